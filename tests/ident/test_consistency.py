"""Logs whose commands contradict their motion are found, left out of fits and scores, and named."""

from __future__ import annotations

import json

import pytest

from hw import logio
from hw.errors import SolverError
from hw.log import Log
from ident import consistency, fitting, problem, synthetic, validation
from ident import experiment as xp
from tests.conftest import layout_for, real_data_root

TRUTH = synthetic.synthetic_rig()


@pytest.fixture(scope="module")
def flights():
    return [synthetic.make_log(TRUTH, duration=12.0, seed=s) for s in (3, 4)]


def _climb_window(ex: xp.Experiment) -> int:
    """Start of a 0.2 s window where the arm rises and its rate grows the most (sample index)."""
    rate = consistency._rates(ex.y[:, xp.OUT_E], ex.dt)
    n = int(round(consistency.WINDOW_S / ex.dt))
    ks = [k for k in range(ex.n // 10, ex.n - 2 * n) if ex.usable[k:k + 3 * n].all()
          and rate[k] > 0]
    return max(ks, key=lambda k: rate[k + n] - rate[k])


def _with_negative_commands(log: Log, k0: int, n: int, v: float = -3.0) -> Log:
    """The same motion with both motors commanded at ``v`` V over samples [k0, k0 + n)."""
    sig = {k: a.copy() for k, a in log.signals.items()}
    for k in ("Vf", "Vb"):
        sig[k][k0:k0 + n] = v
    sig["Vs"] = sig["Vf"] + sig["Vb"]
    sig["Vd"] = sig["Vb"] - sig["Vf"]
    meta = dict(log.meta) | {"source": log.meta["source"] + "+negative"}
    return Log(log.t, sig, dict(log.units), meta)


def test_simulated_flights_are_consistent(flights):
    # the simulator's own commands produced the motion: nothing may be flagged
    for lg in flights:
        assert consistency.contradiction(xp.from_log(lg), TRUTH) is None


def test_negative_commands_under_a_climbing_arm_are_found(flights):
    ex = xp.from_log(flights[0])
    k = _climb_window(ex)
    # 0.6 s of negative commands from there: with the motor lag (tau_m) the effective
    # voltages cross zero within ~0.1 s, so at least one whole tested window lies inside
    bad = xp.from_log(_with_negative_commands(flights[0], k - 50, 300))
    c = consistency.contradiction(bad, TRUTH)
    assert c is not None and c.n_windows >= 1
    # the reported window lies in the doctored stretch (times from the log's start)
    assert ex.t[k - 50] - ex.t[0] - 1e-9 <= c.t0 <= c.t1 <= ex.t[k + 250] - ex.t[0] + 1e-9
    assert "commanded at or below 0 V" in c.reason() and bad.name in c.reason()


def test_the_fit_and_the_scores_leave_the_log_out_and_say_so(flights):
    ex = xp.from_log(flights[0])
    k = _climb_window(ex)
    bad = _with_negative_commands(flights[0], k - 50, 300)
    cfg = problem.FitConfig(free=("Kf", "J_e"), max_iter=8)
    res = fitting.fit([bad, flights[1]], TRUTH, cfg)
    assert res.sources == (flights[1].meta["source"],)
    assert [c.log for c in res.inconsistent] == [bad.meta["source"]]
    assert res.summary()["left_out"][0].startswith(bad.meta["source"])
    # the validation scores the consistent log only, and lists the other
    val = validation.score(TRUTH, {"day": [xp.from_log(bad), xp.from_log(flights[1])]})
    assert val.sessions[0].logs == (flights[1].meta["source"],)
    assert len(val.inconsistent) == 1 and val.as_dict()["not_scored"]
    # ... unless asked to score everything
    allv = validation.score(TRUTH, {"day": [xp.from_log(bad), xp.from_log(flights[1])]},
                            consistent_only=False)
    assert len(allv.sessions[0].logs) == 2 and not allv.inconsistent
    # a fit of nothing but such logs is refused with the reason
    with pytest.raises(SolverError, match="contradict"):
        fitting.fit([bad], TRUTH, cfg)


def test_a_continuation_fit_judges_the_logs_once(flights):
    # freeing Kf2 fits in two stages (linear thrust first): the logs are judged once,
    # before them, so the reason is given once and both stages fit the same logs
    ex = xp.from_log(flights[0])
    bad = _with_negative_commands(flights[0], _climb_window(ex) - 50, 300)
    said = []
    cfg = problem.FitConfig(free=("Kf", "Kf2"), max_iter=4, progress=said.append)
    res = fitting.fit([bad, flights[1]], TRUTH, cfg)
    assert sum(m.startswith("left out") for m in said) == 1
    assert [c.log for c in res.inconsistent] == [bad.meta["source"]]
    assert res.sources == (flights[1].meta["source"],)


@pytest.mark.realdata
def test_real_logs_two_contradicting_logs_in_seventy_five():
    """Measured: of the 75 flight logs of both groups, exactly two are flagged (the 17 Oct
    high-gain elevation-rate runs mag-5.00 ang-0.52 and ang-1.05, whose commands sit at
    -3 to -5 V on both motors while the arm climbs ever faster)."""
    root = real_data_root()
    if not (root / "manifest.json").exists():
        pytest.skip(f"real rig logs not present at {root}")
    from hw import params

    flagged = []
    for m in json.loads((root / "manifest.json").read_text()):
        f = m["file"]
        if "4_kalman_filter/task_1" in f:
            continue  # IMU noise logs: no flight
        ex = xp.from_log(logio.read_log(root / f, layout_for(f)), name=f)
        rig = params.preset(m["rig"]).with_(tau_m=0.14)  # the fitted motor lag
        if consistency.contradiction(ex, rig) is not None:
            flagged.append(f.rsplit("/", 1)[-1])
    assert sorted(flagged) == ["17-Oct-2020-13-27-45-mag-5.00ang-0.52.mat",
                               "17-Oct-2020-13-29-59-mag-5.00ang-1.05.mat"], flagged


@pytest.mark.realdata
def test_a_fit_judges_with_the_motor_lag_it_starts_from():
    """17-Oct-2020-13-33-58-mag-3.00ang-1.05: commanded at or below 0 V for 0.2 s while the
    arm climbs faster, but the motors' lag (tau_m 0.1 s, the fit's start) keeps their
    effective voltages positive there. A fit that frees tau_m keeps the log; one without a
    motor lag leaves it out."""
    root = real_data_root()
    f = ("KSteinsland/2_multivariable_control/task_3_lqr/data-task2/"
         "17-Oct-2020-13-33-58-mag-3.00ang-1.05.mat")
    if not (root / f).exists():
        pytest.skip(f"real rig logs not present at {root}")
    from hw import params

    ex = xp.from_log(logio.read_log(root / f, layout_for(f)), name=f)
    base = params.preset("heli_3_10")
    assert base.tau_m == 0.0
    lagged = problem.FitConfig(free=fitting.STRUCTURES["envelope"])
    kept, bad = fitting._consistent([ex], base, lagged)
    assert [k.name for k in kept] == [f] and not bad
    with pytest.raises(SolverError, match="contradict"):
        fitting._consistent([ex], base, problem.FitConfig())
