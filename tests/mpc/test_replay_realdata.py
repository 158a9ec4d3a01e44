"""The 17 Oct 2020 KSteinsland LQR logs replayed on a plant fitted to part 1 and on Table 1.

The plant is the README's identification on a few part-1 logs (see
``tests/mpc/conftest.py``); the controller of each log is designed from the
Q and R in its name with the group's Vs0 = 7.5 V, and must first reproduce
the logged commands from the logged states.
"""

from __future__ import annotations

import numpy as np
import pytest

from hw import logio
from mpc import replay as rp
from tests.conftest import real_data_root

pytestmark = [pytest.mark.realdata, pytest.mark.slow]

LQR_DIR = "KSteinsland/2_multivariable_control/task_3_lqr/data-task3"
#: Seconds replayed of each log: lift-off and the first two pitch steps (at 5 and 10 s).
SECONDS = 12.0


@pytest.fixture(scope="module")
def lqr_logs():
    root = real_data_root()
    if not (root / "manifest.json").exists():
        pytest.skip(f"real rig logs not present at {root}")
    files = sorted((root / LQR_DIR).glob("*.mat"))
    assert len(files) == 11
    out = []
    for f in files:
        lg = logio.read_log(f, "ksteinsland_lqr")
        out.append(lg.slice(lg.t[0], lg.t[0] + SECONDS))
    return out


def test_designed_gains_reproduce_the_logged_commands(lqr_logs):
    for lg in lqr_logs:
        q, r = rp.weights_from_name(lg.meta["source"])
        ctrl = rp.make_controller("lqr", rp.group_design(7.5), q, r)
        chk = rp.command_check(lg, ctrl)
        # eq. (17-19) on Table 1 with Kf at 7.5 V gives the logged Vs_tilde and Vd to the
        # logs' float rounding (measured <= 1e-14 V); 1 mV would already be another design
        assert np.all(chk.rms < 1e-3), (lg.meta["source"], chk.rms)
        # the same weights on Table 1's own Vs0 (7.03 V) are visibly another controller
        other = rp.make_controller("lqr", rp.group_design(7.028), q, r)
        assert rp.command_check(lg, other).rms[1] > 1e3 * chk.rms[1] + 1e-4


def test_fitted_plant_replays_the_closed_loop_better_than_table_1(part1_fit, lqr_logs):
    fitted = part1_fit.params
    rows = []
    for lg in lqr_logs:
        mine = rp.replay_log(lg, fitted)
        t1 = rp.replay_log(lg, "report_2019")
        rows.append((mine.fit, t1.fit))
        # per log: the fitted plant predicts the closed-loop elevation and the sum
        # voltage the loop commands better (Table 1 flies away: its Vs0 is 7.03 V and
        # the loop gives 7.5 V)
        assert mine.fit["e"] > t1.fit["e"], lg.meta["source"]
        assert mine.fit["Vs"] > t1.fit["Vs"], lg.meta["source"]
    sig = ("p", "e", "lambda", "Vs", "Vd")
    mean = {s: float(np.mean([m[s] for m, _ in rows])) for s in sig}
    mean_t1 = {s: float(np.mean([t[s] for _, t in rows])) for s in sig}
    print("replay fit % (fitted | Table 1):",
          {s: f"{mean[s]:.1f} | {mean_t1[s]:.0f}" for s in sig})
    # over the 11 logs: every signal better on average (measured on full logs with an
    # 8-log, 12 s fit: p 64 | 55, e 26 | -8792, lambda 6 | -36, Vs 39 | -1404, Vd -2 | 5
    # (Vd is the exception there, so it is left out of this claim)
    for s in ("p", "e", "lambda", "Vs"):
        assert mean[s] > mean_t1[s], s
    assert mean["e"] > 0.0 and mean_t1["e"] < -100.0
