"""The FMU's IMU outputs: hw.imu's noise-free equations, generated into its C code."""

from __future__ import annotations

import shutil
from ctypes import c_double

import casadi as ca
import numpy as np
import pytest
from fmpy import extract, read_model_description

from hw import fmuplant, model, params, sim
from hw.fmu import export_fmu, layout
from hw.fmu.check import check_fmu, check_inputs
from hw.imu import (
    IMU_NAMES,
    IMU_UNITS,
    body_rates,
    imu_function,
    noise_free,
    specific_force,
)

from .conftest import open_fmu

#: The brief's bar. Same state to rounding (~1e-15) and the same arithmetic on it.
TOL = 1e-9
VR_IMU = [layout.VR_IMU + i for i in range(len(IMU_NAMES))]


@pytest.fixture(scope="module")
def fmu3(fmu_dir):
    return export_fmu("report_2019", fmu_dir / "imu3.fmu", fmi=3).path


@pytest.fixture(scope="module")
def lag_fmu3(fmu_dir, lag_params):
    return export_fmu(lag_params, fmu_dir / "imu_lag3.fmu", fmi=3).path


CASES = [("heli_fmu", False), ("lag_fmu", True), ("fmu3", False), ("lag_fmu3", True)]


def _case(request, which, lag, lag_params):
    return request.getfixturevalue(which), lag_params if lag else params.preset("report_2019")


def _trajectory(p, n=1000, seed=5):
    """Python simulator run (N + 1, nx) with its inputs (N, 2) and torques (N, 3)."""
    rng = np.random.default_rng(seed)
    u = check_inputs(p, n, seed)  # includes holds past v_max and at v_min (the clamp)
    d = rng.normal(0, 0.03, (n, 3))
    x0 = model.rest_state(p, e_encoder=0.05, p=-0.1, lam=0.2)
    return sim.simulate_inputs(p, x0, u, d=d), u, d


def imu_reference(p, xs, u, d) -> np.ndarray:
    """hw.imu's float equations (N, 6) on states xs (N, nx) with inputs u, d held."""
    lag = model.has_lag(p)
    n = xs.shape[0]
    xdot = model.dynamics(lag).map(n)(xs.T, u.T, model.theta_of(p), d.T).full().T
    return np.array([np.r_[body_rates(x[0], x[2], x[[1, 3, 5]]),
                           specific_force(x, xd, p.l_h, p.g)] for x, xd in zip(xs, xdot,
                                                                                strict=True)])


def test_model_description_has_the_imu_outputs_with_units(heli_fmu, fmu3):
    for path in (heli_fmu, fmu3):
        vs = {v.name: v for v in read_model_description(str(path)).modelVariables}
        for i, (nm, unit) in enumerate(zip(IMU_NAMES, IMU_UNITS, strict=True)):
            v = vs[nm]
            assert (v.valueReference, v.causality, v.unit) == (layout.VR_IMU + i, "output", unit)


@pytest.mark.parametrize("which, lag", CASES)
def test_cs_imu_outputs_match_hw_imu(which, lag, request, lag_params):
    """After each 2 ms doStep the IMU outputs are hw.imu at the new state, inputs held."""
    path, p = _case(request, which, lag, lag_params)
    xs, u, d = _trajectory(p)
    got = np.empty((u.shape[0], 6))
    with fmuplant.FmuPlant(path, p) as plant:
        plant.start(xs[0])
        for k in range(u.shape[0]):
            plant.step(u[k], d[k])
            got[k] = plant.imu()
    ref = imu_reference(p, xs[1:], u, d)
    np.testing.assert_allclose(got, ref, rtol=0, atol=TOL)
    np.testing.assert_array_equal(noise_free(p, xs[1:], u, d), ref)  # the public helper
    # a real motion: gyro and the non-gravity part of the accelerometer both move
    assert np.all(np.ptp(ref, axis=0) > 0.1)  # every axis moves (measured ptp >= 0.15)


