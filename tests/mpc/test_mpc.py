"""The MPC: its QP against the LQR, its limits, its fallback, and closed loops."""

from __future__ import annotations

import numpy as np
import pytest

from hw import references as R
from hw import sim
from hw.errors import ConfigError
from mpc.baseline import LQR, LQRI, lqri_design
from mpc.controller import Cause, MpcController, Source, StepLog
from mpc.design import OSQP_SETTINGS, Mode, MpcConfig, build
from mpc.qp import SOLVED, SOLVED_INACCURATE

#: Tight solver settings for exactness tests. Ruiz scaling off: with the
#: well-conditioned condensed Hessian (cond ~ 1.3 at block = 1) it only slows
#: the final digits.
TIGHT = dict(OSQP_SETTINGS, eps_abs=1e-9, eps_rel=1e-9, max_iter=200000, scaling=0,
             warm_starting=False)


def _free(report):
    """Design whose limits never bind: the unconstrained MPC."""
    return report.with_(v_min=-1e3, v_max=1e3)


def _x(report, p=0.1, pd=-0.2, ed=0.05, lam=0.3, lamd=0.1):
    return np.array([p, pd, -report.e_offset, ed, lam, lamd])


@pytest.mark.parametrize("mode", [Mode.PITCH_ERATE, Mode.TRAVEL])
@pytest.mark.parametrize("block,n_blocks,pre", [(25, 30, True), (1, 40, True), (25, 30, False)])
def test_unconstrained_first_move_is_the_lqr(report, rng, mode, block, n_blocks, pre):
    # pre-stabilized: K is the 2 ms LQR; plain blocking: the lifted system's LQR
    cfg = MpcConfig(mode=mode, block=block, n_blocks=n_blocks, p_max=100.0, e_limits=None,
                    prestabilize=pre, osqp=TIGHT)
    c = MpcController(_free(report), cfg)
    for _ in range(3):
        c.gamma = rng.normal(0, 0.05, 2)
        x = _x(report) + rng.normal(0, 0.05, 6)
        r = np.array([0.3, 0.1, 0.5, 0.0])
        u_qp, u_lqr = c.first_move(x, r)
        assert c.qp.status == 1
        # terminal cost = lifted DARE: equal up to the solver tolerance (1e-9)
        np.testing.assert_allclose(u_qp, u_lqr, atol=1e-6)


def test_unconstrained_first_move_production_settings(report):
    c = MpcController(_free(report), MpcConfig(p_max=100.0, e_limits=None))
    c.step(0.0, _x(report, p=0.0, pd=0.0, ed=0.0), np.zeros(4))
    # warm-started from that hover solution, as in the loop
    u_qp, u_lqr = c.first_move(_x(report), np.array([0.3, 0.1, 0.0, 0.0]))
    assert c.qp.status in (SOLVED, SOLVED_INACCURATE)  # what the loop accepts
    # eps 1e-3 on the KKT residuals, amplified up to 10x by the Hessian's
    # smallest eigenvalue (0.1): within 2 % of the move
    np.testing.assert_allclose(u_qp, u_lqr, atol=0.02 * np.abs(u_lqr).max())


def test_mpc_lqr_is_the_continuous_lqri(report):
    # the 2 ms discrete LQR of dt-weighted costs tends to the continuous design
    # as dt -> 0; 2 ms against poles of at most 2.4 rad/s leaves under 1 %
    k_c = lqri_design(report).K
    for block in (1, 25):
        k_d = build(report, MpcConfig(block=block)).K
        np.testing.assert_allclose(k_d, k_c, rtol=0.01, atol=0.01 * np.abs(k_c).max())
    # plain blocking at 50 ms: the lifted LQR is softer (about 8 % on the pitch gain)
    k_l = build(report, MpcConfig(prestabilize=False)).K
    assert 0.85 * k_c[1, 0] < k_l[1, 0] < 0.97 * k_c[1, 0]


def test_motor_limits_hold_in_vf_vb(report):
    c = MpcController(report, MpcConfig(osqp=TIGHT))
    x = _x(report, p=-0.3, pd=0.0, ed=0.0)
    r = np.array([0.5, 0.3, 0.0, 0.0])
    c.reset()
    v = c.step(0.0, x, r)
    assert c.last_source == Source.QP
    k = list(c.cfg.motor_points())  # blocks whose input carries the clamp
    assert k[0] == 0
    plan_vf = (report.Vs0 + c._plan[k, 0] - c._plan[k, 1]) / 2
    plan_vb = (report.Vs0 + c._plan[k, 0] + c._plan[k, 1]) / 2
    # eps 1e-9: the per-motor rows hold to 1e-6 V on every clamped block
    assert plan_vf.min() >= report.v_min - 1e-6 and plan_vb.max() <= report.v_max + 1e-6
    assert v[1] == pytest.approx(report.v_max, abs=1e-6)  # the back motor is at its clamp
    lqr = LQR(report).vs_vd(x, r)
    assert (lqr[0] + lqr[1]) / 2 > report.v_max  # the LQR would ask for more


