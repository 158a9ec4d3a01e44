"""Speed and scale of the identification, three figures.

1. One 60 s log of 500 Hz data: the wall time of ``ident.fit`` including
   building the problem, on a cold cache (generating and compiling the native
   code, once per machine) and warm, against a ``scipy.optimize.least_squares``
   fit of the same parameters and segment states to the same residuals with a
   finite-difference Jacobian: the ratio, and the accuracy of both against
   the synthetic truth.
2. Sixteen 30 s logs (the size of the KSteinsland part-1 set), structure
   ``envelope`` (the README's): wall and CPU time of
   ``ident.fit`` (best of REPEATS), against the 60 s target, and beside it the
   cost of one Gauss-Newton evaluation (residuals, Jacobian, normal
   equations) in the dense form of the previous implementation and in the
   streaming form, from the same run, as a ratio.
3. One 1-hour log, the CLI's default structure (``lag+pendulum``): the fit in
   a child process, wall, CPU and peak RSS, against the 5 min / 2 GB target,
   and beside it the same fit of a 1-minute log from the same run scaled by
   the data (a ratio near 1 says the cost grows linearly with the data).

The synthetic logs (:mod:`ident.synthetic`) are made once and kept in
``$HELILAB_BENCH_DATA`` (default: the temp folder); the 1-hour log is the
sixteen 30 s logs joined end to end 7.5 times (the closed-loop simulation of
an hour would take longer than its fit), each join flagged as a glitch.
CPU time counts every thread; the machine may be shared, so read the CPU
figures beside the wall ones.

Run: ``.venv/bin/python benchmarks/bench_ident.py [--only 1,2,3]`` (about 15
minutes the first time).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# a fresh cache: figure 1 includes generating and compiling the native code
os.environ.setdefault("HELILAB_CACHE", tempfile.mkdtemp(prefix="helilab-bench-"))

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from hw import log as hwlog  # noqa: E402
from hw import model  # noqa: E402
from hw.params import preset  # noqa: E402
from ident import experiment as xp  # noqa: E402
from ident import fitting, prior, problem, synthetic  # noqa: E402

TARGET_S = 5.0
TARGET_RATIO = 10.0
TARGET_16_S = 60.0
TARGET_HOUR_S = 300.0
TARGET_HOUR_GB = 2.0
REPEATS = 2
JOIN_S = 1.0  # s flagged after each join of the 1-hour log (6 motor-lag time constants)
STRUCTURE_16 = "envelope"
STRUCTURE_HOUR = "lag+pendulum"


def data_dir() -> Path:
    d = Path(os.environ.get("HELILAB_BENCH_DATA", Path(tempfile.gettempdir()) /
                            "helilab-bench-data"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def cached_log(duration: float, seed: int) -> Path:
    """The synthetic log (duration s, seed) as an .npz in data_dir(), made once."""
    path = data_dir() / f"synthetic-{duration:g}s-{seed}.npz"
    if not path.exists():
        t0 = time.perf_counter()
        hwlog.save(synthetic.make_log(synthetic.synthetic_rig(), duration=duration, seed=seed),
                   path)
        print(f"  (made {path.name} in {time.perf_counter() - t0:.0f} s)", flush=True)
    return path


def joined_log(paths: list[Path], name: str) -> hwlog.Log:
    """One long log from several, end to end; each join is flagged as a glitch for its
    first JOIN_S seconds, so no segment spans it and the motor lag has settled."""
    logs = [hwlog.load(p) for p in paths]
    dt = logs[0].dt
    n = sum(lg.n for lg in logs)
    sig = {k: np.concatenate([lg[k] for lg in logs]) for k in logs[0].signals}
    glitch = np.zeros(n)
    k = 0
    for lg in logs[:-1]:
        k += lg.n
        glitch[k:k + int(JOIN_S / dt)] = 1.0
    sig["glitch"] = glitch
    return hwlog.Log(np.arange(n) * dt, sig, dict(logs[0].units), {"source": name})


def timed(fn):
    """(result, wall s, CPU s of every thread) of fn()."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def figure_one() -> bool:
    truth = synthetic.synthetic_rig()
    fixed = {k: getattr(truth, k) for k in ("tau_m", "k_pitch", "c_p", "c_e", "c_lambda")}
    log = synthetic.make_log(truth, duration=61.0, seed=7)  # 60 s after the 1 s warm-up
    print(f"[1] one synthetic log, {log.n} samples at 500 Hz ({log.duration:.1f} s), "
          f"free {list(problem.DEFAULT_FREE)}")
    cfg = problem.FitConfig(start=fixed, hover=False)
    res, t_ident, _ = timed(lambda: fitting.fit([log], "heli_3_10", cfg))
    res_warm, t_warm, _ = timed(lambda: fitting.fit([log], "heli_3_10", cfg))

    # the same problem for scipy: same segments, parameter scaling, start and weights
    exps = [xp.from_log(log)]
    prob = problem._Problem(preset("heli_3_10"), exps, cfg)
    prob.w = 1.0 / res.solution.sigma  # the residual scales ident found
    nf = prob.nf
    z0 = prob.z_of(prob.theta0)
    x00 = prob.seg.x0_guess.copy()

    def fun(v):
        ev = prob.evaluate(v[:nf], v[nf:].reshape(x00.shape), False)
        return np.concatenate([ev.r.ravel(), ev.rp])

    lo = np.concatenate([prob.zlo, np.full(x00.size, -np.inf)])
    hi = np.concatenate([prob.zhi, np.full(x00.size, np.inf)])
    sp, t_scipy, _ = timed(lambda: least_squares(
        fun, np.concatenate([z0, x00.ravel()]), jac="2-point", bounds=(lo, hi),
        x_scale="jac", method="trf", max_nfev=30))
    th_sp = prob.theta_of(sp.x[:nf])

    def err(values):
        return max(abs(values[k] / getattr(truth, k) - 1) for k in problem.DEFAULT_FREE
                   if k in values)

    e_ident = err({k: getattr(res.params, k) for k in problem.DEFAULT_FREE})
    e_scipy = err({k: th_sp[model.THETA_INDEX[k]] for k in problem.DEFAULT_FREE})
    print(f"    ident.fit (incl. build + native compile): {t_ident:7.2f} s  "
          f"(warm cache {t_warm:.2f} s; {res_warm.solution.iterations} iterations, "
          f"max rel. error {100 * e_ident:.2f} %)")
    print(f"    scipy least_squares, FD Jacobian:         {t_scipy:7.2f} s  "
          f"({sp.nfev} evaluations, status {sp.status}, max rel. error {100 * e_scipy:.2f} %)")
    # the target counts building the problem; generating and compiling the native
    # simulators happens once per machine (cached), so the warm run is the figure
    print(f"    ratio scipy / ident: {t_scipy / t_warm:.1f}x warm, {t_scipy / t_ident:.1f}x cold "
          f"(target >= {TARGET_RATIO:.0f}x); "
          f"ident {t_warm:.2f} s warm, {t_ident:.2f} s cold (target <= {TARGET_S:.0f} s)")
    for k in problem.DEFAULT_FREE:
        print(f"      {k:9s} truth {getattr(truth, k):9.5g}  ident {getattr(res.params, k):9.5g}"
              f"  scipy {th_sp[model.THETA_INDEX[k]]:9.5g}")
    return t_warm <= TARGET_S and t_scipy / t_warm >= TARGET_RATIO and e_ident <= e_scipy + 1e-3


