"""The designed experiment's benefit on the synthetic rig (the issue's demonstration).

A part-1-like flight (pitch steps both ways, elevation held) of the synthetic
rig in the report's LQR+I loop leaves the elevation terms open; a plan of the
same length designed on the fit from it pins them, and the fit from the
designed flight holds on three other sessions of the synthetic rig.
"""

from __future__ import annotations

import pytest

from hw import params
from ident import design as dz
from ident import synthetic
from mpc import baseline

pytestmark = pytest.mark.slow

#: The directions a held elevation cannot pin (measured widths 0.21 rad, 0.23 kg m^2,
#: 0.22 N m s, 0.15 N m from the part-1-like flight).
WEAK = ("e_offset", "J_e", "d_e", "k_elev")


@pytest.fixture(scope="module")
def benefit():
    truth = synthetic.synthetic_rig(friction=False)
    held = [synthetic.make_log(truth, duration=20.0, seed=s) for s in (11, 12, 13)]
    # the anchor without the stops, as the synthetic rig flies (its flights dip below the
    # table: scored with the preset's stops, the held-out predictions would land on it)
    rig = params.preset("heli_3_10").with_(k_cf=1.0, k_stop=0.0)
    return truth, dz.benefit(truth, rig, baseline.LQRI, held, structure="lag+pendulum+spring")


def test_designed_plan_pins_the_weak_parameters(benefit):
    truth, b = benefit
    est = {k: r.params for k, r in b.results.items()}
    assert b.design.best.plan.duration == dz.part1_like().duration  # same length
    for k, (wa, wb) in b.widths.items():
        # every interval narrows (measured 1.7x for tau_m, 6-120x for the rest)
        assert wb < wa, k
    for k in WEAK:
        wa, wb = b.widths[k]
        # the elevation terms narrow at least 5x (measured 22-119x)
        assert wb < wa / 5.0, (k, wa, wb)
        # and the designed fit finds the truth inside (a 95 % width is ~4 sd; allow one width)
        assert abs(getattr(est["designed"], k) - getattr(truth, k)) < wb, k


def test_fit_from_the_designed_plan_holds_on_other_sessions(benefit):
    _, b = benefit
    start, designed = b.held_out["start"], b.held_out["designed"]
    # held-out 0.5 s elevation change fit: measured 93.9 % (1 mrad encoder noise caps it
    # near 95 %). Since the hover windows must be still, the part-1-like fit holds there too
    # (93.8 %, its hover rows no longer bend J_e): the plan's benefit is in the intervals
    # above, and the designed fit is no worse anywhere
    assert designed[1] > 90.0
    assert designed[1] > start[1] - 1.0
    assert designed[0] > start[0] - 1.0
    env = dz.coverage(b.design.best.log)
    # the plan spans the envelope: pitch both ways, elevation over 0.3 rad, the arm turning
    assert env["pitch_rad"][0] < -0.1 < 0.1 < env["pitch_rad"][1]
    assert env["elevation_rad"][1] - env["elevation_rad"][0] > 0.3
    assert env["travel_rate_max_rad_s"] > 0.5
