"""The exported controllers' entrance and exit (heli_shape.c) equal the Python ones:
reference shaping to the envelope (mpc.envelope), the bad-sample check and hold
(mpc.guard), in the functions themselves and in closed loops where they act."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hw import references as R
from hw.params import preset
from hw.references import REF_NAMES, Ref
from hw.sim import PLANT_DT, Meas, NativePlant, RunConfig, run, run_loop
from mpc import baseline
from mpc.cexport.binding import load
from mpc.controller import MpcController
from mpc.envelope import OPEN, envelope_of, shape_reference, unshaped
from mpc.guard import HOLD_S, sample_ok
from mpc.travel import TravelLQR, travel_mpc
from tests.mpc.test_bad_samples import BURST, BurstEncoders
from tests.mpc.test_envelope import REQUESTS

PLANT = preset("report_2019")
ENV = envelope_of(PLANT)
#: heli_status_t bits (heli_ctrl.h)
HELD_GUARD = 16
SRC_PLAN, SRC_HOVER, SRC_LAW = 1, 3, 4
CAUSE_BAD_INPUT = 5
#: The linear laws: same doubles, same operations, only the order of a few sums
#: differs from numpy/CasADi (ulp of the commands); the loops are stable.
TOL_LAW = 1e-12
#: The MPC: the same QP data and OSQP code; the issue's bound (measured ~1e-12 V).
TOL_MPC = 1e-6
SWEEP_S = 6.0  # s: the envelope sweep of tests/mpc/test_envelope.py


def _v(log):
    return np.column_stack([log["Vf"], log["Vb"]])


def _shaped_steps(log) -> int:
    """Steps of a logged loop whose reference the envelope changed (recomputed in Python
    from the logged measurement): the shaping did act in that run."""
    meas = np.column_stack([log[n] for n in ("p", "p_dot", "e", "e_dot", "lambda",
                                             "lambda_dot")])
    refs = np.column_stack([log[n] for n in REF_NAMES])
    pairs = zip(meas, refs, strict=True)
    return sum(int(np.any(shape_reference(r, m, ENV) != r)) for m, r in pairs)


@pytest.fixture(scope="module")
def lib(c_build):
    """The library's heli_shape functions, called directly."""
    lib = load(c_build(PLANT, baseline.LQRI(PLANT)))
    pd = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    lib.heli_shape_reference.argtypes = [pd, pd, pd, pd]
    lib.heli_sample_ok.argtypes = [pd, pd]
    return lib


def _c_shape(lib, r, meas, env):
    out = np.empty(4)
    bits = lib.heli_shape_reference(np.ascontiguousarray(r, float),
                                    np.ascontiguousarray(meas, float),
                                    np.ascontiguousarray(env, float), out)
    return out, bits


def test_shape_reference_is_the_python_function_bit_for_bit(lib, rng):
    """Inside, at and far beyond every bound, and with the open envelope."""
    env = ENV.as_vector()
    for k in range(3000):
        meas = rng.uniform(-1.0, 1.0, 6)
        meas[Meas.E] = rng.uniform(ENV.e_min - 0.3, ENV.e_max + 0.3)
        meas[Meas.LAMBDA] = rng.uniform(-30.0, 30.0)
        scale = (0.5, 2.0, 50.0)[k % 3]  # mostly inside, often outside, far outside
        r = rng.uniform(-scale, scale, 4)
        r[Ref.E] += meas[Meas.E]
        r[Ref.LAMBDA] = meas[Meas.LAMBDA] + 10 * r[Ref.LAMBDA]
        if k % 50 == 0:  # exactly on a bound
            r[Ref.P] = ENV.p_max
            r[Ref.LAMBDA] = meas[Meas.LAMBDA] + ENV.travel_step
        py = shape_reference(r, meas, env)
        c, bits = _c_shape(lib, r, meas, env)
        np.testing.assert_array_equal(c, py)
        assert bits == sum(1 << i for i in range(4) if py[i] != r[i])
        c, bits = _c_shape(lib, r, meas, OPEN.as_vector())
        np.testing.assert_array_equal(c, r)
        assert bits == 0


#: the Python check's x.x overflows on purpose
OVERFLOW_OK = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")


@OVERFLOW_OK
def test_sample_check_is_the_python_one(lib):
    x, r = np.zeros(6), np.zeros(4)
    for vals in ([0.0], [1e150], [1e155], [1e300], [np.nan], [np.inf], [-np.inf]):
        for vec in (x, r):
            vec[:] = 0.0
            vec[1] = vals[0]
            assert bool(lib.heli_sample_ok(x, r)) == sample_ok(x, r), (vals, vec)
    x[:] = 1e154  # each square finite, their sum not: bad, as x.x + r.r
    assert not sample_ok(x, np.zeros(4)) and not lib.heli_sample_ok(x, np.zeros(4))


