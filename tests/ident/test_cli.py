"""heli-ident in process (exit codes, outputs, nothing written on bad input) and once for real."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.io

from hw import log as hwlog
from hw import params
from ident import cli, synthetic


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    truth = synthetic.synthetic_rig()
    paths = []
    for s in (1, 2):
        p = d / f"syn{s}.npz"
        hwlog.save(synthetic.make_log(truth, duration=12.0, seed=s), p)
        paths.append(p)
    return paths


def test_fit_writes_params_report_and_json(logs, tmp_path, capsys):
    out, rep = tmp_path / "fit.toml", tmp_path / "rep"
    rc = cli.main(["fit", str(logs[0]), "--rig", "heli_3_10", "--out", str(out),
                   "--report", str(rep), "--json", "--structure", "lag+pendulum+coulomb",
                   "--no-hover"])
    assert rc == 0
    fitted = params.load(out)  # every other command reads it with --params
    truth = synthetic.synthetic_rig()
    summary = json.loads(capsys.readouterr().out)
    kf = summary["estimates"]["Kf"]
    assert fitted.Kf == kf["value"]
    # 12 s of noisy data, the true structure: the estimate lies within 4 standard errors
    assert abs(kf["value"] - truth.Kf) < 4 * kf["std_err"]
    assert set(summary["estimates"]) == set(summary["free"])
    assert summary["estimates"]["Kf"]["ci95"][0] < summary["estimates"]["Kf"]["ci95"][1]
    assert (rep / "stats.json").exists() and list(rep.glob("*.png"))
    text = out.read_text()
    assert "[std_err]" in text and "[provenance]" in text


def test_validate_prints_table_1_beside(logs, tmp_path, capsys):
    out = tmp_path / "fit.toml"
    params.save(synthetic.synthetic_rig(), out)
    rc = cli.main(["validate", "--params", str(out), str(logs[1]), "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    # the truth predicts its own log far better than Table 1
    assert res["pooled"]["ahead_change"]["p"] > res["reference_pooled"]["ahead_change"]["p"]
    rc = cli.main(["validate", "--params", str(out), str(logs[1])])
    assert rc == 0
    assert "Table 1" in capsys.readouterr().out


def test_bad_inputs_exit_2_and_write_nothing(tmp_path, capsys):
    out = tmp_path / "fit.toml"
    m = np.zeros((10, 1000))
    m[0] = np.arange(1000) * 0.002
    m[6, 10] = np.nan
    bad = tmp_path / "bad.mat"
    scipy.io.savemat(bad, {"data": m})
    rc = cli.main(["fit", str(bad), "--layout", "ksteinsland_part1", "--out", str(out)])
    assert rc == 2
    assert "signal 'p': non-finite" in capsys.readouterr().err
    assert cli.main(["fit", str(tmp_path / "none.mat"), "--layout", "ksteinsland_part1",
                     "--out", str(out)]) == 2
    assert cli.main(["fit", str(bad), "--layout", "no_such_layout", "--out", str(out)]) == 2
    assert cli.main(["fit", str(bad), "--out", str(out)]) == 2  # a .mat needs a layout
    assert cli.main(["fit", "--bogus"]) == 2
    assert not out.exists()
    assert not list(tmp_path.glob(".fit.toml*"))  # no temp file left behind


def test_unknown_free_parameter_is_bad_input(logs, tmp_path, capsys):
    out = tmp_path / "fit.toml"
    rc = cli.main(["fit", str(logs[0]), "--out", str(out), "--free", "Kf,l_c"])
    assert rc == 2 and "cannot fit ['l_c']" in capsys.readouterr().err
    assert not out.exists()


def test_real_subprocess_validate(logs, tmp_path):
    out = tmp_path / "truth.toml"
    params.save(synthetic.synthetic_rig(), out)
    proc = subprocess.run([sys.executable, "-m", "ident.cli", "validate", "--params", str(out),
                           str(logs[0])], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "pooled" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "ident.cli", "validate", "--params",
                           str(tmp_path / "missing.toml"), str(logs[0])],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "not found" in proc.stderr


def test_help_exits_0(capsys):
    assert cli.main(["--help"]) == 0
    assert cli.main(["fit", "--help"]) == 0
    assert "heli-ident fit" in capsys.readouterr().out


@pytest.mark.slow
def test_demo_fit_writes_and_recovers(tmp_path):
    import ident

    res = ident.demo_fit(tmp_path / "demo")
    assert (tmp_path / "demo" / "fit.toml").exists()
    assert (tmp_path / "demo" / "report" / "stats.json").exists()
    truth = synthetic.synthetic_rig()
    est = res.stats.by_name()
    for name in ("Kf", "J_p", "J_e", "tau_m"):
        # two 30 s noisy logs of the true structure: within 4 standard errors
        assert abs(est[name].value - getattr(truth, name)) < 4 * est[name].std_err, name


@pytest.mark.parametrize("value", ["0", "-1", "fast"])
def test_bad_travel_rate_is_bad_input(logs, tmp_path, capsys, value):
    out = tmp_path / "fit.toml"
    rc = cli.main(["fit", str(logs[0]), "--out", str(out), "--max-travel-rate", value])
    assert rc == 2 and not out.exists()
    assert "positive number" in capsys.readouterr().err
