"""The FMU rebuilt from its sources/ by fmpy's build (CMake, no -lm) runs in an
importer that has no libm of its own, and gives the simulator's numbers."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description

from hw import model, params, sim
from hw.fmu.export import fmi_header_dir

LOADER = Path(__file__).with_name("loader.c")


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cmake") is None, reason="fmpy's build needs cmake")
def test_rebuild_with_fmpy_runs_without_libm(heli_fmu, tmp_path):
    from fmpy.build import build_platform_binary

    tree = tmp_path / "fmu"
    extract(str(heli_fmu), str(tree))
    so = tree / "binaries" / "linux64" / "heli.so"
    so.unlink()
    (tmp_path / "build").mkdir()
    build_platform_binary(tree.resolve(), build_dir=tmp_path / "build")
    assert so.is_file()
    # an importer linked without libm, loading the binary with RTLD_NOW: any
    # unresolved libm symbol (the old "undefined symbol: sincos") fails here
    exe = tmp_path / "loader"
    subprocess.run(["gcc", "-std=gnu11", f"-I{fmi_header_dir()}", str(LOADER), "-o", str(exe)],
                   check=True)
    ldd = subprocess.run(["ldd", str(exe)], capture_output=True, text=True).stdout
    assert "libm." not in ldd
    guid = read_model_description(str(heli_fmu)).guid
    out = subprocess.run([str(exe), str(so), guid], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout
    x = np.array([float(v) for v in out.stdout.split()])
    p = params.preset("report_2019")
    ref = sim.simulate_inputs(p, model.rest_state(p), np.tile([3.0, 4.0], (500, 1)))[-1]
    # the same RK4 code compiled twice (-O2 here, -O3 by CMake): rounding only
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-10)
