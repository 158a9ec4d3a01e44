"""heli-sim: in-process runs, bad input, and one real subprocess."""

import json
import subprocess
import sys

import numpy as np

from hw import log as hlog
from hw import params
from mpc import simcli


def test_run_writes_log_plot_summary(tmp_path, capsys):
    out = tmp_path / "run"
    rc = simcli.main(["--controller", "lqri", "--scenario", "pitch-step", "--duration", "6",
                      "--out", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["controller"] == "lqri"
    log = hlog.load(out / "log.npz")
    assert log.n == 3000 and log.units["p"] == "rad"
    assert (out / "plot.png").stat().st_size > 10_000
    # the 17.2 deg step is reached within 1 deg by the end of a 6 s run
    assert abs(log["p"][-1] - log["p_ref"][-1]) < np.radians(1.0)
    assert summary["iae"]["x_p"] > 0 and summary["overshoot"] < 0.2


def test_params_file_and_csv(tmp_path):
    f = tmp_path / "plant.toml"
    params.save(params.preset("heli_3_10").with_(tau_m=0.1), f)
    out = tmp_path / "csv"
    rc = simcli.main(["--controller", "pd", "--params", str(f), "--design", "heli_3_10",
                      "--duration", "2", "--format", "csv", "--out", str(out)])
    assert rc == 0
    log = hlog.load(out / "log.csv")
    assert "x_vf" in log  # the lagged plant carries its motor states into the log


def test_bad_input_exit_2_and_no_output(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(params.to_toml(params.preset("report_2019")).replace("m_c = 1.92", "m_c = -1"))
    out = tmp_path / "none"
    rc = simcli.main(["--params", str(f), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "bad.toml: RigParams.m_c must be > 0" in err
    assert not out.exists()
    assert simcli.main(["--duration", "-1", "--out", str(out)]) == 2
    assert simcli.main(["--controller", "nope", "--out", str(out)]) == 2


def test_subprocess(tmp_path):
    out = tmp_path / "sub"
    proc = subprocess.run([sys.executable, "-m", "mpc.simcli", "--duration", "1", "--out",
                           str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (out / "summary.json").exists()


def test_estimator_in_the_loop(tmp_path, capsys):
    rc = simcli.main(["--controller", "lqri", "--estimator", "kalman", "--duration", "4",
                      "--out", str(tmp_path / "kf"), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    log = hlog.load(tmp_path / "kf" / "log.npz")
    assert "p_hat" in log and "imu_gx" in log
    # the filter tracks the encoder pitch within 1 deg once it has converged
    late = log.t > 1.0
    assert np.max(np.abs(log["p_hat"][late] - log["p"][late])) < np.radians(1.0)
    assert summary["estimator"] == "kalman"


def test_mpc_and_travel(tmp_path, capsys):
    assert simcli.main(["--controller", "mpc", "--duration", "3", "--out",
                        str(tmp_path / "mpc"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mpc"]["steps"] == 1500  # one QP per 2 ms step
    assert simcli.main(["--controller", "travel-lqr", "--scenario", "travel-step",
                        "--duration", "8", "--out", str(tmp_path / "tr"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert "x_lambda" in summary["iae"]
    # a travel controller on a pitch scenario is a usage error
    assert simcli.main(["--controller", "travel-mpc", "--out", str(tmp_path / "x")]) == 2
