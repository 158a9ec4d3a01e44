"""Several sessions in one fit, the MAP prior and its information share, the dataset file, CLI.

Synthetic logs of :mod:`ident.synthetic` (the truth is known); the real-log
figures are in ``test_realdata.py``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.io

from hw import log as hwlog
from hw import params
from hw.errors import ConfigError, LogFormatError
from ident import cli, dataset, fitting, metrics, prior, problem, report, synthetic

#: A structure with no lag, pendulum or friction terms: quick, and the truth below matches it.
TRUTH = synthetic.synthetic_rig(friction=False).with_(tau_m=0.0, k_pitch=0.0)


@pytest.fixture(scope="module")
def two_sessions():
    """Two 12 s logs of one rig whose encoders were zeroed differently (e_offset -0.5, -0.4)."""
    logs = []
    for seed, (name, off) in enumerate((("mon", -0.5), ("tue", -0.4)), start=1):
        lg = synthetic.make_log(TRUTH.with_(e_offset=off), duration=12.0, seed=seed)
        lg.meta["session"] = name
        logs.append(lg)
    return logs


@pytest.mark.slow
def test_each_session_gets_its_own_offset(two_sessions, tmp_path):
    cfg = problem.FitConfig(session_offsets=True)
    res = fitting.fit(two_sessions, "heli_3_10", cfg, structure="report")
    st = res.stats.by_name()
    offs = res.solution.session_offsets
    assert set(offs) == {"mon", "tue"} and "e_offset@tue" in st
    # noisy 12 s logs of the true structure: each offset within 4 standard errors of its truth
    assert abs(offs["mon"] + 0.5) < 4 * st["e_offset"].std_err
    assert abs(offs["tue"] + 0.4) < 4 * st["e_offset@tue"].std_err
    # the shared physics is one: Kf within 4 standard errors
    assert abs(res.params.Kf - TRUTH.Kf) < 4 * st["Kf"].std_err
    # each log is scored with its own session's offset
    assert fitting.session_params(res.solution, fitting.experiments(two_sessions)[1]).e_offset \
        == offs["tue"]
    assert res.toml_tables()["session_e_offset"] == {"mon": offs["mon"], "tue": offs["tue"]}
    # and the parameter file reads them back by name (the TOML writer quotes keys)
    import tomllib

    back = tomllib.loads(report.params_toml(res))
    assert back["session_e_offset"] == {"mon": offs["mon"], "tue": offs["tue"]}
    # the report holds the hover map and stats.json the sessions and the per-band hover check
    rep = report.write_report(res, fitting.experiments(two_sessions), tmp_path / "rep")
    assert (rep / "hover_map.png").stat().st_size > 10_000  # a drawn figure, not an empty file
    summary = json.loads((rep / "stats.json").read_text())
    assert summary["sessions"]["e_offset"] == offs
    # (the multisine flights of these logs never hold still for 0.5 s: no window, no band)
    hm = metrics.hover_map(res.params, fitting.experiments(two_sessions), offs)
    assert summary["hover"]["n_windows"] == hm["vs"].size
    bands = summary["hover"]["bands"]
    assert all(b["n_windows"] >= metrics.HOVER_BAND_MIN for b in bands)
    assert sum(b["n_windows"] for b in bands) <= summary["hover"]["n_windows"]


@pytest.mark.slow
def test_a_sharp_prior_wins_and_the_share_says_so(two_sessions):
    """A prior far stronger than the logs pins its parameter, and stats report that share."""
    jl = 1.05 * TRUTH.J_lambda
    pr = prior.Prior(terms={"J_lambda": (jl, 1e-4)}, rest_elevation=None, consistency=False)
    res = fitting.fit(two_sessions[:1], "heli_3_10",
                      problem.FitConfig(prior=pr, hover=False), structure="report")
    st = res.stats.by_name()
    assert res.params.J_lambda == pytest.approx(jl, rel=1e-3)  # within 10 prior sd
    assert st["J_lambda"].share["prior"] > 0.99
    # the other parameters are known from the data; every share sums to one
    assert st["J_p"].share["data"] > 0.9
    for p in res.stats.params:
        assert sum(p.share.values()) == pytest.approx(1.0, abs=1e-6)  # exact decomposition
    assert res.summary()["prior"]["terms"]["J_lambda"]["mean"] == jl


def test_prior_rows_and_the_consistency_penalty():
    base = params.preset("heli_3_10").with_(k_cf=1.0)
    jp, je, jl = params.point_mass_inertias(0.46, 0.66, 0.175, 0.72, 1.92)
    pr = prior.default_prior(base)
    free = ("J_p", "J_e", "J_lambda", "e_offset", "k_elev")
    is_log = {k: k not in problem.LINEAR for k in problem.FITTABLE}
    from hw import model

    def rows(**changes):
        th = model.theta_of(base.with_(**changes))
        return prior.rows(pr, th, free, is_log, np.array([0.0, 0.1]),
                          np.array([-0.52, math.nan]), jp)

    r, src = rows()
    # the point-mass preset sits on every prior mean, and only the session with a rest reading
    # gets an offset row: J_p, J_e, J_lambda, k_elev, one offset row, two consistency rows
    assert src == ["prior"] * 5 + ["consistency"] * 2
    np.testing.assert_allclose(r, 0.0, atol=1e-12)  # exact: J_lambda - J_e = J_p for point masses
    # a travel inertia that vanishes at e = pi/2 is penalised one-sidedly, steeply
    r, _ = rows(J_lambda=je + 0.1 * jp, k_cf=1.0)
    assert r[-1] < -30.0  # violation 0.4 J_p over a scale of 0.01 J_p = -40
    r, _ = rows(J_lambda=je + 2 * jp)
    assert r[-1] == 0.0  # satisfied: no pull at all
    # e_offset: true rest (reading + offset) against the rest elevation
    r, _ = rows(J_e=je * math.e ** 0.35)
    assert r[1] == pytest.approx(1.0)  # one relative sd in log space


def test_prior_rejects_a_non_positive_sd():
    with pytest.raises(ConfigError, match="prior on J_e: sd must be a positive"):
        prior.Prior(terms={"J_e": (1.0, 0.0)})


def test_weakest_direction_names_parameters_and_manoeuvres():
    info = np.diag([1e4, 1e4, 1e-6])
    names = prior.weakest(info, ("Kf", "J_p", "J_lambda"))
    assert names == ["J_lambda"]
    assert "travel steps" in prior.manoeuvres(names)


def _part1_mat(log, path):
    """A synthetic log as a KSteinsland part 1 .mat (row map of ksteinsland_part1)."""
    rows = ["t", "p_ref", "Vd", "Vs", "lambda", "lambda_dot", "p", "p_dot", "e", "e_dot"]
    sig = dict(log.signals) | {"t": log.t, "p_ref": np.zeros(log.n)}
    scipy.io.savemat(path, {"data": np.vstack([sig[k] for k in rows])})


@pytest.fixture(scope="module")
def mats(tmp_path_factory, two_sessions):
    d = tmp_path_factory.mktemp("mats")
    (d / "mon").mkdir()
    (d / "tue").mkdir()
    _part1_mat(two_sessions[0], d / "mon" / "run+1.mat")
    _part1_mat(two_sessions[1], d / "tue" / "run2.mat")
    return d


def test_dataset_reads_groups_with_their_sessions(mats, two_sessions):
    f = mats / "rig.toml"
    f.write_text('rig = "heli_3_10"\n[[logs]]\nsession = "mon"\nlayout = "ksteinsland_part1"\n'
                 'files = ["mon/*.mat"]\n[[logs]]\nsession = "tue"\n'
                 'layout = "ksteinsland_part1"\nfiles = ["tue/run2.mat"]\n')
    ds = dataset.load(f)
    assert ds.sessions == ("mon", "tue") and ds.rig == "heli_3_10"
    logs = ds.read()
    assert [lg.meta["session"] for lg in logs] == ["mon", "tue"]
    np.testing.assert_allclose(logs[1]["e"], two_sessions[1]["e"])  # the row map, exactly
    assert logs[0].n == two_sessions[0].n  # every sample


@pytest.mark.parametrize("text, match", [
    ('[[logs]]\nsession = "a"\nlayout = "ksteinsland_part1"\nfiles = ["x/*.mat"]\n',
     "pattern 'x/\\*.mat' matches no file"),
    ('[[logs]]\nsession = "a"\nfiles = ["mon/*.mat"]\n', "missing key 'layout'"),
    ('[[logs]]\nsession = "a"\nlayout = "nope"\nfiles = ["mon/*.mat"]\n', "nope"),
    ('root = "."\n', "needs at least one"),
    ('logs = 1\nfoo = 2\n', "unknown key"),
])
def test_dataset_errors_name_the_entry(mats, text, match):
    f = mats / "bad.toml"
    f.write_text(text)
    with pytest.raises((ConfigError, LogFormatError), match=match):
        dataset.load(f)


def test_file_names_with_plus_split_into_existing_files(mats, monkeypatch):
    monkeypatch.chdir(mats)
    assert cli._split_parts("mon/run+1.mat") == "mon/run+1.mat"  # one file, + in its name
    assert cli._split_parts("mon/run+1.mat+tue/run2.mat") == ["mon/run+1.mat", "tue/run2.mat"]
    with pytest.raises(LogFormatError, match="no split at"):
        cli._split_parts("mon/run+2.mat")


@pytest.fixture(scope="module")
def npz(tmp_path_factory, two_sessions):
    p = tmp_path_factory.mktemp("npz") / "mon.npz"
    hwlog.save(two_sessions[0], p)
    return p


@pytest.mark.slow
def test_unconverged_fit_exits_1_and_says_so_last(npz, tmp_path, capsys):
    out = tmp_path / "fit.toml"
    argv = ["fit", str(npz), "--out", str(out), "--structure", "report", "--max-iter", "1",
            "--no-hover"]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert "did not converge" in err[-1] and "--accept-unconverged" in err[-1]
    assert not out.exists()  # an untrusted fit writes nothing
    assert cli.main(argv + ["--accept-unconverged"]) == 0
    assert "accepted" in capsys.readouterr().err.strip().splitlines()[-1]
    assert "converged = false" in out.read_text()  # accepted: written, and it says so


@pytest.mark.slow
def test_arm_rotation_off_and_the_dataset_from_the_cli(mats, tmp_path, capsys):
    f = mats / "one.toml"
    f.write_text('[[logs]]\nsession = "mon"\nlayout = "ksteinsland_part1"\n'
                 'files = ["mon/*.mat"]\n')
    out = tmp_path / "fit.toml"
    rc = cli.main(["fit", "--dataset", str(f), "--out", str(out), "--structure", "report",
                   "--arm-rotation", "off", "--no-hover", "--prior", "off"])
    assert rc == 0, capsys.readouterr().err
    fitted = params.load(out)
    assert fitted.k_cf == 0.0  # the report's eq. 2 without the arm's rotation
    assert cli.main(["fit", "--out", str(out)]) == 2  # neither logs nor a dataset
    assert "needs log files or --dataset" in capsys.readouterr().err


def test_validate_takes_a_preset(npz, capsys):
    assert cli.main(["validate", "--params", "heli_3_10", str(npz)]) == 0
    assert "heli_3_10" in capsys.readouterr().out


@pytest.mark.parametrize("session_offsets", [False, True])
def test_offset_jacobian_matches_differences_across_sessions(session_offsets):
    """The offset columns of the Jacobian, one shared or one per session, against differences."""
    logs = [synthetic.make_log(TRUTH, duration=3.0, seed=s) for s in (1, 2)]
    logs[0].meta["session"], logs[1].meta["session"] = "a", "b"
    cfg = problem.FitConfig(session_offsets=session_offsets, segment_s=0.5)
    pb = problem._Problem(TRUTH, fitting.experiments(logs), cfg)
    z, x0 = pb.z_of(pb.theta0), pb.seg.x0_guess
    r, _, _, jz, _ = pb.residuals(z, x0, True)
    cols = [j for j, k in enumerate(pb.free) if k.startswith("e_offset")]
    assert len(cols) == (2 if session_offsets else 1)
    for j in cols:
        dz = np.zeros_like(z)
        dz[j] = 1e-6
        fd = ((pb.residuals(z + dz, x0, False)[0] - pb.residuals(z - dz, x0, False)[0])
              / 2e-6).reshape(r.shape)
        # exact sensitivities vs central differences of step 1e-6: agree to 1e-6 relative
        assert np.abs(fd - jz[..., j]).max() <= 1e-6 * np.abs(fd).max()
