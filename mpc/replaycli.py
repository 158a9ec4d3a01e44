"""``heli-sim replay``: fly a logged LQR / LQR+I run again on a plant model.

Example::

    heli-sim replay 17-Oct-2020-15-10-18-Q-100,1,10-R-1,1.mat --layout ksteinsland_lqr \\
        --params fit.toml --out runs/replay

Q and R come from the file name (``...-Q-100,1,10-R-1,1.mat``) unless given;
the controller is LQR+I when the log holds the integral states gamma and
zeta; Vs0 is the layout's (the group's hover voltage) unless given. The
controller is designed on the report's Table 1 with Kf from eq. (7b) at
that Vs0 (``--design`` for another linear-thrust model). ``--params
report_2019`` is Table 1 with its -31 deg at the table.

Exit 0 ok; 1 the designed law does not reproduce the logged commands
(then the replay is not of that controller) or the run diverged; 2 bad
input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from hw import logio
from hw.errors import HelilabError
from hw.files import atomic_write_text
from mpc import replay as rp

#: The designed law reproduces the logged commands when its rms error is below
#: 5 % of the commands' spread (an exact design leaves only the logs' float rounding).
REPRODUCE_REL = 0.05


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-sim replay", description=__doc__.split("\n")[0],
                                 epilog="example:" + __doc__.split("Example::")[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="+", help="rig logs of an LQR or LQR+I run")
    ap.add_argument("--layout", required=True, help="layout: shipped name or TOML path")
    ap.add_argument("--params", required=True, help="plant: parameter TOML or preset name")
    ap.add_argument("--controller", choices=rp.CONTROLLERS,
                    help="default: lqri when the log has gamma and zeta, else lqr")
    ap.add_argument("--Q", help="diagonal of Q, e.g. 100,1,10 (default: from the file name)")
    ap.add_argument("--R", help="diagonal of R, e.g. 1,1 (default: from the file name)")
    ap.add_argument("--vs0", type=float, help="the group's hover Vs0, V (default: the layout's)")
    ap.add_argument("--design", default="report_2019",
                    help="linear-thrust design model, Kf rescaled to Vs0 (default report_2019)")
    ap.add_argument("--out", help="folder for summary.json and one plot per log")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    return ap


def _one(path: str, a) -> tuple[rp.ReplayResult, object]:
    log = logio.read_log(path, a.layout)
    Q = rp.parse_weights(a.Q, "--Q") if a.Q else None
    R = rp.parse_weights(a.R, "--R") if a.R else None
    return rp.replay_log(log, a.params, kind=a.controller, Q=Q, R=R, vs0=a.vs0,
                         design=a.design), log


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    try:
        a = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0) if exc.code in (0, None) else 2
    results, failed = [], []
    try:
        out = Path(a.out) if a.out else None
        for path in a.logs:
            res, log = _one(path, a)
            results.append(res)
            if res.check.rel.max() > REPRODUCE_REL:
                failed.append(f"{Path(path).name}: the designed law misses the logged commands "
                              f"(rms {res.check.rms[0]:.3g} V Vs, {res.check.rms[1]:.3g} V Vd)")
            if not all(math.isfinite(v) for v in res.fit.values()):
                failed.append(f"{Path(path).name}: the replay diverged")
            if out is not None:
                out.mkdir(parents=True, exist_ok=True)
                rp.plot(log, res, out / f"{Path(path).stem}.png")
    except HelilabError as exc:
        print(f"heli-sim replay: error: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) else 1
    summary = {"plant": a.params, "logs": [r.as_dict() for r in results]}
    if results:
        summary["mean_fit_percent"] = {s: float(np.mean([r.fit[s] for r in results]))
                                       for s in results[0].fit}
    if out is not None:
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    if a.json:
        print(json.dumps(summary, indent=2))
    else:
        names = list(results[0].fit) if results else []
        print(f"replay on {a.params}: fit % per signal (command check: rms of the designed "
              f"law against the logged Vs, Vd)")
        print(f"{'log':44s} {'ctrl':5s} " + " ".join(f"{s:>10s}" for s in names)
              + "   check Vs/Vd [V]")
        for r in results:
            print(f"{Path(r.name).name[:44]:44s} {r.controller:5s} "
                  + " ".join(f"{r.fit[s]:10.1f}" for s in names)
                  + f"   {r.check.rms[0]:.1e}/{r.check.rms[1]:.1e}")
    for f in failed:
        print(f"heli-sim replay: {f}", file=sys.stderr)
    return 1 if failed else 0