def _sequence(rng, n=400):
    """(t, x_hat, r) of random good samples with bursts of bad ones: NaN, inf, an entry
    too large for x.x (1e200), a bad reference; a few longer than the hold."""
    out = []
    k = 0
    while len(out) < n:
        x = rng.normal(0, 0.1, 6)
        r = np.array([rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(-5, 5),
                      rng.uniform(-1.0, 1.0)])
        out.append((k * PLANT_DT, x, r))
        k += 1
        if rng.uniform() < 0.05:
            length = int(rng.choice([1, 10, int(HOLD_S / PLANT_DT), 80]))
            for j in range(length):
                xb, rb = x.copy(), r.copy()
                kind = (j + len(out)) % 4
                if kind == 0:
                    xb[j % 6] = np.nan
                elif kind == 1:
                    xb[:] = np.inf
                elif kind == 2:
                    xb[2] = 1e200
                else:
                    rb[j % 4] = -np.inf
                out.append((k * PLANT_DT, xb, rb))
                k += 1
    return out


@OVERFLOW_OK
@pytest.mark.parametrize("make", [baseline.LQRI, baseline.LQR])
def test_guard_holds_then_hovers_as_the_python(make, c_ctrl, rng):
    """Step by step through bad samples: the last good command for HOLD_S, then hover;
    the law (and its integrator) skipped; the status says what acted."""
    c, py = c_ctrl(PLANT, make(PLANT)), make(PLANT)
    c.reset()
    hover = np.full(2, PLANT.Vs0 / 2.0)
    kinds = set()
    for t, x, r in _sequence(rng):
        u_py = py.step(t, x, r)
        u_c = c.step(t, x, r)
        np.testing.assert_allclose(u_c, u_py, rtol=0, atol=TOL_LAW)
        st = c.status
        if sample_ok(x, r):
            assert (st.source, st.held & HELD_GUARD) == (SRC_LAW, 0)
            assert st.ref_shaped == sum(1 << i for i in range(4)
                                        if shape_reference(r, x, ENV)[i] != r[i])
        else:
            assert st.cause == CAUSE_BAD_INPUT and st.held & HELD_GUARD
            assert st.source in (SRC_PLAN, SRC_HOVER)
            if st.source == SRC_HOVER:
                np.testing.assert_array_equal(u_c, hover)
        kinds.add(st.source)
    assert kinds == {SRC_LAW, SRC_PLAN, SRC_HOVER}  # every branch was reached


def test_reset_forgets_the_held_command(c_ctrl):
    """After a reset nothing good has been seen: a bad sample gets hover at once."""
    c = c_ctrl(PLANT, baseline.LQRI(PLANT))
    u = c.step(0.0, np.array([0.1, 0, 0, 0, 0, 0]), np.zeros(4))
    assert np.max(np.abs(u - PLANT.Vs0 / 2.0)) > 0.1
    np.testing.assert_array_equal(c.step(0.002, np.full(6, np.nan), np.zeros(4)), u)
    c.reset()
    np.testing.assert_array_equal(c.step(0.004, np.full(6, np.nan), np.zeros(4)),
                                  np.full(2, PLANT.Vs0 / 2.0))
    assert c.status.source == SRC_HOVER


def test_held_command_stays_inside_a_lowered_clamp(c_ctrl):
    """The clamp is tunable in C (the Python's is fixed): a command held through a
    lowered v_max is clamped to the limit in force."""
    c = c_ctrl(PLANT, baseline.LQRI(PLANT))
    u = c.step(0.0, np.array([-0.3, 0, 0, 0, 0, 0]), np.zeros(4))
    top = float(u.max()) - 0.5
    c.set_param(4, top)  # HELI_PARAM_V_MAX
    v = c.step(0.002, np.full(6, np.nan), np.zeros(4))
    assert c.status.source == SRC_PLAN and v.max() == top


# --- closed loops where the shaping binds: the issue-11 envelope sweep ---------------

LINEAR = {"lqr": baseline.LQR, "lqri": baseline.LQRI}
SWEEP_LINEAR = [(c, q) for c in LINEAR
                for q in ("pitch_3", "erate_up_2", "erate_down_2", "travel_100")]


