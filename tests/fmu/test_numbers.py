"""The FMU's numbers against the Python simulator, its derivatives, state and instances."""

from __future__ import annotations

import shutil

import casadi as ca
import numpy as np
import pytest

from hw import fmuplant, model, params, sim
from hw.fmu import layout
from hw.fmu.check import check_inputs, simulate_cs_fmpy, simulate_me_rk4

from .conftest import open_fmu

# Same generated RK4 code on both sides; 1e-8 is the bar, the
# measured deviation is at rounding level (~1e-15).
TOL = 1e-8


@pytest.mark.parametrize("which", ["heli_fmu", "lag_fmu"])
def test_cs_and_me_match_python_simulator(which, request, lag_params):
    path = request.getfixturevalue(which)
    p = params.preset("report_2019") if which == "heli_fmu" else lag_params
    u = check_inputs(p, 1500, seed=3)
    x0 = model.rest_state(p, e_encoder=0.05, p=-0.1, lam=0.2)
    ref = sim.simulate_inputs(p, x0, u)
    np.testing.assert_allclose(simulate_cs_fmpy(path, x0, u, sim.PLANT_DT), ref, rtol=0, atol=TOL)
    np.testing.assert_allclose(simulate_me_rk4(path, x0, u, sim.PLANT_DT), ref, rtol=0, atol=TOL)
    # the run goes somewhere (not a trivial match), down onto the table: the
    # stops' contact is exercised on both sides too
    assert np.ptp(ref[:, model.State.P]) > 0.3
    assert ref[:, model.State.E].min() < p.e_stop_low


def test_tuned_parameters_and_disturbance_match(heli_fmu, rng):
    """Parameters set at run time (no re-export) and disturbance torques reach the model."""
    p = params.preset("report_2019").with_(J_p=0.06, Kf=0.15, d_e=0.1, c_lambda=0.02,
                                           k_pitch=0.03, e_offset=-0.4)
    u = model.hover_input(p) + rng.normal(0, 0.8, (1000, 2))
    d = rng.normal(0, 0.05, (1000, 3))
    x0 = model.rest_state(p, e_encoder=0.2)
    ref = sim.simulate_inputs(p, x0, u, d=d)
    got = fmuplant.simulate_inputs(heli_fmu, x0, u, d=d, params=p)
    np.testing.assert_allclose(got, ref, rtol=0, atol=TOL)
    plain = fmuplant.simulate_inputs(heli_fmu, x0, u, params=p)
    assert np.max(np.abs(plain - ref)) > 1e-3  # the torques did matter


def test_substeps_inside_dostep(heli_fmu):
    """One 20 ms doStep = ten 2 ms RK4 sub-steps (h_max = 2 ms), inputs held."""
    p = params.preset("report_2019")
    u = np.tile([3.0, 4.5], (10, 1))
    x0 = model.rest_state(p, e_encoder=0.1)
    ref = sim.simulate_inputs(p, x0, u)[-1]
    with fmuplant.FmuPlant(heli_fmu) as plant:
        plant.start(x0)
        plant.step([3.0, 4.5], h=0.02)
        np.testing.assert_allclose(plant.state(), ref, rtol=0, atol=1e-12)  # rounding only


def _jac_fd(fmu, x, u, eps=1e-6):
    """Central differences of fmi2GetDerivatives with respect to the states and Vf, Vb."""
    nx = x.size
    from ctypes import c_double

    out = np.zeros((nx, nx + 2))
    xb, db = (c_double * nx)(), (c_double * nx)()

    def f(xv, uv):
        xb[:] = xv
        fmu.setContinuousStates(xb, nx)
        fmu.setReal([layout.VR_U, layout.VR_U + 1], list(uv))
        fmu.getDerivatives(db, nx)
        return np.array(db[:])

    for j in range(nx + 2):
        dx, du = np.zeros(nx), np.zeros(2)
        (dx if j < nx else du)[j if j < nx else j - nx] = eps
        out[:, j] = (f(x + dx, u + du) - f(x - dx, u - du)) / (2 * eps)
    f(x, u)
    return out


def test_directional_derivatives_are_exact(lag_fmu, lag_params):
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
        fmu.setContinuousStates((np.ctypeslib.as_ctypes(x.copy())), nx)
        fmu.setReal([layout.VR_U, layout.VR_U + 1], list(u))
        unknowns = [layout.VR_DX + i for i in range(nx)]
        knowns = [layout.VR_X + i for i in range(nx)] + [layout.VR_U, layout.VR_U + 1]
        J = np.column_stack([fmu.getDirectionalDerivative(unknowns, knowns, list(e))
                             for e in np.eye(nx + 2)])
        # against CasADi's Jacobian of the model evaluated in Python: same expression
        xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", 2)
        rhs = model.dynamics(True)(xs, us, model.theta_of(lag_params), np.zeros(3))
        Jca = ca.Function("j", [xs, us], [ca.jacobian(rhs, ca.vertcat(xs, us))])(x, u).full()
        np.testing.assert_allclose(J, Jca, rtol=1e-12, atol=1e-12)  # rounding of one expression
        # against finite differences of the FMU's own derivatives (independent of the Jacobian)
        np.testing.assert_allclose(J, _jac_fd(fmu, x, u), rtol=1e-6, atol=1e-6)  # O(eps^2) + noise
        # outputs: e = x_e - e_offset has derivative 1 along x_e
        assert fmu.getDirectionalDerivative([layout.VR_Y + 2], [layout.VR_X + 2], [1.0]) == [1.0]
    finally:
        fmu.terminate()
        fmu.freeInstance()
        shutil.rmtree(tmp, ignore_errors=True)


