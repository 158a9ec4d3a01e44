"""The exported C controllers' step time, timed in C, beside the Python ones.

Usage::

    .venv/bin/python benchmarks/bench_ctrl.py

* MPC: the inputs (t, x_hat, r) of the 5000 steps of ``bench_mpc.py``'s
  closed-loop run (10 s, pitch steps of 0.45 rad into the motor clamp,
  elevation-rate steps) are replayed through the C MPC by
  ``heli_ctrl_replay`` (each step timed with clock_gettime, CLOCK_MONOTONIC
  and CLOCK_THREAD_CPUTIME_ID), through the ctypes binding, and through
  the Python MPC (its own step timing), in this run; the commands of the
  three are compared.
* Kalman filter: the (u, encoders, IMU) of 10 s of heli-compare's Kalman
  scenario, through the C filter (gap gains and time-varying) and the
  Python one.

* The controller FMU: doStep calls per second through fmpy's low-level
  ``FMU2Slave`` (the LQR+I and the MPC).

* The lean MPC design (``_bench_lean``): the same replay through the lean
  C MPC and the present one on the same inputs, the binding, and the Python
  lean MPC.

Targets of the issue: C MPC step median <= 45 us, p99 <= 120 us, max <=
500 us on the present QP; on the lean design median <= 10 us, p99 <= 30 us;
C Kalman step <= 2 us; the binding adds <= 10 us.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hw import params
from hw.imu import IMU_NAMES
from hw.model import hover_input
from hw.sim import MEAS_NAMES, NativePlant, run_loop
from mpc import baseline
from mpc.cexport.binding import CController
from mpc.cexport.export import build, cached_build, kalman_estimator
from mpc.controller import MpcController
from mpc.design import MpcConfig

HERE = Path(__file__).resolve().parent


def _bench_mpc():
    spec = importlib.util.spec_from_file_location("bench_mpc", HERE / "bench_mpc.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def record_mpc_inputs(design, cfg):
    """(n, 11) [t, x_hat (6), r (4)] of every step of bench_mpc's closed-loop run."""
    rows = []
    orig = MpcController.step

    def step(self, t, x_hat, r):
        rows.append(np.r_[t, x_hat, r])
        return orig(self, t, x_hat, r)

    MpcController.step = step
    try:
        _bench_mpc().record_problems(design, cfg)
    finally:
        MpcController.step = orig
    return np.array(rows)


def replay_c(folder: Path, mode: str, rows: np.ndarray, width_out: int) -> np.ndarray:
    """Run heli_ctrl_replay on ``rows``; returns (n, width_out) [wall ns, cpu ns, ...]."""
    build(folder, "heli_ctrl_replay")
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp, "in.bin"), Path(tmp, "out.bin")
        np.ascontiguousarray(rows, float).tofile(src)
        subprocess.run([str(folder / "heli_ctrl_replay"), mode, str(src), str(dst)], check=True)
        return np.fromfile(dst).reshape(-1, width_out)


def fmt(us: np.ndarray) -> str:
    return (f"median {np.median(us):7.2f} us  p99 {np.percentile(us, 99):7.2f} us  "
            f"max {us.max():8.1f} us")


