"""``heli-sim``: run one controller on one scenario on the nonlinear plant.

Example::

    heli-sim --controller lqri --scenario pitch-step --params fit.toml \\
             --design report_2019 --duration 15 --out runs/lqri-step

writes ``runs/lqri-step/log.npz`` (or ``.csv`` with ``--format csv``), a PNG
plot and ``summary.json``, built whole in a temporary folder and renamed into
place. ``--params`` is the plant (as in ``heli-compare``), ``--design`` what
the controller is designed on: parameters, or the design the lab's tasks vary
(PD poles, LQR Q and R, the MPC horizon and weights) from options or a design
TOML (``--design design.toml``, see :mod:`mpc.designfile`); the designed gains
go to ``design.mat`` beside that TOML (else into ``--out``) for MATLAB.
Exit 0 ok, 1 the run failed, 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from hw import cli, sim
from hw import log as hlog
from hw import params as hparams
from hw import references as R
from hw.errors import ConfigError, SolverError
from hw.files import check_output_dir, output_dir, save_figure
from mpc import baseline, designfile, metrics
from mpc.controller import MpcController
from mpc.design import Mode, MpcConfig
from mpc.travel import TravelLQR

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


def make_controller(name: str, design: hparams.RigParams, dt: float,
                    des: designfile.Design | None = None):
    """A controller of :data:`CONTROLLERS` designed on ``design``, running every dt s,
    with the choices of ``des`` (default: the report's)."""
    des = des or designfile.Design()
    kw = designfile.controller_kwargs(des, name)
    if name == "pd":
        return baseline.PDPitch(design, dt=dt, **kw)
    if name == "lqr":
        return baseline.LQR(design, dt=dt, **kw)
    if name == "lqri":
        return baseline.LQRI(design, dt=dt, **kw)
    if name == "mpc":
        return MpcController(design, des.mpc_config(dt))
    if name == "travel-lqr":
        return TravelLQR(design, dt=dt)
    if name == "travel-mpc":
        return MpcController(design, des.mpc_config(dt, mode=Mode.TRAVEL))
    if name.endswith("-c"):
        from mpc.cexport.factory import c_controller

        return c_controller(name, design, des.mpc_config(dt), dt=dt)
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


def figure(log: hlog.Log, title: str):
    """The run's pitch, elevation rate, angles and commands; a Figure (no pyplot)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 9))
    ax = fig.subplots(4, 1, sharex=True)
    ax[0].plot(log.t, np.degrees(log["p"]), label="p")
    ax[0].plot(log.t, np.degrees(log["p_ref"]), "--", label="p_ref")
    ax[0].set_ylabel("pitch [deg]")
    ax[1].plot(log.t, log["e_dot"], label="e_dot")
    ax[1].plot(log.t, log["e_dot_ref"], "--", label="e_dot_ref")
    ax[1].set_ylabel("e_dot [rad/s]")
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
    return fig


def plot(log: hlog.Log, path: Path, title: str) -> None:
    """PNG of :func:`figure`, written atomically."""
    save_figure(figure(log, title), path, dpi=110)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="heli-sim", description=__doc__.split("\n\n")[0],
        epilog="example:\n  heli-sim --controller lqri --scenario pitch-step "
               "--params fit.toml --design report_2019 --out runs/step\n"
               "  heli-sim replay LOG --layout L --params fit.toml   (a logged LQR run "
               "flown again; see heli-sim replay --help)")
    ap.add_argument("--controller", choices=CONTROLLERS, default="lqri")
    ap.add_argument("--scenario", choices=sorted(SCENARIOS), default="pitch-step")
    ap.add_argument("--params", default="report_2019", help=cli.PARAMS_HELP)
    ap.add_argument("--design", default=None,
                    help="parameters the controller is designed on (preset or TOML), or a "
                         "design TOML ([pd], [lqr], [lqri], [mpc] tables, params = ...); "
                         "default: --params")
    ap.add_argument("--estimator", choices=ESTIMATORS, default="encoders")
    ap.add_argument("--duration", type=cli.positive(MAX_DURATION, "s"), default=15.0,
                    help="simulated time, s")
    ap.add_argument("--controller-dt", type=cli.positive(0.1, "s"), default=sim.PLANT_DT,
                    help="controller sample time, s (a multiple of the plant's "
                         f"{sim.PLANT_DT * 1e3:g} ms)")
    ap.add_argument("--seed", type=cli.count(0), default=0, help="noise seed")
    ap.add_argument("--format", choices=("npz", "csv"), default="npz")
    ap.add_argument("--out", required=True, help="output folder")
    cli.add_force(ap)
    designfile.add_arguments(ap)
    return ap


#: Longest run heli-sim accepts, s: an hour of 2 ms steps is 1.8e6 samples (~0.5 GB of
#: log); the rig's own runs last minutes.
MAX_DURATION = 3600.0
#: Marker kind of a run's output folder.
KIND = "heli-sim run"


def _run(args) -> int:
    plant = hparams.resolve(args.params)
    des = designfile.from_args(args, args.design)
    from_file = designfile.is_design_file(args.design)
    spec = des.params if from_file else args.design
    design = hparams.resolve(spec) if spec else plant
    if args.controller.startswith("travel") != (args.scenario == "travel-step"):
        raise ConfigError("travel-step goes with travel-lqr or travel-mpc, and only them")
    out = check_output_dir(args.out, KIND, force=args.force)
    gains = designfile.gains(des, design, args.controller_dt)  # checks the design
    ctrl = make_controller(args.controller, design, args.controller_dt, des)
    estimator = imu = None
    if args.estimator != "encoders":
        from estimation.factory import make_estimator

        estimator, imu = make_estimator(args.estimator, design, seed=args.seed)
    try:
        cfg = sim.RunConfig(duration=args.duration, references=SCENARIOS[args.scenario](),
                            e0=-plant.e_offset,  # start at hover: true elevation 0
                            seed=args.seed, name=args.scenario)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    log = sim.run(plant, ctrl, cfg, estimator=estimator, imu=imu)
    summary = {"controller": args.controller, "scenario": args.scenario,
               "estimator": args.estimator, "plant": plant.name, "design": design.name,
               **summarize(log, plant, travel=args.controller.startswith("travel"))}
    if hasattr(ctrl, "stats"):
        summary["mpc"] = ctrl.stats().summary()
    if not np.all(np.isfinite(log["p"])):
        raise SolverError("the simulation diverged (non-finite pitch); nothing written",
                          "diverged")
    # the gains go beside a design TOML (a file of their own), else into the run's folder
    mat_beside = designfile.mat_path_for(args.design) if from_file else None
    summary["design_mat"] = str(mat_beside or Path(args.out) / "design.mat")
    with output_dir(out, KIND, force=args.force) as tmp:
        designfile.write_mat(mat_beside or tmp / "design.mat", gains, des.source)
        hlog.save(log, tmp / f"log.{args.format}")
        plot(log, tmp / "plot.png",
             f"{args.controller} on {plant.name} (design {design.name}): {args.scenario}")
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n",
                                          encoding="utf-8")
    if args.json or args.json_out:
        cli.emit_json(args, summary)
    if not args.json:
        iae = ", ".join(f"{k} {v:.4f}" for k, v in summary["iae"].items())
        print(f"heli-sim: wrote {args.out}/log.{args.format}, plot.png, summary.json and the "
              f"gains to {summary['design_mat']} (IAE {iae})")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["replay"]:  # heli-sim replay LOG ...: see mpc.replaycli
        from mpc import replaycli

        return replaycli.main(argv[1:])
    return cli.main("heli-sim", build_parser(), _run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
