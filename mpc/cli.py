"""``heli-compare``: the MPC against the LQR baseline on the comparison scenarios.

Example::

    heli-compare --params fit.toml --scenarios all --out runs/compare --json

Both controllers are designed on ``--design`` (default: the report's Table 1).
``--params`` is the plant, as in ``heli-sim``: the parameters of the simulated
rig (e.g. the identified one). The nominal scenarios run on the design itself;
the mismatch scenarios (mismatch, mismatch_large) run on ``--params``, or
without it on a documented perturbation of the design
(:func:`mpc.scenarios.perturbed`). Writes ``metrics.md``, ``metrics.json``,
one ``<scenario>.png`` per scenario and ``index.html`` into ``--out`` (built
whole in a temporary folder, then renamed into place), and prints the checks
table at the end.

Exit 0 every check met; 1 a check NOT MET (the outputs are written, the table
says which) or a run failed; 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import platform
import sys

from hw import cli
from hw import params as hparams
from hw.files import check_output_dir, output_dir
from mpc import scenarios as S
from mpc.compare import run_all
from mpc.design import DESIGNS, MpcConfig, options_config
from mpc.report import check, checks_table, write_all


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-compare", description=__doc__)
    ap.add_argument("--params", default=None,
                    help=cli.PARAMS_HELP + "; here the plant of the mismatch scenarios "
                         "(default: the design perturbed)")
    ap.add_argument("--design", default="report_2019",
                    help="parameters both controllers are designed on (preset or TOML)")
    ap.add_argument("--scenarios", default="all",
                    help=f"'all' or a comma-separated list of: {', '.join(S.SCENARIOS)}")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--mpc-design", choices=DESIGNS, default="present",
                    help="MPC design: present (uniform blocks, --block x --n-blocks) or lean "
                         "(3 non-uniform blocks, 8 variables x 12 rows; mpc.design.LEAN)")
    ap.add_argument("--p-max", type=cli.positive(1.5, "rad"), default=MpcConfig.p_max,
                    help="soft pitch limit of the MPC (and travel-loop saturation), rad")
    ap.add_argument("--block", type=cli.count(1, 500), default=MpcConfig.block,
                    help="MPC move-blocking length, loop steps of 2 ms")
    ap.add_argument("--n-blocks", type=cli.count(1, 1_000_000), default=MpcConfig.n_blocks,
                    help="MPC number of blocks (horizon = block x n-blocks x 2 ms)")
    cli.add_force(ap)
    ap.add_argument("--controller", action="append", choices=("mpc-c", "lqri-c"), default=[],
                    help="run this one as exported C (mpc.cexport) in place of the Python "
                         "one; repeatable")
    return ap


def condensed_bytes(n_blocks: int) -> float:
    """Memory of the MPC's condensed prediction matrices, B (an upper estimate).

    :class:`mpc.qp.CondensedQp` holds two (N+1, nc, 2N) float64 arrays (phi/gam
    and their elevation twins) with nc <= 8 states: 2 * 8 * (N+1) * nc * 2N B.
    """
    return 2.0 * 8 * (n_blocks + 1) * 8 * 2 * n_blocks


def _run(args) -> int:
    design = hparams.resolve(args.design)
    other = hparams.resolve(args.params) if args.params else S.perturbed(design)
    scs = S.select(args.scenarios)
    cli.refuse_if_too_big(f"--n-blocks {args.n_blocks}", condensed_bytes(args.n_blocks))
    cfg = options_config(args.mpc_design, args.p_max, args.block, args.n_blocks)
    out = check_output_dir(args.out, KIND, force=args.force)
    prog = cli.Progress.for_args("heli-compare", args)

    def progress(i, n, name):
        prog.step(i, n, text=name)

    results = run_all(scs, design, other, cfg, progress=progress, c_code=tuple(args.controller))
    meta = {"design": design.name, "other_plant": other.name,
            "mpc": f"{args.mpc_design}: {cfg.describe()}, p_max {cfg.p_max:g} rad, "
                   f"soft weight {cfg.soft_weight:g}",
            "machine": f"{platform.machine()} {platform.python_version()}",
            "timing": "wall clock of each MPC step on this machine, shared CPU",
            "c_code": list(args.controller)}
    with output_dir(out, KIND, force=args.force) as tmp:
        data = write_all(results, tmp, meta, cfg.p_max)
    failed = [r.scenario.name for r in results if check(r) and not check(r)["ok"]]
    prog.done(f"wrote {args.out}/ (metrics.md, metrics.json, index.html, "
              f"{sum(not r.skipped for r in results)} plots)")
    if args.json or args.json_out:
        cli.emit_json(args, data)
    if not args.json:
        print("\n".join(checks_table(results)))
    if failed:
        print(f"heli-compare: NOT MET: {', '.join(failed)} (see the checks table)",
              file=sys.stderr)
        return 1
    return 0


#: Marker kind of the comparison's output folder.
KIND = "heli-compare"


def main(argv: list[str] | None = None) -> int:
    return cli.main("heli-compare", _parser(), _run, argv)


if __name__ == "__main__":
    sys.exit(main())
