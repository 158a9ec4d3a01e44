"""The exported C controllers' step time, timed in C, beside the Python ones.

Usage::

    .venv/bin/python benchmarks/bench_ctrl.py [--repeats 5]

* MPC: the inputs (t, x_hat, r) of the 5000 steps of ``bench_mpc.py``'s
  closed-loop run (10 s, pitch steps of 0.45 rad into the motor clamp,
  elevation-rate steps) are replayed through the C MPC by
  ``heli_ctrl_replay`` (each step timed with clock_gettime, CLOCK_MONOTONIC
  and CLOCK_THREAD_CPUTIME_ID), through the ctypes binding, and through
  the Python MPC (its own step timing, and OSQP's own ``solve_time``), in
  this run; the commands of the three are compared. The C is exported from
  the whole Python controller, the reference shaped to the envelope
  (``mpc.envelope``) and the bad-sample guard (``mpc.guard``) included, and
  it is compared with that same shaped Python controller.
* Kalman filter: the (u, encoders, IMU) of 10 s of heli-compare's Kalman
  scenario, through the C filter (gains by gap, by phase, time-varying) and the
  Python one.
* The controller FMU: doStep calls per second through fmpy's low-level
  ``FMU2Slave`` (the LQR+I, and the MPC of both designs: present and lean),
  each beside the Python controller of the same design (its steps per
  second); by wall clock and by the thread's CPU time.
* The lean MPC design (``bench_lean``): the replay of bench_mpc's run flown by
  the lean MPC through the lean C MPC and the present one on the same
  inputs, through the binding, and through the Python lean MPC.

Each measurement is repeated (``--repeats``); every figure is the median of
the repeats' figures, with their range [min, max] and, where there is one,
the target and the ratio to the peer of the same repeats (the Python
implementation of the same controller). The machine may be shared: the
wall-clock p99 and max include the time other processes held the CPU, the
thread-CPU figures do not; ``preempted`` counts the steps whose wall time
exceeds their CPU time by more than 20 us.

Targets of the issue: C MPC step median <= 45 us, p99 <= 120 us, max <=
500 us on the present QP; on the lean design median <= 10 us, p99 <= 30 us;
C Kalman step <= 2 us; the binding adds <= 10 us; the controller FMU >=
50,000 doStep/s.
"""

from __future__ import annotations

import argparse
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
PREEMPTED_US = 20.0  # wall - CPU above this: the OS ran something else inside the step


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


def _put(per: dict[str, list[float]], prefix: str, stats: dict[str, float]) -> None:
    """Append one repeat's ``stats`` to ``per`` under "prefix name"."""
    for k, v in stats.items():
        per.setdefault(f"{prefix} {k}", []).append(v)


def step_stats(us: np.ndarray) -> dict[str, float]:
    """Median, p99 and max of one repeat's step times (us)."""
    return {"median": float(np.median(us)), "p99": float(np.percentile(us, 99)),
            "max": float(np.max(us))}


class Table:
    """Figures over repeats: each row the median of the repeats [min, max], its
    target, and how many times its peer's median it is better (peer / figure for
    times, figure / peer for rates)."""

    def __init__(self, title: str):
        self.title = title
        self.rows: list[tuple[str, list[float], str, list[float] | None, str]] = []

    def add(self, name: str, values, target: str = "", peer=None, unit: str = "us"):
        self.rows.append((name, list(values), target, None if peer is None else list(peer),
                          unit))

    def print(self) -> None:
        print(self.title)
        print(f"  {'figure':34s} {'median of repeats [min, max]':>34s}  {'target':16s}"
              f" {'peer (median)':>14s}  ratio")
        for name, vals, target, peer, unit in self.rows:
            med = float(np.median(vals))
            cell = f"{_num(med)} {unit} [{_num(min(vals))}, {_num(max(vals))}]"
            tgt = ""
            if target:
                op, lim = target.split()
                ok = med <= float(lim) if op == "<=" else med >= float(lim)
                tgt = f"{target} {'met' if ok else 'MISSED'}"
            peer_s = ratio = ""
            if peer is not None:
                pm = float(np.median(peer))
                peer_s = f"{_num(pm)} {unit}"
                better = med / pm if unit == "/s" else pm / med
                ratio = f"{better:.1f}x" if med > 0 and pm > 0 else "-"
            print(f"  {name:34s} {cell:>34s}  {tgt:16s} {peer_s:>14s}  {ratio}")


