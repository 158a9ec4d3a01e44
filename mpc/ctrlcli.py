"""``heli-ctrl``: export a designed controller as self-contained C (and an FMU).

Example::

    heli-ctrl export --controller mpc --estimator kalman --params fit.toml \\
              --out build/mpc-c --fmu build/mpc-ctrl.fmu

designs the controller on ``--params`` (the parameters it believes; default
the report's Table 1), writes the C tree into ``--out`` (``heli_ctrl.h``,
the runtime, the generated tables, OSQP's generated solver for the MPC, a
Makefile) and builds it with gcc (``libheli_ctrl.a``, ``libheli_ctrl.so``);
``--fmu`` also writes the controller as an FMI 2.0 Co-Simulation FMU.
See docs/c-controller.md for the API and the real-time build.
Exit 0 ok, 1 the build failed, 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hw import params as hparams
from hw.errors import ConfigError, HelilabError
from mpc.cexport.export import CONTROLLERS, ESTIMATORS, KALMAN_GAINS, ExportSpec, export
from mpc.design import DESIGNS, MpcConfig, options_config


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-ctrl", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    ex = sub.add_parser("export", help="write and build the C controller")
    ex.add_argument("--controller", choices=CONTROLLERS, required=True)
    ex.add_argument("--estimator", choices=ESTIMATORS, default="none",
                    help="none: encoder angles through the rig's rate filter; kalman: the "
                         "Kalman filter on the IMU (calibrated like heli-sim's)")
    ex.add_argument("--kalman-gain", choices=KALMAN_GAINS, default="gap",
                    help="fixed gains by the gap since the last sample, periodic gains, "
                         "or the time-varying filter")
    ex.add_argument("--params", default="report_2019",
                    help="parameters the controller is designed on (preset or TOML)")
    ex.add_argument("--design", default=None,
                    help="alias of --params (the design parameters); wins when both given")
    ex.add_argument("--mpc-design", choices=DESIGNS, default="present",
                    help="MPC design: present (uniform blocks, --block x --n-blocks) or lean "
                         "(3 non-uniform blocks, 8 variables x 12 rows; mpc.design.LEAN)")
    ex.add_argument("--p-max", type=float, default=MpcConfig.p_max,
                    help="MPC soft pitch limit, rad")
    ex.add_argument("--block", type=int, default=MpcConfig.block, help="MPC block length, steps")
    ex.add_argument("--n-blocks", type=int, default=MpcConfig.n_blocks, help="MPC blocks")
    ex.add_argument("--du-max", type=float, default=None, help="MPC input-rate limit, V/s")
    ex.add_argument("--seed", type=int, default=0, help="simulated IMU unit to calibrate on")
    ex.add_argument("--out", required=True, help="output folder of the C tree")
    ex.add_argument("--fmu", default=None, help="also write a controller FMU here")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    out = Path(args.out)
    try:
        spec_name = args.design or args.params
        design = hparams.resolve(spec_name)
        cfg = options_config(args.mpc_design, args.p_max, args.block, args.n_blocks,
                             du_max=args.du_max)
        spec = ExportSpec(controller=args.controller, estimator=args.estimator,
                          kalman_gain=args.kalman_gain, mpc=cfg, seed=args.seed)
        spec.check()
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out} exists and is not a folder")
        if args.fmu is not None and not str(args.fmu).endswith(".fmu"):
            raise ConfigError(f"--fmu must name a .fmu file, got {args.fmu}")
    except ConfigError as exc:
        print(f"heli-ctrl: {exc}", file=sys.stderr)
        return 2
    try:
        info = export(design, spec, out, params_name=str(spec_name))
        if args.fmu is not None:
            from mpc.cexport.fmu import export_ctrl_fmu

            export_ctrl_fmu(out, Path(args.fmu))
    except ConfigError as exc:
        print(f"heli-ctrl: {exc}", file=sys.stderr)
        return 2
    except (HelilabError, OSError) as exc:
        print(f"heli-ctrl: failed: {exc}", file=sys.stderr)
        return 1
    dims = info["dims"]
    size = (f"QP {dims['HELI_MPC_N']} variables x {dims['HELI_MPC_M']} rows"
            if dims["HELI_MPC_N"] else f"linear law, {dims['HELI_LAW_NZ']} states")
    print(f"heli-ctrl: wrote {out} ({args.controller}, estimator {args.estimator}, {size}); "
          f"built {out}/libheli_ctrl.a and libheli_ctrl.so"
          + (f"; FMU {args.fmu}" if args.fmu else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
