"""The designed experiment's benefit on the synthetic rig: interval widths and held-out fit.

Usage::

    .venv/bin/python scripts/design_synthetic.py [--criterion D|E] [--sweeps N] [--json]

A part-1-like flight (pitch steps both ways, the elevation held) of the
synthetic rig (:mod:`ident.synthetic`, without Coulomb friction) in the
report's LQR+I loop is fitted with the spring structure; a plan of the
same length is designed on that fit (:mod:`ident.design`), flown on the
rig and fitted. Prints each parameter's 95 % interval width from both
flights and both fits' 0.5 s change fit on three other sessions of the
synthetic rig (its excitation logs, seeds 11-13).
"""

from __future__ import annotations

import argparse
import json
import sys

from hw import params as hwp
from ident import design as dz
from ident import synthetic


def run(criterion: str = "D", sweeps: int = 1, progress=None) -> dz.Benefit:
    from mpc import baseline  # the rig's loop

    truth = synthetic.synthetic_rig(friction=False)
    held = [synthetic.make_log(truth, duration=20.0, seed=s) for s in (11, 12, 13)]
    rig = hwp.preset("heli_3_10").with_(k_cf=1.0)
    return dz.benefit(truth, rig, baseline.LQRI, held, structure="lag+pendulum+spring",
                      kind=criterion, sweeps=sweeps, progress=progress)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--criterion", choices=dz.CRITERIA, default="D")
    ap.add_argument("--sweeps", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    b = run(a.criterion, a.sweeps, progress=lambda s: print(s, file=sys.stderr, flush=True))
    if a.json:
        print(json.dumps(b.as_dict(), indent=2))
        return 0
    truth = synthetic.synthetic_rig(friction=False)
    print(f"95 % interval widths, {a.criterion}-optimal plan of "
          f"{b.design.best.plan.duration:g} s vs the part-1-like flight of the same length")
    print(f"{'parameter':10s} {'truth':>10s} {'part-1-like':>12s} {'designed':>10s} {'ratio':>7s}")
    for k, (wa, wb) in b.widths.items():
        print(f"{k:10s} {getattr(truth, k):10.4g} {wa:12.3g} {wb:10.3g} {wa / wb:7.1f}")
    for k, v in b.held_out.items():
        print(f"held-out 0.5 s change fit, fit from the {k} plan: "
              + "/".join(f"{x:.1f}" for x in v) + " % (p/e/lambda)")
    env = b.design.summary()["envelope"]
    print(f"designed plan: p_ref {b.design.best.plan.p_levels}, e_dot_ref "
          f"{b.design.best.plan.e_dot_levels}; elevation {env['elevation_rad'][0]:+.2f} .. "
          f"{env['elevation_rad'][1]:+.2f} rad, travel rate up to "
          f"{env['travel_rate_max_rad_s']:.2f} rad/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
