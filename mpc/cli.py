"""``heli-compare``: the MPC against the LQR baseline on the comparison scenarios.

Example::

    heli-compare --params fit.toml --scenarios all --out runs/compare --json

Both controllers are designed on ``--design`` (default: the report's Table 1);
``--params`` is the other parameter set (the identified rig) used as the
plant of the mismatch scenarios; without it, a documented perturbation of
the design (:func:`mpc.scenarios.perturbed`) stands in. Writes
``metrics.md``, ``metrics.json``, one ``<scenario>.png`` per scenario and
``index.html`` into ``--out``; ``--json`` also prints the JSON to stdout.
Exit 0 ok, 1 a run failed, 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

from hw import params as hparams
from hw.errors import ConfigError, HelilabError
from mpc import scenarios as S
from mpc.compare import run_all
from mpc.design import MpcConfig
from mpc.report import write_all


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="heli-compare", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", default=None,
                    help="parameter TOML (or preset) of the mismatched plant, e.g. the "
                         "identified rig; default: the design perturbed")
    ap.add_argument("--design", default="report_2019",
                    help="parameters both controllers are designed on (preset or TOML)")
    ap.add_argument("--scenarios", default="all",
                    help=f"'all' or a comma-separated list of: {', '.join(S.SCENARIOS)}")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--json", action="store_true", help="print the metrics JSON to stdout")
    ap.add_argument("--p-max", type=float, default=MpcConfig.p_max,
                    help="soft pitch limit of the MPC (and travel-loop saturation), rad")
    ap.add_argument("--block", type=int, default=MpcConfig.block,
                    help="MPC move-blocking length, loop steps of 2 ms")
    ap.add_argument("--n-blocks", type=int, default=MpcConfig.n_blocks,
                    help="MPC number of blocks (horizon = block x n-blocks x 2 ms)")
    ap.add_argument("--controller", action="append", choices=("mpc-c", "lqri-c"), default=[],
                    help="run this one as exported C (mpc.cexport) in place of the Python "
                         "one; repeatable")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:  # argparse: --help is 0, usage errors are 2
        return int(exc.code or 0)
    try:
        design = hparams.resolve(args.design)
        other = hparams.resolve(args.params) if args.params else S.perturbed(design)
        scs = S.select(args.scenarios)
        cfg = MpcConfig(p_max=args.p_max, block=args.block, n_blocks=args.n_blocks)
        from mpc.design import check_config

        check_config(cfg)
    except ConfigError as exc:
        print(f"heli-compare: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"heli-compare: --out {out} exists and is not a folder", file=sys.stderr)
        return 2

    def progress(i, n, name):
        if not args.quiet:
            print(f"[{i + 1}/{n}] {name}", file=sys.stderr, flush=True)

    try:
        results = run_all(scs, design, other, cfg, progress=progress,
                          c_code=tuple(args.controller))
        meta = {"design": design.name, "other_plant": other.name,
                "mpc": f"{cfg.n_blocks} blocks x {cfg.block} steps of {cfg.dt * 1e3:g} ms "
                       f"(horizon {cfg.horizon:g} s), p_max {cfg.p_max:g} rad, "
                       f"soft weight {cfg.soft_weight:g}",
                "machine": f"{platform.machine()} {platform.python_version()}",
                "timing": "wall clock of each MPC step on this machine, shared CPU",
                "c_code": list(args.controller)}
        data = write_all(results, out, meta, cfg.p_max)
    except (HelilabError, OSError) as exc:
        print(f"heli-compare: failed: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(data, indent=2))
    elif not args.quiet:
        print(f"wrote {out}/metrics.md, metrics.json, index.html and "
              f"{sum(not r.skipped for r in results)} plots", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
