"""Closed-loop replay: a simulated LQR / LQR+I log replayed on its own plant comes back whole."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.io

from hw import params, sim
from hw import references as R
from hw.errors import ConfigError, LogFormatError
from mpc import baseline, simcli
from mpc import replay as rp

Q3 = np.diag([100.0, 1.0, 10.0])
Q5 = np.diag([100.0, 1.0, 1.0, 5.0, 1.0])
R2 = np.eye(2)


@pytest.fixture(scope="module")
def plant():
    # hovers at 8 V level: the group's 7.5 V lifts it off a table at -0.5 rad true
    return params.preset("heli_3_10").with_(d_e=0.2, d_lambda=0.05)


def _flight(plant, ctrl, seconds=8.0):
    refs = R.References(p=R.step(0.2, 2.0) + R.step(-0.4, 5.0), e_dot=R.step(0.05, 3.0))
    cfg = sim.RunConfig(duration=seconds, references=refs, e0=-0.5, name="flight")
    log = sim.run(plant, ctrl, cfg)
    assert log.meta["compiled_loop"]  # the replay runs the Python loop: two paths
    return log


def _gamma_zeta(log, ctrl) -> dict:
    """The LQR+I's integral states along a log, as the rig logs them (forward Euler)."""
    w = np.column_stack([log[s] for s in sim.MEAS_NAMES + R.REF_NAMES])
    z = np.vstack([np.zeros((1, 2)), np.cumsum(w @ ctrl.law.B.T, axis=0)[:-1]])
    return {"gamma": z[:, 0], "zeta": z[:, 1]}


def test_group_design_has_the_groups_hover_voltage():
    d = rp.group_design(7.5)
    assert math.isclose(d.Vs0, 7.5, rel_tol=1e-12)
    t1 = params.preset("report_2019")
    # eq. (7b): Kf scales as 1 / Vs0 with the geometry fixed
    assert math.isclose(d.Kf, t1.Kf * t1.Vs0 / 7.5, rel_tol=1e-12)
    assert (d.J_p, d.J_e) == (t1.J_p, t1.J_e)
    with pytest.raises(ConfigError, match="linear-thrust"):
        rp.group_design(7.5, t1.with_(Kf2=0.01))


def test_weights_from_file_names():
    q, r = rp.weights_from_name("17-Oct-2020-15-10-18-Q-100,1,10-R-1,1.mat")
    np.testing.assert_array_equal(np.diag(q), [100, 1, 10])
    np.testing.assert_array_equal(np.diag(r), [1, 1])
    q, _ = rp.weights_from_name("x/17-Oct-2020-16-50-37-Q-150,1,500,5,1-R-10,1.mat")
    assert q.shape == (5, 5)
    assert rp.weights_from_name("17-Oct-2020-13-19-15-mag-5-25.mat") is None


@pytest.mark.parametrize("kind", ["lqr", "lqri"])
def test_replay_on_the_true_plant_reproduces_the_log(plant, kind):
    ctrl = rp.make_controller(kind, rp.group_design(7.5), Q3 if kind == "lqr" else Q5, R2)
    log = _flight(plant, ctrl)
    if kind == "lqri":
        from hw.log import Log

        log = Log(log.t, dict(log.signals) | _gamma_zeta(log, ctrl), dict(log.units), log.meta)
    chk = rp.command_check(log, ctrl)
    # the same law on the same signals: float rounding only
    np.testing.assert_allclose(chk.rms, 0.0, atol=1e-9)
    res = rp.replay(log, plant, ctrl, kind=kind)
    # compiled and Python loop of one plant, controller and references: the same run
    # (the references are re-sampled by interpolation at the same instants)
    for s in ("p", "e", "lambda", "Vs", "Vd"):
        assert res.fit[s] > 99.99, (s, res.fit[s])
    assert res.n == log.n


