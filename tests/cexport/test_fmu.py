"""The controller FMU: a valid FMI 2.0 Co-Simulation FMU, and with the plant FMU,
co-simulated through fmpy, the Python closed loop."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from hw import fmuplant
from hw.fmu import export_fmu
from hw.sim import run
from mpc import baseline
from mpc.cexport.fmu import FmuController, export_ctrl_fmu
from mpc.compare import controllers
from tests.cexport.conftest import scenario_setup

#: The issue's bound for FMU co-simulation against the Python loop; measured 1e-13 V
#: (the same C inside, the plant FMU's generated RK4 equal to hw.sim's).
TOL_V = 1e-6


@pytest.fixture(scope="module")
def loop_fmus(c_build, tmp_path_factory):
    """(scenario setup, Python MPC, plant FMU, controller FMU) of pitch_large."""
    out = tmp_path_factory.mktemp("ctrl-fmu")
    sc, plant, design, rc = scenario_setup("pitch_large", 20.0)
    py, _ = controllers(sc, design)
    fresh, _ = controllers(sc, design)
    ctrl_fmu = export_ctrl_fmu(c_build(design, fresh), out / "mpc.fmu")
    plant_fmu = export_fmu(plant, out / "plant.fmu").path
    return (sc, plant, design, rc), py, plant_fmu, ctrl_fmu


def test_fmu_is_valid_and_carries_its_sources(loop_fmus):
    from fmpy.validation import validate_fmu

    *_, ctrl_fmu = loop_fmus
    assert validate_fmu(str(ctrl_fmu)) == []
    zf = zipfile.ZipFile(ctrl_fmu)
    names = zf.namelist()
    runtime = ("heli_ctrl.c", "heli_ctrl_data.c", "fmi2_ctrl.c", "heli_kkt.c", "heli_shape.c",
               "osqp/heli_qp_workspace.c")
    for f in [f"sources/{n}" for n in runtime + ("heli_kkt.h", "heli_shape.h")] + [
            "binaries/linux64/heli_ctrl.so"]:
        assert f in names
    md = zf.read("modelDescription.xml").decode()
    for n in runtime:  # the C files an importer compiles from sources/
        assert f'<File name="{n}"/>' in md


def test_guid_covers_every_source_of_the_fmu(loop_fmus, c_build, tmp_path):
    """The GUID is a hash of every C source and header the FMU is built from (the
    runtime, heli_kkt, heli_shape, the generated data and OSQP's solver): changing
    any one gives another GUID; the tree's own programs are not part of it."""
    import shutil

    from mpc.cexport.fmu import _guid

    (sc, _, design, _), *_ = loop_fmus
    tree = tmp_path / "tree"
    shutil.copytree(c_build(design, controllers(sc, design)[0]), tree)  # the FMU's tree
    base = _guid(tree)
    for name in ("heli_kkt.c", "heli_kkt.h", "heli_shape.c", "heli_shape.h",
                 "heli_kalman.h", "osqp/heli_qp_workspace.c", "osqp/src/matrix.c"):
        f = tree / name
        text = f.read_bytes()
        f.write_bytes(text + b"\n")
        assert _guid(tree) != base, name
        f.write_bytes(text)
    assert _guid(tree) == base
    (tree / "heli_ctrl_fuzz.c").write_text("/* a tool, not built into the FMU */\n")
    assert _guid(tree) == base


def _fly_and_compare(plant_fmu, ctrl, rc, plant, lp):
    """The two FMUs co-simulated through fmpy; their commands equal the Python loop's."""
    try:
        lf = fmuplant.run(plant_fmu, ctrl, rc, params=plant)
    finally:
        ctrl.close()
    np.testing.assert_allclose(np.column_stack([lf["Vf"], lf["Vb"]]),
                               np.column_stack([lp["Vf"], lp["Vb"]]), rtol=0, atol=TOL_V)
    return lf


@pytest.mark.slow
def test_plant_and_controller_fmus_in_fmpy_equal_python(loop_fmus):
    (sc, plant, design, rc), py, plant_fmu, ctrl_fmu = loop_fmus
    lp = run(plant, py, rc)
    lf = _fly_and_compare(plant_fmu, FmuController(ctrl_fmu), rc, plant, lp)
    np.testing.assert_allclose(lf["x_p"], lp["x_p"], rtol=0, atol=TOL_V)


@pytest.fixture(scope="module")
def lqri_fmu(c_build, tmp_path_factory):
    sc, plant, design, rc = scenario_setup("pitch_erate_large", 1.0)
    out = tmp_path_factory.mktemp("lqri-fmu")
    return export_ctrl_fmu(c_build(design, baseline.LQRI(design)), out / "lqri.fmu")


@pytest.mark.slow
def test_lqri_fmu_shapes_as_the_python_loop(loop_fmus, lqri_fmu):
    """pitch_erate_large drives the elevation rate into its bound near the upper
    elevation bound: the shaped Python LQR+I, and the FMUs, both shape there."""
    (_, plant, _, _), _, plant_fmu, _ = loop_fmus
    sc, plant_e, design, rc = scenario_setup("pitch_erate_large", 20.0)
    assert plant_e == plant  # the same plant FMU serves both scenarios
    lp = run(plant, baseline.LQRI(design), rc)
    ctrl = FmuController(lqri_fmu)
    shaped = 0
    step = ctrl.step

    def counted(t, x_hat, r):  # the FMU's own flags, step by step
        nonlocal shaped
        u = step(t, x_hat, r)
        shaped += ctrl.flags()[1] != 0
        return u

    ctrl.step = counted
    _fly_and_compare(plant_fmu, ctrl, rc, plant, lp)
    assert shaped > 100


def test_fmu_holds_through_bad_encoder_samples(lqri_fmu):
    """NaN encoder inputs: the law is skipped, the last good command held 0.1 s, then
    hover; flagged in the held output."""
    hover = np.full(2, scenario_setup("pitch_erate_large", 1.0)[2].Vs0 / 2.0)
    ctrl = FmuController(lqri_fmu)
    try:
        ctrl.reset()
        good = ctrl.step(0.0, np.array([0.2, 0, 0, 0, 0, 0]), np.zeros(4))
        seen = []
        for k in range(1, 80):
            u = ctrl.step(k * 0.002, np.full(6, np.nan), np.zeros(4))
            src, cause, _ = ctrl.status()
            held, _ = ctrl.flags()
            assert cause == 5 and held & 16 and held & 7 == 7  # bad input, guard, encoders
            seen.append(src)
            np.testing.assert_array_equal(u, good if src == 1 else hover)
        assert seen.count(1) == 50 and seen.count(3) == 29  # 0.1 s held, then hover
    finally:
        ctrl.close()


def test_tunable_and_bad_calls(c_build, tmp_path):
    """p_max is tunable (a lower soft limit changes the command); a doStep that is not
    a whole number of periods and a value out of range are refused, not crashes."""
    from fmpy.fmi1 import FMICallException

    sc, plant, design, rc = scenario_setup("pitch_large", 1.0)
    fmu = export_ctrl_fmu(c_build(design, baseline.LQRI(design)), tmp_path / "lqri.fmu")
    ctrl = FmuController(fmu)
    try:
        ctrl.reset()
        u = ctrl.step(0.0, np.zeros(6), np.array([0.3, 0.0, 0.0, 0.0]))
        assert np.all(np.abs(u) <= 5.0) and ctrl.status() == [4, 0, 0]
        with pytest.raises(FMICallException):
            ctrl.fmu.doStep(currentCommunicationPoint=0.002, communicationStepSize=0.003)
        with pytest.raises(FMICallException):
            ctrl.fmu.setReal([34], [-10.0])  # v_max below v_min
        ctrl.fmu.setReal([34], [3.0])
        u = ctrl.step(0.002, np.zeros(6), np.array([0.45, 0.3, 0.0, 0.0]))
        assert u.max() <= 3.0
    finally:
        ctrl.close()
