"""Scenarios, metrics, the travel loop and the heli-compare CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hw import params, sim
from hw import references as R
from hw.errors import ConfigError
from hw.log import Log
from mpc import scenarios as S
from mpc.cli import main
from mpc.compare import LQR, MPC, run_scenario
from mpc.metrics import score
from mpc.report import check
from mpc.travel import TravelLQR, travel_mpc


def _log(y, r, vf=None, vb=None, p=None, e=None, dt=0.002):
    n = y.size
    z = np.zeros(n)
    sig = {"x_y": y, "y_ref": r, "Vf": z + 3.0 if vf is None else vf,
           "Vb": z + 3.0 if vb is None else vb, "x_p": z if p is None else p,
           "x_e": z if e is None else e}
    return Log(np.arange(n) * dt, sig, {}, {})


def test_metrics_on_a_known_response(report):
    # first-order response to a unit step at t = 1 s: y = 1 - exp(-(t - 1) / tau)
    dt, tau = 0.002, 0.5
    t = np.arange(0, 6, dt)
    r = np.where(t >= 1.0, 1.0, 0.0)
    y = np.where(t >= 1.0, 1.0 - np.exp(-(t - 1.0) / tau), 0.0)
    vb = np.where((t > 1.0) & (t < 1.5), 6.0, 3.0)  # 0.5 s beyond the 5 V clamp
    m = score(_log(y, r, vb=vb, p=0.6 * r), report, (("x_y", "y_ref"),), 0.5, (-0.4, 0.4))
    # closed forms: IAE = tau (1 - exp(-5/tau)), 5 % settling = tau ln 20; dt-level accuracy
    assert m.iae["x_y"] == pytest.approx(tau * (1 - np.exp(-5 / tau)), abs=2 * dt)
    assert m.settling == pytest.approx(tau * np.log(20), abs=2 * dt)
    assert m.overshoot == 0.0
    assert m.sat_time == pytest.approx(0.5, abs=2 * dt)
    assert m.p_violation == pytest.approx(0.1, abs=1e-12)
    assert m.ss_error == pytest.approx(0.0, abs=1e-3)  # exp(-8) after 4 s


def test_select_and_errors():
    assert [s.name for s in S.select("all")] == list(S.SCENARIOS)
    assert [s.name for s in S.select("pitch_step, kalman")] == ["pitch_step", "kalman"]
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        S.select("pitch_step,nope")


def test_perturbed_differs_from_the_design(report):
    o = S.perturbed(report)
    assert o.Kf == pytest.approx(0.92 * report.Kf) and o.d_e > 0 and o.name != report.name


def test_travel_lqr_saturates_its_pitch_command(report):
    c = TravelLQR(report, p_lim=0.3)
    x = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    assert c.pitch_command(x, np.array([0.0, 0.0, 10.0, 0.0])) == pytest.approx(0.3)
    assert c.pitch_command(x, np.array([0.0, 0.0, -10.0, 0.0])) == pytest.approx(-0.3)
    with pytest.raises(ConfigError, match="omega"):
        TravelLQR(report, omega=-1.0)


def test_travel_step_mpc_holds_the_pitch_limit(report):
    cfg = sim.RunConfig(duration=5.0, references=R.References(lam=R.step(3.0, 0.2)),
                        e0=-report.e_offset)
    m = sim.run(report, travel_mpc(report, p_max=0.4), cfg)
    q = sim.run(report, TravelLQR(report, p_lim=0.4), cfg)
    # soft margin 0.01 rad: intersample and the nonlinear plant
    assert np.max(np.abs(m.signals["x_p"])) < 0.4 + 0.01
    assert np.max(np.abs(q.signals["x_p"])) > 0.4 + 0.01  # the cascade overshoots its p_c
    # both are heading to 3 rad, the MPC is not slower on the way
    assert m.signals["x_lambda"][-1] > 0.9 * q.signals["x_lambda"][-1]


def test_run_scenario_pitch_step(report):
    res = run_scenario(S.SCENARIOS["pitch_step"], report, S.perturbed(report))
    assert set(res.metrics) == {MPC, LQR} and res.lqr_name == "LQRI"
    # nothing active: within 5 % on IAE (move blocking vs the continuous design)
    assert res.primary_iae(MPC) == pytest.approx(res.primary_iae(LQR), rel=0.05)
    assert res.mpc_timing["steps"] == 3000
    assert res.mpc_timing["fallback_lqr"] == 0
    c = check(res)
    assert c["kind"] == "inactive" and c["ok"]


def test_cli_writes_everything(tmp_path, report):
    fit = tmp_path / "fit.toml"
    params.save(S.perturbed(report), fit)
    out = tmp_path / "out"
    rc = main(["--params", str(fit), "--scenarios", "pitch_step", "--out", str(out), "--quiet"])
    assert rc == 0
    for f in ("metrics.md", "metrics.json", "index.html", "pitch_step.png"):
        assert (out / f).stat().st_size > 0
    data = json.loads((out / "metrics.json").read_text())
    row = data["scenarios"][0]
    assert row["scenario"] == "pitch_step" and set(row["metrics"]) == {"MPC", "LQR"}
    assert row["mpc_timing"]["steps"] == 3000
    assert "pitch_step.png" in (out / "index.html").read_text()
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temp files


@pytest.mark.parametrize("argv,msg", [
    (["--scenarios", "bogus"], "unknown scenario"),
    (["--params", "/nonexistent/fit.toml"], "not found"),
    (["--p-max", "-1"], "--p-max"),
])
def test_cli_bad_input_exit_2(tmp_path, capsys, argv, msg):
    out = tmp_path / "o"
    assert main([*argv, "--out", str(out)]) == 2
    assert msg in capsys.readouterr().err
    assert not out.exists()  # nothing written on bad input


def test_cli_subprocess_json(tmp_path):
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "mpc.cli", "--scenarios", "erate_steps",
                        "--out", str(out), "--json", "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)
    assert data["scenarios"][0]["scenario"] == "erate_steps"
