"""The report's controllers: gains by equation, and closed loop on the nonlinear plant."""

import math

import control
import numpy as np
import pytest
import scipy.linalg

from hw import references as R
from hw import sim
from hw.errors import ConfigError
from mpc import baseline

P_STEP = math.radians(17.2)  # the report's pitch step, section 3.2


def test_pd_gains_eq_11(report):
    k_pp, k_pd = baseline.pd_gains_for_poles(report.K1, (-2, -2))
    # section 2.2 prints 7.0925 (with K1 = 0.5640 of Table 1)
    assert k_pp == pytest.approx(7.0925, rel=2e-4)
    assert k_pd == pytest.approx(7.0925, rel=2e-4)
    poles = np.roots([1, report.K1 * k_pd, report.K1 * k_pp])  # eq. (9) denominator
    np.testing.assert_allclose(poles, [-2, -2], atol=1e-6)


def test_omega_zeta_eq_12_13(report):
    k_pp, k_pd = baseline.gains_for_omega_zeta(report.K1, 1.5, 0.7)
    w0, zeta = baseline.omega_zeta(report.K1, k_pp, k_pd)
    assert (w0, zeta) == (pytest.approx(1.5), pytest.approx(0.7))
    # critically damped double pole at -2 is w0 = 2, zeta = 1
    w0, zeta = baseline.omega_zeta(report.K1, *baseline.pd_gains_for_poles(report.K1, (-2, -2)))
    assert (w0, zeta) == (pytest.approx(2.0), pytest.approx(1.0))
    with pytest.raises(ConfigError, match="conjugate pair"):
        baseline.pd_gains_for_poles(report.K1, (-2 + 1j, -3))


def test_lqr_gain_eq_18(report):
    d = baseline.lqr_design(report)
    # eq. (18) residual: the Riccati equation holds to rounding
    res = d.A.T @ d.P + d.P @ d.A - d.P @ d.B @ d.B.T @ d.P + baseline.Q_REPORT
    np.testing.assert_allclose(res, 0, atol=1e-9)
    k_ctrl, _, _ = control.lqr(d.A, d.B, baseline.Q_REPORT, baseline.R_REPORT)
    np.testing.assert_allclose(d.K, k_ctrl, rtol=1e-9)
    # with these decoupled weights K has the closed form sqrt(q): K[1,0] = sqrt(100)
    assert d.K[1, 0] == pytest.approx(10.0) and d.K[0, 2] == pytest.approx(math.sqrt(40))
    # eq. (19): unit DC gain from r_c to y
    dc = d.C @ np.linalg.solve(d.B @ d.K - d.A, d.B) @ d.F
    np.testing.assert_allclose(dc, np.eye(2), atol=1e-12)


def test_lqri_design_eq_20(report):
    d = baseline.lqri_design(report)
    p = scipy.linalg.solve_continuous_are(d.A, d.B, baseline.Q_REPORT_I, np.eye(2))
    np.testing.assert_allclose(d.K, d.B.T @ p, rtol=1e-8)
    assert np.all(np.linalg.eigvals(d.A - d.B @ d.K).real < 0)
    # eq. (40): F_bar equals F of the plain LQR only when K1 equals its K; check eq. (40) itself
    k1 = d.K[:, :3]
    a, b = d.A[:3, :3], d.B[:3]
    np.testing.assert_allclose(d.C @ np.linalg.solve(b @ k1 - a, b) @ d.F, np.eye(2), atol=1e-12)


def test_bad_weights(report):
    with pytest.raises(ConfigError, match=r"Q must have shape \(3, 3\), got \(2, 2\)"):
        baseline.LQR(report, Q=np.eye(2))
    with pytest.raises(ConfigError, match="R must be positive definite"):
        baseline.LQR(report, R=np.zeros((2, 2)))


def _pitch_step(design, plant, ctrl, duration=12.0):
    cfg = sim.RunConfig(duration=duration, e0=-plant.e_offset,
                        references=R.References(p=R.step(P_STEP, 1.0)))
    return sim.run(plant, ctrl, cfg)


def _settling_time(t, y, target, band=0.02):
    err = np.abs(y - target) > band * abs(target)
    idx = np.nonzero(err)[0]
    return t[idx[-1]] if idx.size else t[0]


@pytest.mark.parametrize("cls, t_settle", [(baseline.PDPitch, 9.0), (baseline.LQR, 9.0),
                                             (baseline.LQRI, 20.0)])
def test_pitch_step_settles(report, cls, t_settle):
    log = _pitch_step(report, report, cls(report), duration=25.0)
    ts = _settling_time(log.t, log["p"], P_STEP)
    # 2 % band; the LQR+I's integral mode (q4 = 1) is the slow one
    assert ts < t_settle
    assert abs(log["p"][-1] - P_STEP) < 0.01 * P_STEP


def test_integral_action_removes_kf_error(report):
    plant = report.with_(Kf=report.Kf * 0.9)  # the rig's Kf 10 % below the design's
    lqr = _pitch_step(report, plant, baseline.LQR(report), duration=15.0)
    lqri = _pitch_step(report, plant, baseline.LQRI(report), duration=15.0)
    quasi = (lqr.t > 2.0) & (lqr.t < 6.0)
    # plain LQR adds the design's Vs0, 0.78 V short of the plant's: the arm sinks at
    # about -(delta Vs0) / K[0, 2] = -0.12 rad/s until gravity's cos(e) balances it
    assert np.mean(lqr["e_dot"][quasi]) < -0.08
    assert lqr["e"][0] - lqr["e"][-1] > 0.4
    # integral action (eq. 20) drives the elevation-rate error to zero and holds the arm
    assert abs(np.mean(lqri["e_dot"][quasi])) < 0.03
    assert abs(lqri["e_dot"][-1]) < 1e-3
    assert lqri["e"][0] - lqri["e"][-1] < 0.15
    assert abs(lqri["p"][-1] - P_STEP) < 0.01


@pytest.mark.parametrize("cls", [baseline.PDPitch, baseline.LQR, baseline.LQRI])
def test_step_runs_the_linear_law_of_its_matrices(report, cls):
    # step() works the law on floats, row by row; the matrix form of the same
    # LinearLaw (and of its shaping) gives the same voltages up to rounding order
    # (1e-12 V: a thousand times the sums' rounding at these magnitudes)
    from hw.model import vs_vd_to_vf_vb
    from mpc.envelope import shape_reference

    ctrl = cls(report)
    law = ctrl.law
    z = np.zeros(law.A.shape[0])
    rng = np.random.default_rng(2)
    for k in range(300):
        x = rng.normal(0, [0.05, 0.1, 0.05, 0.1, 0.2, 0.1])
        r = rng.normal(0, [0.1, 0.1, 0.5, 0.1])
        w = np.concatenate([x, shape_reference(r, x, law.ref_env)])
        vs, vd = law.D @ w + law.v0 + law.C @ z
        z = law.A @ z + law.B @ w
        want = np.clip(vs_vd_to_vf_vb(vs, vd), report.v_min, report.v_max)
        np.testing.assert_allclose(ctrl.step(0.002 * k, x, r), want, rtol=0, atol=1e-12)
