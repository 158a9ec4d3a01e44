"""The exported Kalman filter equals the Python one: in the loop and on a replay."""

from __future__ import annotations

import numpy as np
import pytest

from hw.imu import IMU_NAMES
from hw.model import hover_input
from hw.sim import MEAS_NAMES, NativePlant, run_loop
from mpc import baseline
from mpc.cexport.export import kalman_estimator
from tests.cexport.conftest import scenario_setup

#: Same model, same gains, same conversion: the sums differ in order only, a few
#: ulp per step; the filter forgets them at its own pace (measured 4e-12 rad in
#: 60 s of the closed loop, 6e-14 on the replay), far inside the issue's 1e-9.
TOL_X = 1e-9
HAT = [f"{n}_hat" for n in MEAS_NAMES]


@pytest.fixture(scope="session")
def kalman_loop():
    """heli-compare's Kalman scenario, 60 s, Python LQR+I behind the Python filter (gap
    gains, as the comparison runs it): the reference log and what produced it."""
    sc, plant, design, rc = scenario_setup("kalman")
    est, imu = kalman_estimator(design, "gap", sc.seed)
    log = run_loop(NativePlant(plant), plant, baseline.LQRI(design), rc, estimator=est, imu=imu)
    return sc, plant, design, rc, log


def _inputs(log, n=None):
    """(commands (N, 2), measurements (N, 6), raw IMU (N, 6)) of a loop log."""
    sl = slice(0, n)
    return (np.column_stack([log["Vf"], log["Vb"]])[sl],
            np.column_stack([log[k] for k in MEAS_NAMES])[sl],
            np.column_stack([log[k] for k in IMU_NAMES])[sl])


def _replay(log, plant, step, inputs=None):
    """Feed the loop's commands and IMU samples, as the loop fed them, to ``step``."""
    u, meas, imu = _inputs(log) if inputs is None else inputs
    out = np.empty((u.shape[0], 6))
    prev = hover_input(plant)
    for k in range(u.shape[0]):
        y = None if np.all(np.isnan(imu[k])) else imu[k]
        out[k] = step(prev, meas[k], y)
        prev = u[k]
    return out


@pytest.mark.slow
def test_closed_loop_gap_gains_equal_python(kalman_loop, c_ctrl):
    sc, plant, design, rc, py = kalman_loop
    est, imu = kalman_estimator(design, "gap", sc.seed)
    c_est, c = c_ctrl(design, baseline.LQRI(design), est).loop_pair()
    lc = run_loop(NativePlant(plant), plant, c, rc, estimator=c_est, imu=imu)
    for n in HAT:
        np.testing.assert_allclose(lc[n], py[n], rtol=0, atol=TOL_X, err_msg=n)
    cmd = np.clip(np.column_stack([py["Vf"], py["Vb"]]), plant.v_min, plant.v_max)
    np.testing.assert_allclose(np.column_stack([lc["Vf"], lc["Vb"]]), cmd, rtol=0, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("gain", ["gap", "periodic", "time-varying"])
def test_replay_equals_python(gain, kalman_loop, c_ctrl):
    """Every gain form on the loop's own inputs.

    The periodic gains are indexed by the step since reset, the pattern of an exact
    390 Hz clock; the simulated IMU is jittered, and on it that filter is not stable:
    the two implementations agree to 5e-14 for 40 s, then their ulp differences grow
    (3e-8 at 60 s, both estimates by then far off; in a closed loop it diverges at
    45 s). So the periodic form is compared over its first 40 s.
    """
    sc, plant, design, rc, log = kalman_loop
    py, _ = kalman_estimator(design, gain, sc.seed)
    est, _ = kalman_estimator(design, gain, sc.seed)
    c = c_ctrl(design, baseline.LQRI(design), est)
    py.reset()
    c.reset()
    xp = _replay(log, plant, lambda u, m, y: py.step(0.0, u, m, y))
    xc = _replay(log, plant, lambda u, m, y: c.estimate(u, m[[0, 2, 4]], y))
    n = 20000 if gain == "periodic" else xp.shape[0]
    np.testing.assert_allclose(xc[:n], xp[:n], rtol=0, atol=TOL_X)
    if gain == "gap":  # the replay reproduces the loop's own estimate
        np.testing.assert_allclose(xp, np.column_stack([log[n] for n in HAT]), rtol=0, atol=0)


@pytest.mark.parametrize("gain", ["gap", "time-varying"])
def test_missing_columns_equal_python(gain, kalman_loop, c_ctrl, rng):
    """Samples with the gyro or the accelerometer missing (NaN): the partial correction
    and the conversion's NaN rules. An inf entry is a missing one in C (the
    bad-measurement hold): C fed inf equals Python fed NaN there."""
    sc, plant, design, rc, log = kalman_loop
    u, meas, imu = _inputs(log, 4000)
    imu = imu.copy()
    # only samples followed by another sample: the Python gap filter keeps a partial
    # sample's NaN in its fused input vector and turns the next prediction-only step
    # into NaN (FixedGainFilter.step, H_pred @ z); the C predicts with A x + B u
    followed = np.r_[~np.isnan(imu[1:, 0]), False]
    gyro = (rng.random(imu.shape[0]) < 0.2) & followed
    acc = (rng.random(imu.shape[0]) < 0.2) & followed & ~gyro  # never both: a sample stays
    imu[gyro, :3] = np.nan
    imu[acc, 3:] = np.nan
    imu_inf = imu.copy()
    bad = (rng.random(imu.shape[0]) < 0.05) & ~np.isnan(imu[:, 0]) & followed & ~acc
    imu_inf[bad, 0] = np.inf
    imu[bad, :3] = np.nan  # Python: the gyro sample is unusable as a whole
    py, _ = kalman_estimator(design, gain, sc.seed)
    est, _ = kalman_estimator(design, gain, sc.seed)
    c = c_ctrl(design, baseline.LQRI(design), est)
    py.reset()
    c.reset()
    xp = _replay(log, plant, lambda u, m, y: py.step(0.0, u, m, y), (u, meas, imu))
    xc = _replay(log, plant, lambda u, m, y: c.estimate(u, m[[0, 2, 4]], y), (u, meas, imu_inf))
    np.testing.assert_allclose(xc, xp, rtol=0, atol=TOL_X)


def test_bias_is_a_tunable(kalman_loop, c_ctrl):
    """The IMU bias changes without a new design (heli_ctrl_set_param 5..10)."""
    sc, plant, design, rc, log = kalman_loop
    py, _ = kalman_estimator(design, "gap", sc.seed)
    est, _ = kalman_estimator(design, "gap", sc.seed)
    c = c_ctrl(design, baseline.LQRI(design), est)
    shifted = py.bias.__class__(py.bias.gyro + 0.01, py.bias.acc - 0.2)
    py.bias = shifted
    for i, v in enumerate(np.concatenate([shifted.gyro, shifted.acc])):
        c.set_param(5 + i, v)
    py.reset()
    c.reset()
    inputs = _inputs(log, 3000)
    xp = _replay(log, plant, lambda u, m, y: py.step(0.0, u, m, y), inputs)
    xc = _replay(log, plant, lambda u, m, y: c.estimate(u, m[[0, 2, 4]], y), inputs)
    np.testing.assert_allclose(xc, xp, rtol=0, atol=TOL_X)
    assert np.max(np.abs(xp - np.column_stack([log[n] for n in HAT])[:3000])) > 1e-3
