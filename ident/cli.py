"""``heli-ident``: identify rig parameters from logs, and validate them on others.

Examples::

    heli-ident fit run1.mat run2.mat --layout ksteinsland_part1 --rig heli_3_10 \\
        --out fit.toml --report fit_report
    heli-ident fit --dataset ksteinsland.toml --structure envelope \
        --out fit.toml --report fit_report     # several sessions, one layout per group
    heli-ident validate --params fit.toml run3.mat --layout ksteinsland_part1
    heli-ident validate --params fit.toml --group part1=ksteinsland_part1 p1/*.mat \\
        --group oct17=ksteinsland_lqr lqr/*.mat        # per session and band
    heli-ident validate --loso --rig heli_3_10 --structure lag+pendulum \\
        --group ksteinsland_part1 p1/*.mat --group ksteinsland_lqr lqr/*.mat
    heli-ident design --params fit.toml --out plan   # excitation plan for the LQR+I loop
    heli-ident demo --out demo_fit       # synthetic rig, no files needed
    heli-ident inspect run1.mat --layout ksteinsland_part1 --plot run1.png

Exit codes: 0 success, 1 the fit failed or did not converge (unless
--accept-unconverged), 2 bad input (log, layout, option).
Progress goes to stderr; ``--json`` prints the machine-readable result on stdout.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from hw import cli, logio
from hw import params as hwp
from hw.errors import ConfigError, LogFormatError, SolverError
from hw.files import check_file_target, check_output_dir, output_set
from hw.log import load as load_native
from ident import (
    consistency,
    dataset,
    designcli,
    fitting,
    prior,
    problem,
    report,
    trust,
    validatecli,
    validation,
)
from ident import experiment as xp

EXAMPLES = __doc__.split("Examples::")[1].split("Exit codes")[0]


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
            logs.append(load_native(p, allow_glitches=allow_glitches))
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


def _pairs(items: list[str], flag: str, shape: str) -> dict[str, tuple[float, float]]:
    """``NAME=A:B`` items of a repeatable option as {name: (a, b)}; ConfigError names it."""
    out = {}
    for it in items:
        try:
            name, rng = it.split("=")
            a, b = (float(v) for v in rng.split(":"))
        except ValueError:
            raise ConfigError(f"{flag} {it!r}: expected {shape}") from None
        out[name.strip()] = (a, b)
    return out


def _parse_free(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    return tuple(s.strip() for s in text.split(",") if s.strip())


def _cmd_fit(a) -> int:
    say = cli.Progress.for_args("heli-ident", a, steps_per_stage=a.max_iter)
    # refuse a bad output path before the work, not after it
    check_file_target(a.out, "--out")
    if a.report:
        check_output_dir(a.report, report.REPORT_KIND, force=a.force, what="--report")
    if a.dataset:
        ds = dataset.load(a.dataset)
        logs = ds.read(allow_glitches=a.allow_glitches)
        logs += _read(a.logs, a.layout, a.allow_glitches) if a.logs else []
        rig = hwp.resolve(a.rig or ds.rig or _layout_rig(a.layout, logs))
        sessions = {str(lg.meta.get("session", "")) for lg in logs}
    elif not a.logs:
        raise ConfigError("fit needs log files or --dataset")
    else:
        logs = _read(a.logs, a.layout, a.allow_glitches)
        rig = hwp.resolve(a.rig or _layout_rig(a.layout, logs))
        sessions = {""}
    unexcited = trust.excitation_problems(logs)
    if unexcited:
        raise SolverError(f"nothing to identify: {unexcited[0]}"
                          + (f" (and {len(unexcited) - 1} more log(s))"
                             if len(unexcited) > 1 else ""), "unexcited")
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
        terms = _pairs(a.prior_term, "--prior-term", "NAME=MEAN:SD")
        map_prior = prior.with_overrides(prior.default_prior(rig), terms)
    elif a.prior_term:
        raise ConfigError("--prior-term needs --prior on")
    session_offsets = (len(sessions) > 1 if a.session_offsets is None
                       else a.session_offsets == "on")
    cfg = problem.FitConfig(segment_s=a.segment, max_iter=a.max_iter,
                            hover=not a.no_hover, offset_ref=offset_ref, progress=say,
                            bounds=_pairs(a.bound, "--bound", "NAME=LOW:HIGH"),
                            travel_rate_max=a.max_travel_rate,
                            arm_rotation=a.arm_rotation == "on", prior=map_prior,
                            session_offsets=session_offsets,
                            segment_stride_s=a.segment_stride, start=_starts(a.start))
    free = _parse_free(a.free)
    if free is not None:
        cfg = replace(cfg, free=free)
    structure = None if free is not None else a.structure
    res = fitting.fit(logs, rig, cfg, structure=structure)
    doubts = trust.result_problems(res)
    if getattr(a, "accept_unconverged", False):
        doubts = [d for d in doubts if "without converging" not in d]
    if doubts:
        raise SolverError("the fit cannot be trusted, nothing written: " + "; ".join(doubts),
                          "untrusted")
    with output_set(force=a.force) as outs:
        outs.file(a.out, "--out").write_text(report.params_toml(res), encoding="utf-8")
        if a.report:
            exps = fitting.experiments(logs, a.max_travel_rate)
            report.fill_report(res, exps, outs.folder(a.report, report.REPORT_KIND, "--report"),
                               extra={"validation": validation.score(
                                   res.params, {"fitted": exps}).as_dict()})
    # the whole job's wall time (solver.seconds covers only the last solve)
    summ = res.summary() | {"wall_seconds": say.elapsed}
    say.done("fit done")
    if a.json or a.json_out:
        cli.emit_json(a, summ, report.to_json(summ))
    if not a.json:
        print(f"structure {res.structure}: {len(res.sources)} log(s), "
              f"{res.solution.iterations} iterations (last stage), "
              f"{say.elapsed:.1f} s wall time")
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
        for c in res.inconsistent:
            print(f"  left out of the fit: {c.reason()}")
        print(f"wrote {a.out}" + (f" and {a.report}/" if a.report else ""))
    if not res.solution.converged:
        msg = (f"the fit did not converge in {res.solution.iterations} iterations "
               f"({a.out} says converged = false)")
        # unaccepted, trust.result_problems refused it above and nothing was written
        print(f"warning: {msg}; accepted (--accept-unconverged)", file=sys.stderr)
    return 0


def _layout_rig(layout: str | None, logs: list) -> str:
    """The rig the layout (or the logs' provenance) names; heli_3_10 otherwise."""
    if layout is not None:
        rig = logio.load_layout(layout).rig
        if rig:
            return rig
    for lg in logs:
        if lg.meta.get("rig") in hwp.PRESETS:
            return str(lg.meta["rig"])
    return "heli_3_10"


def _fmt(v) -> str:
    return "/".join(f"{x:.0f}" for x in v) + " % (p/e/lambda)"


def _cmd_validate(a) -> int:
    if a.group or a.loso:  # sessions, bands, cross-validation: ident.validatecli
        return validatecli.run(a, _read, report.to_json)
    if not a.logs:
        raise ConfigError("no logs to validate on: give LOG... or --group LAYOUT LOG...")
    params = hwp.resolve(a.params)
    logs = _read(a.logs, a.layout, a.allow_glitches)
    unexcited = trust.excitation_problems(logs)
    if unexcited:
        raise SolverError(f"nothing to validate on: {unexcited[0]}", "unexcited")
    ref = hwp.resolve(a.reference)
    exps = fitting.experiments(logs, a.max_travel_rate)
    # which logs contradict their motion is judged once, with the model scored, so that
    # the model and Table 1 are pooled over the same logs
    ok, left_out = consistency.split(exps, params)
    out = fitting.validate(params, exps, reference=ref, split=(ok, left_out))
    empty = [m["log"] for m in out["logs"] if m["n_windows"] == 0]
    if empty:
        raise LogFormatError(f"{empty[0]}: no 0.5 s windows of flight to score the "
                             f"prediction on (the log is too short or the rig never flew)")
    bad = [m["log"] for m in out["logs"]
           if not all(np.isfinite(m[k][c]) for k in ("free_run", "ahead_change")
                      for c in ("p", "e"))]
    if bad:
        raise SolverError(f"{bad[0]}: fit % of p or e is not finite (the model's prediction "
                          f"diverges on this log, or the log does not move)", "nan")
    if a.json or a.json_out:
        cli.emit_json(a, out, report.to_json(out))
        if a.json:
            return 0
    print(f"fit % on {len(logs)} held-out log(s): {a.params} vs {ref.name} (Table 1)")
    print(f"{'log':34s} {'0.5 s change p/e/l':>22s} {'table 1':>16s} {'free run p/e/l':>18s}")
    for mine, theirs in zip(out["logs"], out["reference_logs"], strict=True):
        print(f"{Path(mine['log']).name[:34]:34s} {_tri(mine['ahead_change']):>22s} "
              f"{_tri(theirs['ahead_change']):>16s} {_tri(mine['free_run']):>18s}")
    print(f"{'pooled':34s} {_tri(out['pooled']['ahead_change']):>22s} "
          f"{_tri(out['reference_pooled']['ahead_change']):>16s}")
    for why in out["not_scored"]:
        print(f"  not pooled: {why}")
    h = out["hover"]
    print(f"hover Vs: logs {h['measured_V']:.3f} V, model {h['model_V']:.3f} V "
          f"({100 * h['rel_error']:+.1f} %)")
    band_kw = {"e_edges": a.e_bands, "rate_edges": a.rate_bands, "consistent_only": False,
               "left_out": tuple(left_out)}
    validatecli.print_scores(validation.score(params, {"logs": ok}, **band_kw),
                             validation.score(ref, {"logs": ok}, **band_kw))
    return 0


def _tri(d: dict) -> str:
    return "/".join(f"{d[k]:.0f}" for k in ("p", "e", "lambda"))


def _cmd_demo(a) -> int:
    check_output_dir(a.out, fitting.DEMO_KIND, force=a.force)
    say = cli.Progress.for_args("heli-ident", a, steps_per_stage=problem.FitConfig.max_iter)
    say("making two 30 s synthetic rig logs")
    res = fitting.demo_fit(a.out, force=a.force, progress=say)
    say.done(f"demo fit written to {a.out}/ (fit.toml, report/)")
    if a.json or a.json_out:
        summ = res.summary()
        cli.emit_json(a, summ, report.to_json(summ))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-ident", description=__doc__.split("\n")[0],
                                 epilog="examples:" + EXAMPLES)
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fit", help="fit parameters to logs", epilog="example:" + EXAMPLES)
    f.add_argument("logs", nargs="*", help="log files (.mat/.csv with --layout, or .npz); "
                   "a+b joins the files of one run")
    f.add_argument("--layout", help="layout: shipped name or TOML path")
    f.add_argument("--dataset", help="dataset TOML: files or globs of several sessions, "
                   "each group with its layout (see ident.dataset)")
    f.add_argument("--rig", help="preset or TOML anchoring the geometry (default: the "
                   "dataset's rig, else the rig the layout names, else heli_3_10)")
    f.add_argument("--out", required=True, help="parameter TOML to write")
    f.add_argument("--report", help="folder for plots and stats.json")
    f.add_argument("--structure", default="lag+pendulum", choices=list(fitting.STRUCTURES),
                   help="model terms to fit")
    f.add_argument("--free", help="comma-separated free parameters (overrides --structure)")
    f.add_argument("--bound", action="append", default=[], help="NAME=LOW:HIGH (repeatable)")
    f.add_argument("--start", action="append", default=[], metavar="NAME=VALUE",
                   help="start value of a free parameter (a started Kf2 skips the "
                   "linear-thrust continuation)")
    f.add_argument("--segment", type=cli.positive(60.0, "s"), default=2.0,
                   help="shooting segment length, s")
    f.add_argument("--max-iter", type=cli.count(1, 10000), default=60,
                   help="Gauss-Newton iterations per stage; a fit that reaches it fails")
    f.add_argument("--no-hover", action="store_true", help="drop the hover-voltage reference")
    f.add_argument("--offset-ref", nargs="+", help="IMU log(s) whose accelerometer pins e_offset")
    f.add_argument("--offset-layout", help="layout of the --offset-ref logs")
    f.add_argument("--offset-sigma", type=cli.positive(1.0, "rad"), default=0.02,
                   help="std of that reference, rad")
    f.add_argument("--allow-glitches", action="store_true",
                   help="fit around voltage glitches instead of rejecting the log")
    f.add_argument("--max-travel-rate", type=cli.positive(unit="rad/s"), metavar="RAD_S",
                   help="do not fit samples where the arm turns faster (a spun-up rig)")
    cli.add_force(f)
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
    f.add_argument("--segment-stride", type=cli.positive(unit="s"), metavar="S",
                   help="spacing of the segment starts, s (above --segment: a quick fit on "
                   "part of the data)")
    f.add_argument("--accept-unconverged", action="store_true",
                   help="exit 0 even when the fit did not converge (it says so)")
    f.set_defaults(func=_cmd_fit)
    v = sub.add_parser("validate", help="fit %% of parameters on held-out logs")
    v.add_argument("logs", nargs="*")
    v.add_argument("--params", default="report_2019", help="parameter TOML (from fit) or a "
                   f"preset ({', '.join(hwp.PRESETS)})")
    v.add_argument("--layout")
    v.add_argument("--reference", default="report_2019", help="side-by-side parameters")
    v.add_argument("--allow-glitches", action="store_true")
    v.add_argument("--max-travel-rate", type=cli.positive(unit="rad/s"), metavar="RAD_S",
                   help="score only where the arm turns slower")
    v.add_argument("--max-iter", type=cli.count(1, 10000), default=60,
                   help="with --loso: Gauss-Newton iterations per fit")
    validatecli.add_arguments(v, fitting.STRUCTURES)
    v.set_defaults(func=_cmd_validate)
    designcli.add_parser(sub)
    d = sub.add_parser("demo", help="fit the built-in synthetic demo logs")
    d.add_argument("--out", default="demo_fit", help="output folder")
    cli.add_force(d)
    d.set_defaults(func=_cmd_demo)
    from ident import inspect

    inspect.add_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    return cli.main("heli-ident", build_parser(), lambda a: a.func(a), argv)


if __name__ == "__main__":
    sys.exit(main())
