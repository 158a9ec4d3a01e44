"""heli-ctrl export, and the C controllers behind heli-sim / heli-compare --controller."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mpc import cli as compare_cli
from mpc import ctrlcli, simcli


def test_export_writes_a_tree_that_builds(tmp_path, capsys):
    out = tmp_path / "lqri"
    assert ctrlcli.main(["export", "--controller", "lqri", "--estimator", "kalman",
                         "--out", str(out)]) == 0
    for f in ("heli_ctrl.h", "heli_ctrl.c", "heli_ctrl_data.c", "Makefile",
              "libheli_ctrl.a", "libheli_ctrl.so"):
        assert (out / f).is_file(), f
    info = json.loads((out / "export.json").read_text())
    assert info["controller"] == "lqri" and info["estimator"] == "kalman"
    assert "wrote" in capsys.readouterr().out
    # the plain make build, as documented
    subprocess.run(["make", "-s", "clean"], cwd=out, check=True)
    subprocess.run(["make", "-s"], cwd=out, check=True, capture_output=True)
    assert (out / "libheli_ctrl.a").is_file()


def test_bad_input_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    cases = [["--params", str(tmp_path / "missing.toml")], ["--out", str(tmp_path / "file")],
             ["--fmu", str(tmp_path / "ctrl.zip")], ["--p-max", "-1"]]
    for extra in cases:
        argv = ["export", "--controller", "mpc", "--out", str(tmp_path / "o")] + extra
        assert ctrlcli.main(argv) == 2, extra
        err = capsys.readouterr().err.strip()
        assert err.startswith("heli-ctrl:") and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()  # nothing half-written
    (tmp_path / "theirs").mkdir()
    (tmp_path / "theirs" / "notes.txt").write_text("mine")
    assert ctrlcli.main(["export", "--controller", "lqr", "--out",
                         str(tmp_path / "theirs")]) == 2
    assert (tmp_path / "theirs" / "notes.txt").read_text() == "mine"
    assert ctrlcli.main(["--help"]) == 0


def test_subprocess_export(tmp_path):
    out = tmp_path / "lqr"
    proc = subprocess.run([sys.executable, "-m", "mpc.ctrlcli", "export", "--controller", "lqr",
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (out / "libheli_ctrl.so").is_file()


def test_heli_sim_runs_the_c_lqri_like_the_python_one(tmp_path):
    for name in ("lqri", "lqri-c"):
        assert simcli.main(["--controller", name, "--duration", "3", "--out",
                            str(tmp_path / name), "--json"]) == 0
    a = json.loads((tmp_path / "lqri" / "summary.json").read_text())
    b = json.loads((tmp_path / "lqri-c" / "summary.json").read_text())
    assert abs(a["iae"]["x_p"] - b["iae"]["x_p"]) < 1e-9  # same loop, same law


def test_heli_compare_with_the_c_lqri(tmp_path):
    assert compare_cli.main(["--scenarios", "pitch_step", "--controller", "lqri-c",
                             "--out", str(tmp_path), "--quiet"]) == 0
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert "pitch_step" in json.dumps(data)


@pytest.mark.slow
def test_export_and_compare_the_lean_mpc(tmp_path, capsys):
    """heli-ctrl export --mpc-design lean writes the 8 x 12 QP; heli-compare flies the
    lean C MPC (and names the design in its metrics)."""
    out = tmp_path / "lean"
    assert ctrlcli.main(["export", "--controller", "mpc", "--mpc-design", "lean",
                         "--out", str(out)]) == 0
    assert "QP 8 variables x 12 rows" in capsys.readouterr().out
    info = json.loads((out / "export.json").read_text())
    assert info["mpc"]["blocks"] == [10, 40, 150]
    assert (out / "libheli_ctrl.so").is_file()
    assert ctrlcli.main(["export", "--controller", "mpc", "--mpc-design", "lean",
                         "--block", "5", "--out", str(tmp_path / "no")]) == 2
    assert "--mpc-design lean has its own" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()
    res = tmp_path / "cmp"
    assert compare_cli.main(["--scenarios", "pitch_step", "--mpc-design", "lean",
                             "--controller", "mpc-c", "--out", str(res), "--quiet"]) == 0
    meta = json.loads((res / "metrics.json").read_text())
    assert "lean: 3 blocks of 10, 40, 150 steps" in json.dumps(meta)


@pytest.mark.slow
def test_heli_compare_flies_the_shaped_c_controllers():
    """heli-compare --controller mpc-c --controller lqri-c: on pitch_erate_large, where
    the envelope shapes the LQR+I's elevation-rate reference, the C runs equal the
    Python ones (the bounds of tests/cexport/test_linear.py and test_mpc.py)."""
    from hw.params import preset
    from hw.sim import run
    from mpc import scenarios as S
    from mpc.baseline import LQRI
    from mpc.compare import LQR, MPC, run_scenario
    from mpc.envelope import unshaped

    design = preset("report_2019")
    sc = S.SCENARIOS["pitch_erate_large"]
    py = run_scenario(sc, design, S.perturbed(design))
    c = run_scenario(sc, design, S.perturbed(design), c_code=("mpc-c", "lqri-c"))
    for name, tol in ((LQR, 1e-12), (MPC, 1e-6)):
        a, b = py.logs[name], c.logs[name]
        np.testing.assert_allclose(np.column_stack([b["Vf"], b["Vb"]]),
                                   np.column_stack([a["Vf"], a["Vb"]]), rtol=0, atol=tol)
    assert c.lqr_name == "CController" and py.lqr_name == "LQRI"
    # the shaping does act here: the law alone flies another run (1.06 V apart measured)
    plant = S.plant_for(sc, design, S.perturbed(design))
    bare = run(plant, unshaped(LQRI(design.with_(e_offset=plant.e_offset))),
               sc.run_config(plant))
    a = py.logs[LQR]
    assert np.max(np.abs(np.column_stack([bare["Vf"], bare["Vb"]]).clip(plant.v_min, plant.v_max)
                         - np.column_stack([a["Vf"], a["Vb"]]))) > 0.5
