"""``heli-estimate``: IMU noise statistics and the Kalman filter on rig logs.

Examples::

    heli-estimate noise R_d_higher_lambdad.mat --layout ksteinsland_task1_imu \\
        --detrend 0.1 --plot psd.png --json-out noise.json
    heli-estimate filter run.mat --layout ksteinsland_task3_kalman \\
        --params heli_3_10 --plot filter.png --json-out filter.json

Exit status: 0 done, 1 the job failed (the filter diverged), 2 bad usage or
bad input (a missing signal, a malformed log, an invalid parameter).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from hw import cli
from hw.errors import ConfigError, SolverError
from hw.files import save_figure

#: R of the rig's IMU in flight (5, 5), order [p_dot, e_dot, lambda_dot, p, e]:
#: ``heli-estimate noise`` on KSteinsland task_1 R_d_higher_lambdad.mat with a
#: 0.1 s detrend (11425 samples at 390 Hz).
R_RIG = np.array([
    [0.00555, -0.00543, -0.00029, 0.00454, 0.00608],
    [-0.00543, 0.00853, 0.00012, -0.00554, -0.00595],
    [-0.00029, 0.00012, 0.00016, -0.00019, -0.00014],
    [0.00454, -0.00554, -0.00019, 0.00521, 0.00351],
    [0.00608, -0.00595, -0.00014, 0.00351, 0.02057],
])
#: Q per 2 ms step for the rig, from :func:`estimation.tuning.tune_q` on the
#: first KSteinsland task_3 log (RMSE of p, p_dot, e, e_dot against the encoders).
Q_RIG = np.diag([5.3e-7, 1.25e-5, 5.3e-7, 1.25e-5, 9.0e-8, 4.85e-5])


def _cmd_noise(a: argparse.Namespace) -> int:
    from estimation import noise
    from estimation.convert import Y_LOG_NAMES
    from hw.logio import read_log

    log = read_log(a.log, a.layout, required=("t",) + Y_LOG_NAMES)
    y = np.column_stack([log.signals[n] for n in Y_LOG_NAMES])
    rate_guess = noise.arrivals(y).sum() / max(log.t[-1] - log.t[0], 1e-9)
    window = int(round(a.detrend * rate_guess))
    if a.lags >= log.n // 2:
        raise ConfigError(f"--lags {a.lags}: the whiteness test needs fewer lags than half "
                          f"the log's {log.n} samples")
    if window > log.n // 2:
        raise ConfigError(f"--detrend {a.detrend} s is {window} samples, more than half the "
                          f"log's {log.n}; give a shorter window")
    rep = noise.noise_report(log.t, y, Y_LOG_NAMES, detrend_window=window, lags=a.lags)
    out = print if not a.json else (lambda *x, **k: None)
    out(f"{a.log}: {rep.n_samples} IMU samples at {rep.rate_hz:.1f} Hz"
          f"{f', detrended over {a.detrend} s' if window > 1 else ''}")
    out("R (order " + ", ".join(Y_LOG_NAMES) + "):")
    for row in rep.R:
        out("  [" + ", ".join(f"{v: .3e}" for v in row) + "]")
    out(f"{'signal':16s} {'std':>10s} {'flatness':>9s} {'LjungBox Q':>11s} {'p':>8s} white")
    for i, nm in enumerate(Y_LOG_NAMES):
        w = rep.whiteness[i]
        out(f"{nm:16s} {np.sqrt(rep.R[i, i]):10.3e} {rep.flatness[i]:9.3f} {w.q:11.1f} "
              f"{w.p_value:8.2g} {'yes' if w.white else 'no'}")
    if a.plot:
        from estimation import plots

        save_figure(plots.psd(rep, f"Welch PSD, {Path(a.log).name}"), Path(a.plot), dpi=110)
    if a.json or a.json_out:
        res = {"log": str(a.log), "layout": a.layout, "signals": list(Y_LOG_NAMES),
               "n_samples": rep.n_samples, "rate_hz": rep.rate_hz, "detrend_s": a.detrend,
               "R": rep.R.tolist(), "mean": rep.mean.tolist(),
               "flatness": rep.flatness.tolist(),
               "ljung_box": [{"q": w.q, "p_value": w.p_value, "white": w.white,
                              "frac_acf_outside": w.frac_outside} for w in rep.whiteness]}
        cli.emit_json(a, res)
    return 0


def _q_from(arg: list[float] | None) -> np.ndarray:
    if arg is None:
        return Q_RIG
    q = np.asarray(arg, float)
    if q.shape != (6,) or not np.all(np.isfinite(q)) or np.any(q < 0):
        raise ConfigError(f"--q needs 6 finite numbers >= 0, got {arg}")
    return np.diag(q)


def _cmd_filter(a: argparse.Namespace) -> int:
    from estimation import kalman, noise, offline
    from estimation.convert import Y_LOG_NAMES
    from hw import params
    from hw.logio import read_log

    design = params.resolve(a.params)
    log = read_log(a.log, a.layout,
                   required=("t", "Vs", "Vd") + Y_LOG_NAMES + offline.STATE_NAMES)
    R = R_RIG
    if a.r_log:
        if not a.r_layout:
            raise ConfigError("--r-log needs --r-layout")
        rl = read_log(a.r_log, a.r_layout, required=("t",) + Y_LOG_NAMES)
        yr = np.column_stack([rl.signals[n] for n in Y_LOG_NAMES])
        R = noise.noise_report(rl.t, yr, Y_LOG_NAMES, detrend_window=39).R
    model = kalman.model_for(design, _q_from(a.q), R)
    score = offline.filter_log(log, model, design, calibration=a.calibration, skip_s=a.skip,
                               compensate=not a.no_compensate)
    if not np.all(np.isfinite(score.run.x)):
        raise SolverError(f"{a.log}: the filter diverged (non-finite estimate)", "diverged")
    out = print if not a.json else (lambda *x, **k: None)
    out(f"{a.log}: {score.n} samples scored (after {a.skip} s), design {design.name}, "
          f"calibration {a.calibration}")
    out(f"{'state':12s} {'RMSE kalman':>12s} {'RMSE raw IMU':>13s} {'ratio':>7s}")
    for i, nm in enumerate(offline.STATE_NAMES):
        k, r = score.rmse_kalman[i], score.rmse_raw[i]
        out(f"{nm:12s} {k:12.4g} {r:13.4g} {k / r if r > 0 else float('nan'):7.3f}")
    nis_mean = float(np.mean(score.run.nis / score.run.nis_dof)) if score.run.nis.size else 0.0
    out(f"mean NIS per measured row: {nis_mean:.3f} (1 for a consistent filter)")
    if a.plot:
        from estimation import plots

        save_figure(plots.filter_run(log.t, score.truth, score.raw, score.run.x,
                                     offline.STATE_NAMES, title=Path(a.log).name),
                    Path(a.plot), dpi=110)
    if a.json or a.json_out:
        res = {"log": str(a.log), "layout": a.layout, "design": design.name,
               "calibration": a.calibration, "skip_s": a.skip, "n_scored": score.n,
               "states": list(offline.STATE_NAMES),
               "rmse_kalman": score.rmse_kalman.tolist(), "rmse_raw": score.rmse_raw.tolist(),
               "measurement_bias": score.bias.tolist(), "mean_nis_per_row": nis_mean,
               "Q_diag": np.diag(model.Q).tolist(), "R": model.R.tolist()}
        cli.emit_json(a, res)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-estimate", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    n = sub.add_parser("noise", help="R, Welch PSD and whiteness of an IMU log")
    n.add_argument("log")
    n.add_argument("--layout", required=True, help="shipped layout name or TOML path")
    n.add_argument("--detrend", type=cli.number(0.0, 600.0, unit="s"), default=0.0,
                   help="subtract a centered moving average over this many seconds "
                        "(in flight); 0: none")
    n.add_argument("--lags", type=cli.count(1, 10000), default=20,
                   help="lags of the Ljung-Box whiteness test")
    n.add_argument("--plot", help="write the PSD plot here (PNG)")

    f = sub.add_parser("filter", help="run the Kalman filter on a rig log, RMSE vs encoders")
    f.add_argument("log")
    f.add_argument("--layout", required=True, help="shipped layout name or TOML path")
    f.add_argument("--params", required=True, help="rig preset or parameter TOML (fit.toml)")
    f.add_argument("--q", type=cli.number(0.0), nargs=6, help="diagonal of Q per 2 ms step")
    f.add_argument("--r-log", help="IMU log in flight to take R from (default: built-in R)")
    f.add_argument("--r-layout", help="layout of --r-log")
    f.add_argument("--calibration", choices=("rest", "flight", "none"), default="rest",
                   help="IMU offset from the samples at rest (default), the whole log, or none")
    f.add_argument("--skip", type=cli.number(0.0, 3600.0, unit="s"), default=1.0,
                   help="seconds left out of the RMSE at the start")
    f.add_argument("--no-compensate", action="store_true",
                   help="do not remove the head's own acceleration from the accelerometer")
    f.add_argument("--plot", help="write the estimate-vs-encoder plot here (PNG)")

    return ap


def main(argv: list[str] | None = None) -> int:
    return cli.main("heli-estimate", build_parser(),
                    lambda a: _cmd_noise(a) if a.cmd == "noise" else _cmd_filter(a), argv)


if __name__ == "__main__":
    sys.exit(main())
