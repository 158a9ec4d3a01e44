"""60 s of closed-loop LQR at 500 Hz on the nonlinear plant: how much faster than real time.

Target (issue: foundation): at least 200x real time. Peers from the same run:
helilab's own Python loop (native plant step, numpy controller), and the plain
way of writing it, a Python loop that calls the CasADi RK4 Function each step.
Each figure is the best of several repeats, after one warm-up run that
compiles (and caches) the native code.
"""

from __future__ import annotations

import math
import time

import numpy as np

from hw import model, params, sim
from hw import references as R
from mpc.baseline import LQR

DURATION = 60.0


def best_of(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def naive_loop(plant, ctrl, duration):
    """The textbook loop: casadi Function call per step, numpy controller."""
    f = model.rk4_step(False)
    th = model.theta_of(plant)
    x = model.rest_state(plant, e_encoder=-plant.e_offset)
    d = np.zeros(3)
    ctrl.reset()
    n = int(duration / sim.PLANT_DT)
    r = np.array([math.radians(17.2), 0.0, 0.0, 0.0])
    for _ in range(n):
        y = np.array([x[0], x[1], x[2] - plant.e_offset, x[3], x[4], x[5]])
        u = ctrl.step(0.0, y, r)
        x = np.asarray(f(x, u, th, d, sim.PLANT_DT)).ravel()
    return x


def main() -> None:
    plant = params.preset("report_2019")
    ctrl = LQR(plant)
    cfg = sim.RunConfig(duration=DURATION, e0=-plant.e_offset,
                        references=R.References(p=R.step(math.radians(17.2), 1.0)))
    t0 = time.perf_counter()
    sim.run(plant, ctrl, cfg)  # warm-up: compiles the loop once (cached on disk)
    first = time.perf_counter() - t0
    compiled = best_of(lambda: sim.run(plant, ctrl, cfg), 5)
    python = best_of(lambda: sim.run(plant, ctrl, cfg, fast=False), 2)
    short = 5.0
    naive = best_of(lambda: naive_loop(plant, ctrl, short), 1) * DURATION / short
    print(f"closed-loop LQR, {DURATION:.0f} s at 500 Hz ({int(DURATION / sim.PLANT_DT)} steps)")
    print(f"  first run incl. compile   : {first:8.3f} s")
    rt = DURATION / compiled
    print(f"  helilab compiled loop     : {compiled:8.4f} s  = {rt:8.0f}x real time")
    print(f"  helilab Python loop       : {python:8.4f} s  = {DURATION / python:8.0f}x real time")
    print(f"  peer: casadi call per step: {naive:8.3f} s  = {DURATION / naive:8.0f}x real time "
          f"(measured on {short:.0f} s, scaled)")
    print(f"  ratio compiled / peer     : {naive / compiled:8.0f}x")
    print(f"  ratio Python loop / peer  : {naive / python:8.1f}x")
    target = 200.0
    ok = DURATION / compiled >= target
    print(f"  target >= {target:.0f}x real time: {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