def _num(v: float) -> str:
    return f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.2f}" if abs(v) < 100 else f"{v:.1f}"


def python_mpc_run(design, cfg, rows):
    """(commands (n, 2), its :class:`mpc.controller.MpcStats`, OSQP solve_time us (n,))
    of the Python MPC on ``rows``: the whole controller, its reference shaped to the
    envelope as the exported C shapes it."""
    py = MpcController(design, cfg)
    solve_us = []
    orig = py.qp.solve

    def solve(pi):
        status = orig(pi)
        solve_us.append(py.qp._info.solve_time * 1e6)
        return status

    py.qp.solve = solve
    u = np.array([py.step(r[0], r[1:7], r[7:]) for r in rows])
    return u, py.stats(), np.array(solve_us)


def binding_run(ctrl: CController, rows):
    """(commands (n, 2), step us (n,)) through the ctypes binding, timed in Python
    around the call alone (the inputs sliced before, the command stored after)."""
    ctrl.reset()
    args = [(float(r[0]), r[1:7].copy(), r[7:].copy()) for r in rows]
    u = [None] * len(args)
    ts = np.empty(len(args))
    perf, step = time.perf_counter, ctrl.step
    for k, (t, x, ref) in enumerate(args):
        t0 = perf()
        v = step(t, x, ref)
        ts[k] = perf() - t0
        u[k] = v
    return np.array(u), ts * 1e6


def bench_mpc(design, repeats: int) -> None:
    cfg = MpcConfig()
    rows = record_mpc_inputs(design, cfg)
    folder = cached_build(design, MpcController(design, cfg), None)
    ctrl = CController(folder)
    per: dict[str, list[float]] = {}
    dev, it_c, it_py = 0.0, None, None

    for _ in range(repeats):
        out = replay_c(folder, "control", rows, 5)
        wall, cpu, u_c, it_c = out[:, 0] / 1e3, out[:, 1] / 1e3, out[:, 2:4], out[:, 4]
        _put(per, "C wall", step_stats(wall))
        _put(per, "C cpu", step_stats(cpu))
        per.setdefault("preempted", []).append(float(np.sum(wall - cpu > PREEMPTED_US)))
        u_b, t_b = binding_run(ctrl, rows)
        _put(per, "binding", step_stats(t_b))
        per.setdefault("binding adds", []).append(float(np.median(t_b) - np.median(wall)))
        u_py, st_py, t_osqp = python_mpc_run(design, cfg, rows)
        it_py = st_py.iters
        _put(per, "Python", step_stats(st_py.solve_s * 1e6))
        _put(per, "Python cpu", step_stats(st_py.cpu_s * 1e6))
        per.setdefault("OSQP solve_time", []).append(float(np.median(t_osqp)))
        dev = max(dev, np.abs(u_c - u_py).max(), np.abs(u_b - u_py).max())
    ctrl.release()
    n = rows.shape[0]
    lay = MpcController(design, cfg).qp.layout
    same = "the same" if np.array_equal(it_c, it_py) else "NOT the same"
    tab = Table(f"MPC: {lay.n} variables, {lay.m} rows; {n} replayed steps of bench_mpc's "
                f"run, {repeats} repeats; iterations mean {it_c.mean():.2f} max "
                f"{it_c.max():.0f} (Python {it_py.mean():.2f}, {same} step by step)")
    for stat, target in (("median", "<= 45"), ("p99", "<= 120"), ("max", "<= 500")):
        tab.add(f"C step {stat}, wall", per[f"C wall {stat}"], target, per[f"Python {stat}"])
    for stat, target in (("median", "<= 45"), ("p99", "<= 120"), ("max", "<= 500")):
        tab.add(f"C step {stat}, thread CPU", per[f"C cpu {stat}"], target,
                per[f"Python cpu {stat}"])
    tab.add("C steps preempted (of 5000)", per["preempted"], unit="")
    tab.add("through the binding, median", per["binding median"], "", per["Python median"])
    tab.add("binding adds (median - C median)", per["binding adds"], "<= 10")
    tab.add("Python MPC step median (peer)", per["Python median"])
    tab.add("Python's OSQP solve_time median", per["OSQP solve_time"], "",
            per["Python median"])
    tab.print()
    print(f"  largest command difference C and binding vs the Python MPC (reference "
          f"shaped, as the C): {dev:.2e} V (the issue's equality bar: 1e-6 V)")