def test_soft_pitch_limit_never_on_the_initial_state(report):
    c = MpcController(report, MpcConfig(p_max=0.3))
    x = _x(report, p=0.45, pd=0.0, ed=0.0)  # already 0.15 rad beyond the limit
    c.step(0.0, x, np.zeros(4))
    assert c.last_source == Source.QP  # feasible, solved
    slack = c.qp.slack()[0]
    assert slack > 0.01  # the first block cannot undo 0.15 rad in 50 ms
    c2 = MpcController(report, MpcConfig(p_max=0.3))
    c2.step(0.0, _x(report, p=0.1, pd=0.0, ed=0.0), np.zeros(4))
    # nothing to violate: the exact penalty leaves the slack at zero (1e-5 rad:
    # eps 1e-3 on the scaled slack, 1/300 rad per unit)
    assert abs(c2.qp.slack()[0]) < 1e-5


def test_rate_limit_bounds_each_applied_change(report):
    du = 20.0  # V/s
    c = MpcController(report, MpcConfig(du_max=du, osqp=TIGHT))
    c.reset()
    x = _x(report, p=0.0, pd=0.0, ed=0.0)
    prev = None
    for k in range(20):
        v = c.step(k * 0.002, x, np.array([0.4, 0.0, 0.0, 0.0]))
        vsvd = np.array([v[0] + v[1], v[1] - v[0]])
        if prev is not None:
            # [Vs, Vd] may move du * 2 ms per step; 1e-6 V: solver tolerance
            assert np.all(np.abs(vsvd - prev) <= du * 0.002 + 1e-6)
        prev = vsvd
    assert c.stats().summary()["fallback_plan"] == 0


def test_fallback_shifted_plan_then_lqr(report):
    c = MpcController(report, MpcConfig())
    x = _x(report, p=0.05, pd=0.0, ed=0.0)
    r = np.array([0.2, 0.0, 0.0, 0.0])
    c.reset()
    c.step(0.0, x, r)
    assert c.last_source == Source.QP
    plan = c._plan.copy()
    # a solver that stops after one iteration short of tolerances it cannot
    # meet: every step is capped
    c.qp.solver.update_settings(max_iter=1, eps_abs=1e-12, eps_rel=1e-12)
    # far from the warm start and into the clamp (an unconstrained step is
    # solved by the warm start in one iteration: v = 0 is its optimum)
    x2 = _x(report, p=-0.4, pd=0.0, ed=0.0)
    r = np.array([0.45, 0.0, 0.0, 0.0])
    v = c.step(0.06, x2, r)  # 60 ms later: the plan's second block
    assert c.last_source == Source.PLAN
    vs, vd = report.Vs0 + plan[1, 0], plan[1, 1]
    np.testing.assert_allclose(v, [(vs - vd) / 2, (vs + vd) / 2], atol=1e-12)
    v = c.step(2.0, x2, r)  # beyond the 1.5 s horizon: the LQR
    assert c.last_source == Source.LQR
    assert np.all(np.isfinite(v)) and np.all(v <= report.v_max) and np.all(v >= report.v_min)
    st = c.stats()
    assert list(st.cause) == [Cause.NONE, Cause.MAX_ITER, Cause.MAX_ITER]
    s = st.summary()
    assert (s["fallback_plan"], s["fallback_lqr"], s["cause_max_iter"]) == (1, 1, 2)


def test_step_never_raises_on_garbage(report):
    c = MpcController(report, MpcConfig())
    c.reset()
    for x in (np.full(6, np.nan), np.full(6, np.inf), np.zeros(3)):
        v = c.step(0.0, x, np.zeros(4))
        assert v.shape == (2,) and np.all(np.isfinite(v))
        assert np.all(v >= report.v_min) and np.all(v <= report.v_max)
    assert c.stats().n == 3


def test_config_errors(report):
    with pytest.raises(ConfigError, match="Q must have shape"):
        MpcController(report, MpcConfig(Q=np.eye(3)))
    with pytest.raises(ConfigError, match="p_max"):
        MpcController(report, MpcConfig(p_max=-1.0))
    with pytest.raises(ConfigError, match="e_limits"):
        MpcController(report, MpcConfig(e_limits=(0.3, -0.3)))
    with pytest.raises(ConfigError, match="Riccati"):
        # travel unweighted: its integrator mode is invisible to the cost
        MpcController(report, MpcConfig(mode=Mode.TRAVEL, Q=np.diag([1, 1, 1, 0, 0, 0, 1.0])))


# --- closed loop on the nonlinear plant ----------------------------------------------

def _iae(log, y, r):
    return float(np.sum(np.abs(log.signals[y] - log.signals[r])) * sim.PLANT_DT)


def test_nothing_active_mpc_agrees_with_lqri(report):
    refs = R.References(p=R.step(0.1, 0.2), e_dot=R.step(0.05, 1.5))
    cfg = sim.RunConfig(duration=3.0, references=refs, e0=-report.e_offset)
    m = sim.run(report, MpcController(report), cfg)
    q = sim.run(report, LQRI(report), cfg)
    # 50 ms blocks vs the continuous design: within 5 % of the step, and IAE within 5 %
    assert np.max(np.abs(m.signals["x_p"] - q.signals["x_p"])) < 0.05 * 0.1
    assert np.max(np.abs(m.signals["x_e_dot"] - q.signals["x_e_dot"])) < 0.05 * 0.05
    assert _iae(m, "x_p", "p_ref") == pytest.approx(_iae(q, "x_p", "p_ref"), rel=0.05)
    assert max(m.signals["Vb"].max(), q.signals["Vb"].max()) < report.v_max  # truly inactive