def bench_mpc(design) -> dict:
    cfg = MpcConfig()
    rows = record_mpc_inputs(design, cfg)
    n = rows.shape[0]
    py = MpcController(design, cfg)
    u_py = np.array([py.step(r[0], r[1:7], r[7:]) for r in rows])
    t_py = py.stats().solve_s * 1e6
    folder = cached_build(design, MpcController(design, cfg), None)
    out = replay_c(folder, "control", rows, 5)
    c_wall, c_cpu, u_c, it_c = out[:, 0] / 1e3, out[:, 1] / 1e3, out[:, 2:4], out[:, 4]
    ctrl = CController(folder)
    ctrl.reset()
    u_b = np.empty((n, 2))
    t_b = np.empty(n)
    for k, r in enumerate(rows):
        t0 = time.perf_counter()
        u_b[k] = ctrl.step(r[0], r[1:7], r[7:])
        t_b[k] = time.perf_counter() - t0
    ctrl.release()
    t_b *= 1e6
    lay = py.qp.layout
    print(f"MPC: {lay.n} variables, {lay.m} rows; {n} replayed steps of bench_mpc's run; "
          f"iterations mean {it_c.mean():.2f} (Python {py.stats().iters.mean():.2f})")
    print(f"  C step, wall (clock_gettime) {fmt(c_wall)}")
    print(f"  C step, thread CPU           {fmt(c_cpu)}")
    print(f"  C through the ctypes binding {fmt(t_b)}")
    print(f"  Python MPC step (same run)   {fmt(t_py)}")
    print(f"  ratio Python / C (median): {np.median(t_py) / np.median(c_wall):.1f}x; "
          f"binding adds {np.median(t_b) - np.median(c_wall):.1f} us (median)")
    dev = max(np.abs(u_c - u_py).max(), np.abs(u_b - u_py).max())
    print(f"  largest command difference C vs Python on these steps: {dev:.2e} V")
    med, p99, mx = np.median(c_wall), np.percentile(c_wall, 99), c_wall.max()
    print(f"  targets: median <= 45 us {'met' if med <= 45 else 'MISSED'}, p99 <= 120 us "
          f"{'met' if p99 <= 120 else 'MISSED'}, max <= 500 us {'met' if mx <= 500 else 'MISSED'}"
          f", binding <= +10 us {'met' if np.median(t_b) - med <= 10 else 'MISSED'}"
          f" (CPU median {np.median(c_cpu):.1f} us, p99 {np.percentile(c_cpu, 99):.1f} us)")
    return {"median_us": med, "p99_us": p99, "max_us": mx}


def bench_kalman(design) -> None:
    from tests.cexport.conftest import scenario_setup

    sc, plant, design, rc = scenario_setup("kalman", 10.0)
    est, imu = kalman_estimator(design, "gap", sc.seed)
    log = run_loop(NativePlant(plant), plant, baseline.LQRI(design), rc, estimator=est, imu=imu)
    u = np.column_stack([log["Vf"], log["Vb"]])
    prev = np.vstack([hover_input(plant), u[:-1]])
    meas = np.column_stack([log[k] for k in MEAS_NAMES])
    raw = np.column_stack([log[k] for k in IMU_NAMES])
    rows = np.column_stack([prev, meas[:, [0, 2, 4]], raw])
    for gain in ("gap", "time-varying"):
        py, _ = kalman_estimator(design, gain, sc.seed)
        e2, _ = kalman_estimator(design, gain, sc.seed)
        folder = cached_build(design, baseline.LQRI(design), e2)
        out = replay_c(folder, "estimate", rows, 9)
        py.reset()
        ts = np.empty(rows.shape[0])
        xp = np.empty((rows.shape[0], 6))
        for k, r in enumerate(rows):
            y = None if np.isnan(r[5]) else r[5:]
            t0 = time.perf_counter()
            xp[k] = py.step(0.0, r[:2], meas[k], y)
            ts[k] = time.perf_counter() - t0
        c_us = out[:, 0] / 1e3
        print(f"Kalman filter ({gain}), {rows.shape[0]} steps of the Kalman scenario:")
        print(f"  C step, wall {fmt(c_us)}   target <= 2 us (median): "
              f"{'met' if np.median(c_us) <= 2 else 'MISSED'}")
        ratio = np.median(ts * 1e6) / np.median(c_us)
        print(f"  Python step  {fmt(ts * 1e6)}   ratio {ratio:.0f}x;"
              f" largest estimate difference {np.abs(out[:, 2:8] - xp).max():.1e}")


def bench_fmu(design) -> None:
    """doStep calls per second of the controller FMU through fmpy's FMU2Slave."""
    from mpc.cexport.fmu import FmuController, export_ctrl_fmu

    with tempfile.TemporaryDirectory() as tmp:
        for name, py in (("lqri", baseline.LQRI(design)),
                         ("mpc", MpcController(design, MpcConfig()))):
            fmu = export_ctrl_fmu(cached_build(design, py, None), Path(tmp, f"{name}.fmu"))
            ctrl = FmuController(fmu)
            ctrl.reset()
            f, n = ctrl.fmu, 20000
            f.setReal([10], [0.3])
            t0 = time.perf_counter()
            for k in range(n):
                f.doStep(currentCommunicationPoint=k * ctrl.dt, communicationStepSize=ctrl.dt)
            rate = n / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            for k in range(n):
                f.setReal([0, 1, 2], [0.01, 0.0, 0.0])
                f.doStep(currentCommunicationPoint=(n + k) * ctrl.dt,
                         communicationStepSize=ctrl.dt)
                f.getReal([20, 21])
            rate_io = n / (time.perf_counter() - t0)
            ctrl.close()
            print(f"controller FMU ({name}) through fmpy: {rate:,.0f} doStep/s alone, "
                  f"{rate_io:,.0f}/s with setReal + getReal; target >= 50,000/s: "
                  f"{'met' if rate >= 50000 else 'MISSED'}")


