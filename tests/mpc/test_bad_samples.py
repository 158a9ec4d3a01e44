"""Every controller holds a safe output through a burst of bad samples (NaN and inf
in the state it is given) and returns to the nominal trajectory afterwards."""

from __future__ import annotations

import numpy as np
import pytest

from hw import references as R
from hw.params import preset
from hw.sim import PLANT_DT, RunConfig, run
from mpc.baseline import LQR, LQRI, PDPitch
from mpc.controller import MpcController
from mpc.guard import HOLD_S, OutputHold
from mpc.travel import TravelLQR, travel_mpc

PLANT = preset("report_2019")
BURST = (1.5, 2.0)  # s: longer than HOLD_S, so both the hold and the hover are used
DURATION = 10.0
#: Within TOL (rad or rad/s) of the nominal run on the tracked signals at most
#: RECOVERY s after the burst; a poisoned integrator never returns. 0.005 is far
#: above the loops' rounding and below the burst's excursion (0.01-0.15); the
#: travel cascade is slow (0.8 rad/s) and lightly damped through its pitch
#: saturation, so it gets 0.02. Measured (report_2019): PD 1.3 s, LQR 1.2 s,
#: LQR+I 1.1 s, MPC 0 s, travel LQR 7.2 s, travel MPC 4.0 s.
TOL = 0.005


class BurstEncoders:
    """Encoder feedback whose samples turn bad during BURST (NaN, then inf)."""

    dt = PLANT_DT

    def reset(self):
        pass

    def step(self, t, u, meas, imu):
        if BURST[0] <= t < BURST[1]:
            bad = meas.copy()
            bad[:] = np.nan if t < (BURST[0] + BURST[1]) / 2 else np.inf
            return bad
        return meas


_PE = ("x_p", "x_e_dot")  # the pitch loops track pitch and elevation rate
_TR = ("x_lambda", "x_e_dot")
_P02 = R.References(p=R.step(0.2, 0.5))
_L1 = R.References(lam=R.step(1.0, 0.5))
#: controller -> (constructor, references, the signals it tracks, tol, recovery s)
CONTROLLERS = {
    "pd": (PDPitch, R.References(p=R.step(0.2, 0.5), e=R.constant(-PLANT.e_offset)),
           ("x_p", "x_e"), TOL, 2.0),
    "lqr": (LQR, _P02, _PE, TOL, 2.0),
    "lqri": (LQRI, _P02, _PE, TOL, 2.0),
    "mpc": (MpcController, _P02, _PE, TOL, 1.0),
    "travel_lqr": (TravelLQR, _L1, _TR, 0.02, 7.5),
    "travel_mpc": (travel_mpc, _L1, _TR, TOL, 5.0),
}


def _run(name, estimator):
    make, refs = CONTROLLERS[name][:2]
    cfg = RunConfig(duration=DURATION, references=refs, e0=-PLANT.e_offset)
    return run(PLANT, make(PLANT), cfg, estimator=estimator).signals


def recovery_time(bad, nominal, signals, t_end: float, tol: float = TOL) -> float:
    """Seconds after ``t_end`` from which ``signals`` stay within ``tol`` of nominal."""
    dev = np.max(np.abs(np.column_stack([bad[k] - nominal[k] for k in signals])), axis=1)
    out = np.flatnonzero(dev > tol)
    return max(0.0, (out[-1] + 1) * PLANT_DT - t_end) if out.size else 0.0


@pytest.fixture(scope="module")
def runs():
    return {n: (_run(n, None), _run(n, BurstEncoders())) for n in CONTROLLERS}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_burst_held_safely_and_recovered(runs, name):
    nominal, bad = runs[name]
    u = np.column_stack([bad["Vf"], bad["Vb"]])
    assert np.all(np.isfinite(u))
    assert np.all(u >= PLANT.v_min) and np.all(u <= PLANT.v_max)
    _, _, signals, tol, bound = CONTROLLERS[name]
    t_rec = recovery_time(bad, nominal, signals, BURST[1], tol)
    print(f"{name}: back within {tol} of nominal {t_rec:.2f} s after the burst")
    assert t_rec <= bound, f"{name}: back to nominal only {t_rec:.2f} s after the burst"


def test_hold_then_hover():
    h = OutputHold(7.0, -5.0, 5.0)
    np.testing.assert_array_equal(h.bad(0.0), [3.5, 3.5])  # nothing good yet: hover
    np.testing.assert_array_equal(h.good(1.0, np.array([9.0, -9.0])), [5.0, -5.0])  # clamped
    np.testing.assert_array_equal(h.bad(1.0 + HOLD_S), [5.0, -5.0])  # held
    np.testing.assert_array_equal(h.bad(1.0 + HOLD_S + 0.002), [3.5, 3.5])  # then hover
    np.testing.assert_array_equal(h.good(2.0, np.array([np.nan, 1.0])), [3.5, 3.5])


@pytest.mark.parametrize("make", [PDPitch, LQR, LQRI, TravelLQR])
def test_single_bad_state_does_not_poison_the_law(make):
    """One NaN state among good ones: that step repeats the last output, and the
    law goes on as without it (the integrators miss one 2 ms sample only)."""
    rng = np.random.default_rng(4)
    xs = rng.normal(0, 0.05, (40, 6))
    r = np.array([0.1, 0.0, 0.5, 0.0])
    clean, hit = make(PLANT), make(PLANT)
    u_prev = None
    for k, x in enumerate(xs):
        t = k * PLANT_DT
        u_clean = clean.step(t, x, r)
        if k == 10:
            np.testing.assert_array_equal(hit.step(t, np.full(6, np.nan), r), u_prev)
            continue
        u_prev = hit.step(t, x, r)
        # one missed integration step moves the output by K_i dt error: below
        # 5e-3 V here (errors < 0.1 rad, K_i < 20 V/(rad s) for PD, dt 2 ms)
        np.testing.assert_allclose(u_prev, u_clean, rtol=0, atol=5e-3 if k > 10 else 0.0)


def test_sample_lists_decides_as_sample_ok():
    # the float form of the rule (the controllers' steps) and the numpy form agree on
    # every sample: NaN, infinities, squares that overflow (1e154 and up), tiny values,
    # and wrong shapes
    from mpc.guard import sample_lists, sample_ok

    rng = np.random.default_rng(4)
    odd = (np.nan, np.inf, -np.inf, 1e200, 1.4e154, 1e-300)
    for k in range(5000):
        x = rng.normal(0, 1, 6) * 10.0 ** rng.integers(-3, 4, 6)
        r = rng.normal(0, 1, 4) * 10.0 ** rng.integers(-3, 4, 4)
        if k % 3 == 0:
            x[k % 6] = odd[k % 6]
        if k % 5 == 0:
            r[k % 4] = odd[(k + 1) % 6]
        with np.errstate(over="ignore", invalid="ignore"):
            want = sample_ok(x, r)
        got = sample_lists(x, r)
        assert (got is not None) == want, (x, r)
        if got is not None:
            assert got == (x.tolist(), r.tolist())
    assert sample_lists(np.zeros(5), np.zeros(4)) is None
    assert sample_lists(np.zeros((6, 1)), np.zeros(4)) is None
