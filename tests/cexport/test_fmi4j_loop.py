"""A master not written by this project: FMI4j (Java) co-simulates the plant FMU and
the controller FMU (fmi4j/.../CoSimLoop.java); the loop equals the Python one."""

from __future__ import annotations

import io
import subprocess

import numpy as np
import pytest

from hw.fmu import export_fmu
from hw.sim import PLANT_DT, run
from mpc import baseline
from mpc.cexport.fmu import export_ctrl_fmu
from mpc.compare import controllers
from tests.cexport.conftest import scenario_setup
from tests.fmu.test_fmi4j import runner_jar  # noqa: F401 - the built FMI4j jar (fixture)

pytestmark = pytest.mark.slow
#: The issue's bound; the same C and the same generated RK4 run in both loops.
TOL_V = 1e-6


def _cosim(jar, plant_fmu, ctrl_fmu, refs, tmp_path):
    path = tmp_path / "refs.csv"
    np.savetxt(path, refs, delimiter=",", fmt="%.17g")
    cmd = ["java", "-cp", str(jar), "helilab.fmi4j.CoSimLoop", str(plant_fmu), str(ctrl_fmu),
           str(path), repr(PLANT_DT), "x_p=0.0", "x_e=0.0", "x_lambda=0.0"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return np.genfromtxt(io.StringIO(proc.stdout), delimiter=",", names=True)


@pytest.mark.parametrize("controller", ["lqri", "mpc"])
def test_fmi4j_cosimulation_equals_python(controller, runner_jar, c_build, tmp_path):  # noqa: F811
    # pitch_erate_large: the LQR+I's reference is shaped near the upper elevation bound
    sc, plant, design, rc = scenario_setup("pitch_erate_large",
                                           60.0 if controller == "lqri" else 10.0)
    if controller == "lqri":
        py, fresh = baseline.LQRI(design), baseline.LQRI(design)
    else:
        (py, _), (fresh, _) = controllers(sc, design), controllers(sc, design)
    ctrl_fmu = export_ctrl_fmu(c_build(design, fresh), tmp_path / "ctrl.fmu")
    plant_fmu = export_fmu(plant, tmp_path / "plant.fmu").path
    lp = run(plant, py, rc)
    refs = np.column_stack([lp["p_ref"], lp["e_dot_ref"], lp["lambda_ref"], lp["e_ref"]])
    got = _cosim(runner_jar, plant_fmu, ctrl_fmu, refs, tmp_path)
    cmd = np.clip(np.column_stack([lp["Vf"], lp["Vb"]]), plant.v_min, plant.v_max)
    np.testing.assert_allclose(np.column_stack([got["Vf"], got["Vb"]]), cmd, rtol=0, atol=TOL_V)
    np.testing.assert_allclose(got["x_p"], lp["x_p"], rtol=0, atol=TOL_V)
