"""``heli-sim``: run one controller on one scenario on the nonlinear plant.

Example::

    heli-sim --controller lqri --scenario pitch-step --params fit.toml \\
             --design report_2019 --duration 15 --out runs/lqri-step

writes ``runs/lqri-step/log.npz`` (or ``.csv`` with ``--format csv``), a PNG
plot and ``summary.json``. Exit 0 ok, 1 the run failed, 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from hw import log as hlog
from hw import params as hparams
from hw import references as R
from hw import sim
from hw.errors import ConfigError, HelilabError
from hw.files import atomic_write_text, save_figure
from mpc import baseline, metrics
from mpc.controller import MpcController
from mpc.design import MpcConfig
from mpc.travel import TravelLQR, travel_mpc

SCENARIOS = {
    # the report's pitch step of 17.2 deg (section 3.2), elevation held
    "pitch-step": lambda: R.References(p=R.step(math.radians(17.2), 1.0)),
    # elevation-rate steps up and down (fig. 8b, 9b)
    "e-dot-step": lambda: R.References(e_dot=R.step(0.15, 1.0) + R.step(-0.3, 6.0)
                                       + R.step(0.15, 11.0)),
    "pitch-square": lambda: R.References(p=R.square(math.radians(15), 6.0, 1.0)),
    "pitch-sine": lambda: R.References(p=R.sine(math.radians(20), 0.2, 1.0)),  # section 5.7
    "joystick": lambda: R.References(p=R.joystick(60, math.radians(25), seed=7),
                                     e_dot=R.joystick(60, 0.15, seed=8)),
    # travel steps (use a travel controller: travel-lqr or travel-mpc)
    "travel-step": lambda: R.References(lam=R.step(1.0, 1.0) + R.step(-1.0, 16.0)),
}

CONTROLLERS = ("pd", "lqr", "lqri", "mpc", "travel-lqr", "travel-mpc",
               "mpc-c", "lqri-c", "lqr-c")  # *-c: the exported C controller (mpc.cexport)
ESTIMATORS = ("encoders", "kalman", "imu-raw", "predict")


def make_controller(name: str, design: hparams.RigParams, dt: float):
    """A controller of :data:`CONTROLLERS` designed on ``design``, running every dt s."""
    if name == "pd":
        return baseline.PDPitch(design, dt=dt)
    if name == "lqr":
        return baseline.LQR(design, dt=dt)
    if name == "lqri":
        return baseline.LQRI(design, dt=dt)
    if name == "mpc":
        return MpcController(design, MpcConfig(dt=dt))
    if name == "travel-lqr":
        return TravelLQR(design, dt=dt)
    if name == "travel-mpc":
        return travel_mpc(design, dt=dt)
    if name.endswith("-c"):
        from mpc.cexport.factory import c_controller

        return c_controller(name, design, MpcConfig(dt=dt), dt=dt)
    raise ConfigError(f"unknown controller {name!r}; choose one of {CONTROLLERS}")


def summarize(log: hlog.Log, plant: hparams.RigParams, travel: bool = False) -> dict:
    """Scores of a run (:func:`mpc.metrics.score`): IAE, overshoot, settling, saturation..."""
    lead = ("x_lambda", "lambda_ref") if travel else ("x_p", "p_ref")
    m = metrics.score(log, plant, (lead, ("x_e_dot", "e_dot_ref")), MpcConfig.p_max, None)
    return {"duration_s": log.duration + log.dt, **metrics_dict(m)}


def metrics_dict(m: metrics.RunMetrics) -> dict:
    from dataclasses import asdict

    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in asdict(m).items()}


def plot(log: hlog.Log, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    ax[0].plot(log.t, np.degrees(log["p"]), label="p")
    ax[0].plot(log.t, np.degrees(log["p_ref"]), "--", label="p_ref")
    ax[0].set_ylabel("pitch [deg]")
    ax[1].plot(log.t, log["e_dot"], label="e_dot")
    ax[1].plot(log.t, log["e_dot_ref"], "--", label="e_dot_ref")
    ax[1].set_ylabel("elev. rate [rad/s]")
    ax[2].plot(log.t, np.degrees(log["e"]), label="e (encoder)")
    ax[2].plot(log.t, np.degrees(log["lambda"]), label="lambda")
    ax[2].set_ylabel("angle [deg]")
    ax[3].plot(log.t, log["Vf"], label="Vf")
    ax[3].plot(log.t, log["Vb"], label="Vb")
    ax[3].set_ylabel("command [V]")
    ax[3].set_xlabel("t [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="heli-sim", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="example:\n  heli-sim --controller lqri --scenario pitch-step "
               "--params fit.toml --design report_2019 --out runs/step")
    ap.add_argument("--controller", choices=CONTROLLERS, default="lqri")
    ap.add_argument("--scenario", choices=sorted(SCENARIOS), default="pitch-step")
    ap.add_argument("--params", default="report_2019",
                    help="plant parameters: a preset name or a TOML file (default report_2019)")
    ap.add_argument("--design", default=None,
                    help="parameters the controller is designed on (default: --params)")
    ap.add_argument("--estimator", choices=ESTIMATORS, default="encoders")
    ap.add_argument("--duration", type=float, default=15.0, help="seconds (default 15)")
    ap.add_argument("--controller-dt", type=float, default=sim.PLANT_DT)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--format", choices=("npz", "csv"), default="npz")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        plant = hparams.resolve(args.params)
        design = hparams.resolve(args.design) if args.design else plant
        ctrl = make_controller(args.controller, design, args.controller_dt)
        estimator = imu = None
        if args.estimator != "encoders":
            from estimation.factory import make_estimator

            estimator, imu = make_estimator(args.estimator, design, seed=args.seed)
        cfg = sim.RunConfig(duration=args.duration, references=SCENARIOS[args.scenario](),
                            e0=-plant.e_offset,  # start at hover: true elevation 0
                            seed=args.seed, name=args.scenario)
    except (HelilabError, ValueError) as exc:
        print(f"heli-sim: error: {exc}", file=sys.stderr)
        return 2
    if args.controller.startswith("travel") != (args.scenario == "travel-step"):
        print("heli-sim: error: travel-step goes with travel-lqr or travel-mpc, and only them",
              file=sys.stderr)
        return 2
    try:
        log = sim.run(plant, ctrl, cfg, estimator=estimator, imu=imu)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        summary = {"controller": args.controller, "scenario": args.scenario,
                   "estimator": args.estimator, "plant": plant.name, "design": design.name,
                   **summarize(log, plant, travel=args.controller.startswith("travel"))}
        if hasattr(ctrl, "stats"):
            summary["mpc"] = ctrl.stats().summary()
        if not np.all(np.isfinite(log["p"])):
            print("heli-sim: error: the simulation diverged (non-finite pitch)", file=sys.stderr)
            return 1
        hlog.save(log, out / f"log.{args.format}")
        plot(log, out / "plot.png",
             f"{args.controller} on {plant.name} (design {design.name}): {args.scenario}")
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    except ConfigError as exc:
        print(f"heli-sim: error: {exc}", file=sys.stderr)
        return 2
    except HelilabError as exc:
        print(f"heli-sim: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        iae = ", ".join(f"{k} {v:.4f}" for k, v in summary["iae"].items())
        print(f"heli-sim: wrote {out}/log.{args.format}, plot.png, summary.json (IAE {iae})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
