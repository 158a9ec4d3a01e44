"""heli-estimate: noise and filter subcommands, exit codes, atomic outputs."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.io

from estimation.cli import main

TASK1 = "KSteinsland/4_kalman_filter/task_1"
TASK3 = "KSteinsland/4_kalman_filter/task_3/data_encoder_mse"


@pytest.fixture
def fake_task1(tmp_path, rng):
    """A log in the task_1 layout: white noise held like the rig's 390 Hz IMU."""
    n = 6000
    t = np.arange(n) * 0.002
    held = np.repeat(rng.normal(scale=0.01, size=(n, 5)), 1, axis=0)
    held[1::4] = held[0::4][: held[1::4].shape[0]]  # every 4th tick repeats the last sample
    data = np.vstack([t, held.T])
    path = tmp_path / "imu.mat"
    scipy.io.savemat(path, {"data": data})
    return path


def test_noise_on_synthetic_log(fake_task1, tmp_path, capsys):
    js, png = tmp_path / "n.json", tmp_path / "psd.png"
    rc = main(["noise", str(fake_task1), "--layout", "ksteinsland_task1_imu",
               "--plot", str(png), "--json-out", str(js)])
    assert rc == 0
    out = json.loads(js.read_text())
    R = np.array(out["R"])
    # white noise of 0.01 std per signal: R = 1e-4 I within sampling error (4500 samples)
    np.testing.assert_allclose(np.diag(R), 1e-4, rtol=0.1)
    assert png.stat().st_size > 1000
    assert "white" in capsys.readouterr().out


def test_missing_log_exit_2(tmp_path, capsys):
    out = tmp_path / "x.json"
    rc = main(["noise", str(tmp_path / "none.mat"), "--layout", "ksteinsland_task1_imu",
               "--json-out", str(out)])
    assert rc == 2
    assert "not found" in capsys.readouterr().err
    assert not out.exists()  # no half-written output


def test_filter_needs_encoders_exit_2(fake_task1, capsys):
    rc = main(["filter", str(fake_task1), "--layout", "ksteinsland_task1_imu",
               "--params", "heli_3_10"])
    assert rc == 2
    assert "missing" in capsys.readouterr().err


@pytest.mark.realdata
def test_bad_q_exit_2(real_data, capsys):
    f = sorted((real_data / TASK3).glob("*.mat"))[0]
    rc = main(["filter", str(f), "--layout", "ksteinsland_task3_kalman", "--params",
               "heli_3_10", "--q", "1", "1", "1", "1", "1", "-1"])
    assert rc == 2 and "--q" in capsys.readouterr().err


def test_bad_usage_exit_2(capsys):
    assert main(["filter"]) == 2


@pytest.mark.realdata
def test_filter_on_rig_log(real_data, tmp_path, capsys):
    f = sorted((real_data / TASK3).glob("*.mat"))[0]
    js, png = tmp_path / "f.json", tmp_path / "f.png"
    rc = main(["filter", str(f), "--layout", "ksteinsland_task3_kalman", "--params",
               "heli_3_10", "--json-out", str(js), "--plot", str(png)])
    assert rc == 0
    out = json.loads(js.read_text())
    k, r = np.array(out["rmse_kalman"]), np.array(out["rmse_raw"])
    assert np.all(k[:4] < r[:4])
    assert png.exists()
    assert "RMSE kalman" in capsys.readouterr().out


@pytest.mark.realdata
def test_subprocess_noise(real_data, tmp_path):
    js = tmp_path / "g.json"
    proc = subprocess.run([sys.executable, "-m", "estimation.cli", "noise",
                           str(real_data / TASK1 / "R_d_ground.mat"), "--layout",
                           "ksteinsland_task1_ground", "--json-out", str(js)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(js.read_text())
    assert 385 < out["rate_hz"] < 395


@pytest.mark.realdata
def test_diverged_filter_exit_1(real_data, monkeypatch, capsys, tmp_path):
    from estimation import offline

    real = offline.filter_log

    def diverging(*a, **kw):
        s = real(*a, **kw)
        s.run.x[5] = np.nan
        return s

    monkeypatch.setattr(offline, "filter_log", diverging)
    f = sorted((real_data / TASK3).glob("*.mat"))[0]
    js = tmp_path / "f.json"
    rc = main(["filter", str(f), "--layout", "ksteinsland_task3_kalman", "--params",
               "heli_3_10", "--json-out", str(js)])
    assert rc == 1 and "diverged" in capsys.readouterr().err
    assert not js.exists()
