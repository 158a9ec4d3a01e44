"""References beyond the rig's envelope: shaped at every controller's entrance, so
that no request (travel steps of 3-100 rad, pitch of 3 rad, elevation rates of
2 rad/s) drives the rig out of its envelope; a plan that predicts the rig beyond
its stops falls back."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from hw import references as R
from hw.params import preset
from hw.references import Ref
from hw.sim import Meas, RunConfig, run
from mpc.baseline import LQR, LQRI, PDPitch
from mpc.controller import Cause, MpcController
from mpc.envelope import E_DOT_MAX, N_ENV, OPEN, envelope_of, pitch_limit, shape_reference
from mpc.travel import TravelLQR, travel_mpc

PLANT = preset("report_2019")
ENV = envelope_of(PLANT)
DURATION = 6.0  # s: the unshaped travel MPC lost the rig 1 s after a 20 rad step

CONTROLLERS = {
    "pd": lambda d: PDPitch(d), "lqr": lambda d: LQR(d), "lqri": lambda d: LQRI(d),
    "mpc": lambda d: MpcController(d), "travel_lqr": lambda d: TravelLQR(d),
    "travel_mpc": lambda d: travel_mpc(d),
}
REQUESTS = {
    "travel_3": R.References(lam=R.step(3.0, 0.5)),
    "travel_20": R.References(lam=R.step(20.0, 0.5)),
    "travel_100": R.References(lam=R.step(100.0, 0.5)),
    "pitch_3": R.References(p=R.step(3.0, 0.5)),
    "erate_up_2": R.References(e_dot=R.step(2.0, 0.5)),
    "erate_down_2": R.References(e_dot=R.step(-2.0, 0.5)),
    "elevation_2": R.References(e=R.step(2.0, 0.5)),
}
#: The channels each controller reads: a request on any other is not its input.
READS = {
    "pd": ("pitch_3", "elevation_2", "travel_100"),
    "lqr": ("pitch_3", "erate_up_2", "erate_down_2", "travel_100"),
    "lqri": ("pitch_3", "erate_up_2", "erate_down_2", "travel_100"),
    "mpc": ("pitch_3", "erate_up_2", "erate_down_2", "travel_100"),
    "travel_lqr": ("travel_3", "travel_20", "travel_100", "erate_up_2", "erate_down_2"),
    "travel_mpc": ("travel_3", "travel_20", "travel_100", "erate_up_2", "erate_down_2"),
}
CASES = [(c, q) for c, qs in READS.items() for q in qs]


def _true_e_enc(e_true):
    return e_true - PLANT.e_offset


def test_inside_the_envelope_nothing_changes(rng):
    for _ in range(200):
        meas = rng.uniform(-0.3, 0.3, 6)
        meas[Meas.E] = _true_e_enc(rng.uniform(-0.3, 0.15))
        r = np.zeros(4)
        r[Ref.P] = rng.uniform(-0.9, 0.9) * ENV.p_max
        r[Ref.E_DOT] = rng.uniform(-0.1, 0.1)
        r[Ref.E] = meas[Meas.E] + rng.uniform(-0.19, 0.19)
        r[Ref.LAMBDA] = meas[Meas.LAMBDA] + rng.uniform(-1.4, 1.4)
        np.testing.assert_array_equal(shape_reference(r, meas, ENV), r)


def test_outside_the_envelope_clipped_and_shaped():
    meas = np.zeros(6)
    meas[Meas.E] = _true_e_enc(0.0)
    meas[Meas.LAMBDA] = 2.0
    r = np.array([3.0, 2.0, 102.0, 5.0])  # Ref order: p, e_dot, lambda, e
    s = shape_reference(r, meas, ENV)
    assert s[Ref.P] == ENV.p_max
    assert s[Ref.E_DOT] == E_DOT_MAX
    assert s[Ref.LAMBDA] == 2.0 + ENV.travel_step
    assert s[Ref.E] == meas[Meas.E] + ENV.e_step  # the carrot, towards e_max
    meas[Meas.E] = ENV.e_max - 0.1
    assert shape_reference(r, meas, ENV)[Ref.E] == ENV.e_max
    # at the upper elevation bound the rate towards it is zero, beyond it negative
    meas[Meas.E] = ENV.e_max
    assert shape_reference(r, meas, ENV)[Ref.E_DOT] == 0.0
    meas[Meas.E] = ENV.e_max + 0.05
    assert shape_reference(r, meas, ENV)[Ref.E_DOT] == pytest.approx(-0.05 * ENV.e_gain)
    # at the table a downward request gives zero
    meas[Meas.E] = ENV.e_min
    r[Ref.E_DOT] = -2.0
    assert shape_reference(r, meas, ENV)[Ref.E_DOT] == 0.0


def test_casadi_form_is_the_same_arithmetic(rng):
    """The compiled loop (and a C port) evaluate the same function on symbols."""
    r_s, m_s, e_s = ca.SX.sym("r", 4), ca.SX.sym("m", 6), ca.SX.sym("env", N_ENV)
    f = ca.Function("shape", [r_s, m_s, e_s], [shape_reference(r_s, m_s, e_s)])
    env = ENV.as_vector()
    for _ in range(300):
        r = rng.uniform(-4, 4, 4)
        r[Ref.LAMBDA] *= 20
        m = rng.uniform(-1, 1, 6)
        np.testing.assert_array_equal(np.asarray(f(r, m, env)).ravel(),
                                      shape_reference(r, m, env))


def test_pitch_limit_follows_the_thrust_headroom():
    # report: linear thrust, hover at Vs0 ~ 7 V of 10 V: cos p = Vs0 / (0.85 * 10 V)
    assert pitch_limit(PLANT) == pytest.approx(np.arccos(PLANT.Vs0 / 8.5), rel=1e-12)
    # heli_3_10 hovers at 8 V: less headroom, a smaller limit
    assert pitch_limit(preset("heli_3_10")) < pitch_limit(PLANT)


def test_compiled_and_python_loops_shape_alike():
    """PD on an elevation request far above the stop: both loops give the same run."""
    cfg = RunConfig(duration=3.0, references=REQUESTS["elevation_2"], e0=-PLANT.e_offset)
    fast = run(PLANT, PDPitch(PLANT), cfg, fast=True)
    slow = run(PLANT, PDPitch(PLANT), cfg, fast=False)
    # the two loops round differently (fused C vs numpy): 1e-9 rad over 3 s
    np.testing.assert_allclose(fast.signals["x_e"], slow.signals["x_e"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(fast.signals["Vf"], slow.signals["Vf"], atol=1e-8, rtol=0)


@pytest.fixture(scope="module")
def sweep():
    out = {}
    for c, q in CASES:
        cfg = RunConfig(duration=DURATION, references=REQUESTS[q], e0=-PLANT.e_offset)
        out[c, q] = run(PLANT, CONTROLLERS[c](PLANT), cfg).signals
    return out


@pytest.mark.slow
@pytest.mark.parametrize("ctrl,request_", CASES)
def test_requests_beyond_the_envelope_keep_the_rig_inside(sweep, ctrl, request_):
    s = sweep[ctrl, request_]
    p, e, lam_dot = s["x_p"], s["x_e"], s["x_lambda_dot"]
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(e))
    # the pitch loops overshoot their (shaped) reference by up to 0.05 rad
    assert np.max(np.abs(p)) <= ENV.p_max + 0.1
    # never at the upper stop; onto the table at most as a landing (0.03 rad
    # into the contact is an impact below 1.5 rad/s)
    assert np.max(e) < PLANT.e_stop_high
    assert np.min(e) > PLANT.e_stop_low - 0.03
    if ctrl.startswith("travel"):
        # the travel carrot holds the travel loops near their design speed (a
        # pitch loop has no travel feedback: a held pitch spins the travel up)
        assert np.max(np.abs(lam_dot)) < 1.0
    u = np.column_stack([s["Vf"], s["Vb"]])
    assert np.all(u >= PLANT.v_min) and np.all(u <= PLANT.v_max)


@pytest.mark.slow
def test_a_plan_beyond_the_stops_falls_back():
    """With the shaping switched off, the travel MPC's plan for a 20 rad step
    predicts the pitch past its stop: those steps must not use the plan."""
    c = travel_mpc(PLANT)
    c._env = np.array([1e6, -1e6, 1e6, 1e6, 1.0, 1e6, 1e6])  # no shaping
    cfg = RunConfig(duration=2.0, references=REQUESTS["travel_20"], e0=-PLANT.e_offset)
    run(PLANT, c, cfg)
    st = c.stats()
    diverged = st.cause == Cause.DIVERGED
    assert np.sum(diverged) > 0
    assert np.all(st.source[diverged] != 0)  # never the diverged QP's own move
    # and with the shaping on, the same step never predicts beyond the stops
    c = travel_mpc(PLANT)
    run(PLANT, c, cfg)
    assert not np.any(c.stats().cause == Cause.DIVERGED)


def test_float_path_shapes_bit_for_bit_as_the_generic_one():
    # shape_reference on float64 arrays runs shape_floats (plain floats, the builtins'
    # min/max written out); lists of numpy scalars take the generic path: the two must
    # agree bit for bit, NaN, infinities and signed zeros included
    rng = np.random.default_rng(5)
    for env in (ENV.as_vector(), OPEN.as_vector()):
        for k in range(3000):
            r = rng.normal(0, [0.5, 0.5, 3.0, 0.5]) * rng.choice([0.01, 1.0, 10.0], 4)
            m = rng.normal(0, 1.0, 6) * rng.choice([0.01, 1.0, 10.0], 6)
            if k % 7 == 0:
                r[k % 4] = (np.nan, np.inf, -np.inf, -0.0)[k % 4]
            if k % 11 == 0:
                m[Meas.E if k % 2 else Meas.LAMBDA] = (np.nan, np.inf)[k % 2]
            fast = shape_reference(r, m, env)
            with np.errstate(invalid="ignore"):
                generic = np.array(shape_reference(list(r), list(m), list(env)), dtype=float)
            assert fast.tobytes() == generic.tobytes(), (r, m)
