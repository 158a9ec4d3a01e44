"""The FMU's files: fmpy validation, exported symbols, sources, model description."""

from __future__ import annotations

import shutil
import subprocess
import zipfile

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from hw import model, params
from hw.errors import ConfigError, SolverError
from hw.fmu import export, layout
from hw.fmu.check import check_fmu, exported_symbols
from hw.fmu.export import LIBM_FUNCS


def test_fmpy_validation_finds_no_problem(heli_fmu, lag_fmu):
    assert validate_fmu(str(heli_fmu)) == []
    assert validate_fmu(str(lag_fmu)) == []


def test_both_interfaces_one_binary_and_sources(heli_fmu):
    md = read_model_description(str(heli_fmu))
    assert md.fmiVersion == "2.0"
    assert md.modelExchange.modelIdentifier == md.coSimulation.modelIdentifier == "heli"
    names = zipfile.ZipFile(heli_fmu).namelist()
    assert [n for n in names if n.startswith("binaries/")] == ["binaries/linux64/heli.so"]
    for src in ("sources/heli_model.c", "sources/heli_core.c", "sources/fmi2_wrapper.c",
                "sources/heli_config.h", "sources/fmi2Functions.h"):
        assert src in names


@pytest.mark.skipif(shutil.which("nm") is None, reason="nm (binutils) not installed")
def test_only_fmi2_symbols_exported_and_no_libm_symbol_left(heli_fmu, tmp_path):
    zipfile.ZipFile(heli_fmu).extractall(tmp_path)
    lib = tmp_path / "binaries" / "linux64" / "heli.so"
    syms = exported_symbols(lib)
    assert syms and all(s.startswith("fmi2") for s in syms), syms
    assert {"fmi2Instantiate", "fmi2DoStep", "fmi2GetDerivatives"} <= set(syms)
    # the model's libm calls go through heli_libm.c (resolved at instantiation), so a
    # binary rebuilt without -lm loads in any importer: no libm symbol is left to bind
    undef = subprocess.run(["nm", "-D", "--undefined-only", str(lib)], capture_output=True,
                           text=True).stdout
    names = {line.split()[-1].split("@")[0] for line in undef.splitlines() if line.strip()}
    assert names.isdisjoint(LIBM_FUNCS) and "sincos" not in names, names


def test_sources_rebuild_to_a_working_library(heli_fmu, tmp_path):
    """sources/ alone rebuilds the binary, with a plain compiler call (what another host does)."""
    zipfile.ZipFile(heli_fmu).extractall(tmp_path)
    src = tmp_path / "sources"
    out = tmp_path / "rebuilt.so"
    cmd = ["gcc", "-shared", "-fPIC", "-O2", f"-I{src}", *map(str, sorted(src.glob("*.c"))),
           "-o", str(out), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    syms = exported_symbols(out)
    assert syms is None or syms == exported_symbols(tmp_path / "binaries/linux64/heli.so")
    # the rebuilt library runs: load it in place of the shipped one and step it
    shutil.copyfile(out, tmp_path / "binaries/linux64/heli.so")
    fmu, tmp = open_fmu_dir(tmp_path)
    fmu.setupExperiment()
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.setReal([layout.VR_U, layout.VR_U + 1], [5.0, 5.0])
    fmu.doStep(0.0, 0.1)
    assert fmu.getReal([layout.VR_Y + 3])[0] > 0  # full thrust lifts the arm: e_dot > 0
    fmu.freeInstance()


def open_fmu_dir(root):
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(root / "modelDescription.xml"))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(root), modelIdentifier="heli")
    fmu.instantiate()
    return fmu, root


def test_every_rigparams_field_is_a_tunable_parameter_with_its_unit(heli_fmu):
    md = read_model_description(str(heli_fmu))
    by_name = {v.name: v for v in md.modelVariables}
    p = params.preset("report_2019")
    for key in model.THETA_FIELDS:
        v = by_name[key]
        # without the motor-lag states tau_m is the constant 0 (test_stress covers it)
        kind = ("local", "constant") if key == "tau_m" else ("parameter", "tunable")
        assert (v.causality, v.variability) == kind
        assert v.unit == params.FIELD_INFO[key][0]
        assert float(v.start) == getattr(p, key)
    for nm in layout.state_names(6):
        assert by_name[nm].initial == "exact"
    assert by_name["e"].causality == "output" and "e_offset" in by_name["e"].description
    assert md.defaultExperiment.stepSize == "0.002" or float(md.defaultExperiment.stepSize) == 0.002


def test_lag_structure_fixed_at_export(heli_fmu, lag_fmu):
    n_states = [len(read_model_description(str(f)).derivatives) for f in (heli_fmu, lag_fmu)]
    assert n_states == [6, 8]


def test_check_reports_ok(heli_fmu):
    rep = check_fmu(heli_fmu, duration=1.0)
    assert rep.ok, rep.problems
    assert rep.max_dev_cs <= 1e-8 and rep.max_dev_me <= 1e-8


def test_export_is_atomic_when_the_compiler_fails(tmp_path, monkeypatch):
    monkeypatch.setattr(export, "c_compiler", lambda: "false")
    out = tmp_path / "bad.fmu"
    with pytest.raises(SolverError, match="compiling the FMU failed"):
        export.export_fmu("report_2019", out)
    assert list(tmp_path.iterdir()) == []


def test_export_rejects_bad_input(tmp_path):
    with pytest.raises(ConfigError, match="must end in .fmu"):
        export.export_fmu("report_2019", tmp_path / "x.zip")
    with pytest.raises(ConfigError, match="FMI version"):
        export.export_fmu("report_2019", tmp_path / "x.fmu", fmi=1)
    bad = tmp_path / "neg.toml"
    bad.write_text(params.to_toml(params.preset("report_2019")).replace(
        "J_p = 0.0441", "J_p = -0.0441"))
    with pytest.raises(ConfigError, match="J_p must be > 0"):
        export.export_fmu(bad, tmp_path / "x.fmu")
    assert not (tmp_path / "x.fmu").exists()


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cmake") is None, reason="fmpy compile needs cmake")
def test_fmpy_compile_rebuilds_from_sources_and_passes_the_check(heli_fmu, tmp_path):
    """Another tool's build (fmpy's CMake project from the SourceFiles list) works too."""
    import sys

    fmu = tmp_path / "rebuilt.fmu"
    shutil.copyfile(heli_fmu, fmu)
    proc = subprocess.run([sys.executable, "-m", "fmpy", "compile", str(fmu)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rep = check_fmu(fmu, duration=0.5)
    assert rep.ok, rep.problems
