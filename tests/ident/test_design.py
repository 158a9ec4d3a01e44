"""Experiment design: plans, the Fisher information, the search, the CLI, and the benefit."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io

from hw import params
from hw.errors import ConfigError
from ident import cli, synthetic
from ident import design as dz
from mpc import baseline

FREE = ("Kf", "J_p", "J_e", "J_lambda", "e_offset", "d_p", "d_e", "d_lambda", "tau_m",
        "k_pitch", "k_elev")


@pytest.fixture(scope="module")
def truth():
    return synthetic.synthetic_rig(friction=False)


@pytest.fixture(scope="module")
def loop(truth):
    return baseline.LQRI(truth)


def test_plan_references_hold_each_level_for_its_segment():
    plan = dz.Plan((0.2, -0.1, 0.0), (0.0, 0.05, -0.05), seg_s=2.0, lead_s=1.0)
    assert plan.duration == 7.0
    t, r = plan.sample()
    for i, (p, ed) in enumerate(zip(plan.p_levels, plan.e_dot_levels, strict=True)):
        m = (t >= 1.0 + 2.0 * i + 1e-9) & (t < 1.0 + 2.0 * (i + 1) - 1e-9)
        # the levels as sums of steps: exact to float rounding
        np.testing.assert_allclose(r[m, 0], p, atol=1e-15)
        np.testing.assert_allclose(r[m, 1], ed, atol=1e-15)
    assert np.all(r[t < 1.0] == 0.0)
    assert plan.with_segment(1, 0.3, 0.1).p_levels == (0.2, 0.3, 0.0)
    with pytest.raises(ConfigError, match="as many"):
        dz.Plan((0.1,), (0.0, 0.0))


def test_information_is_symmetric_and_scales_with_the_noise(truth, loop):
    log = dz.fly(dz.part1_like(11.0), truth, loop)
    info = dz.information(truth, log, FREE)
    np.testing.assert_allclose(info, info.T, rtol=1e-9, atol=1e-9 * np.abs(info).max())
    assert np.linalg.eigvalsh(info).min() > 0
    # Gaussian noise: the information goes as 1 / sigma^2 (closed form)
    np.testing.assert_allclose(dz.information(truth, log, FREE, sigma=2e-3), info / 4,
                               rtol=1e-10)
    with pytest.raises(ConfigError, match="cannot design"):
        dz.information(truth, log, ("J_x",))


def test_held_elevation_leaves_the_elevation_terms_weak_and_the_search_pins_them(truth, loop):
    start = dz.part1_like(11.0)  # 4 segments of 2.5 s
    first = dz.evaluate(start, truth, loop, FREE)
    assert first.ok
    sd = dict(zip(FREE, dz.relative_sd(first.info), strict=True))
    # pitch steps alone: the pitch terms are pinned to < 1 %, the elevation spring is not
    assert sd["J_p"] < 0.01 and sd["k_elev"] > 10 * sd["J_p"]
    des = dz.optimize(truth, loop, FREE, start=start, sweeps=1, p_levels=(-0.15, 0.15),
                      e_dot_levels=(-0.1, 0.0, 0.1))
    assert des.best.value > des.start.value
    assert dz.within(des.best.log, truth, dz.Limits())[0]
    sd1 = dict(zip(FREE, dz.relative_sd(des.best.info), strict=True))
    # moving the elevation through the envelope pins the spring and the offset (measured
    # 20x and more on the full-length plan); a factor 3 on this 11 s one
    assert sd1["k_elev"] < sd["k_elev"] / 3 and sd1["e_offset"] < sd["e_offset"] / 3
    env = dz.coverage(des.best.log)
    assert env["elevation_rad"][1] - env["elevation_rad"][0] > 0.2


def test_criteria_and_limits():
    info = np.diag([4.0, 1.0, 9.0])
    assert dz.criterion(info, "D") == pytest.approx(np.log(36.0))
    assert dz.criterion(info, "E") == pytest.approx(1.0)
    with pytest.raises(ConfigError, match="criterion"):
        dz.criterion(info, "A")


def test_cli_design_writes_a_simulink_plan(truth, tmp_path, capsys):
    toml = tmp_path / "model.toml"
    params.save(truth, toml)
    out = tmp_path / "plan"
    rc = cli.main(["design", "--params", str(toml), "--out", str(out), "--duration", "6",
                   "--sweeps", "1", "--free", "Kf,J_e,e_offset,k_elev", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    mat = scipy.io.loadmat(out / "plan.mat")
    rows = mat["plan"]
    assert rows.shape[0] == 3 and np.all(np.diff(rows[0]) > 0)  # From File: [t; p; e_dot]
    np.testing.assert_array_equal(mat["plan_ts"], rows.T)
    csv = np.loadtxt(out / "plan.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(csv, rows.T, rtol=1e-5, atol=1e-9)  # 6 significant digits
    # the levels written are the plan's, segment by segment
    t = rows[0]
    for i, p in enumerate(summary["p_ref_rad"]):
        k = np.searchsorted(t, 1.0 + 2.5 * i + 1.25)
        assert rows[1, k] == pytest.approx(p)
    assert (out / "plan.png").exists() and (out / "plan.json").exists()
    assert summary["value"]["designed"] >= summary["value"]["start"]
    # a folder helilab did not write is never replaced
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    assert cli.main(["design", "--params", str(toml), "--out", str(other), "--duration",
                     "6"]) == 2
    assert "not a plan folder" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "keep"
    assert cli.main(["design", "--params", str(toml), "--out", str(out),
                     "--e-range", "0.4,-0.4"]) == 2
