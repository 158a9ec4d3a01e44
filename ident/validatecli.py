"""The session, band and cross-validation part of ``heli-ident validate``.

Sessions on the command line: the positional logs (with ``--layout``) form
one session; each ``--group [NAME=]LAYOUT LOG...`` adds one more (named
NAME, or after its layout; the layout ``native`` reads the project's own
``.npz`` / ``.csv`` logs). ``--loso`` fits on every session but one and
scores the one left out, for each in turn (it needs ``--rig`` and
``--structure``, as ``fit`` does).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from hw import params as hwp
from hw.errors import ConfigError
from ident import experiment as xp
from ident import validation


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got "
                                         f"{text!r}") from None


def add_arguments(v: argparse.ArgumentParser, structures) -> None:
    """The session, band and cross-validation options of ``validate``."""
    v.add_argument("--group", nargs="+", action="append", default=[],
                   metavar="[NAME=]LAYOUT LOG",
                   help="one more session: its layout, then its logs (repeatable)")
    v.add_argument("--e-bands", type=_floats, default=validation.E_EDGES, metavar="EDGES",
                   help="elevation band edges, encoder rad (default %(default)s)")
    v.add_argument("--rate-bands", type=_floats, default=validation.RATE_EDGES,
                   metavar="EDGES", help="travel-rate band edges, rad/s (default %(default)s)")
    v.add_argument("--loso", action="store_true",
                   help="leave-one-session-out: fit on the other sessions, score on each")
    v.add_argument("--rig", default="heli_3_10", help="with --loso: the fit's anchor preset")
    v.add_argument("--structure", default="lag+pendulum", choices=list(structures),
                   help="with --loso: the model structure fitted")


def sessions(a, read) -> dict[str, list[xp.Experiment]]:
    """Session name -> experiments from the positional logs and the ``--group`` options."""
    out: dict[str, list[xp.Experiment]] = {}

    def add(name: str, paths: list[str], layout: str | None) -> None:
        base, k = name, 2
        while name in out:
            name, k = f"{base}#{k}", k + 1
        logs = read(paths, layout, a.allow_glitches)
        out[name] = [xp.from_log(lg, travel_rate_max=a.max_travel_rate) for lg in logs]

    if a.logs:
        add(a.layout or "logs", a.logs, a.layout)
    for g in a.group:
        if len(g) < 2:
            raise ConfigError(f"--group {' '.join(g)}: expected a layout and at least one log")
        name, _, layout = g[0].rpartition("=")
        # "native": the project's own .npz / .csv logs, which need no layout
        add(name or Path(layout).stem, g[1:], None if layout == "native" else layout)
    if not out:
        raise ConfigError("no logs to validate on: give LOG... or --group LAYOUT LOG...")
    return out


def _tri(v: np.ndarray) -> str:
    return "/".join("  -" if not np.isfinite(x) else f"{x:3.0f}" for x in v)


def print_scores(val: validation.Validation, ref: validation.Validation | None = None,
                 file=None) -> None:
    """Per-session and per-band 0.5 s change fit % (p/e/lambda), beside a reference."""
    file = file or sys.stdout
    side = ref is not None
    head = f"{'':40s} {'0.5 s change p/e/l':>20s}" + (f" {'reference':>14s}" if side else "")
    print(head + f" {'windows':>8s}", file=file)
    rows = [(f"session {s.name}", s.pooled.ahead_change, s.pooled.n_windows, i)
            for i, s in enumerate(val.sessions)]
    for label, fit, n, i in rows:
        r = f" {_tri(ref.sessions[i].pooled.ahead_change):>14s}" if side else ""
        print(f"{label[:40]:40s} {_tri(fit):>20s}{r} {n:8d}", file=file)
    for i, b in enumerate(val.bands):
        r = f" {_tri(ref.bands[i].ahead_change):>14s}" if side else ""
        print(f"{b.label[:40]:40s} {_tri(b.ahead_change):>20s}{r} {b.n_windows:8d}",
              file=file)
    for c in val.inconsistent:
        print(f"not scored: {c.reason()}", file=file)


def run(a, read, as_json) -> int:
    """``validate`` with sessions, bands and (``--loso``) cross-validation."""
    groups = sessions(a, read)
    band_kw = {"e_edges": a.e_bands, "rate_edges": a.rate_bands}
    if a.loso:
        from ident import problem

        cfg = problem.FitConfig(max_iter=a.max_iter,
                                progress=lambda s: print(s, file=sys.stderr, flush=True),
                                travel_rate_max=a.max_travel_rate)
        cv = validation.loso(groups, a.rig, cfg, structure=a.structure, **band_kw)
        if a.json:
            print(as_json(cv.as_dict()))
        else:
            for f in cv.folds:
                if f.error:
                    print(f"held out {f.held_out}: the fit on {', '.join(f.train)} failed: "
                          f"{f.error}")
                    continue
                print(f"held out {f.held_out} (fitted on {', '.join(f.train)}"
                      f"{'' if f.converged else ', NOT converged'}):")
                print_scores(f.validation)
            print(f"leave-one-session-out, all held-out windows: 0.5 s change "
                  f"{_tri(cv.pooled_change)} % (p/e/lambda)")
        if not cv.trusted:
            bad = [f.held_out for f in cv.folds if f.error or not f.converged]
            print(f"heli-ident: the fits holding out {bad} failed or did not converge: "
                  f"the cross-validation is not to be trusted", file=sys.stderr)
            return 1
        return 0
    params = hwp.resolve(a.params)
    ref = hwp.resolve(a.reference)
    val = validation.score(params, groups, **band_kw)
    rval = validation.score(ref, groups, **band_kw)
    if a.json:
        print(as_json({"params": val.as_dict(), "reference": rval.as_dict()}))
        return 0
    print(f"fit % on {sum(len(v) for v in groups.values())} held-out log(s) in "
          f"{len(groups)} session(s): {a.params} vs {ref.name}")
    print_scores(val, rval)
    print(f"{'all sessions':40s} {_tri(val.overall.ahead_change):>20s} "
          f"{_tri(rval.overall.ahead_change):>14s} {val.overall.n_windows:8d}")
    return 0
