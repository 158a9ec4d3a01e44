"""``heli-fmu``: export the plant as an FMU and check one.

Examples::

    heli-fmu export --params fit.toml --out heli.fmu            # FMI 2.0, ME + CS
    heli-fmu export --params report_2019 --out heli3.fmu --fmi 3
    heli-fmu check heli.fmu --json

``--params`` takes a TOML file written by ``heli-ident`` or a preset name
(report_2019, heli_3_10, heli_1_2). The motor-lag structure is fixed from
those parameters (tau_m > 0 adds two states); every field stays a tunable
FMU parameter. ``check`` runs fmpy's validation, lists the exported
symbols and simulates the FMU (Co-Simulation and Model Exchange) against
the Python simulator on the same inputs and parameters.

Exit 0 ok, 1 the job failed (compiler error, check found problems),
2 bad usage or bad input.
"""

from __future__ import annotations

import argparse
import sys

from hw import cli
from hw.sim import PLANT_DT


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-fmu", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    ex = sub.add_parser("export", help="build an FMU of the plant")
    ex.add_argument("--params", required=True, help="parameter TOML file or preset name")
    ex.add_argument("--out", required=True, help="output .fmu path")
    ex.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version")
    ck = sub.add_parser("check", help="validate an FMU and compare it with hw.sim")
    ck.add_argument("fmu", help="the .fmu file")
    ck.add_argument("--duration", type=cli.number(PLANT_DT, 600.0, unit="s"), default=2.0,
                    help="simulated time, s (at least one 2 ms step)")
    return ap


def _run(args) -> int:
    if args.cmd == "export":
        from hw.fmu.export import export_fmu

        r = export_fmu(args.params, args.out, fmi=args.fmi)
        info = {"path": str(r.path), "fmi_version": r.fmi_version, "guid": r.guid,
                "states": r.nx, "motor_lag": r.motor_lag, "seconds": round(r.seconds, 3)}
        if args.json or args.json_out:
            cli.emit_json(args, info)
        if not args.json:
            print(f"wrote {r.path} (FMI {r.fmi_version}.0, {r.nx} states, "
                  f"{r.seconds:.2f} s)")
        return 0
    from hw.fmu.check import TOLERANCE, check_fmu

    rep = check_fmu(args.fmu, duration=args.duration)
    if args.json or args.json_out:
        cli.emit_json(args, rep.as_dict())
    if not args.json:
        print(f"{rep.path}: FMI {rep.fmi_version}.0, {rep.nx} states, "
              f"{len(rep.exported_symbols)} exported symbols")
        print(f"  Co-Simulation  max |x - x_sim| = {rep.max_dev_cs:.3g} over "
              f"{rep.n_steps} steps (tolerance {TOLERANCE})")
        print(f"  Model Exchange max |x - x_sim| = {rep.max_dev_me:.3g} (RK4, same step)")
        print(f"  IMU outputs    max |y - hw.imu| = {rep.max_dev_imu:.3g} (after each "
              "Co-Simulation step)")
        for p in rep.problems:
            print(f"  problem: {p}")
        print("  ok" if rep.ok else f"  {len(rep.problems)} problem(s)")
    return 0 if rep.ok else 1


def main(argv: list[str] | None = None) -> int:
    return cli.main("heli-fmu", _parser(), _run, argv)


if __name__ == "__main__":
    sys.exit(main())
