"""The one model: RK4 against solve_ivp, against the linear model, and its terms."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hw import linear, model, sim


def _rich(report):
    # every optional term switched on, so the comparison exercises all of them
    return report.with_(d_p=0.004, d_e=0.05, d_lambda=0.05, tau_m=0.12, k_pitch=0.02,
                        c_p=0.002, c_e=0.01, c_lambda=0.01, k_elev=0.1, Kf2=0.01, k_cf=1.0)


@pytest.mark.parametrize("lagged", [False, True])
def test_rk4_matches_solve_ivp_over_10s(report, rng, lagged):
    p = _rich(report) if lagged else report.with_(d_p=0.004, k_pitch=0.02)
    # the run climbs past the upper stop (0.61 rad): the stops' contact is only
    # once differentiable, which costs RK4 its h^4 order; test_stops covers them
    p = p.with_(k_stop=0.0)
    lag = model.has_lag(p)
    f = model.dynamics(lag)
    th = model.theta_of(p)
    # piecewise-constant inputs held for 0.1 s, some beyond the clamp
    n_seg, per = 100, 50
    vd = rng.uniform(-1.5, 1.5, n_seg)
    vs = p.Vs0 + rng.uniform(-1.0, 1.0, n_seg)
    vs[::17] = 12.0  # Vf, Vb = 6 V: clamped to 5 V
    u_seg = np.column_stack(model.vs_vd_to_vf_vb(vs, vd))
    u = np.repeat(u_seg, per, axis=0)
    x0 = model.hover_state(p)
    xs = sim.simulate_inputs(p, x0, u)
    x = x0.copy()
    zero_d = np.zeros(3)
    for k in range(n_seg):
        sol = solve_ivp(lambda t, y, uk=u_seg[k]: np.array(f(y, uk, th, zero_d)).ravel(),
                        (0, per * sim.PLANT_DT), x, method="DOP853", rtol=1e-12, atol=1e-13)
        x = sol.y[:, -1]
        # RK4 at 2 ms has a global error ~h^4 ~ 1e-11 rad here; 1e-8 is the requirement
        np.testing.assert_allclose(xs[(k + 1) * per], x, atol=1e-8, rtol=0)


def test_nonlinear_matches_linear_near_hover(report, rng):
    sysd = linear.discretize(linear.linearize(report, "report6"), sim.PLANT_DT)
    n = 1000  # 2 s
    w = np.column_stack([0.05 * np.sin(np.arange(n) * 0.01), 0.02 * np.cos(np.arange(n) * 0.013)])
    u = np.column_stack(model.vs_vd_to_vf_vb(report.Vs0 + w[:, 0], w[:, 1]))
    xs = sim.simulate_inputs(report, model.hover_state(report), u)
    xl = np.zeros(6)
    xl_traj = [xl]
    for k in range(n):
        xl = sysd.A @ xl + sysd.B @ w[k]
        xl_traj.append(xl)
    xl_traj = np.array(xl_traj)
    scale = np.max(np.abs(xl_traj), axis=0)
    # second-order terms (Vs_tilde p in eq. 6, cos p) are ~1 % of the motion here
    np.testing.assert_array_less(np.max(np.abs(xs - xl_traj), axis=0), 0.02 * scale + 1e-9)


def test_hover_is_an_equilibrium(report):
    p = _rich(report)
    f = model.dynamics(True)
    xdot = np.array(f(model.hover_state(p), model.hover_input(p), model.theta_of(p),
                      np.zeros(3))).ravel()
    np.testing.assert_allclose(xdot, 0.0, atol=1e-12)  # eq. (7a) balances eq. (2b)


def test_clamp_limits_each_motor(report):
    f = model.dynamics(False)
    th = model.theta_of(report)
    x = model.hover_state(report)
    a = np.array(f(x, [5.0, 5.0], th, np.zeros(3))).ravel()
    b = np.array(f(x, [9.0, 40.0], th, np.zeros(3))).ravel()
    np.testing.assert_allclose(a, b, atol=0)  # both motors at the 5 V clamp


def test_terms_have_the_documented_signs(report):
    f = model.dynamics(False)
    x = np.array([0.3, 0.5, 0.0, -0.4, 0.0, 0.2])
    base = report.with_()
    hov = model.hover_input(base)
    x0 = np.array(f(x, hov, model.theta_of(base), np.zeros(3))).ravel()
    # restoring torque pulls the pitch back, friction opposes every rate
    xr = np.array(f(x, hov, model.theta_of(base.with_(k_pitch=0.05)), np.zeros(3))).ravel()
    assert xr[1] < x0[1]
    xc = np.array(f(x, hov, model.theta_of(base.with_(c_p=0.01, c_e=0.01, c_lambda=0.01)),
                    np.zeros(3))).ravel()
    assert xc[1] < x0[1] and xc[3] > x0[3] and xc[5] < x0[5]
    # the disturbance torque enters each axis through its inertia
    xd = np.array(f(x, hov, model.theta_of(base), [0.1, 0.0, 0.0])).ravel()
    assert xd[1] - x0[1] == pytest.approx(0.1 / base.J_p)


def test_quadratic_thrust_curve(report):
    # F(V) = Kf V + Kf2 V|V| per motor: the pitch acceleration of one motor alone
    f = model.dynamics(False)
    x = np.zeros(6)
    p = report.with_(Kf2=0.02)
    for v in (-3.0, 1.0, 4.0):
        xa = np.array(f(x, [0.0, v], model.theta_of(p), np.zeros(3))).ravel()
        force = p.Kf * v + p.Kf2 * v * abs(v)
        assert xa[1] == pytest.approx(p.l_p * force / p.J_p, rel=1e-12)


def test_linear_design_uses_the_slope_at_hover(report):
    # eq. (4) linearized at the operating point: L1 = l_p dF/dV at Vs0/2
    p = report.with_(Kf2=0.015, Kf=report.Kf * 0.8)
    v0, h = p.Vs0 / 2.0, 1e-6
    slope = ((p.Kf * (v0 + h) + p.Kf2 * (v0 + h) ** 2)
             - (p.Kf * (v0 - h) + p.Kf2 * (v0 - h) ** 2)) / (2 * h)
    assert p.Kf_hover == pytest.approx(slope, rel=1e-8)
    assert p.L1 == pytest.approx(slope * p.l_p, rel=1e-8)
    b = linear.linearize(p, "report6").B  # the CasADi Jacobian at hover
    assert b[1, 1] == pytest.approx(p.K1, rel=1e-9)  # p'' = K1 Vd
    assert b[3, 0] == pytest.approx(p.K2, rel=1e-9)  # e'' = K2 Vs_tilde


def test_arm_rotation_terms(report):
    # k_cf = 1: Lagrange's equations of the rigid arm (travel inertia J_lambda - J_e sin^2 e)
    f = model.dynamics(False)
    p = report.with_(k_cf=1.0)
    x = np.array([0.0, 0.0, -0.3, 0.4, 0.0, 1.5])
    u = model.hover_input(p)
    with_cf = np.array(f(x, u, model.theta_of(p), np.zeros(3))).ravel()
    without = np.array(f(x, u, model.theta_of(report), np.zeros(3))).ravel()
    sc = np.sin(-0.3) * np.cos(-0.3)
    # centrifugal: the spinning arm is pushed toward the horizontal
    assert with_cf[3] - without[3] == pytest.approx(-sc * 1.5**2, rel=1e-12)
    assert with_cf[3] > without[3]  # below the horizontal (e < 0) it lifts the arm
    # Coriolis: the travel torque 2 J_e sin e cos e e' lambda' over the reduced inertia
    assert with_cf[5] == pytest.approx(2 * p.J_e * sc * 0.4 * 1.5
                                       / (p.J_lambda - p.J_e * np.sin(-0.3) ** 2), rel=1e-12)
    # with no torques the arm's angular momentum about the travel axis is conserved
    pf = p.with_(d_p=0.0, d_e=0.0, d_lambda=0.0)
    x0 = np.array([0.0, 0.0, -0.3, 0.4, 0.0, 1.5])
    u0 = np.zeros(2)  # no thrust: the arm swings under gravity while it spins
    xs = sim.simulate_inputs(pf, x0, np.zeros((500, 2)) + u0)
    h = (pf.J_lambda - pf.J_e * np.sin(xs[:, 2]) ** 2) * xs[:, 5]
    np.testing.assert_allclose(h, h[0], rtol=1e-9)


def test_encoder_offset(report):
    y = np.array(model.encoders()(model.rest_state(report, e_encoder=0.0),
                                  model.theta_of(report))).ravel()
    assert y[1] == pytest.approx(0.0)  # at rest on the table the encoder reads 0
    x = model.rest_state(report, e_encoder=0.0)
    assert x[model.State.E] == pytest.approx(report.e_offset)  # true = enc + e_offset


def test_product_of_inertia_conserves_the_arm_energy(report):
    # J_xz enters both equations from one kinetic energy, T = J_e e'^2 / 2 + J(e) lambda'^2 / 2
    # with J(e) = J_lambda - k_cf J_e sin^2 e + k_cf J_xz sin 2e: with no thrust, damping or
    # friction, T plus the potential of gravity (-grav sin e) and of the restoring torque
    # (-k_elev cos e) stays constant; a J_xz missing from either equation breaks it
    p = report.with_(k_cf=1.0, J_xz=0.08, k_elev=0.3, k_stop=0.0, v_min=-1e-9, v_max=0.0)
    step = model.rk4_step(False)
    th = model.theta_of(p)

    def energy(x):
        e, ed, ld = x[2], x[3], x[5]
        jl = p.J_lambda - p.J_e * np.sin(e) ** 2 + p.J_xz * np.sin(2 * e)
        return (0.5 * p.J_e * ed**2 + 0.5 * jl * ld**2 - p.gravity_torque * np.sin(e)
                - p.k_elev * np.cos(e))

    x = np.array([0.0, 0.0, -0.2, 0.3, 0.0, 1.8])
    e0 = energy(x)
    for _ in range(1000):  # 2 s at 2 ms
        x = np.array(step(x, [0.0, 0.0], th, np.zeros(3), 0.002)).ravel()
    assert abs(x[2] + 0.2) > 0.05  # the arm swung (the test is not of a still arm)
    # RK4 at 2 ms: relative energy drift ~1e-9 over 2 s of this smooth motion
    assert energy(x) == pytest.approx(e0, rel=1e-7)


@pytest.mark.parametrize("e_true,p_enc,rate", [(-0.3, 0.1, 1.2), (0.2, -0.2, -0.8),
                                               (0.0, 0.0, 0.0)])
def test_hover_voltage_holds_the_arm_with_every_term(report, e_true, p_enc, rate):
    # hw.params.hover_sum_voltage is eq. (2b) at rest with the arm's geometry terms
    p = report.with_(k_cf=1.0, J_xz=0.05, p_tilt=0.08, k_elev=0.4, Kf2=0.02, k_stop=0.0)
    vs = p.hover_vs(e_true - p.e_offset, p_enc, rate)
    f = model.dynamics(False)
    x = np.array([p_enc, 0.0, e_true, 0.0, 0.0, rate])
    xdot = np.array(f(x, [vs / 2, vs / 2], model.theta_of(p), np.zeros(3))).ravel()
    assert abs(xdot[3]) < 1e-12  # no elevation acceleration


def test_reverse_thrust_ratio(report):
    # k_rev scales the thrust of a motor driven below 0 V only (1: the report's eq. 1)
    f = model.dynamics(False)
    x = np.zeros(6)
    p = report.with_(Kf2=0.02, k_rev=0.2)
    for v, k in ((-3.0, 0.2), (-0.5, 0.2), (1.0, 1.0), (4.0, 1.0)):
        xa = np.array(f(x, [0.0, v], model.theta_of(p), np.zeros(3))).ravel()
        force = k * (p.Kf * v + p.Kf2 * v * abs(v))
        assert xa[1] == pytest.approx(p.l_p * force / p.J_p, rel=1e-12)


def test_flapping_moment_of_the_turning_arm(report):
    # k_flap: the pitch moment k_flap T v of both rotors' thrust T in the edgewise flow
    # v = l_h cos(e) lambda' of the turning arm; none at rest, odd in the travel rate
    f = model.dynamics(False)
    p = report.with_(k_flap=0.01)
    v = 3.0
    force = 2.0 * p.Kf * v
    for e, rate in ((0.0, 0.0), (0.3, 1.5), (-0.2, -0.8)):
        x = np.array([0.0, 0.0, e, 0.0, 0.0, rate])
        xa = np.array(f(x, [v, v], model.theta_of(p), np.zeros(3))).ravel()
        want = -p.k_flap * force * p.l_h * np.cos(e) * rate / p.J_p
        assert xa[1] == pytest.approx(want, rel=1e-12, abs=1e-15)