def _per_evaluation(prob: problem._Problem) -> tuple[float, float]:
    """CPU s of one Gauss-Newton evaluation, (dense reference, streaming), best of 2."""
    z, x0e = prob.z_of(prob.theta0), prob.seg.x0_guess
    dense = min(timed(lambda: problem._normal_dense(*prob.residuals(z, x0e, True)))[2]
                for _ in range(2))
    stream = min(timed(lambda: problem._normal(prob.evaluate(z, x0e, True)))[2]
                 for _ in range(2))
    return dense, stream


def figure_sixteen() -> bool:
    paths = [cached_log(30.0, 100 + i) for i in range(16)]
    logs = [hwlog.load(p) for p in paths]
    print(f"[2] 16 synthetic logs of 30 s ({sum(lg.n for lg in logs)} samples), "
          f"structure {STRUCTURE_16}, {os.environ.get('HELILAB_THREADS', 'all')} core(s)")
    # the CLI's fit: the MAP estimate with the documented prior (without it one log leaves
    # the arm's product of inertia J_xz free to run to an unphysical travel inertia)
    cfg = problem.FitConfig(prior=prior.default_prior(preset("heli_3_10")))
    fitting.fit(logs[:1], "heli_3_10", cfg, structure=STRUCTURE_16)  # compile outside
    runs = [timed(lambda: fitting.fit(logs, "heli_3_10", cfg, structure=STRUCTURE_16))
            for _ in range(REPEATS)]
    res = runs[0][0]
    wall = min(r[1] for r in runs)
    cpu = min(r[2] for r in runs)
    prob = problem._Problem(preset("heli_3_10").with_(k_cf=1.0),
                            fitting.experiments(logs),
                            problem.FitConfig(free=fitting.STRUCTURES[STRUCTURE_16]))
    dense, stream = _per_evaluation(prob)
    sol = res.solution
    print(f"    ident.fit: {wall:6.1f} s wall, {cpu:6.1f} s CPU (best of {REPEATS}; target "
          f"<= {TARGET_16_S:.0f} s wall): {TARGET_16_S / wall:.2f}x inside the target; "
          f"{sol.iterations} iterations in the last solve, structure {res.structure}, "
          f"converged {sol.converged}")
    print(f"    one Gauss-Newton evaluation ({prob.seg.n} segments, {prob.nf} parameters): "
          f"dense reference {dense:.2f} s CPU, streaming {stream:.2f} s CPU: "
          f"{dense / stream:.1f}x")
    return wall <= TARGET_16_S


