"""One Kalman filter step at 500 Hz with the IMU at its own rate: time-varying vs fixed gains.

Targets (issue 4): the time-varying step (prediction, plus the correction
when an IMU sample arrived) under 30 us on average; the fixed-gain fast path
at least 5x faster. The arrivals come from the simulated IMU's own clock
(390 Hz with jitter, 78 % of the ticks). Prints each figure, the peer's
figure from the same run and their ratio; exit 1 when a target is missed.

    .venv/bin/python benchmarks/bench_kalman.py
"""

from __future__ import annotations

import sys
import time

import numpy as np

from estimation import kalman
from estimation.factory import Q_DEFAULT, make_estimator
from hw import params
from hw.imu import Imu
from hw.sim import PLANT_DT

N = 50_000  # 100 s of loop
REPEATS = 5


def arrivals(n: int) -> np.ndarray:
    imu = Imu(params.preset("heli_3_10"), seed=0)
    rng = np.random.default_rng(1)
    imu.reset(rng)
    x = np.zeros(6)
    return np.array([imu.sample(k * PLANT_DT, x, x, rng) is not None for k in range(n)])


def time_loop(filt, us, ys) -> float:
    """Seconds per step, best of REPEATS passes."""
    best = np.inf
    for _ in range(REPEATS):
        filt.reset()
        t0 = time.perf_counter()
        for u, y in zip(us, ys, strict=True):
            filt.step(u, y)
        best = min(best, (time.perf_counter() - t0) / len(us))
    return best


def main() -> int:
    design = params.preset("heli_3_10")
    R = np.diag([0.05, 0.05, 0.05, 0.05, 0.05]) ** 2
    model = kalman.model_for(design, Q_DEFAULT, R)
    arr = arrivals(N)
    rng = np.random.default_rng(2)
    us = [u for u in rng.normal(size=(N, 2))]
    ys = [rng.normal(scale=0.05, size=5) if a else None for a in arr]
    tv = kalman.KalmanFilter(model)
    fast = kalman.FixedGainFilter(model, kalman.gap_gains(model, kalman.nominal_pattern(390.0)))
    t_tv = time_loop(tv, us, ys)
    t_fast = time_loop(fast, us, ys)
    # predict + correct alone: only the ticks with a sample
    idx = np.flatnonzero(arr)
    t_tv_pc = time_loop(tv, [us[i] for i in idx], [ys[i] for i in idx])
    t_fast_pc = time_loop(fast, [us[i] for i in idx], [ys[i] for i in idx])
    print(f"IMU samples on {arr.mean() * 100:.1f} % of the {N} ticks "
          f"({arr.mean() / PLANT_DT:.0f} Hz)")
    print(f"time-varying step, average at 500 Hz:  {t_tv * 1e6:7.2f} us  (target < 30 us)")
    print(f"fixed-gain step, average at 500 Hz:    {t_fast * 1e6:7.2f} us")
    print(f"ratio time-varying / fixed gain:       {t_tv / t_fast:7.2f}x  (target >= 5x)")
    print(f"predict + correct, every step a sample: time-varying {t_tv_pc * 1e6:.2f} us, "
          f"fixed gain {t_fast_pc * 1e6:.2f} us, ratio {t_tv_pc / t_fast_pc:.2f}x")
    # the whole in-loop observer: input clamp, IMU conversion (eq. 22, 25, 26 with the
    # head's acceleration removed) and the filter, as hw.sim.run calls it
    est, imu = make_estimator("kalman", design, seed=0)
    irng = np.random.default_rng(3)
    imu.reset(irng)
    x = np.zeros(6)
    raws = [imu.sample(k * PLANT_DT, x, x, irng) for k in range(10_000)]
    u_cmd = np.full(2, design.Vs0 / 2)
    meas = np.zeros(6)
    est.reset()
    t0 = time.perf_counter()
    for k, r in enumerate(raws):
        est.step(k * PLANT_DT, u_cmd, meas, r)
    t_est = (time.perf_counter() - t0) / len(raws)
    print(f"in-loop KalmanEstimator.step (conversion included): {t_est * 1e6:.2f} us")
    ok = t_tv < 30e-6 and t_tv / t_fast >= 5.0
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
