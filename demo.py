"""helilab's built-in demo: the report's controllers on the nonlinear simulator.

    ./dev.sh demo [OUT]

writes plots, logs and ``summary.md`` / ``summary.json`` into OUT
(default ``demo-out/``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from hw import params, sim
from hw import references as R
from hw.errors import HelilabError
from mpc import baseline, simcli


def stage_report_controllers(out: Path, plant: params.RigParams, design: params.RigParams,
                             log) -> dict:
    """PD, LQR and LQR+I (eq. 8-20) on the 17.2 deg pitch step, nonlinear plant."""
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    cfg = sim.RunConfig(duration=15.0, e0=-plant.e_offset, name="pitch-step",
                        references=R.References(p=R.step(math.radians(17.2), 1.0)))
    for name, ctrl in (("pd", baseline.PDPitch(design)), ("lqr", baseline.LQR(design)),
                       ("lqri", baseline.LQRI(design))):
        run = sim.run(plant, ctrl, cfg)
        simcli.plot(run, out / f"{name}_pitch_step.png",
                    f"{name} (design {design.name}) on {plant.name}: 17.2 deg pitch step")
        results[name] = simcli.summarize(run, plant)
        log(f"  {name:5s} IAE pitch {results[name]['iae']['x_p']:.4f} rad s, overshoot "
            f"{100 * results[name]['overshoot']:.1f} %, steady-state error "
            f"{math.degrees(results[name]['ss_error']):+.3f} deg")
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="demo.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="demo-out")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        print(msg, flush=True)

    t0 = time.perf_counter()
    summary: dict = {}
    try:
        report = params.preset("report_2019")
        log("[1/1] the report's controllers on the nonlinear plant (design: Table 1)")
        summary["report_controllers"] = stage_report_controllers(out / "controllers", report,
                                                                 report, log)
    except HelilabError as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return 1
    summary["wall_time_s"] = time.perf_counter() - t0
    params.atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    log(f"demo: done in {summary['wall_time_s']:.1f} s; results in {out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