def _bench_lean(design) -> dict:
    """The lean MPC design (mpc.design.LEAN) in C, beside the present design on the same inputs.

    The (t, x_hat, r) of bench_mpc's closed-loop run flown by the lean MPC are
    replayed through the lean C MPC and the present one (heli_ctrl_replay,
    clock_gettime per step), through the lean C via the ctypes binding, and
    through the Python lean MPC without reference shaping (the law the C
    implements; mpc.envelope.unshaped), whose commands the C must equal.
    Targets of the issue: lean C step median <= 10 us, p99 <= 30 us; the
    binding adds <= 10 us.
    """
    from mpc.envelope import unshaped

    lean = MpcConfig.lean()
    rows = record_mpc_inputs(design, lean)
    n = rows.shape[0]
    c = {}
    for name, cfg in (("lean", lean), ("present", MpcConfig())):
        ctrl = MpcController(design, cfg)
        lay = ctrl.qp.layout
        folder = cached_build(design, ctrl, None)
        out = replay_c(folder, "control", rows, 5)
        c[name] = dict(wall=out[:, 0] / 1e3, cpu=out[:, 1] / 1e3, u=out[:, 2:4],
                       iters=out[:, 4], size=f"{lay.n} variables x {lay.m} rows", folder=folder)
    py = unshaped(MpcController(design, lean))
    u_py = np.array([py.step(r[0], r[1:7], r[7:]) for r in rows])
    t_py = py.stats().solve_s * 1e6
    ctrl = CController(c["lean"]["folder"])
    ctrl.reset()
    t_b = np.empty(n)
    for k, r in enumerate(rows):
        t0 = time.perf_counter()
        ctrl.step(r[0], r[1:7], r[7:])
        t_b[k] = time.perf_counter() - t0
    ctrl.release()
    t_b *= 1e6
    w, p = c["lean"]["wall"], c["present"]["wall"]
    med, p99, mx = np.median(w), np.percentile(w, 99), w.max()
    added = np.median(t_b) - med
    print(f"lean MPC ({lean.describe()}): {n} replayed steps of bench_mpc's run flown by "
          f"the lean MPC")
    print(f"  lean C step, wall ({c['lean']['size']})     {fmt(w)}; iterations mean "
          f"{c['lean']['iters'].mean():.2f}, max {c['lean']['iters'].max():.0f}")
    print(f"  lean C step, thread CPU                      {fmt(c['lean']['cpu'])}")
    print(f"  present C step, wall ({c['present']['size']})  {fmt(p)}; iterations mean "
          f"{c['present']['iters'].mean():.2f}")
    print(f"  lean through the ctypes binding              {fmt(t_b)}")
    print(f"  Python lean MPC step (same run)              {fmt(t_py)}")
    print(f"  ratio present C / lean C (median): {np.median(p) / med:.1f}x; Python lean / "
          f"lean C: {np.median(t_py) / med:.1f}x; binding adds {added:.1f} us (median)")
    dev = np.abs(c["lean"]["u"] - u_py).max()
    print(f"  largest command difference lean C vs Python lean: {dev:.2e} V (equal: 1e-6 V)")
    print(f"  targets: median <= 10 us {'met' if med <= 10 else 'MISSED'}, p99 <= 30 us "
          f"{'met' if p99 <= 30 else 'MISSED'}, binding <= +10 us "
          f"{'met' if added <= 10 else 'MISSED'}, equal to 1e-6 V "
          f"{'met' if dev <= 1e-6 else 'MISSED'}")
    return {"median_us": med, "p99_us": p99, "max_us": mx, "binding_us": added, "dev_v": dev}


def main() -> int:
    sys.path.insert(0, str(HERE.parent))
    design = params.preset("report_2019")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs (wall-clock "
          "figures include the time other processes hold the CPU)")
    bench_mpc(design)
    _bench_lean(design)
    bench_kalman(design)
    bench_fmu(design)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
