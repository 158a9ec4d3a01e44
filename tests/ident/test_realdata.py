"""Real rig logs: fit on half of a family's logs, validate on the other half.

The issue's bar (held-out 0.5 s-ahead change fit >= 55 % pitch and >= 75 %
elevation on KSteinsland Part 1) is kept as its own test; the properties that
hold are asserted hard. KSteinsland: the fit beats the report's Table 1 on
held-out logs, the implied hover voltage is within 10 % of the logs'
quasi-static hover Vs, and no parameter ends at a bound. Pederhly (PD pitch
steps with no travel loop: the rig spins up to 1.7 rad/s, and the elevation
hardly answers the sum voltage): fitted where the arm turns slower than
1 rad/s, it beats Table 1 on held-out logs, and the statistics flag the
elevation parameters the logs cannot pin.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hw import logio, params
from ident import experiment as xp
from ident import fitting, metrics, problem

pytestmark = [pytest.mark.realdata, pytest.mark.slow]

STRUCTURE = {"ksteinsland": "lag+pendulum+spring+quad", "pederhly": "lag+pendulum"}
TRAVEL_RATE_MAX = {"pederhly": 1.0}


def _family(root, family: str):
    manifest = json.loads((root / "manifest.json").read_text())
    if family == "ksteinsland":
        files = sorted(m["file"] for m in manifest if "1_monovariable" in m["file"])
        layout, rig = "ksteinsland_part1", "heli_3_10"
        imu = [logio.read_log(root / m["file"], "ksteinsland_task3_kalman")
               for m in manifest if "kalman_filter/task_3" in m["file"]]
        offs = [xp.imu_offset(lg) for lg in imu]
        # the same group's IMU logs: the accelerometer pins the elevation offset
        offset_ref = (float(np.mean([o[0] for o in offs])), 0.02)
    else:
        files = sorted(m["file"] for m in manifest if m["file"].startswith("Pederhly"))
        layout, rig, offset_ref = "pederhly_lab1", "heli_1_2", None
    rate_max = TRAVEL_RATE_MAX.get(family)
    exps = [xp.from_log(logio.read_log(root / f, layout), name=f, travel_rate_max=rate_max)
            for f in files]
    return exps[0::2], exps[1::2], rig, offset_ref


def _fit(root, family):
    train, test, rig, offset_ref = _family(root, family)
    # Pederhly: the elevation hardly moves, so J_e is weakly pinned, and with the turning
    # arm's centrifugal torque (proportional to J_e) the fit would raise J_e to explain the
    # spun-up rig; its fit leaves the rotation out along with the fast-turning samples
    cfg = problem.FitConfig(offset_ref=offset_ref, max_iter=40,
                            arm_rotation=family != "pederhly")
    res = fitting.fit(train, rig, cfg, structure=STRUCTURE[family])
    return res, test, rig


@pytest.fixture(scope="module")
def ksteinsland(request):
    from tests.conftest import real_data_root

    root = real_data_root()
    if not (root / "manifest.json").exists():
        pytest.skip(f"real rig logs not present at {root}")
    return _fit(root, "ksteinsland")


@pytest.fixture(scope="module")
def pederhly(request):
    from tests.conftest import real_data_root

    root = real_data_root()
    if not (root / "manifest.json").exists():
        pytest.skip(f"real rig logs not present at {root}")
    return _fit(root, "pederhly")


@pytest.mark.parametrize("family", ["ksteinsland", "pederhly"])
def test_held_out_fit_beats_table_1(family, request):
    res, test, _ = request.getfixturevalue(family)
    mine = metrics.pooled_fit(res.params, test)
    table1 = metrics.pooled_fit(params.preset("report_2019"), test)
    # the fitted model predicts the held-out logs better than Table 1, on pitch and elevation
    # (fit % points; measured: KSteinsland +39 / +30, Pederhly +9 / +7)
    assert mine.ahead_change[0] > table1.ahead_change[0] + 5.0
    assert mine.ahead_change[1] > table1.ahead_change[1] + 5.0


def test_ksteinsland_parameters_are_physical(ksteinsland):
    res, test, _ = ksteinsland
    hover = metrics.hover_check(res.params, test)
    assert hover["n_windows"] > 0
    assert abs(hover["rel_error"]) <= 0.10  # the issue's bar: hover Vs within 10 %
    assert not [p.name for p in res.stats.params if p.at_bound]


def test_pederhly_weak_elevation_is_flagged(pederhly):
    # the logs hardly move the elevation on purpose: the fit must say so, not hide it
    res, test, _ = pederhly
    st = res.stats.by_name()
    flagged = {p.name for p in res.stats.params if p.at_bound}
    flagged |= {k for w in res.stats.weak_directions for k, v in w["direction"].items()
                if abs(v) > 0.3}
    flagged |= {k for k in st if any(w.startswith(f"{k} and ") or f" and {k} " in w
                                     for w in res.stats.warnings)}
    assert flagged & {"J_e", "d_e", "e_offset"}, res.stats.warnings


def test_ksteinsland_meets_the_issue_bar(ksteinsland):
    # held-out 0.5 s-ahead change fit: >= 55 % pitch, >= 75 % elevation (measured 57.2 / 77.7)
    res, test, _ = ksteinsland
    fit = metrics.pooled_fit(res.params, test)
    assert fit.ahead_change[0] >= 55.0, fit.as_dict()
    assert fit.ahead_change[1] >= 75.0, fit.as_dict()
    # the thrust curve is the rotor's: Kf2 carries most of the thrust at hover
    p = res.params
    v = p.Vs0 / 2
    assert p.Kf2 * v * v > p.Kf * v