@pytest.mark.parametrize("ctrl,request_", SWEEP_LINEAR)
def test_linear_laws_equal_python_beyond_the_envelope(ctrl, request_, c_ctrl):
    """The compiled Python loop (what heli-compare flies) against the C in the Python loop."""
    rc = RunConfig(duration=SWEEP_S, references=REQUESTS[request_], e0=-PLANT.e_offset)
    py = run(PLANT, LINEAR[ctrl](PLANT), rc)
    c = c_ctrl(PLANT, LINEAR[ctrl](PLANT))
    lc = run_loop(NativePlant(PLANT), PLANT, c, rc)
    np.testing.assert_allclose(_v(lc), _v(py), rtol=0, atol=TOL_LAW)
    np.testing.assert_allclose(lc["x_e"], py["x_e"], rtol=0, atol=TOL_LAW)
    if request_ != "travel_100":  # the pitch loops do not read travel: shaped, not felt
        bare = run(PLANT, unshaped(LINEAR[ctrl](PLANT)), rc)
        clamp = np.clip(_v(bare), PLANT.v_min, PLANT.v_max)
        assert np.max(np.abs(clamp - _v(py))) > 0.1  # the shaping changed the flight


SWEEP_MPC = [("mpc", q) for q in ("pitch_3", "erate_up_2", "erate_down_2", "travel_100")] + [
    ("travel_mpc", q) for q in ("travel_3", "travel_20", "travel_100", "erate_up_2")]


@pytest.mark.slow
@pytest.mark.parametrize("ctrl,request_", SWEEP_MPC)
def test_mpc_equals_python_beyond_the_envelope(ctrl, request_, c_ctrl):
    make = MpcController if ctrl == "mpc" else travel_mpc
    rc = RunConfig(duration=SWEEP_S, references=REQUESTS[request_], e0=-PLANT.e_offset)
    py = make(PLANT)
    lp = run(PLANT, py, rc)
    c = c_ctrl(PLANT, make(PLANT))
    lc = run_loop(NativePlant(PLANT), PLANT, c, rc)
    np.testing.assert_allclose(_v(lc), _v(lp), rtol=0, atol=TOL_MPC)
    st, rec = py.stats(), c.records()
    np.testing.assert_array_equal(rec[:, 0], st.source)
    np.testing.assert_array_equal(rec[:, 1], st.cause)
    np.testing.assert_array_equal(rec[:, 2], st.iters)
    assert _shaped_steps(lp) > 100  # the envelope acted on the way


# --- a NaN-then-inf burst in the estimate ----------------------------------------------

BURST_REFS = R.References(p=R.step(0.2, 0.5))


def _burst_runs(py, c, refs=BURST_REFS, duration=4.0):
    rc = RunConfig(duration=duration, references=refs, e0=-PLANT.e_offset)
    lp = run(PLANT, py, rc, estimator=BurstEncoders())
    lc = run(PLANT, c, rc, estimator=BurstEncoders())
    return lp, lc


@pytest.mark.parametrize("ctrl", list(LINEAR))
def test_linear_laws_equal_python_through_a_burst(ctrl, c_ctrl):
    c = c_ctrl(PLANT, LINEAR[ctrl](PLANT))
    lp, lc = _burst_runs(LINEAR[ctrl](PLANT), c)
    np.testing.assert_allclose(_v(lc), _v(lp), rtol=0, atol=TOL_LAW)
    src = c.records()[:, 0]
    n_hold = int(round(HOLD_S / PLANT_DT))  # t - t_good <= HOLD_S: 50 steps
    n_burst = int(round((BURST[1] - BURST[0]) / PLANT_DT))
    assert np.sum(src == SRC_PLAN) == n_hold and np.sum(src == SRC_HOVER) == n_burst - n_hold


@pytest.mark.slow
def test_mpc_and_travel_lqr_equal_python_through_a_burst(c_ctrl):
    py, c = MpcController(PLANT), c_ctrl(PLANT, MpcController(PLANT))
    lp, lc = _burst_runs(py, c)
    np.testing.assert_allclose(_v(lc), _v(lp), rtol=0, atol=TOL_MPC)
    np.testing.assert_array_equal(c.records()[:, :2], np.column_stack([py.stats().source,
                                                                        py.stats().cause]))
    # the travel cascade in Python, the C LQR+I inside: the inner loop holds
    outer = TravelLQR(PLANT)
    outer.inner = c_ctrl(PLANT, baseline.LQRI(PLANT))
    lp, lc = _burst_runs(TravelLQR(PLANT), outer, R.References(lam=R.step(1.0, 0.5)))
    # numpy's matrix-vector order in the outer loop against the compiled one: 5 ulp
    dev = np.max(np.abs(_v(lc) - _v(lp)))
    assert dev <= 5 * TOL_LAW, dev
    assert math.isfinite(dev)
