"""Per-session and per-band scores, and leave-one-session-out cross-validation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hw import log as hwlog
from hw import params
from hw.errors import ConfigError, SolverError
from ident import cli, metrics, problem, synthetic, validation
from ident import experiment as xp

#: Elevation band edges over the synthetic logs' range (encoder rad).
EDGES = (-0.02, 0.03, 0.1)


@pytest.fixture(scope="module")
def sessions():
    truth = synthetic.synthetic_rig()
    return {f"day{s}": [xp.from_log(synthetic.make_log(truth, duration=14.0, seed=s))]
            for s in (1, 2, 3)}


def test_bands_partition_the_windows_and_session_matches_pooled(sessions):
    truth = synthetic.synthetic_rig()
    val = validation.score(truth, sessions, e_edges=EDGES)
    for s in val.sessions:
        pooled = metrics.pooled_fit(truth, sessions[s.name])
        # the session score is the pooled fit of its logs, to rounding
        np.testing.assert_allclose(s.pooled.ahead_change, pooled.ahead_change, rtol=1e-12)
        for kind, n_bands in (("elevation", len(EDGES) + 1), ("travel_rate", 3)):
            bands = [b for b in s.bands if b.kind == kind]
            assert len(bands) == n_bands
            # every window falls in exactly one band of each kind
            assert sum(b.n_windows for b in bands) == pooled.n_windows
    assert val.overall.n_windows == sum(s.pooled.n_windows for s in val.sessions)


def test_a_model_wrong_away_from_hover_fails_in_the_low_bands(sessions):
    truth = synthetic.synthetic_rig()
    # an elevation spring about the true horizontal (encoder 0.5 rad here): its torque
    # k_elev sin(e) grows the lower the logs fly (encoder -0.06 ... 0.34 rad)
    wrong = truth.with_(k_elev=0.3)
    good = validation.score(truth, sessions, e_edges=EDGES)
    bad = validation.score(wrong, sessions, e_edges=EDGES)
    ebands = [i for i, b in enumerate(bad.bands) if b.kind == "elevation"]
    assert all(bad.bands[i].n_windows >= validation.MIN_WINDOWS for i in ebands)
    for i in ebands:
        # the truth predicts the 0.5 s elevation change in every band (1 mrad noise: ~90 %)
        assert good.bands[i].ahead_change[xp.OUT_E] > 85.0
    fits = [bad.bands[i].ahead_change[xp.OUT_E] for i in ebands]
    # the wrong model is worst in the lowest band and best nearest the horizontal
    # (measured 59 / 65 / 78 / 82 %); a 10-point gap is far outside band-to-band noise
    assert fits[0] < fits[-1] - 10.0
    assert bad.worst_band() is bad.bands[ebands[0]]
    # pooled over all sessions the wrong model still looks fair: the bands show where
    assert bad.overall.ahead_change[xp.OUT_E] > fits[0] + 5.0


def test_band_edges_are_checked(sessions):
    with pytest.raises(ConfigError, match="increasing"):
        validation.score(synthetic.synthetic_rig(), sessions, e_edges=(0.5, 0.4))
    with pytest.raises(ConfigError, match="at least two sessions"):
        validation.loso({"one": sessions["day1"]}, "heli_3_10")


def test_a_failed_fold_is_reported_not_hidden(sessions):
    def diverges(train):
        raise SolverError("the fit ran to unphysical parameters", "unphysical")

    cv = validation.loso(sessions, "heli_3_10", fit_fn=diverges)
    assert not cv.trusted
    assert [f.error for f in cv.folds] == ["the fit ran to unphysical parameters"] * 3
    assert np.all(np.isnan(cv.pooled_change))
    assert cv.as_dict()["folds"][0]["scores"] is None


@pytest.mark.slow
def test_leave_one_session_out_recovers_the_rig_on_each_held_out_day(sessions):
    truth = synthetic.synthetic_rig()
    start = truth.with_(Kf=0.12, J_p=1.1 * truth.J_p, J_e=0.9 * truth.J_e)
    cfg = problem.FitConfig(free=("Kf", "J_p", "J_e", "e_offset"), max_iter=20,
                            warm_segments=(), reweight=0)
    cv = validation.loso(sessions, start, cfg, e_edges=EDGES)
    assert [f.held_out for f in cv.folds] == list(sessions)
    for f in cv.folds:
        assert f.held_out not in f.train
        # two 14 s logs pin Kf to well under 1 %; allow 2 %
        assert abs(f.params.Kf - truth.Kf) < 0.02 * truth.Kf
        # held-out 0.5 s change fit of pitch and elevation as the truth's, within 3 points
        ref = metrics.pooled_fit(truth, sessions[f.held_out]).ahead_change
        got = f.validation.overall.ahead_change
        assert np.all(got[:2] > ref[:2] - 3.0)
    assert np.all(cv.pooled_change[:2] > 80.0)
    assert cv.trusted


def test_cli_validate_groups_print_sessions_and_bands(tmp_path, capsys):
    truth = synthetic.synthetic_rig()
    paths = []
    for s in (4, 5):
        p = tmp_path / f"syn{s}.npz"
        hwlog.save(synthetic.make_log(truth, duration=10.0, seed=s), p)
        paths.append(str(p))
    toml = tmp_path / "truth.toml"
    params.save(truth, toml)
    rc = cli.main(["validate", "--params", str(toml), "--group", "a=native", paths[0],
                   "--group", "b=native", paths[1], "--e-bands", "0.0,0.1", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert [s["session"] for s in out["params"]["sessions"]] == ["a", "b"]
    assert len(out["params"]["bands"]) == 3 + 3  # 2 elevation edges, 2 travel-rate edges
    rc = cli.main(["validate", "--params", str(toml), paths[0], "--e-bands", "0.0,0.1"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "elevation [0, 0.1) rad" in text and "session logs" in text
    assert cli.main(["validate", "--params", str(toml), "--group", "native"]) == 2
    assert "expected a layout and at least one log" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_loso_fits_each_fold(tmp_path, capsys):
    truth = synthetic.synthetic_rig()
    paths = []
    for s in (6, 7):
        p = tmp_path / f"syn{s}.npz"
        hwlog.save(synthetic.make_log(truth, duration=10.0, seed=s), p)
        paths.append(str(p))
    # the anchor: the rig's geometry without its stops, as the synthetic rig flies (its
    # excitation dips below the table; with the stops the scoring simulation would land
    # the arm on a table the flight went through)
    anchor = tmp_path / "anchor.toml"
    params.save(params.preset("heli_3_10").with_(k_stop=0.0), anchor)
    rc = cli.main(["validate", "--loso", "--structure", "lag+pendulum+coulomb", "--rig",
                   str(anchor), "--group", "a=native", paths[0], "--group", "b=native",
                   paths[1], "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert [f["held_out"] for f in out["folds"]] == ["a", "b"]
    for f in out["folds"]:
        assert f["converged"] and f["error"] is None
        # the true structure fitted on the other day predicts this one (1 mrad noise)
        assert f["scores"]["overall"]["ahead_change"]["e"] > 85.0
    assert cli.main(["validate", "--loso", "--group", "a=native", paths[0]]) == 2
    assert "at least two sessions" in capsys.readouterr().err