@pytest.mark.parametrize("which, lag", CASES)
def test_me_imu_outputs_match_hw_imu(which, lag, request, lag_params, tmp_path):
    """Model Exchange: states and inputs set by the host, IMU outputs read at that point."""
    path, p = _case(request, which, lag, lag_params)
    xs, u, d = _trajectory(p, n=400, seed=6)
    xs = xs[:-1]
    md = read_model_description(str(path))
    extract(str(path), tmp_path)
    kw = dict(guid=md.guid, unzipDirectory=str(tmp_path), modelIdentifier="heli",
              instanceName="me")
    nx = xs.shape[1]
    th = list(model.theta_of(p))
    vr_th = [layout.VR_THETA + i for i in range(model.N_THETA)]
    vr_ud = [layout.VR_U, layout.VR_U + 1] + [layout.VR_D + i for i in range(3)]
    if md.fmiVersion.startswith("3"):
        from fmpy.fmi3 import FMU3Model

        fmu = FMU3Model(**kw)
        fmu.instantiate()
        fmu.enterInitializationMode(startTime=0.0)
        fmu.setFloat64(vr_th, th)
        fmu.exitInitializationMode()
        fmu.updateDiscreteStates()
        set_, get_ = fmu.setFloat64, fmu.getFloat64
    else:
        from fmpy.fmi2 import FMU2Model

        fmu = FMU2Model(**kw)
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.setReal(vr_th, th)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.newDiscreteStates()
        set_, get_ = fmu.setReal, fmu.getReal
    fmu.enterContinuousTimeMode()
    xb = (c_double * nx)()
    got = np.empty((xs.shape[0], 6))
    try:
        for k, x in enumerate(xs):
            xb[:] = x
            fmu.setContinuousStates(xb, nx)
            set_(vr_ud, [*map(float, u[k]), *map(float, d[k])])
            got[k] = get_(VR_IMU)
    finally:
        fmu.terminate()
        fmu.freeInstance()
    np.testing.assert_allclose(got, imu_reference(p, xs, u, d), rtol=0, atol=TOL)


def _imu_jac_fd(fmu, x, u, eps=1e-6):
    """Central differences of the FMU's IMU outputs with respect to the states and Vf, Vb."""
    nx = x.size
    xb = (c_double * nx)()

    def f(xv, uv):
        xb[:] = xv
        fmu.setContinuousStates(xb, nx)
        fmu.setReal([layout.VR_U, layout.VR_U + 1], list(uv))
        return np.array(fmu.getReal(VR_IMU))

    out = np.zeros((6, nx + 2))
    for j in range(nx + 2):
        dx, du = np.zeros(nx), np.zeros(2)
        (dx if j < nx else du)[j if j < nx else j - nx] = eps
        out[:, j] = (f(x + dx, u + du) - f(x - dx, u - du)) / (2 * eps)
    f(x, u)
    return out


def test_imu_directional_derivatives_are_exact(lag_fmu, lag_params):
    """ME: d(IMU)/d[x; u; d] from the generated Jacobian equals CasADi's and the FMU's own FD."""
    nx = 8
    fmu, tmp = open_fmu(lag_fmu, "me")
    try:
        fmu.setupExperiment()
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.newDiscreteStates()
        fmu.enterContinuousTimeMode()
        x = np.array([0.2, -0.3, 0.1, 0.4, 0.5, -0.2, 3.0, 4.0])
        u = np.array([2.5, 3.5])
        fmu.setContinuousStates(np.ctypeslib.as_ctypes(x.copy()), nx)
        fmu.setReal([layout.VR_U, layout.VR_U + 1], list(u))
        knowns = ([layout.VR_X + i for i in range(nx)] + [layout.VR_U, layout.VR_U + 1]
                  + [layout.VR_D + i for i in range(3)])
        J = np.column_stack([fmu.getDirectionalDerivative(VR_IMU, knowns, list(e))
                             for e in np.eye(nx + 5)])
        xs, us, ds = ca.SX.sym("x", nx), ca.SX.sym("u", 2), ca.SX.sym("d", 3)
        y = imu_function(True)(xs, us, model.theta_of(lag_params), ds)
        Jca = ca.Function("j", [xs, us, ds], [ca.jacobian(y, ca.vertcat(xs, us, ds))])(
            x, u, np.zeros(3)).full()
        np.testing.assert_allclose(J, Jca, rtol=1e-12, atol=1e-12)  # rounding of one expression
        # independent of the Jacobian: finite differences of the FMU's IMU outputs
        np.testing.assert_allclose(J[:, :nx + 2], _imu_jac_fd(fmu, x, u), rtol=1e-6,
                                   atol=1e-6)  # O(eps^2) truncation + rounding / eps
        # with the motor lag the thrust acts through the lag states, the torques directly
        assert np.min(np.max(np.abs(J[3:, 6:8]), axis=0)) > 0.01
        assert np.all(J[:, nx:nx + 2] == 0)
        assert np.max(np.abs(J[3:, nx + 2:])) > 0.01
    finally:
        fmu.terminate()
        fmu.freeInstance()
        shutil.rmtree(tmp, ignore_errors=True)


def test_cs_imu_derivative_with_respect_to_the_inputs(heli_fmu):
    """CS: the knowns are the inputs; the IMU's direct feedthrough from Vf, Vb is exact."""
    p = params.preset("report_2019")
    fmu, tmp = open_fmu(heli_fmu, "cs")
    try:
        fmu.setupExperiment()
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        u = model.hover_input(p) + [0.4, -0.3]
        fmu.setReal([layout.VR_U, layout.VR_U + 1], list(u))
        for t in np.arange(50) * 0.002:
            fmu.doStep(t, 0.002)
        x = np.array(fmu.getReal([layout.VR_X + i for i in range(6)]))
        J = np.column_stack([fmu.getDirectionalDerivative(VR_IMU, [layout.VR_U, layout.VR_U + 1],
                                                          list(e)) for e in np.eye(2)])
        us = ca.SX.sym("u", 2)
        y = imu_function(False)(x, us, model.theta_of(p), np.zeros(3))
        Jca = ca.Function("j", [us], [ca.jacobian(y, us)])(u).full()
        np.testing.assert_allclose(J, Jca, rtol=1e-12, atol=1e-12)  # rounding of one expression
        assert np.max(np.abs(J)) > 0.01  # not a structurally zero block
    finally:
        fmu.terminate()
        fmu.freeInstance()
        shutil.rmtree(tmp, ignore_errors=True)


