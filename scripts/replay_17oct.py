"""The 17 Oct 2020 KSteinsland LQR and LQR+I logs flown again on a fitted plant and on Table 1.

Usage::

    .venv/bin/python scripts/replay_17oct.py --params fit.toml [--data ../shared/data/real]
        [--lqri] [--json]

For every log with Q and R in its name (``task_3_lqr/data-task3``, and with
``--lqri`` the LQR+I logs too) the group's controller is designed with
:mod:`mpc.baseline` on the report's Table 1 with Kf at Vs0 = 7.5 V, checked
against the logged commands, and run against the logged references from the
logged rest on the fitted plant and on the report's Table 1
(:func:`mpc.replay.table1_for`). Prints the fit % per signal for both plants,
per log and averaged. Exit 1 when a designed law misses its logged commands
(its replay would not be of the logged controller).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from hw import logio
from hw import params as hwp
from hw.errors import HelilabError
from mpc import replay as rp
from mpc.replaycli import REPRODUCE_REL

FOLDERS = (("KSteinsland/2_multivariable_control/task_3_lqr/data-task3", "ksteinsland_lqr"),
           ("KSteinsland/2_multivariable_control/task_3_lqr_with_integral_action/"
            "data-task3-integral", "ksteinsland_lqri"))


def logs_17oct(root: Path, lqri: bool = False) -> list[tuple[Path, str]]:
    """(file, layout) of the 17 Oct logs with Q and R in their names, sorted by time."""
    out = []
    for folder, layout in FOLDERS[: 2 if lqri else 1]:
        out += [(f, layout) for f in sorted((root / folder).glob("*.mat"))
                if rp.weights_from_name(f.name) is not None]
    return out


def replay_both(path: Path, layout: str, fitted, *, seconds: float | None = None
                ) -> tuple[rp.ReplayResult, rp.ReplayResult]:
    """The replay of one log on ``fitted`` and on Table 1 (first ``seconds`` s, or all)."""
    log = logio.read_log(path, layout)
    if seconds is not None:
        log = log.slice(log.t[0], log.t[0] + seconds)
    return rp.replay_log(log, fitted), rp.replay_log(log, "report_2019")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--params", required=True, help="fitted parameter TOML (or preset)")
    ap.add_argument("--data", default=os.environ.get(
        "HELILAB_REAL_DATA", str(Path(__file__).resolve().parents[1].parent / "shared" / "data"
                                 / "real")))
    ap.add_argument("--lqri", action="store_true", help="also the LQR+I logs")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    try:
        fitted = hwp.resolve(a.params)
        files = logs_17oct(Path(a.data), a.lqri)
        if not files:
            print(f"replay_17oct: no 17 Oct logs under {a.data}", file=sys.stderr)
            return 2
        rows = [(f, *replay_both(f, lay, fitted)) for f, lay in files]
    except HelilabError as exc:
        print(f"replay_17oct: error: {exc}", file=sys.stderr)
        return 2
    sig = list(rows[0][1].fit)
    bad = [f.name for f, mine, _ in rows if mine.check.rel.max() > REPRODUCE_REL]
    if a.json:
        print(json.dumps({"params": a.params, "logs": [
            {"log": f.name, "fitted": m.as_dict(), "table1": t.as_dict()} for f, m, t in rows]},
            indent=2))
    else:
        print(f"closed-loop replay fit % per signal: fitted plant {fitted.name} | Table 1")
        print(f"{'log':44s} {'ctrl':5s} " + " ".join(f"{s:>16s}" for s in sig)
              + "  law rms Vs/Vd [V]")
        for f, mine, t1 in rows:
            cells = " ".join(f"{mine.fit[s]:7.1f} |{t1.fit[s]:7.0f}" for s in sig)
            print(f"{f.name[:44]:44s} {mine.controller:5s} {cells}  "
                  f"{mine.check.rms[0]:.1e}/{mine.check.rms[1]:.1e}")
        for kind in ("lqr", "lqri"):
            sel = [(m, t) for _, m, t in rows if m.controller == kind]
            if sel:
                cells = " ".join(f"{np.mean([m.fit[s] for m, _ in sel]):7.1f} |"
                                 f"{np.mean([t.fit[s] for _, t in sel]):7.0f}" for s in sig)
                print(f"{'mean of ' + str(len(sel)) + ' logs':44s} {kind:5s} {cells}")
        worst = max(max(m.check.rms) for _, m, _ in rows)
        print(f"designed gains against the logged commands: largest rms {worst:.2e} V")
    for name in bad:
        print(f"replay_17oct: {name}: the designed law misses the logged commands",
              file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
