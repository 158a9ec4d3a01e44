"""``heli-rig``: usage errors, references from CSV, the controller registry, stats."""

from __future__ import annotations

import numpy as np
import pytest

from hw import log as hlog
from hw import params
from hw.errors import ConfigError
from hw.rig import server, session
from mpc import rigcli
from mpc.rigflight import free_port


def test_help_and_usage_errors_exit_0_and_2(capsys):
    assert rigcli.main(["--help"]) == 0
    assert "heli-rig serve --controller lqri" in capsys.readouterr().out
    assert rigcli.main(["serve", "--port", "70000"]) == 2
    assert rigcli.main(["serve", "--controller", "pid"]) == 2
    assert rigcli.main(["sim", "--watchdog-ms", "0"]) == 2


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    assert rigcli.main(["serve", "--params", str(tmp_path / "none.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("heli-rig: error:") and "\n" not in err
    taken = tmp_path / "taken.npz"
    taken.write_bytes(b"keep me")
    assert rigcli.main(["serve", "--port", str(free_port()), "--log", str(taken)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert taken.read_bytes() == b"keep me"
    assert rigcli.main(["sim", "--loss", "1.5", "--duration", "0.1"]) == 2
    assert "probability" in capsys.readouterr().err
    assert rigcli.main(["stats", str(tmp_path / "missing.npz")]) == 2
    foreign = tmp_path / "notes.csv"
    foreign.write_text("not a log\n")
    assert rigcli.main(["sim", "--duration", "0.1", "--out", str(foreign), "--force"]) == 2
    assert "not a helilab log" in capsys.readouterr().err
    assert foreign.read_text() == "not a log\n"
    # poll windows: the server's must leave half the period, the stand-in's under one
    assert rigcli.main(["serve", "--port", str(free_port()), "--poll-us", "1000"]) == 2
    assert "poll_s must be in [0, period_s / 2" in capsys.readouterr().err
    assert rigcli.main(["sim", "--duration", "0.1", "--answer-poll-us", "2000"]) == 2
    assert "answer_poll_s must be in" in capsys.readouterr().err


def test_registry_builds_each_chain_with_the_last_resort():
    design = params.preset("report_2019")
    for name, first in (("lqr", ["lqr"]), ("lqri", ["lqri", "lqr"]), ("mpc", ["mpc", "lqr"])):
        chain = rigcli.build_chain(name, design)
        assert [s.name for s in chain] == first + ["hover", "zero"]
        u = np.asarray(chain[0].step(0.0, np.zeros(6), np.zeros(4)), dtype=float)
        assert u.shape == (2,) and np.isfinite(u).all()
    with pytest.raises(ConfigError, match="unknown controller"):
        rigcli.build_chain("pid", design)


@pytest.mark.slow
def test_c_controllers_answer_as_the_python_ones():
    # the exported C LQR+I in the server's chain gives the Python law's voltages: the C
    # and Python forms of one design (equality to 1e-12 V in tests/cexport), about
    # hover, with references beyond the envelope (shaped alike) and bad samples (held)
    design = params.preset("report_2019")
    py = rigcli.build_chain("lqri", design)[0]
    c = rigcli.build_chain("lqri-c", design)
    assert [s.name for s in c] == ["lqri-c", "lqr", "hover", "zero"]
    rng = np.random.default_rng(5)
    for k in range(90):
        x = rng.normal(0.0, 0.05, 6)
        x[2] -= design.e_offset  # encoder elevation about the true horizontal
        r = np.array([0.1, 0.02, 0.0, 0.0]) if k < 30 else np.array([3.0, 2.0, 50.0, 0.0])
        if 60 <= k < 70:
            x[k % 6] = np.nan
        u_py = np.asarray(py.step(k * 0.002, x, r), dtype=float)
        u_c = np.asarray(c[0].step(k * 0.002, x, r), dtype=float)
        np.testing.assert_allclose(u_c, u_py, rtol=0, atol=1e-9)  # rounding of one law


def test_references_from_csv(tmp_path):
    good = tmp_path / "r.csv"
    good.write_text("t,p_ref,e_dot_ref\n0,0,0\n1,0.2,0.1\n3,0.2,-0.1\n")
    refs = rigcli.references_from_csv(str(good)).sample([0.5, 2.0, 9.0])
    np.testing.assert_allclose(refs, [[0.1, 0.05, 0, 0], [0.2, 0.0, 0, 0], [0.2, -0.1, 0, 0]],
                               atol=1e-12)  # linear between rows, held after the last
    bad = tmp_path / "b.csv"
    bad.write_text("t,pitch\n0,1\n")
    with pytest.raises(ConfigError, match="header must hold"):
        rigcli.references_from_csv(str(bad))
    bad.write_text("t,p_ref\n1,0\n0,1\n")
    with pytest.raises(ConfigError, match="increase strictly"):
        rigcli.references_from_csv(str(bad))


def _session(path, n, complete):
    cols = list(server.COLUMNS_BASE)
    w = session.SessionWriter(path, cols, meta={"chain": ["lqri", "lqr", "hover", "zero"]})
    for k in range(n):
        row = w.row()
        row[:] = 0.0
        row[cols.index("t")] = k * 0.002
        row[cols.index("lat_us")] = 100.0 + (2500.0 if k == 7 else 0.0)
        row[cols.index("step_us")] = 30.0
        if w.commit():
            w.flush()
    if complete:
        st = server.LinkStats(levels={"lqri": n}, stage_failures={}, answered=n, received=n,
                              late=1, stop_reason="SIGINT", rehearsed=n - 3, early=2,
                              rehearsal_backoffs=4)
        w.close({"link": st.summary()})
    else:
        w.abandon()


def test_stats_of_a_clean_and_of_a_crashed_session(tmp_path, capsys):
    _session(tmp_path / "ok.npz", 1200, True)
    assert rigcli.main(["stats", str(tmp_path / "ok.npz")]) == 0
    out = capsys.readouterr().out
    assert "1200 samples" in out and "late (> 2 ms): 1 of 1200" in out
    assert "median 100 us" in out and "lqri 1200" in out
    assert "gap-free stretches: 1, the longest 2.398 s" in out  # 1200 rows at 2 ms, no gap
    assert ("rehearsed 1197 (sample early 2, failed 0, the controller's paused over budget 4 "
            "times)") in out
    _session(tmp_path / "crash.npz", 1200, False)
    assert rigcli.main(["stats", str(tmp_path / "crash.npz")]) == 1  # cannot be trusted whole
    cap = capsys.readouterr()
    assert "1000 samples" in cap.out and "incomplete session" in cap.err
    plain = tmp_path / "plain.npz"
    hlog.save(hlog.Log(np.arange(3.0), {"p": np.zeros(3)}), plain)
    assert rigcli.main(["stats", str(plain)]) == 2


def test_stand_in_without_a_server_holds_its_safe_voltages(tmp_path, capsys):
    out = tmp_path / "rig.npz"
    rc = rigcli.main(["sim", "--port", "9", "--duration", "0.3", "--safe-voltage", "0.25",
                      "--watchdog-ms", "20", "--out", str(out)])
    assert rc == 1 and "no answer arrived" in capsys.readouterr().err
    rig = hlog.load(out)
    assert rig["answered"].sum() == 0
    # the watchdog (20 ms) fires on the 10th tick without an answer (index 9)
    np.testing.assert_array_equal(rig["Vf"], 0.25)  # safe from the start: never answered
    assert rig["watchdog"][:9].sum() == 0 and rig["watchdog"][9:].all()
    assert rig.meta["link"]["watchdog_events"] == 1


def test_mpc_stage_answers_then_settles_as_the_plain_step():
    # the server sends the stage's answer, then calls its settle() (the MPC's
    # integrator update); a step that finds the last one unsettled settles it first.
    # Either way the commands are those of MpcController.step, to 1e-12 V (the same
    # arithmetic: identical in practice)
    from mpc.controller import MpcController
    from mpc.design import MpcConfig

    design = params.preset("report_2019")
    stage = rigcli.build_chain("mpc", design)[0]
    plain = MpcController(design, MpcConfig())
    rng = np.random.default_rng(3)
    e0 = -design.e_offset  # encoder elevation of the arm level: in flight
    x0 = np.array([0.0, 0.0, e0, 0.0, 0.0, 0.0])
    n_int = 0
    for k in range(400):
        t = 0.002 * k
        x = x0 + rng.normal(0.0, 0.01, 6)
        r = np.array([0.05 * np.sin(10 * t), 0.05, 0.0, e0])
        want = plain.step(t, x, r)
        got = stage.step(t, x, r)
        if k % 3:  # and every third answer is left for the next step to settle
            stage.settle()
        assert got is not None
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        n_int += bool(np.any(plain.gamma))
    assert n_int > 100  # the integrators did move: their update is what is deferred
