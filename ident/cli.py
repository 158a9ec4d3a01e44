"""``heli-ident``: identify rig parameters from logs, and validate them on others.

Examples::

    heli-ident fit run1.mat run2.mat --layout ksteinsland_part1 --rig heli_3_10 \\
        --out fit.toml --report fit_report
    heli-ident fit --dataset ksteinsland.toml --structure lag+pendulum+spring+quad \
        --out fit.toml --report fit_report     # several sessions, one layout per group
    heli-ident validate --params fit.toml run3.mat --layout ksteinsland_part1
    heli-ident demo --out demo_fit       # synthetic rig, no files needed

Exit codes: 0 success, 1 the fit failed or did not converge (unless
--accept-unconverged), 2 bad input (log, layout, option).
Progress goes to stderr; ``--json`` prints the machine-readable result on stdout.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from hw import logio
from hw import params as hwp
from hw.errors import ConfigError, LogFormatError, SolverError
from hw.log import load as load_native
from ident import dataset, fitting, prior, problem, report
from ident import experiment as xp

EXAMPLES = __doc__.split("Examples::")[1].split("Exit codes")[0]


def _err(msg: str) -> None:
    print(f"heli-ident: error: {msg}", file=sys.stderr)


def _split_parts(p: str) -> str | list[str]:
    """A file, or the files of one run joined as ``a+b`` (file names may hold ``+`` too)."""
    if Path(p).exists() or "+" not in p:
        return p
    pieces = p.split("+")

    def split(i: int) -> list[str] | None:
        # the first split of pieces[i:] into existing files, shortest names first
        for j in range(i + 1, len(pieces) + 1):
            name = "+".join(pieces[i:j])
            if Path(name).exists():
                rest = [] if j == len(pieces) else split(j)
                if rest is not None:
                    return [name] + rest
        return None

    parts = split(0)
    if parts is None:
        raise LogFormatError(f"{p}: no such file, and no split at '+' into existing files")
    return parts


def _read(paths: list[str], layout: str | None, allow_glitches: bool) -> list:
    logs = []
    for p in paths:
        if layout is None:
            if Path(p).suffix not in (".npz", ".csv"):
                raise LogFormatError(f"{p}: a rig log needs --layout (a shipped name such as "
                                     f"{logio.shipped_layouts()[0]} or a TOML file)")
            logs.append(load_native(p))
        else:
            # files of one run joined by time are given as a+b
            logs.append(logio.read_log(_split_parts(p), layout, allow_glitches=allow_glitches))
    return logs


def _starts(items: list[str]) -> dict[str, float]:
    out = {}
    for it in items:
        try:
            name, value = it.split("=")
            out[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--start {it!r}: expected NAME=VALUE") from None
    return out


def _prior_terms(items: list[str]) -> dict[str, tuple[float, float]]:
    out = {}
    for it in items:
        try:
            name, rng = it.split("=")
            mean, sd = (float(v) for v in rng.split(":"))
        except ValueError:
            raise ConfigError(f"--prior-term {it!r}: expected NAME=MEAN:SD") from None
        out[name.strip()] = (mean, sd)
    return out


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _parse_free(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    return tuple(s.strip() for s in text.split(",") if s.strip())


def _bounds(items: list[str]) -> dict[str, tuple[float, float]]:
    out = {}
    for it in items:
        try:
            name, rng = it.split("=")
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise ConfigError(f"--bound {it!r}: expected NAME=LOW:HIGH") from None
        out[name.strip()] = (lo, hi)
    return out


def _cmd_fit(a) -> int:
    def say(s: str) -> None:
        print(s, file=sys.stderr, flush=True)

    if a.dataset:
        ds = dataset.load(a.dataset)
        logs = ds.read(allow_glitches=a.allow_glitches)
        logs += _read(a.logs, a.layout, a.allow_glitches) if a.logs else []
        rig = hwp.resolve(a.rig or ds.rig or "heli_3_10")
        sessions = {str(lg.meta.get("session", "")) for lg in logs}
    elif not a.logs:
        raise ConfigError("fit needs log files or --dataset")
    else:
        logs = _read(a.logs, a.layout, a.allow_glitches)
        rig = hwp.resolve(a.rig or "heli_3_10")
        sessions = {""}
    offset_ref = None
    if a.offset_ref:
        imu_logs = _read(a.offset_ref, a.offset_layout or a.layout, False)
        refs = [xp.imu_offset(lg) for lg in imu_logs]
        refs = [r for r in refs if r is not None]
        if not refs:
            raise LogFormatError(f"{a.offset_ref}: no accelerometer rest samples (e_acc) for "
                                 f"an elevation-offset reference")
        val = sum(r[0] for r in refs) / len(refs)
        offset_ref = (val, max(a.offset_sigma, max(r[1] for r in refs)))
        say(f"elevation offset reference from the IMU: {val:+.4f} rad")
    map_prior = None
    if a.prior == "on":
        map_prior = prior.with_overrides(prior.default_prior(rig), _prior_terms(a.prior_term))
    elif a.prior_term:
        raise ConfigError("--prior-term needs --prior on")
    session_offsets = (len(sessions) > 1 if a.session_offsets is None
                       else a.session_offsets == "on")
    cfg = problem.FitConfig(segment_s=a.segment, max_iter=a.max_iter,
                            hover=not a.no_hover, offset_ref=offset_ref, progress=say,
                            bounds=_bounds(a.bound), travel_rate_max=a.max_travel_rate,
                            arm_rotation=a.arm_rotation == "on", prior=map_prior,
                            session_offsets=session_offsets,
                            segment_stride_s=a.segment_stride, start=_starts(a.start))
    free = _parse_free(a.free)
    if free is not None:
        cfg = replace(cfg, free=free)
    structure = None if free is not None else a.structure
    res = fitting.fit(logs, rig, cfg, structure=structure)
    report.write_params(res, a.out)
    if a.report:
        report.write_report(res, fitting.experiments(logs, a.max_travel_rate), a.report)
    summ = res.summary()
    if a.json:
        print(report.to_json(summ))
    else:
        print(f"structure {res.structure}: {len(res.sources)} log(s), "
              f"{res.solution.iterations} iterations, {res.solution.seconds:.1f} s")
        for p in res.stats.params:
            share = ""
            if p.share is not None and res.solution.prior is not None:
                by_prior = p.share.get("prior", 0.0) + p.share.get("consistency", 0.0)
                share = f"   prior share {100 * by_prior:.0f} %"
            print(f"  {p.name:9s} = {p.value:11.5g}  +- {p.std_err:9.3g}   95 % CI "
                  f"[{p.ci_low:.5g}, {p.ci_high:.5g}]{share}")
        h = res.hover
        print(f"  hover Vs: logs {h['measured_V']:.3f} V, model {h['model_V']:.3f} V")
        for b in h["bands"]:
            print(f"    e in [{b['e_low']:+.1f}, {b['e_high']:+.1f}) rad: logs "
                  f"{b['measured_V']:.3f} V, model {b['model_V']:.3f} V "
                  f"({100 * b['rel_error']:+.1f} %, {b['n_windows']} windows)")
        if len(res.solution.sessions) > 1:
            for name, off in res.solution.session_offsets.items():
                print(f"  session {name}: e_offset {off:+.4f} rad")
        for f in res.log_fits:
            print(f"  {Path(f.name).name}: free run {_fmt(f.free_run)}, 0.5 s change "
                  f"{_fmt(f.ahead_change)}")
        for w in res.stats.warnings:
            print(f"  warning: {w}")
        print(f"wrote {a.out}" + (f" and {a.report}/" if a.report else ""))
    if not res.solution.converged:
        msg = (f"the fit did not converge in {res.solution.iterations} iterations "
               f"({a.out} says converged = false)")
        if not a.accept_unconverged:
            _err(f"{msg}; raise --max-iter, or accept it with --accept-unconverged")
            return 1
        print(f"warning: {msg}; accepted (--accept-unconverged)", file=sys.stderr)
    return 0


def _fmt(v) -> str:
    return "/".join(f"{x:.0f}" for x in v) + " % (p/e/lambda)"


def _cmd_validate(a) -> int:
    params = hwp.resolve(a.params)
    logs = _read(a.logs, a.layout, a.allow_glitches)
    ref = hwp.resolve(a.reference)
    out = fitting.validate(params, logs, reference=ref, travel_rate_max=a.max_travel_rate)
    if a.json:
        print(report.to_json(out))
        return 0
    print(f"fit % on {len(logs)} held-out log(s): {a.params} vs {ref.name} (Table 1)")
    print(f"{'log':34s} {'0.5 s change p/e/l':>22s} {'table 1':>16s} {'free run p/e/l':>18s}")
    for mine, theirs in zip(out["logs"], out["reference_logs"], strict=True):
        print(f"{Path(mine['log']).name[:34]:34s} {_tri(mine['ahead_change']):>22s} "
              f"{_tri(theirs['ahead_change']):>16s} {_tri(mine['free_run']):>18s}")
    print(f"{'pooled':34s} {_tri(out['pooled']['ahead_change']):>22s} "
          f"{_tri(out['reference_pooled']['ahead_change']):>16s}")
    h = out["hover"]
    print(f"hover Vs: logs {h['measured_V']:.3f} V, model {h['model_V']:.3f} V "
          f"({100 * h['rel_error']:+.1f} %)")
    return 0


def _tri(d: dict) -> str:
    return "/".join(f"{d[k]:.0f}" for k in ("p", "e", "lambda"))


def _cmd_demo(a) -> int:
    res = fitting.demo_fit(a.out)
    if a.json:
        print(report.to_json(res.summary()))
    else:
        print(f"demo fit written to {a.out}/ (fit.toml, report/)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-ident", description=__doc__.split("\n")[0],
                                 epilog="examples:" + EXAMPLES,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fit", help="fit parameters to logs", epilog="example:" + EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    f.add_argument("logs", nargs="*", help="log files (.mat/.csv with --layout, or .npz); "
                   "a+b joins the files of one run")
    f.add_argument("--layout", help="layout: shipped name or TOML path")
    f.add_argument("--dataset", help="dataset TOML: files or globs of several sessions, "
                   "each group with its layout (see ident.dataset)")
    f.add_argument("--rig", help="preset or TOML anchoring the geometry (default: the "
                   "dataset's rig, else heli_3_10)")
    f.add_argument("--out", required=True, help="parameter TOML to write")
    f.add_argument("--report", help="folder for plots and stats.json")
    f.add_argument("--structure", default="lag+pendulum", choices=list(fitting.STRUCTURES))
    f.add_argument("--free", help="comma-separated free parameters (overrides --structure)")
    f.add_argument("--bound", action="append", default=[], help="NAME=LOW:HIGH (repeatable)")
    f.add_argument("--start", action="append", default=[], metavar="NAME=VALUE",
                   help="start value of a free parameter (a started Kf2 skips the "
                   "linear-thrust continuation)")
    f.add_argument("--segment", type=float, default=2.0, help="shooting segment length, s")
    f.add_argument("--max-iter", type=int, default=60)
    f.add_argument("--no-hover", action="store_true", help="drop the hover-voltage reference")
    f.add_argument("--offset-ref", nargs="+", help="IMU log(s) whose accelerometer pins e_offset")
    f.add_argument("--offset-layout", help="layout of the --offset-ref logs")
    f.add_argument("--offset-sigma", type=float, default=0.02, help="std of that reference, rad")
    f.add_argument("--allow-glitches", action="store_true",
                   help="fit around voltage glitches instead of rejecting the log")
    f.add_argument("--max-travel-rate", type=_positive, metavar="RAD_S",
                   help="do not fit samples where the arm turns faster (a spun-up rig)")
    f.add_argument("--arm-rotation", choices=("on", "off"), default="on",
                   help="the arm's centrifugal and Coriolis terms (k_cf = 1); off: the "
                   "report's eq. 2 without them")
    f.add_argument("--prior", choices=("on", "off"), default="on",
                   help="MAP fit with the documented prior (ident.prior: point-mass inertias, "
                   "rest elevation, arm consistency); off: the logs alone")
    f.add_argument("--prior-term", action="append", default=[], metavar="NAME=MEAN:SD",
                   help="replace one prior term (log-scale parameters: SD relative)")
    f.add_argument("--session-offsets", choices=("on", "off"),
                   help="each session its own e_offset (default: on with several sessions)")
    f.add_argument("--segment-stride", type=_positive, metavar="S",
                   help="spacing of the segment starts, s (above --segment: a quick fit on "
                   "part of the data)")
    f.add_argument("--accept-unconverged", action="store_true",
                   help="exit 0 even when the fit did not converge (it says so)")
    f.add_argument("--json", action="store_true", help="print the statistics as JSON")
    f.set_defaults(func=_cmd_fit)
    v = sub.add_parser("validate", help="fit %% of parameters on held-out logs")
    v.add_argument("logs", nargs="+")
    v.add_argument("--params", required=True, help="parameter TOML (from fit) or a preset "
                   f"({', '.join(hwp.PRESETS)})")
    v.add_argument("--layout")
    v.add_argument("--reference", default="report_2019", help="side-by-side parameters")
    v.add_argument("--allow-glitches", action="store_true")
    v.add_argument("--max-travel-rate", type=_positive, metavar="RAD_S",
                   help="score only where the arm turns slower")
    v.add_argument("--json", action="store_true")
    v.set_defaults(func=_cmd_validate)
    d = sub.add_parser("demo", help="fit the built-in synthetic demo logs")
    d.add_argument("--out", default="demo_fit")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=_cmd_demo)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    try:
        a = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0) if exc.code in (0, None) else 2
    try:
        return a.func(a)
    except (LogFormatError, ConfigError) as exc:
        _err(str(exc))
        return 2
    except SolverError as exc:
        _err(f"fit failed: {exc}")
        return 1


if __name__ == "__main__":
    sys.exit(main())
