"""helilab's built-in demo: identify, compare, export, on a synthetic rig.

    ./dev.sh demo [OUT]

1. identify: logs of a synthetic rig that differs from the report (Kf, the
   inertias, friction, motor lag, elevation offset, noise, rate filter,
   clamp) are fitted by ``heli-ident``; the fit is validated on a held-out
   log beside the report's Table 1;
2. compare: ``heli-compare`` runs the OSQP MPC against the report's LQR with
   integral action, designed on Table 1, with the identified rig as the
   mismatched plant;
3. export: ``heli-fmu`` builds the identified plant as an FMI 2.0 FMU and
   checks it against the Python simulator, and the LQR+I closes the loop on
   the FMU;
4. the report's controllers (PD, LQR, LQR+I) on the 17.2 deg pitch step.

Everything lands in OUT (default ``demo-out/``), with ``summary.md`` and
``summary.json`` on top. Exit 0 ok, 1 a stage failed.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from hw import params, sim
from hw import references as R
from hw.errors import HelilabError
from hw.files import atomic_write_text
from mpc import baseline, simcli


class StageError(HelilabError):
    """A demo stage's command returned a non-zero exit code."""


def _call(main, argv: list[str], ok: tuple[int, ...] = (0,)) -> str:
    """Run a CLI's ``main(argv)`` in process; its stdout is returned, stderr passes.

    ``ok``: the exit codes that are not a failed stage.
    """
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(argv)
    if rc not in ok:
        raise StageError(f"{main.__module__} {' '.join(argv)} exited with {rc}")
    return buf.getvalue()


def stage_identify(out: Path, log) -> dict:
    """Synthetic logs -> heli-ident fit -> fit.toml; validate on a held-out log."""
    from ident import cli as ident_cli
    from ident.synthetic import synthetic_rig, write_demo_logs

    logs = write_demo_logs(out / "logs")
    fit_logs, held_out = [str(p) for p in logs[:-1]], [str(logs[-1])]
    log(f"  {len(fit_logs)} synthetic logs to fit, 1 held out ({out / 'logs'})")
    fit = json.loads(_call(ident_cli.main, ["fit", *fit_logs, "--rig", "heli_3_10",
                                            "--structure", "lag+pendulum+coulomb",
                                            "--out", str(out / "fit.toml"),
                                            "--report", str(out / "report"), "--json"]))
    val = json.loads(_call(ident_cli.main, ["validate", "--params", str(out / "fit.toml"),
                                            *held_out, "--json"]))
    truth = synthetic_rig()
    worst = max(abs(v["value"] / getattr(truth, k) - 1) for k, v in fit["estimates"].items()
                if getattr(truth, k) != 0)
    mine, ref = val["pooled"]["ahead_change"], val["reference_pooled"]["ahead_change"]
    log(f"  {fit['structure']}: {fit['solver']['iterations']} iterations (last stage), "
        f"{fit['wall_seconds']:.1f} s wall time; worst parameter error vs the truth "
        f"{100 * worst:.1f} %")
    log(f"  held-out 0.5 s change fit p/e/lambda: {mine['p']:.0f}/{mine['e']:.0f}/"
        f"{mine['lambda']:.0f} % (Table 1: {ref['p']:.0f}/{ref['e']:.0f}/{ref['lambda']:.0f} %)")
    return {"fit": fit, "validate": val, "params": str(out / "fit.toml"),
            "worst_param_error": worst}


def stage_compare(out: Path, plant_toml: str, log) -> dict:
    """MPC vs LQR+I (designed on Table 1) with the identified rig as the other plant."""
    from mpc import cli as compare_cli

    data = json.loads(_call(compare_cli.main, ["--params", plant_toml, "--design",
                                               "report_2019", "--scenarios", "all",
                                               "--out", str(out), "--json", "--quiet"],
                                 ok=(0, 1)))  # 1: a check NOT MET, listed below
    for row in data["scenarios"]:
        if "check" not in row:
            log(f"  {row['scenario']:18s} skipped: {row['note']}")
            continue
        ck = row["check"]
        log(f"  {row['scenario']:18s} IAE MPC / {row['baseline']}: "
            f"{row['iae_ratio_mpc_over_lqr']:.3f} ({ck['kind']}, "
            f"{'as expected' if ck['ok'] else 'NOT as expected'})")
    return data