def _casadi_imu_jacobian(lag, p, x, u, d):
    nx = x.size
    xs, us, ds = ca.SX.sym("x", nx), ca.SX.sym("u", 2), ca.SX.sym("d", 3)
    y = imu_function(lag)(xs, us, model.theta_of(p), ds)
    return ca.Function("j", [xs, us, ds], [ca.jacobian(y, ca.vertcat(xs, us, ds))])(
        x, u, d).full()


@pytest.mark.parametrize("which, lag", [("fmu3", False), ("lag_fmu3", True)])
def test_fmi3_directional_and_adjoint_derivatives_of_the_imu(which, lag, request, lag_params,
                                                             tmp_path):
    from fmpy.fmi3 import FMU3Model

    path, p = _case(request, which, lag, lag_params)
    nx = model.nx_of(lag)
    md = read_model_description(str(path))
    extract(str(path), tmp_path)
    fmu = FMU3Model(guid=md.guid, unzipDirectory=str(tmp_path), modelIdentifier="heli",
                    instanceName="me3")
    fmu.instantiate()
    try:
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        fmu.updateDiscreteStates()
        fmu.enterContinuousTimeMode()
        x = np.array([0.2, -0.3, 0.1, 0.4, 0.5, -0.2, 3.0, 4.0])[:nx]
        u, d = np.array([2.5, 3.5]), np.array([0.01, -0.02, 0.03])
        fmu.setContinuousStates((c_double * nx)(*x), nx)
        knowns = ([layout.VR_X + i for i in range(nx)] + [layout.VR_U, layout.VR_U + 1]
                  + [layout.VR_D + i for i in range(3)])
        fmu.setFloat64(knowns[nx:], [*u, *d])
        fwd = np.column_stack([fmu.getDirectionalDerivative(VR_IMU, knowns, list(e))
                               for e in np.eye(len(knowns))])
        adj = np.vstack([fmu.getAdjointDerivative(VR_IMU, knowns, list(e), len(knowns))
                         for e in np.eye(6)])
    finally:
        fmu.terminate()
        fmu.freeInstance()
    Jca = _casadi_imu_jacobian(lag, p, x, u, d)
    np.testing.assert_allclose(fwd, Jca, rtol=1e-12, atol=1e-12)  # rounding of one expression
    np.testing.assert_array_equal(adj, fwd)  # the same Jacobian entries, read transposed
    assert np.count_nonzero(fwd) > 20  # a real block, not all zeros


@pytest.mark.parametrize("which, lag", CASES)
def test_model_structure_lists_the_imu_feedthrough(which, lag, request, lag_params):
    """Dependencies from the Jacobian's pattern: without the motor lag the accelerometer
    feels Vf, Vb at once (direct feedthrough); with it, through the lag states only."""
    path, _ = _case(request, which, lag, lag_params)
    deps = {o.variable.name: {v.name for v in o.dependencies}
            for o in read_model_description(str(path)).outputs}
    assert set(IMU_NAMES) <= set(deps)
    for nm in ("imu_ay", "imu_az"):
        assert ({"Vf", "Vb"} <= deps[nm]) != lag
        assert ({"x_vf", "x_vb"} <= deps[nm]) == lag
        assert {"tau_e", "tau_lambda", "x_p", "x_e"} <= deps[nm]
    assert deps["imu_gx"] == {"x_p_dot", "x_e", "x_lambda_dot"}  # gx = p_dot - lambda_dot sin e


@pytest.mark.parametrize("which", ["heli_fmu", "lag_fmu3"])
def test_check_compares_the_imu_outputs(which, request):
    rep = check_fmu(request.getfixturevalue(which), duration=1.0)
    assert rep.ok, rep.problems
    assert rep.max_dev_imu <= 1e-8  # check.TOLERANCE; measured at rounding level


def test_check_reports_an_fmu_without_imu_outputs(heli_fmu, tmp_path):
    """An FMU whose description lacks the IMU outputs is a problem, not a crash."""
    import zipfile

    old = tmp_path / "old.fmu"
    with zipfile.ZipFile(heli_fmu) as src, zipfile.ZipFile(old, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'name="imu_gx"', b'name="gyro_x"')
            dst.writestr(item, data)
    rep = check_fmu(old, duration=0.2)
    assert any("no IMU outputs" in p for p in rep.problems)
    assert np.isnan(rep.max_dev_imu)
