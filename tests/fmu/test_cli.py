"""heli-fmu in process (export, check, bad input) and one real subprocess run."""

from __future__ import annotations

import json
import subprocess
import sys

from hw import params
from hw.fmu.cli import main


def test_export_and_check_in_process(tmp_path, capsys):
    toml = tmp_path / "fit.toml"
    params.save(params.preset("heli_1_2").with_(d_p=0.02, name="fit"), toml)
    out = tmp_path / "heli.fmu"
    assert main(["export", "--params", str(toml), "--out", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["states"] == 6 and out.is_file()
    assert main(["check", str(out), "--json", "--duration", "0.5"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] and rep["max_dev_cs"] <= 1e-8 and rep["max_dev_me"] <= 1e-8
    assert rep["max_dev_imu"] <= 1e-8


def test_bad_input_exit_2(tmp_path, capsys):
    assert main(["export", "--params", str(tmp_path / "none.toml"),
                 "--out", str(tmp_path / "a.fmu")]) == 2
    assert "parameter file not found" in capsys.readouterr().err
    assert main(["check", str(tmp_path / "none.fmu")]) == 2
    assert main(["export", "--params", "report_2019"]) == 2  # --out missing
    assert not list(tmp_path.glob("*.fmu"))


def test_check_subprocess(heli_fmu):
    proc = subprocess.run([sys.executable, "-m", "hw.fmu.cli", "check", str(heli_fmu)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "Co-Simulation  max |x - x_sim|" in proc.stdout and proc.stdout.strip().endswith("ok")
    assert "IMU outputs    max |y - hw.imu|" in proc.stdout