def stage_export(out: Path, plant_toml: str, log) -> dict:
    """heli-fmu export + check, and the LQR+I on the FMU against the Python simulator."""
    from hw import fmuplant
    from hw.fmu import cli as fmu_cli

    fmu = out / "heli.fmu"
    exported = json.loads(_call(fmu_cli.main, ["export", "--params", plant_toml, "--out",
                                               str(fmu), "--json"]))
    checked = json.loads(_call(fmu_cli.main, ["check", str(fmu), "--json"]))
    plant = params.load(plant_toml)
    design = params.preset("report_2019")
    cfg = sim.RunConfig(duration=10.0, e0=-plant.e_offset, name="pitch-step",
                        references=R.References(p=R.step(math.radians(17.2), 1.0)))
    on_fmu = fmuplant.run(fmu, baseline.LQRI(design), cfg)
    on_sim = sim.run(plant, baseline.LQRI(design), cfg, fast=False)
    dev = float(np.max(np.abs(on_fmu["p"] - on_sim["p"])))
    log(f"  {fmu}: {exported['states']} states, check "
        f"{'ok' if checked['ok'] else 'FAILED'} (CS {checked['max_dev_cs']:.1e}, "
        f"ME {checked['max_dev_me']:.1e}); LQR+I on the FMU vs simulator: "
        f"max |dp| {dev:.1e} rad")
    if not checked["ok"]:
        raise StageError(f"FMU check found problems: {checked['problems']}")
    return {"export": exported, "check": checked, "closed_loop_max_dp_rad": dev}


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


def _markdown(summary: dict) -> str:
    lines = ["# helilab demo", ""]
    ident = summary.get("identify", {})
    if ident:
        lines += ["## 1. Identification (synthetic rig)", "",
                  f"Fitted parameters: `{ident['params']}`; report and plots in "
                  "`identify/report/`.",
                  f"Worst parameter error against the synthetic truth: "
                  f"{100 * ident['worst_param_error']:.2f} %.", "",
                  "| parameter | estimate | 95 % interval |", "|---|---|---|"]
        for k, v in ident["fit"]["estimates"].items():
            lines.append(f"| {k} | {v['value']:.5g} | [{v['ci95'][0]:.5g}, {v['ci95'][1]:.5g}] |")
        mine = ident["validate"]["pooled"]["ahead_change"]
        ref = ident["validate"]["reference_pooled"]["ahead_change"]
        lines += ["", "Held-out log, 0.5 s-ahead change fit (p / e / lambda): "
                  f"{mine['p']:.1f} / {mine['e']:.1f} / {mine['lambda']:.1f} % "
                  f"(Table 1: {ref['p']:.1f} / {ref['e']:.1f} / {ref['lambda']:.1f} %).", ""]
    if "compare" in summary:
        lines += ["## 2. MPC vs LQR+I", "", "Full table and plots: `compare/metrics.md`, "
                  "`compare/index.html`.", "", "| scenario | IAE MPC / baseline | check |",
                  "|---|---|---|"]
        for row in summary["compare"]["scenarios"]:
            if "check" in row:
                ok = "ok" if row["check"]["ok"] else "NOT met"
                lines.append(f"| {row['scenario']} | {row['iae_ratio_mpc_over_lqr']:.3f} | "
                             f"{row['check']['kind']}: {ok} |")
        lines += ["", "Both controllers are designed on Table 1; the mismatch rows run them on "
                  "the identified rig (motor lag, friction, restoring torque: terms the "
                  "design model lacks), where the checks say how the MPC fares.", ""]
    if "export" in summary:
        ex = summary["export"]
        lines += ["## 3. FMU", "", f"`{ex['export']['path']}`: check "
                  f"{'ok' if ex['check']['ok'] else 'failed'}, max deviation from the "
                  f"simulator CS {ex['check']['max_dev_cs']:.2e}, ME "
                  f"{ex['check']['max_dev_me']:.2e}; LQR+I closed on the FMU: max pitch "
                  f"difference {ex['closed_loop_max_dp_rad']:.2e} rad.", ""]
    lines += ["## 4. The report's controllers", "", "| controller | IAE pitch [rad s] | "
              "overshoot [%] | steady-state error [deg] |", "|---|---|---|---|"]
    for name, m in summary["report_controllers"].items():
        lines.append(f"| {name} | {m['iae']['x_p']:.4f} | {100 * m['overshoot']:.1f} | "
                     f"{math.degrees(m['ss_error']):+.3f} |")
    lines += ["", f"Wall time: {summary['wall_time_s']:.1f} s.", ""]
    return "\n".join(lines)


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
        log("[1/4] identify: fit the synthetic rig's logs (heli-ident)")
        summary["identify"] = stage_identify(out / "identify", log)
        fit_toml = summary["identify"]["params"]
        log("[2/4] compare: MPC vs LQR+I on the nonlinear plant (heli-compare)")
        summary["compare"] = stage_compare(out / "compare", fit_toml, log)
        log("[3/4] export: the identified plant as an FMU (heli-fmu)")
        summary["export"] = stage_export(out / "fmu", fit_toml, log)
        log("[4/4] the report's controllers on the identified plant (design: Table 1)")
        summary["report_controllers"] = stage_report_controllers(
            out / "controllers", params.load(fit_toml), params.preset("report_2019"), log)
    except HelilabError as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return 1
    summary["wall_time_s"] = time.perf_counter() - t0
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    atomic_write_text(out / "summary.md", _markdown(summary))
    log(f"demo: done in {summary['wall_time_s']:.1f} s; see {out}/summary.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