def test_a_plant_error_shows_in_the_replay_not_in_the_command_check(plant):
    ctrl = rp.make_controller("lqr", rp.group_design(7.5), Q3, R2)
    log = _flight(plant, ctrl)
    weak = plant.with_(Kf=0.95 * plant.Kf)
    res = rp.replay(log, weak, ctrl)
    np.testing.assert_allclose(res.check.rms, 0.0, atol=1e-9)  # the law is right
    # 5 % less thrust: hover at a lower elevation, the loop settles elsewhere
    assert res.fit["e"] < 90.0
    assert res.fit["p"] > 90.0  # pitch is held by its own loop
    other = rp.make_controller("lqr", rp.group_design(7.5), np.diag([10.0, 1.0, 10.0]), R2)
    # a law with other weights misses the logged commands
    assert rp.command_check(log, other).rel.max() > 0.05


def test_table_holds_the_head(plant):
    ctrl = rp.make_controller("lqr", rp.group_design(7.5), Q3, R2)
    log = _flight(plant, ctrl)
    heavy = plant.with_(Kf=0.5 * plant.Kf)  # cannot lift off at 7.5 V
    res = rp.replay(log, heavy, ctrl)
    # the head stays on the table, never below it (encoder noise-free here)
    assert res.sim["e"].min() >= rp.rest_elevation(log) - 1e-9
    assert np.ptp(res.sim["e"]) < 0.05


def test_replay_refuses_a_log_that_starts_in_flight(plant):
    ctrl = rp.make_controller("lqr", rp.group_design(7.5), Q3, R2)
    log = _flight(plant, ctrl)
    late = log.slice(5.05, 8.0)  # in the pitch step
    with pytest.raises(LogFormatError, match="does not start at rest"):
        rp.replay(late, plant, ctrl)


def _write_mat(log, path, gamma_zeta=None):
    """A log in the ksteinsland_lqr(i) row layout (Vs_tilde = Vs - 7.5)."""
    rows = [log.t, log["p_ref"], log["e_dot_ref"], log["Vs"] - 7.5, log["Vd"], log["lambda"],
            log["lambda_dot"], log["p"], log["p_dot"], log["e"], log["e_dot"]]
    if gamma_zeta is not None:
        rows += [gamma_zeta["gamma"], gamma_zeta["zeta"]]
    scipy.io.savemat(path, {"data": np.vstack(rows)})


def test_cli_replay(plant, tmp_path, capsys):
    ctrl = rp.make_controller("lqr", rp.group_design(7.5), Q3, R2)
    log = _flight(plant, ctrl)
    good = tmp_path / "run-Q-100,1,10-R-1,1.mat"
    _write_mat(log, good)
    ptoml = tmp_path / "plant.toml"
    params.save(plant, ptoml)
    out = tmp_path / "out"
    rc = simcli.main(["replay", str(good), "--layout", "ksteinsland_lqr", "--params",
                      str(ptoml), "--out", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["logs"][0]["controller"] == "lqr"
    assert summary["logs"][0]["fit_percent"]["e"] > 99.9
    assert (out / "summary.json").exists() and (out / f"{good.stem}.png").exists()
    # the wrong weights: the law misses the logged commands, the job fails (exit 1)
    rc = simcli.main(["replay", str(good), "--layout", "ksteinsland_lqr", "--params",
                      str(ptoml), "--Q", "10,1,10"])
    assert rc == 1
    assert "misses the logged commands" in capsys.readouterr().err
    # no weights in the name and none given: bad input (exit 2), nothing written
    plain = tmp_path / "run.mat"
    _write_mat(log, plain)
    out2 = tmp_path / "out2"
    rc = simcli.main(["replay", str(plain), "--layout", "ksteinsland_lqr", "--params",
                      str(ptoml), "--out", str(out2)])
    assert rc == 2
    assert "give Q and R (--Q, --R)" in capsys.readouterr().err
    assert not out2.exists()
    assert simcli.main(["replay", str(good), "--layout", "ksteinsland_lqr", "--params",
                        str(ptoml), "--Q", "1,x"]) == 2


def test_lqri_designed_through_the_baseline_matches_eq_20():
    d = rp.group_design(7.5)
    ctrl = rp.make_controller("lqri", d, Q5, R2)
    ref = baseline.lqri_design(d, Q5, R2)
    np.testing.assert_array_equal(ctrl.design.K, ref.K)
