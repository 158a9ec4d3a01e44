"""Every estimator stays finite through a burst of bad samples (NaN and inf in the
command and the IMU reading) and returns to its clean estimate afterwards."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.factory import make_estimator
from estimation.kalman import KalmanFilter, safe_input
from hw import params, sim
from hw import references as refs
from mpc.baseline import LQRI

PLANT = params.preset("heli_3_10")
BURST = (1.5, 2.0)  # s
DURATION = 6.0
#: Back within TOL (rad, rad/s) of the clean estimate this long after the burst,
#: s, on the states the IMU observes (p, p_dot, e, e_dot, lambda_dot: the travel
#: angle integrates the rate error of the burst and keeps it, as it keeps any).
#: The filters forget the burst with their own time constants; measured
#: kalman 1.3 s, fast kalman (steady-state gains, slower) 2.6 s, raw IMU 0 s.
RECOVERY = {"kalman": 2.0, "kalman_fast": 3.5, "imu-raw": 0.1}
OBSERVED = [0, 1, 2, 3, 5]
TOL = 1e-3  # far above rounding, far below the estimate's swing over the run


@pytest.fixture(scope="module")
def recording():
    """Commands and IMU samples of one closed-loop LQR+I run with the Kalman filter."""
    est, imu = make_estimator("kalman", PLANT, seed=1)
    cfg = sim.RunConfig(duration=DURATION, e0=-PLANT.e_offset,
                        references=refs.References(p=refs.step(0.3, 0.5),
                                                   e_dot=refs.step(0.1, 2.5)))
    log = sim.run(PLANT, LQRI(PLANT), cfg, estimator=est, imu=imu)
    s = log.signals
    u = np.column_stack([s["Vf"], s["Vb"]])
    u_prev = np.vstack([np.full(2, PLANT.Vs0 / 2.0), u[:-1]])  # what step k was given
    raw = np.column_stack([s[n] for n in imu.names])
    return log.t, u_prev, raw


def _replay(name, t, u, raw, burst: bool):
    base = "kalman" if name.startswith("kalman") else name
    est, _ = make_estimator(base, PLANT, seed=1, fast=name == "kalman_fast")
    est.reset()
    out = np.empty((t.size, 6))
    for k, tk in enumerate(t):
        uk = u[k]
        y = raw[k] if np.any(np.isfinite(raw[k])) else None
        if burst and BURST[0] <= tk < BURST[1]:
            first_half = tk < sum(BURST) / 2
            uk = np.array([np.nan, np.inf]) if first_half else np.array([-np.inf, 1.0])
            if y is not None:
                y = np.full(6, np.inf if first_half else np.nan)
                y[0] = -np.inf
        out[k] = est.step(tk, uk, np.full(6, np.nan), y)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", list(RECOVERY))
def test_estimator_rides_through_a_burst(recording, name):
    t, u, raw = recording
    clean = _replay(name, t, u, raw, burst=False)
    hit = _replay(name, t, u, raw, burst=True)
    assert np.all(np.isfinite(hit))
    dev = np.max(np.abs(hit - clean)[:, OBSERVED], axis=1)
    assert np.max(dev) > TOL  # the burst did disturb the estimate
    late = np.flatnonzero(dev > TOL)
    t_rec = max(0.0, (late[-1] + 1) * sim.PLANT_DT - BURST[1])
    print(f"{name}: back within {TOL} of the clean estimate {t_rec:.2f} s after the burst")
    assert t_rec <= RECOVERY[name]


def test_prediction_only_resumes_the_model(recording):
    """Open loop, the prediction cannot return to the clean one; it stays finite and
    after the burst it is the model's prediction from its state again."""
    t, u, raw = recording
    hit = _replay("predict", t, u, raw, burst=True)
    assert np.all(np.isfinite(hit))
    est, _ = make_estimator("predict", PLANT, seed=1)
    k = int(round(BURST[1] / sim.PLANT_DT)) + 5
    est._x = hit[k - 1].copy()
    est._x[2] += PLANT.e_offset  # back to true elevation (the model's state)
    np.testing.assert_allclose(est.step(t[k], u[k], None, None), hit[k], atol=1e-12)


def test_filter_skips_infinite_rows_like_missing_ones():
    from estimation import kalman
    km = kalman.model_for(PLANT, np.eye(6) * 1e-6, np.eye(5) * 1e-4)
    a, b = KalmanFilter(km), KalmanFilter(km)
    y = np.array([0.01, 0.0, 0.0, 0.02, 0.0])
    a.step(np.zeros(2), np.where(np.arange(5) == 1, np.nan, y))
    b.step(np.zeros(2), np.where(np.arange(5) == 1, np.inf, y))
    np.testing.assert_array_equal(a.x, b.x)
    b.step(np.array([np.nan, 0.0]), None)  # a bad input predicts with the hover input
    a.step(np.zeros(2), None)
    np.testing.assert_array_equal(a.x, b.x)
    assert safe_input(np.array([1.0, math.inf])).tolist() == [0.0, 0.0]