def _steps(fmu, n, t0, u=(3.0, 4.0)):
    fmu.setReal([layout.VR_U, layout.VR_U + 1], list(u))
    t = t0
    for _ in range(n):
        fmu.doStep(t, 0.002)
        t += 0.002
    return np.array(fmu.getReal([layout.VR_X + i for i in range(6)])), t


def test_fmu_state_get_set_and_serialize(heli_fmu):
    a, ta = open_fmu(heli_fmu, "cs", "a")
    b, tb = open_fmu(heli_fmu, "cs", "b")
    try:
        for f in (a, b):
            f.setupExperiment()
            f.enterInitializationMode()
            f.exitInitializationMode()
        _, t = _steps(a, 100, 0.0)
        st = a.getFMUstate()
        x_ref, _ = _steps(a, 200, t, (4.0, 3.0))
        a.setFMUstate(st)
        x_again, _ = _steps(a, 200, t, (4.0, 3.0))
        np.testing.assert_array_equal(x_again, x_ref)  # deterministic: bit for bit
        blob = a.serializeFMUstate(st)
        st_b = b.deSerializeFMUstate(blob)
        b.setFMUstate(st_b)
        x_b, _ = _steps(b, 200, t, (4.0, 3.0))
        np.testing.assert_array_equal(x_b, x_ref)
        assert a.getReal([layout.VR_THETA + model.THETA_INDEX["J_p"]]) == [0.0441]
        a.freeFMUstate(st)
        b.freeFMUstate(st_b)
    finally:
        for f, d in ((a, ta), (b, tb)):
            f.freeInstance()
            shutil.rmtree(d, ignore_errors=True)


def test_several_instances_in_one_process_are_independent(heli_fmu, tmp_path):
    """Three instances of one loaded library, different parameters, stepped interleaved."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    p1 = params.preset("report_2019")
    p2 = p1.with_(J_p=0.08, Kf=0.13)
    u = np.tile(model.hover_input(p1) + [0.3, -0.2], (300, 1))
    x0 = model.rest_state(p1)
    md = read_model_description(str(heli_fmu))
    extract(str(heli_fmu), tmp_path)  # one unzip dir: the same shared object for all
    insts = [FMU2Slave(guid=md.guid, unzipDirectory=str(tmp_path), modelIdentifier="heli",
                       instanceName=f"i{k}") for k in range(3)]
    vr_th = [layout.VR_THETA + i for i in range(model.N_THETA)]
    vr_x = [layout.VR_X + i for i in range(6)]
    try:
        for f, p in zip(insts, (p1, p2, p1), strict=True):
            f.instantiate()
            f.setupExperiment()
            f.setReal(vr_th, list(model.theta_of(p)))
            f.setReal(vr_x, list(x0))
            f.enterInitializationMode()
            f.exitInitializationMode()
        t = 0.0
        for k in range(u.shape[0]):
            for f in insts:
                f.setReal([layout.VR_U, layout.VR_U + 1], list(u[k]))
                f.doStep(t, 0.002)
            t += 0.002
        got = [np.array(f.getReal(vr_x)) for f in insts]
    finally:
        for f in insts:
            f.freeInstance()
    np.testing.assert_allclose(got[0], sim.simulate_inputs(p1, x0, u)[-1], rtol=0, atol=TOL)
    np.testing.assert_allclose(got[1], sim.simulate_inputs(p2, x0, u)[-1], rtol=0, atol=TOL)
    np.testing.assert_array_equal(got[0], got[2])
    assert np.max(np.abs(got[0] - got[1])) > 1e-3  # the parameters did differ


def test_model_exchange_with_fmpys_own_variable_step_solver(heli_fmu):
    """fmpy's CVode on the ME interface agrees with hw.sim's RK4 to RK4's own error."""
    from fmpy import simulate_fmu

    p = params.preset("report_2019")
    x0 = model.rest_state(p, e_encoder=0.05, p=0.1)
    names = layout.state_names(6)
    const_u = np.array([(0.0, 3.0, 4.5)], dtype=[("time", float), ("Vf", float), ("Vb", float)])
    res = simulate_fmu(str(heli_fmu), fmi_type="ModelExchange", solver="CVode",
                       relative_tolerance=1e-10, stop_time=2.0, output_interval=0.002,
                       start_values=dict(zip(names, map(float, x0), strict=True)),
                       output=names, input=const_u)
    got = np.column_stack([res[nm] for nm in names])
    ref = sim.simulate_inputs(p, x0, np.tile([3.0, 4.5], (1000, 1)))
    # RK4 at 2 ms is accurate to ~1e-8 here (measured 1.1e-8); CVode at rtol 1e-10
    np.testing.assert_allclose(got, ref[:got.shape[0]], rtol=0, atol=1e-6)
    assert np.ptp(ref[:, model.State.P]) > 0.5  # a real motion, not a resting arm