def kalman_rows():
    """(rows (n, 11) [u_prev (2), encoders (3), imu (6)], measurements, design, seed) of
    10 s of heli-compare's Kalman scenario."""
    from tests.cexport.conftest import scenario_setup

    sc, plant, design, rc = scenario_setup("kalman", 10.0)
    est, imu = kalman_estimator(design, "gap", sc.seed)
    log = run_loop(NativePlant(plant), plant, baseline.LQRI(design), rc, estimator=est, imu=imu)
    u = np.column_stack([log["Vf"], log["Vb"]])
    prev = np.vstack([hover_input(plant), u[:-1]])
    meas = np.column_stack([log[k] for k in MEAS_NAMES])
    raw = np.column_stack([log[k] for k in IMU_NAMES])
    return np.column_stack([prev, meas[:, [0, 2, 4]], raw]), meas, design, sc.seed


def bench_kalman(repeats: int) -> None:
    rows, meas, design, seed = kalman_rows()
    for gain in ("gap", "periodic", "time-varying"):
        e2, _ = kalman_estimator(design, gain, seed)
        folder = cached_build(design, baseline.LQRI(design), e2)
        c_med, c_p99, py_med, dev = [], [], [], 0.0
        for _ in range(repeats):
            out = replay_c(folder, "estimate", rows, 9)
            c_us = out[:, 0] / 1e3
            c_med.append(float(np.median(c_us)))
            c_p99.append(float(np.percentile(c_us, 99)))
            py, _ = kalman_estimator(design, gain, seed)
            py.reset()
            ts = np.empty(rows.shape[0])
            xp = np.empty((rows.shape[0], 6))
            for k, r in enumerate(rows):
                y = None if np.isnan(r[5]) else r[5:]
                t0 = time.perf_counter()
                xp[k] = py.step(0.0, r[:2], meas[k], y)
                ts[k] = time.perf_counter() - t0
            py_med.append(float(np.median(ts) * 1e6))
            dev = max(dev, float(np.abs(out[:, 2:8] - xp).max()))
        tab = Table(f"Kalman filter ({gain}), {rows.shape[0]} steps of the Kalman scenario, "
                    f"{repeats} repeats")
        tab.add("C step median, wall", c_med, "<= 2", py_med)
        tab.add("C step p99, wall", c_p99)
        tab.add("Python step median (peer)", py_med)
        tab.print()
        print(f"  largest estimate difference C vs Python: {dev:.1e} (the bar: 1e-9)")


