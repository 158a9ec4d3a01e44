"""The FMI 3.0 artefact: same model code, validated, same numbers, same error handling."""

from __future__ import annotations

import math
import shutil
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from hw import fmuplant, model, params, sim
from hw.fmu import export_fmu, layout
from hw.fmu.check import check_fmu, exported_symbols
from hw.references import References, step
from mpc.baseline import LQRI

FMI3_ERROR = 3


@pytest.fixture(scope="module")
def fmu3(fmu_dir):
    return export_fmu("report_2019", fmu_dir / "heli3.fmu", fmi=3).path


@pytest.fixture(scope="module")
def lag_fmu3(fmu_dir, lag_params):
    return export_fmu(lag_params, fmu_dir / "lag3.fmu", fmi=3).path


def test_validation_symbols_and_sources(fmu3, tmp_path):
    assert validate_fmu(str(fmu3)) == []
    md = read_model_description(str(fmu3))
    assert md.fmiVersion == "3.0"
    assert md.modelExchange is not None and md.coSimulation is not None
    zipfile.ZipFile(fmu3).extractall(tmp_path)
    syms = exported_symbols(tmp_path / "binaries" / "x86_64-linux" / "heli.so")
    if syms is not None:
        assert syms and all(s.startswith("fmi3") for s in syms)
    for f in ("heli_model.c", "heli_core.c", "fmi3_wrapper.c", "buildDescription.xml"):
        assert (tmp_path / "sources" / f).is_file()
    # the model code is the FMI 2 artefact's, byte for byte
    fmu2_tree = tmp_path / "fmi2"
    export_fmu("report_2019", tmp_path / "h2.fmu")
    zipfile.ZipFile(tmp_path / "h2.fmu").extractall(fmu2_tree)
    for f in ("heli_model.c", "heli_core.c", "heli_core.h"):
        assert (tmp_path / "sources" / f).read_text() == (fmu2_tree / "sources" / f).read_text()


@pytest.mark.parametrize("which", ["fmu3", "lag_fmu3"])
def test_cs_and_me_match_python_simulator(which, request):
    rep = check_fmu(request.getfixturevalue(which), duration=2.0)
    assert rep.ok, rep.problems
    # same generated RK4 code as hw.sim: the 1e-8 bar, met at rounding level
    assert rep.max_dev_cs <= 1e-8 and rep.max_dev_me <= 1e-8


def test_lqri_loop_on_fmi3(fmu3):
    p = params.preset("report_2019")
    cfg = sim.RunConfig(duration=3.0, references=References(p=step(math.radians(17.2), 0.5)),
                        e0=-p.e_offset)
    np.testing.assert_allclose(fmuplant.run(fmu3, LQRI(p), cfg)["p"],
                               sim.run(p, LQRI(p), cfg)["p"], rtol=0, atol=1e-9)  # rounding


@pytest.fixture
def slave3(fmu3, tmp_path):
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(fmu3))
    extract(str(fmu3), tmp_path)
    msgs: list[tuple[int, str]] = []

    def log(env, status, category, message):
        msgs.append((status, message.decode()))

    fmu = FMU3Slave(guid=md.guid, unzipDirectory=str(tmp_path), modelIdentifier="heli")
    fmu.instantiate(logMessage=log)
    yield fmu, msgs
    fmu.freeInstance()
    shutil.rmtree(tmp_path, ignore_errors=True)


def _raises(msgs, fn, *args, match):
    with pytest.raises(FMICallException) as info:
        fn(*args)
    assert info.value.status == FMI3_ERROR
    assert any(match in m for s, m in msgs if s >= FMI3_ERROR), msgs


def test_bad_use_fmi3(slave3):
    fmu, msgs = slave3
    vr_jp = layout.VR_THETA + model.THETA_INDEX["J_p"]
    _raises(msgs, fmu.setFloat64, [vr_jp], [-1.0], match="J_p must be > 0")
    _raises(msgs, fmu.doStep, 0.0, 0.002, match="not allowed in state Instantiated")
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    _raises(msgs, fmu.setFloat64, [layout.VR_U], [math.nan], match="value must be finite")
    _raises(msgs, fmu.doStep, 0.0, -0.002, match="communicationStepSize must be >= 0")
    fmu.setFloat64([layout.VR_U, layout.VR_U + 1], [4.0, 3.0])
    fmu.doStep(0.0, 0.002)
    assert fmu.getFloat64([layout.VR_TIME]) == [0.002]
    st = fmu.getFMUState()
    blob = fmu.serializeFMUState(st)
    fmu.doStep(0.002, 0.002)
    x1 = fmu.getFloat64([layout.VR_X + i for i in range(6)])
    fmu.setFMUState(fmu.deserializeFMUState(blob))
    fmu.doStep(0.002, 0.002)
    assert fmu.getFloat64([layout.VR_X + i for i in range(6)]) == x1  # bit for bit


def test_fmi3_sources_rebuild_with_a_plain_compiler_call(fmu3, tmp_path):
    import subprocess

    zipfile.ZipFile(fmu3).extractall(tmp_path)
    src = tmp_path / "sources"
    out = tmp_path / "rebuilt.so"
    proc = subprocess.run(["gcc", "-shared", "-fPIC", "-O2", f"-I{src}",
                           *map(str, sorted(src.glob("*.c"))), "-o", str(out), "-lm"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    syms = exported_symbols(out)
    assert syms is None or syms == exported_symbols(tmp_path / "binaries/x86_64-linux/heli.so")
