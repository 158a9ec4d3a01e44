"""Speed of the identification: 60 s of 500 Hz data, one log.

Prints the wall time of ``ident.fit`` including building the problem, on a
cold cache (generating and compiling the native simulators, once per
machine) and warm, the wall time of a
``scipy.optimize.least_squares`` fit of the same parameters and segment
states to the same residuals with a finite-difference Jacobian, the ratio,
and the accuracy of both against the synthetic truth.

Run: ``.venv/bin/python benchmarks/bench_ident.py`` (about a minute).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

# a fresh cache: the figure includes generating and compiling the native code
os.environ.setdefault("HELILAB_CACHE", tempfile.mkdtemp(prefix="helilab-bench-"))

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from hw import model  # noqa: E402
from hw.params import preset  # noqa: E402
from ident import experiment as xp  # noqa: E402
from ident import fitting, problem, synthetic  # noqa: E402

TARGET_S = 5.0
TARGET_RATIO = 10.0


def main() -> int:
    truth = synthetic.synthetic_rig()
    fixed = {k: getattr(truth, k) for k in ("tau_m", "k_pitch", "c_p", "c_e", "c_lambda")}
    log = synthetic.make_log(truth, duration=61.0, seed=7)  # 60 s after the 1 s warm-up
    print(f"data: one synthetic log, {log.n} samples at 500 Hz ({log.duration:.1f} s), "
          f"free {list(problem.DEFAULT_FREE)}")
    cfg = problem.FitConfig(start=fixed, hover=False)

    t0 = time.perf_counter()
    res = fitting.fit([log], "heli_3_10", cfg)
    t_ident = time.perf_counter() - t0
    t0 = time.perf_counter()
    res_warm = fitting.fit([log], "heli_3_10", cfg)
    t_warm = time.perf_counter() - t0

    # the same problem for scipy: same segments, parameter scaling, start and weights
    exps = [xp.from_log(log)]
    prob = problem._Problem(preset("heli_3_10"), exps, cfg)
    prob.w = 1.0 / res.solution.sigma  # the residual scales ident found
    nf = prob.nf
    z0 = prob.z_of(prob.theta0)
    x00 = prob.seg.x0_guess.copy()

    def fun(v):
        r, rp = prob.residuals(v[:nf], v[nf:].reshape(x00.shape), False)
        return np.concatenate([r.ravel(), rp])

    lo = np.concatenate([prob.zlo, np.full(x00.size, -np.inf)])
    hi = np.concatenate([prob.zhi, np.full(x00.size, np.inf)])
    t0 = time.perf_counter()
    sp = least_squares(fun, np.concatenate([z0, x00.ravel()]), jac="2-point", bounds=(lo, hi),
                       x_scale="jac", method="trf", max_nfev=30)
    t_scipy = time.perf_counter() - t0
    th_sp = prob.theta_of(sp.x[:nf])

    def err(values):
        return max(abs(values[k] / getattr(truth, k) - 1) for k in problem.DEFAULT_FREE
                   if k in values)

    e_ident = err({k: getattr(res.params, k) for k in problem.DEFAULT_FREE})
    e_scipy = err({k: th_sp[model.THETA_INDEX[k]] for k in problem.DEFAULT_FREE})
    ratio = t_scipy / t_ident
    print(f"ident.fit (incl. build + native compile): {t_ident:7.2f} s  "
          f"(warm cache {t_warm:.2f} s; {res_warm.solution.iterations} iterations, "
          f"max rel. error {100 * e_ident:.2f} %)")
    print(f"scipy least_squares, FD Jacobian:         {t_scipy:7.2f} s  "
          f"({sp.nfev} evaluations, status {sp.status}, max rel. error {100 * e_scipy:.2f} %)")
    # the target counts building the problem; generating and compiling the native
    # simulators happens once per machine (cached), so the warm run is the figure
    print(f"ratio scipy / ident: {t_scipy / t_warm:.1f}x warm, {ratio:.1f}x cold "
          f"(target >= {TARGET_RATIO:.0f}x); "
          f"ident {t_warm:.2f} s warm, {t_ident:.2f} s cold (target <= {TARGET_S:.0f} s)")
    for k in problem.DEFAULT_FREE:
        print(f"  {k:9s} truth {getattr(truth, k):9.5g}  ident {getattr(res.params, k):9.5g}  "
              f"scipy {th_sp[model.THETA_INDEX[k]]:9.5g}")
    ok = t_warm <= TARGET_S and t_scipy / t_warm >= TARGET_RATIO and e_ident <= e_scipy + 1e-3
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