def fmu_rates(fmu_path: Path, make, n: int, repeats: int) -> dict[str, list[float]]:
    """One controller FMU through fmpy's FMU2Slave, and its peer, per repeat.

    Each repeat: ``n`` doSteps alone (each timed with perf_counter; the rate is
    ``n`` over their sum, the CPU rate ``n`` over the thread CPU time of the loop),
    on a constant measurement (the rig at rest) and a 0.3 rad pitch reference;
    ``n`` more with the inputs set and the outputs read around each doStep as a
    master does, with the step's QP iterations; and ``n / 10`` steps of the Python
    controller ``make()`` on the same measurement and reference (the peer).
    """
    from mpc.cexport.fmu import FmuController

    ctrl = FmuController(fmu_path)
    per: dict[str, list[float]] = {}
    try:
        for _ in range(repeats):
            ctrl.reset()
            f, dt = ctrl.fmu, ctrl.dt
            f.setReal([10], [0.3])
            ts = np.empty(n)
            perf, do_step = time.perf_counter, f.doStep
            c0 = time.thread_time()
            for k in range(n):
                t0 = perf()
                do_step(currentCommunicationPoint=k * dt, communicationStepSize=dt)
                ts[k] = perf() - t0
            cpu = time.thread_time() - c0
            per.setdefault("alone", []).append(n / ts.sum())
            per.setdefault("cpu", []).append(n / cpu)
            per.setdefault("call", []).append(float(np.median(ts) * 1e6))
            its = 0
            t0 = time.perf_counter()
            for k in range(n):
                f.setReal([0, 1, 2], [0.01, 0.0, 0.0])
                f.doStep(currentCommunicationPoint=(n + k) * dt, communicationStepSize=dt)
                f.getReal([20, 21])
                its += f.getInteger([2])[0]  # the step's QP iterations
            per.setdefault("with_io", []).append(n / (time.perf_counter() - t0))
            per.setdefault("iters", []).append(its / n)
            py = make()  # the same steps through the Python controller: the peer
            py.reset()
            x, r = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0]), np.array([0.3, 0, 0, 0])
            m = n // 10
            t0 = time.perf_counter()
            for k in range(m):
                py.step(k * dt, x, r)
            per.setdefault("python", []).append(m / (time.perf_counter() - t0))
    finally:
        ctrl.close()
    return per


def bench_fmu(design, repeats: int) -> None:
    """doStep calls per second of the controller FMU through fmpy's FMU2Slave: the
    LQR+I, and the MPC exported from each design (present, lean), each beside the
    Python controller of the same design."""
    from mpc.cexport.fmu import export_ctrl_fmu

    n = 20000
    cases = (("LQR+I", lambda: baseline.LQRI(design)),
             ("MPC present", lambda: MpcController(design, MpcConfig())),
             ("MPC lean", lambda: MpcController(design, MpcConfig.lean())))
    res, sizes = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, make in cases:
            ctrl = make()
            if hasattr(ctrl, "qp"):
                sizes[name] = f"{ctrl.qp.layout.n} x {ctrl.qp.layout.m}"
            path = Path(tmp, f"{name.replace(' ', '_')}.fmu")
            res[name] = fmu_rates(export_ctrl_fmu(cached_build(design, ctrl, None), path),
                                  make, n, repeats)
    tab = Table(f"controller FMUs (reference shaped) through fmpy, {n} doSteps, {repeats} "
                "repeats; the peer: the Python controller of the same design")
    for name, _ in cases:
        per = res[name]
        label = f"{name} ({sizes[name]} QP)" if name in sizes else name
        tab.add(f"{label} doStep/s", per["alone"], ">= 50000", per["python"], unit="/s")
        tab.add(f"{name} doStep/s, thread CPU", per["cpu"], ">= 50000", per["python"],
                unit="/s")
        # a master's whole exchange: fmpy's setReal, getReal and getInteger calls beside
        # the doStep (the figure is the doStep's)
        tab.add(f"{name} doStep+set/get/s", per["with_io"], "", per["python"], unit="/s")
        tab.add(f"{name} doStep call, median", per["call"])
        if name in sizes:
            tab.add(f"{name} QP iterations per doStep", per["iters"], unit="")
        tab.add(f"{name}: Python steps/s (peer)", per["python"], unit="/s")
    tab.print()
    # a doStep is one controller step: what it costs beyond fmpy's call (the LQR+I's
    # doStep, a law of well under a microsecond) is the step itself
    base = float(np.median(res["LQR+I"]["call"]))
    for name in sizes:
        call = float(np.median(res[name]["call"]))
        print(f"  {name}: a doStep is one MPC step of "
              f"{np.median(res[name]['iters']):.2f} QP iterations; its median {call:.1f} us "
              f"is about fmpy's call ({base:.1f} us, the LQR+I's doStep) and "
              f"{call - base:.1f} us of the C step: the QP bounds the rate at "
              f"~{1e6 / call:,.0f}/s")


