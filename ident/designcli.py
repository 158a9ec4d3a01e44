"""``heli-ident design``: an excitation plan for the rig's LQR+I loop, written for Simulink.

Writes a folder with ``plan.mat`` (``plan``: rows [t; p_ref; e_dot_ref] for a
"From File" block, ``plan_ts``: the same as columns for "From Workspace",
and ``t``, ``p_ref``, ``e_dot_ref`` as column vectors; s, rad, rad/s),
``plan.csv`` (the same columns), ``plan.png`` (the predicted flight on the
current model) and ``plan.json`` (the criterion, the predicted parameter
spreads before and after, the envelope flown). The plan starts in flight
at level hover: start it once the head has lifted off.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np

from hw import params as hwp
from hw.errors import ConfigError
from hw.files import atomic_write_bytes, atomic_write_text
from ident import design as dz

#: Free set designed for when the parameter file names none (the README's spring structure).
DEFAULT_FREE = ("Kf", "J_p", "J_e", "J_lambda", "e_offset", "d_p", "d_e", "d_lambda", "tau_m",
                "k_pitch", "k_elev")


def _pair(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"expected LOW,HIGH, got {text!r}") from None
    if not lo < hi:
        raise ConfigError(f"expected LOW < HIGH, got {text!r}")
    return lo, hi


def add_parser(sub) -> None:
    d = sub.add_parser("design", help="excitation plan for the LQR+I loop (D/E-optimal)",
                       description=__doc__.split("\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="example:\n  heli-ident design --params fit.toml --out plan "
                              "--criterion E\n\n" + __doc__.split("\n\n", 1)[1])
    d.add_argument("--params", required=True, help="the current model: TOML from fit, or preset")
    d.add_argument("--out", required=True, help="folder to write (plan.mat, .csv, .png, .json)")
    d.add_argument("--free", help="parameters to pin (default: the fit's free set)")
    d.add_argument("--criterion", choices=dz.CRITERIA, default="D",
                   help="D: all directions (log det); E: the weakest one")
    d.add_argument("--duration", type=float, default=31.0, help="plan length, s")
    d.add_argument("--segment", type=float, default=2.5, help="segment length, s")
    d.add_argument("--sweeps", type=int, default=2, help="coordinate-search sweeps")
    d.add_argument("--loop-design", help="model the rig's LQR+I is designed on (default --params)")
    d.add_argument("--Q", help="diagonal of the LQR+I's Q (default the report's 100,1,40,1,100)")
    d.add_argument("--R", help="diagonal of R (default 1,1)")
    d.add_argument("--e-range", default="-0.4,0.4", help="true elevation limits, rad")
    d.add_argument("--p-max", type=float, default=0.6, help="|pitch| limit, rad")
    d.add_argument("--rate-max", type=float, default=1.5, help="|travel rate| limit, rad/s")
    d.add_argument("--sigma", type=float, default=1e-3, help="encoder noise std, rad")
    d.set_defaults(func=run)


def _free(a, path: str) -> tuple[str, ...]:
    if a.free:
        return tuple(s.strip() for s in a.free.split(",") if s.strip())
    p = Path(path)
    if p.suffix == ".toml" and p.exists():
        prov = tomllib.loads(p.read_text()).get("provenance", {})
        if prov.get("free"):
            return tuple(prov["free"])
    return DEFAULT_FREE


def _diag(text: str | None, default: np.ndarray, what: str) -> np.ndarray:
    if text is None:
        return default
    try:
        return np.diag([float(v) for v in text.split(",")])
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected comma-separated numbers") from None


def _loop(a, current):
    # the rig's loop is the report's LQR+I (a controller, so it comes from mpc)
    from mpc import baseline

    design = hwp.resolve(a.loop_design) if a.loop_design else current
    q = _diag(a.Q, baseline.Q_REPORT_I, "--Q")
    r = _diag(a.R, baseline.R_REPORT, "--R")
    return baseline.LQRI(design, q, r)


def write_plan(result: dz.Design, params, out: str | os.PathLike) -> Path:
    """The folder of the module doc, assembled aside and renamed into place."""
    import scipy.io

    out = Path(out)
    if out.exists() and not (out / "plan.json").exists():
        raise ConfigError(f"{out} exists and is not a plan folder; choose another --out")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    try:
        plan = result.best.plan
        t, r = plan.sample()
        cols = np.column_stack([t, r])
        buf = io.BytesIO()
        scipy.io.savemat(buf, {"plan": cols.T, "plan_ts": cols, "t": t[:, None],
                               "p_ref": r[:, :1], "e_dot_ref": r[:, 1:]})
        atomic_write_bytes(tmp / "plan.mat", buf.getvalue())
        text = io.StringIO()
        np.savetxt(text, cols, delimiter=",", header="t,p_ref,e_dot_ref", comments="",
                   fmt="%.6g")
        atomic_write_text(tmp / "plan.csv", text.getvalue())
        atomic_write_text(tmp / "plan.json", json.dumps(result.summary(), indent=2) + "\n")
        _plot(result, params, tmp / "plan.png")
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _plot(result: dz.Design, params, path: Path) -> None:
    from matplotlib.figure import Figure

    from hw.files import save_figure

    lg, st = result.best.log, result.start.log
    fig = Figure(figsize=(10, 9))
    ax = fig.subplots(4, 1, sharex=True)
    ax[0].plot(lg.t, lg["p_ref"], "k--", lw=0.8, label="p_ref")
    ax[0].plot(lg.t, lg["x_p"], lw=0.9, label="p (predicted)")
    ax[0].set_ylabel("pitch [rad]")
    ax[1].plot(lg.t, lg["e_dot_ref"], "k--", lw=0.8, label="e_dot_ref")
    ax[1].plot(lg.t, lg["x_e_dot"], lw=0.9, label="e_dot (predicted)")
    ax[1].set_ylabel("elev. rate [rad/s]")
    ax[2].plot(lg.t, lg["x_e"], lw=0.9, label="designed plan")
    ax[2].plot(st.t, st["x_e"], color="0.6", lw=0.8, label="start plan")
    ax[2].set_ylabel("true elevation [rad]")
    ax[3].plot(lg.t, lg["x_lambda_dot"], lw=0.9, label="designed plan")
    ax[3].plot(st.t, st["x_lambda_dot"], color="0.6", lw=0.8, label="start plan")
    ax[3].set_ylabel("travel rate [rad/s]")
    ax[3].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    ax[0].set_title(f"{result.kind}-optimal plan on {params.name} "
                    f"({result.start.value:.4g} -> {result.best.value:.4g})")
    fig.tight_layout()
    save_figure(fig, path, dpi=90)


def run(a) -> int:
    current = hwp.resolve(a.params)
    free = _free(a, a.params)
    e_lo, e_hi = _pair(a.e_range)
    limits = dz.Limits(p_max=a.p_max, e_min=e_lo, e_max=e_hi, rate_max=a.rate_max)
    start = dz.part1_like(a.duration, a.segment)
    result = dz.optimize(current, _loop(a, current), free, start=start, kind=a.criterion,
                         limits=limits, sweeps=a.sweeps, sigma=a.sigma,
                         progress=lambda s: print(s, file=sys.stderr, flush=True))
    out = write_plan(result, current, a.out)
    summary = result.summary()
    if a.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{a.criterion}-optimal plan of {result.best.plan.duration:g} s for {len(free)} "
          f"parameters: criterion {result.start.value:.4g} (part-1-like start) -> "
          f"{result.best.value:.4g}")
    print(f"{'parameter':10s} {'predicted sd (scaled), start':>30s} {'designed':>10s}")
    for k, v in summary["predicted_scaled_sd"].items():
        print(f"{k:10s} {v['start']:30.3g} {v['designed']:10.3g}")
    env = summary["envelope"]
    print(f"envelope: elevation {env['elevation_rad'][0]:+.2f} .. {env['elevation_rad'][1]:+.2f}"
          f" rad, pitch {env['pitch_rad'][0]:+.2f} .. {env['pitch_rad'][1]:+.2f} rad, travel "
          f"rate up to {env['travel_rate_max_rad_s']:.2f} rad/s")
    print(f"wrote {out}/ (plan.mat, plan.csv, plan.png, plan.json)")
    return 0