def test_constraints_active_mpc_beats_lqri(report):
    # 0.45 rad pitch steps: both motors hit their clamp, the LQR+I overshoots
    refs = R.References(p=R.step(0.45, 0.2) + R.step(-0.9, 2.5))
    cfg = sim.RunConfig(duration=5.0, references=refs, e0=-report.e_offset)
    mpc = MpcController(report, MpcConfig(p_max=0.5))
    m = sim.run(report, mpc, cfg)
    q = sim.run(report, LQRI(report), cfg)
    # the LQR runs into the clamp (its commands are clamped to the motor limits)
    assert q.signals["Vb"].max() == report.v_max
    assert _iae(m, "x_p", "p_ref") < _iae(q, "x_p", "p_ref")
    # soft margin 0.01 rad: intersample and model error of the nonlinear plant
    assert np.max(np.abs(m.signals["x_p"])) < 0.5 + 0.01
    assert np.max(np.abs(q.signals["x_p"])) > 0.5 + 0.01  # the LQR does exceed it


def test_offset_free_against_thrust_bias(report):
    # plant with 10 % less thrust per volt and a motor-imbalance pitch torque;
    # a faster integral weight than the report's so the test stays short
    plant = report.with_(Kf=report.Kf * 0.9)
    q = np.diag([100.0, 1.0, 40.0, 60.0, 100.0])
    refs = R.References(p=R.step(0.2, 0.2))
    cfg = sim.RunConfig(duration=10.0, references=refs, e0=-plant.e_offset,
                        disturbance=sim.Disturbance(pitch=R.constant(0.01)))
    m = sim.run(plant, MpcController(report, MpcConfig(Q=q)), cfg)
    lqr = sim.run(plant, LQR(report), cfg)
    n = 500  # last second
    err_m = abs(np.mean(m.signals["x_p"][-n:]) - 0.2)
    err_l = abs(np.mean(lqr.signals["x_p"][-n:]) - 0.2)
    assert err_l > 0.03  # the bias does show without integral action
    assert err_m < 0.1 * err_l
    assert abs(np.mean(m.signals["x_e_dot"][-n:])) < 1e-3  # rad/s: holds its elevation


def test_soft_elevation_limit_holds(report):
    # 0.3 rad/s of elevation rate for 2.5 s would climb 0.75 rad: past the 0.45 rad limit
    refs = R.References(e_dot=R.step(0.3, 0.2) + R.step(-0.3, 2.7))
    cfg = sim.RunConfig(duration=4.0, references=refs, e0=-report.e_offset)
    m = sim.run(report, MpcController(report, MpcConfig(e_limits=(-0.45, 0.45))), cfg)
    q = sim.run(report, LQRI(report), cfg)
    # soft margin 0.01 rad, as for pitch
    assert np.max(m.signals["x_e"]) < 0.45 + 0.01
    # the LQR+I has no elevation limit of its own, but its reference is shaped to
    # the rig's envelope (mpc.envelope): it stays off the upper stop too
    assert np.max(q.signals["x_e"]) < report.e_stop_high


def test_a_bounded_step_log_keeps_the_newest_steps_in_order():
    log = StepLog(keep=4)
    for k in range(10):
        log.add((k % 5, 0, k, k * 1e-6, k * 1e-6))
    assert log.n == 10
    np.testing.assert_array_equal(log.rows()[:, 2], [6, 7, 8, 9])  # oldest first
    st = log.stats()
    assert st.n == 4 and st.earlier == 6 and st.summary()["steps_not_kept"] == 6
    log.reset()
    assert log.n == 0 and log.rows().shape == (0, 5)
    for keep in (0, -1, 2.5):
        with pytest.raises(ConfigError, match="steps to keep"):
            StepLog(keep)


def test_a_controller_with_a_bounded_record_steps_the_same(report):
    """keep_steps bounds the record only: commands equal to the bit, the kept record
    equal to the newest steps of an unbounded one."""
    full, kept = MpcController(report, MpcConfig()), MpcController(report, MpcConfig(),
                                                                    keep_steps=7)
    for c in (full, kept):
        c.reset()
    r = np.array([0.3, 0.0, 0.0, 0.0])
    for k in range(25):
        x = _x(report, p=0.01 * k, pd=0.0, ed=0.0)
        np.testing.assert_array_equal(kept.step(k * 0.002, x, r), full.step(k * 0.002, x, r))
    a, b = full.stats(), kept.stats()
    assert (b.n, b.earlier, a.n) == (7, 18, 25)
    np.testing.assert_array_equal(b.iters, a.iters[-7:])
    np.testing.assert_array_equal(b.source, a.source[-7:])