def bench_lean(design, repeats: int) -> None:
    """The lean MPC design (mpc.design.LEAN) in C, beside the present design on the same inputs.

    The (t, x_hat, r) of bench_mpc's closed-loop run flown by the lean MPC are
    replayed through the lean C MPC and the present one (heli_ctrl_replay,
    clock_gettime per step), through the lean C via the ctypes binding, and
    through the Python lean MPC (:func:`python_mpc_run`), whose commands the C
    must equal. Targets of the issue: lean C step median <= 10 us, p99 <= 30 us;
    the binding adds <= 10 us.
    """
    lean = MpcConfig.lean()
    rows = record_mpc_inputs(design, lean)
    folders, sizes = {}, {}
    for name, cfg in (("lean", lean), ("present", MpcConfig())):
        ctrl = MpcController(design, cfg)
        sizes[name] = f"{ctrl.qp.layout.n} variables x {ctrl.qp.layout.m} rows"
        folders[name] = cached_build(design, ctrl, None)
    ctrl = CController(folders["lean"])
    per: dict[str, list[float]] = {}
    dev, it_c = 0.0, None
    for _ in range(repeats):
        out = replay_c(folders["lean"], "control", rows, 5)
        wall, u_c, it_c = out[:, 0] / 1e3, out[:, 2:4], out[:, 4]
        _put(per, "C wall", step_stats(wall))
        _put(per, "C cpu", step_stats(out[:, 1] / 1e3))
        _put(per, "present", step_stats(replay_c(folders["present"], "control", rows, 5)[:, 0]
                                        / 1e3))
        u_b, t_b = binding_run(ctrl, rows)
        _put(per, "binding", step_stats(t_b))
        per.setdefault("binding adds", []).append(float(np.median(t_b) - np.median(wall)))
        u_py, st_py, _ = python_mpc_run(design, lean, rows)
        _put(per, "Python", step_stats(st_py.solve_s * 1e6))
        dev = max(dev, np.abs(u_c - u_py).max(), np.abs(u_b - u_py).max())
    ctrl.release()
    tab = Table(f"lean MPC ({lean.describe()}; {sizes['lean']}); {rows.shape[0]} replayed "
                f"steps of bench_mpc's run flown by the lean MPC, {repeats} repeats; "
                f"iterations mean {it_c.mean():.2f} max {it_c.max():.0f}")
    for stat, target in (("median", "<= 10"), ("p99", "<= 30"), ("max", "")):
        tab.add(f"lean C step {stat}, wall", per[f"C wall {stat}"], target,
                per[f"Python {stat}"])
    tab.add("lean C step median, thread CPU", per["C cpu median"], "<= 10")
    tab.add(f"present C median ({sizes['present']})", per["present median"])
    tab.add("through the binding, median", per["binding median"], "", per["Python median"])
    tab.add("binding adds (median - C median)", per["binding adds"], "<= 10")
    tab.add("Python lean MPC step median (peer)", per["Python median"])
    tab.print()
    print(f"  present C / lean C (medians on the same inputs): "
          f"{np.median(per['present median']) / np.median(per['C wall median']):.1f}x")
    print(f"  largest command difference lean C and binding vs the Python lean MPC "
          f"(reference shaped, as the C): {dev:.2e} V (the issue's equality bar: 1e-6 V)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="repeats of each measurement")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")
    sys.path.insert(0, str(HERE.parent))
    design = params.preset("report_2019")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs (wall-clock "
          "figures include the time other processes hold the CPU)")
    bench_mpc(design, args.repeats)
    bench_lean(design, args.repeats)
    bench_kalman(args.repeats)
    bench_fmu(design, args.repeats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
