"""heli-sim's design options and design TOML, and the gains written for MATLAB."""

import math

import numpy as np
import pytest
import scipy.io

from hw import params
from hw.errors import ConfigError
from mpc import designfile, simcli

DESIGN = """\
params = "heli_3_10"
[pd]
poles = ["-3+1j", "-3-1j"]
[lqr]
Q = [50, 2, 20]
[mpc]
horizon = 1.0
block = 20
"""


def _mat(path):
    return scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One short PD run on a design TOML with an R given on the command line."""
    d = tmp_path_factory.mktemp("design")
    (d / "design.toml").write_text(DESIGN)
    rc = simcli.main(["--controller", "pd", "--design", str(d / "design.toml"),
                      "--duration", "1", "--lqr-r", "2,2", "--out", str(d / "run")])
    return rc, d


def test_gains_beside_the_toml_match_the_closed_forms(run):
    rc, d = run
    assert rc == 0
    m = _mat(d / "design.mat")
    rig = params.preset("heli_3_10")
    assert m["params"] == "heli_3_10"
    # eq. (10-11): s^2 + K1 K_pd s + K1 K_pp = (s + 3 - j)(s + 3 + j) = s^2 + 6 s + 10
    np.testing.assert_allclose(m["pd"].K_pp, 10 / rig.K1, rtol=1e-12)  # same formula, rounding
    np.testing.assert_allclose(m["pd"].K_pd, 6 / rig.K1, rtol=1e-12)
    # eq. (14) decouples into a pitch double integrator and an elevation-rate integrator:
    # LQR gains sqrt(q_p / r) on p and sqrt(q_edot / r) on e_dot (scalar Riccati)
    K = m["lqr"].K
    np.testing.assert_allclose(K[1, 0], math.sqrt(50 / 2), rtol=1e-8)  # Riccati solver tolerance
    np.testing.assert_allclose(K[0, 2], math.sqrt(20 / 2), rtol=1e-8)
    np.testing.assert_allclose(m["lqr"].R, 2 * np.eye(2))
    # F of eq. (19) gives unit steady-state gain: C (B K - A)^-1 B F = I
    lq = m["lqr"]
    dc = lq.C @ np.linalg.solve(lq.B @ K - lq.A, lq.B) @ lq.F
    np.testing.assert_allclose(dc, np.eye(2), atol=1e-9)  # inverse of a 2 x 2, rounding
    # horizon 1 s in blocks of 20 x 2 ms
    assert m["mpc"].n_blocks == 25 and m["mpc"].block == 20
    assert m["mpc"].K.shape == (2, 5) and m["mpc"].A.shape == (5, 5)
    # the MPC's unconstrained gain stabilizes its own lifted model
    assert np.max(np.abs(np.linalg.eigvals(m["mpc"].A - m["mpc"].B @ m["mpc"].K))) < 1


def test_the_controller_runs_the_design(run):
    _, d = run
    rig = params.preset("heli_3_10")
    des = designfile.from_args(simcli.build_parser().parse_args(
        ["--out", "x", "--lqri-q=10,1,10,1,10"]), str(d / "design.toml"))
    pd = simcli.make_controller("pd", rig, 0.002, des)
    assert pd.k_pp == pytest.approx(10 / rig.K1, rel=1e-12)
    lqri = simcli.make_controller("lqri", rig, 0.002, des)
    np.testing.assert_allclose(np.diag(lqri.design.P) > 0, True)
    assert lqri.design.K.shape == (2, 5)
    default = simcli.make_controller("lqri", rig, 0.002)
    assert not np.allclose(lqri.design.K, default.design.K)
    mpc = simcli.make_controller("mpc", rig, 0.002, des)
    assert mpc.cfg.n_blocks == 25 and mpc.cfg.block == 20


def test_options_alone_write_the_mat_into_out(tmp_path, capsys):
    rc = simcli.main(["--controller", "lqr", "--duration", "0.5", "--lqr-q", "10,1,10",
                      "--mpc-horizon", "0.5", "--out", str(tmp_path / "r")])
    assert rc == 0
    m = _mat(tmp_path / "r" / "design.mat")
    np.testing.assert_allclose(m["lqr"].K[1, 0], math.sqrt(10), rtol=1e-8)  # Riccati tolerance
    assert m["mpc"].n_blocks == 10  # 0.5 s / (25 x 2 ms)
    assert "design.mat" in capsys.readouterr().out


def test_a_foreign_mat_is_not_overwritten(tmp_path, capsys):
    (tmp_path / "design.toml").write_text(DESIGN)
    scipy.io.savemat(tmp_path / "design.mat", {"mine": np.arange(3.0)})
    before = (tmp_path / "design.mat").read_bytes()
    rc = simcli.main(["--controller", "lqr", "--design", str(tmp_path / "design.toml"),
                      "--duration", "0.5", "--out", str(tmp_path / "r")])
    assert rc == 2
    assert "not written by helilab" in capsys.readouterr().err
    assert (tmp_path / "design.mat").read_bytes() == before


@pytest.mark.parametrize(("text", "match"), [
    ("[lqr]\nQ = [1, 2]\n", r"\[lqr\] Q must be 3 finite numbers"),
    ("[pd]\npoles = [2, -2]\n", r"left half-plane"),
    ("[mpc]\nhorizon = -1\n", r"\[mpc\] horizon must be a finite number > 0"),
    ("[lqr]\nq = [1, 2, 3]\n", r"\[lqr\] has unknown key"),
    ("[lqri]\nR = [[1, 0], [0, -1]]\n", r"R must be positive definite"),
])
def test_bad_design_exit_2_naming_the_file(tmp_path, capsys, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    rc = simcli.main(["--controller", "lqri", "--design", str(f), "--duration", "0.5",
                      "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert str(f) in err or "bad.toml" in err
    with pytest.raises(ConfigError, match=match):
        designfile.gains(designfile.load(f), params.preset("heli_3_10"))
    assert not (tmp_path / "r").exists() and not (tmp_path / "bad.mat").exists()