def _child_fit(n_logs: int) -> None:
    """The fit of figure 3 in its own process: prints wall, CPU, peak RSS as JSON."""
    paths = [cached_log(30.0, 100 + i % 16) for i in range(n_logs)]
    log = joined_log(paths, f"{n_logs} x 30 s")
    res, wall, cpu = timed(lambda: fitting.fit([log], "heli_3_10", structure=STRUCTURE_HOUR))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: kB
    fitted = int(np.sum(fitting.experiments([log])[0].usable))
    print(json.dumps({"wall": wall, "cpu": cpu, "rss": rss, "samples": log.n,
                      "fitted": fitted, "segments": res.solution.segments.n,
                      "converged": res.solution.converged}))


def _run_child(n_logs: int) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", str(n_logs)], check=True,
                         capture_output=True, text=True, env=os.environ.copy())
    return json.loads(out.stdout.strip().splitlines()[-1])


def figure_hour() -> bool:
    print(f"[3] one 1-hour log (the 16 synthetic 30 s logs joined end to end, 7.5 times), "
          f"structure {STRUCTURE_HOUR}, fitted in a child process (peak RSS of the process)")
    small = _run_child(2)
    big = _run_child(120)
    scale = big["fitted"] / small["fitted"]
    print(f"    1 minute: {small['wall']:6.1f} s wall, {small['cpu']:6.1f} s CPU, "
          f"{small['rss'] / 1e9:.2f} GB peak RSS")
    print(f"    1 hour:   {big['wall']:6.1f} s wall, {big['cpu']:6.1f} s CPU, "
          f"{big['rss'] / 1e9:.2f} GB peak RSS, {big['segments']} segments, "
          f"converged {big['converged']} (target <= {TARGET_HOUR_S:.0f} s, "
          f"<= {TARGET_HOUR_GB:.0f} GB)")
    print(f"    1 hour / ({scale:.0f} x 1 minute): CPU {big['cpu'] / (scale * small['cpu']):.2f}x, "
          f"wall {big['wall'] / (scale * small['wall']):.2f}x (1 = linear); peak RSS "
          f"{big['rss'] / small['rss']:.1f}x for {scale:.0f}x the data")
    return big["wall"] <= TARGET_HOUR_S and big["rss"] <= TARGET_HOUR_GB * 1e9


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="1,2,3", help="figures to run, e.g. 2,3")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        _child_fit(a.child)
        return 0
    figures = {"1": figure_one, "2": figure_sixteen, "3": figure_hour}
    ok = True
    for key in a.only.split(","):
        ok &= figures[key.strip()]()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
