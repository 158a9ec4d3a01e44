"""The conventions every command shares: --json on stdout, --json-out, progress, exit 1 on
a check NOT MET, and verdicts whose words match their numbers."""

from __future__ import annotations

import io
import json
import re
import time

import pytest

from hw import cli
from hw import log as hwlog
from ident import cli as ident_cli
from ident import synthetic
from mpc import cli as cmp_cli
from mpc import scenarios as S
from mpc import simcli
from mpc.compare import LQR, MPC, ScenarioResult
from mpc.metrics import AGREE_REL, SOFT_MARGIN, RunMetrics
from mpc.report import check, checks_table


def _metrics(iae: float, p_violation: float = 0.0) -> RunMetrics:
    return RunMetrics(iae={"x_p": iae, "x_e_dot": 1.0}, overshoot=0.0, settling=1.0,
                      ss_error=0.0, sat_time=0.0, p_violation=p_violation, e_violation=0.0,
                      max_abs_p=0.3, effort=1.0)


def _result(name: str, mpc_iae: float, lqr_iae: float = 1.0, viol: float = 0.0):
    sc = S.SCENARIOS[name]
    return ScenarioResult(sc, "plant", metrics={MPC: _metrics(mpc_iae, viol),
                                                LQR: _metrics(lqr_iae)}, lqr_name="LQRI")


@pytest.mark.parametrize("ratio,ok,word", [
    (0.93, True, "MPC better: IAE 7.0 % below"),  # the case reported as "NOT MET: DIFFER"
    (1.0 + AGREE_REL / 2, True, "agree"),
    (1.0 - AGREE_REL / 2, True, "agree"),
    (1.07, False, "MPC WORSE: IAE 7.0 % above"),
])
def test_inactive_verdict_matches_its_numbers(ratio, ok, word):
    c = check(_result("pitch_step", ratio))
    assert c["kind"] == "inactive" and c["ok"] is ok and word in c["verdict"]
    line = [ln for ln in checks_table([_result("pitch_step", ratio)]) if "pitch_step" in ln][0]
    assert line.split("|")[4].strip().startswith("ok" if ok else "NOT MET")


@pytest.mark.parametrize("ratio,viol,ok,word", [
    (0.8, 0.0, True, "20.0 % below"), (1.1, 0.0, False, "10.0 % ABOVE"),
    (0.8, 2 * SOFT_MARGIN, False, "BEYOND its limit by 0.020 rad"),
])
def test_active_verdict_matches_its_numbers(ratio, viol, ok, word):
    c = check(_result("pitch_large", ratio, viol=viol))
    assert c["kind"] == "active" and c["ok"] is ok and word in c["verdict"]


@pytest.mark.slow
def test_compare_exits_1_on_a_check_not_met_and_prints_the_table(tmp_path, capsys):
    # a soft pitch limit of 0.1 rad under a 0.3 rad step: the MPC must track worse
    rc = cmp_cli.main(["--scenarios", "pitch_step", "--p-max", "0.1", "--out",
                       str(tmp_path / "c"), "--quiet"])
    cap = capsys.readouterr()
    assert rc == 1, cap.err
    assert "NOT MET: pitch_step" in cap.err
    table = cap.out.strip().splitlines()
    assert table[0].startswith("## Checks") and "NOT MET: MPC WORSE" in table[-1]
    assert (tmp_path / "c" / "metrics.json").exists()  # the outputs are still written


def test_json_on_stdout_and_json_out_agree(tmp_path, capsys):
    js = tmp_path / "s.json"
    rc = simcli.main(["--duration", "0.5", "--out", str(tmp_path / "r"), "--json",
                      "--json-out", str(js)])
    out = capsys.readouterr().out
    assert rc == 0
    assert json.loads(out) == json.loads(js.read_text())  # stdout holds the JSON only
    hwlog.save(synthetic.make_log(synthetic.synthetic_rig(), duration=4.0, seed=1),
               tmp_path / "syn.npz")
    rc = ident_cli.main(["validate", "--params", "heli_3_10", str(tmp_path / "syn.npz"),
                         "--json"])
    assert rc == 0 and "pooled" in json.loads(capsys.readouterr().out)


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_progress_plain_lines_in_a_log_with_time_left():
    buf, clock = io.StringIO(), _Clock()
    pr = cli.Progress("heli-x", stream=buf, steps_per_stage=10, clock=clock)
    pr("warm start on 0.5 s segments")
    for i in range(1, 11):
        clock.t += 2.0
        pr(f"  iteration {i:2d}: cost {100.0 / i:.6g}, lambda 1.0e-03")
    clock.t += 1.0
    pr.done("fit done")
    lines = buf.getvalue().splitlines()
    assert "\r" not in buf.getvalue()
    assert lines[0] == "heli-x: [0.0 s] stage 1: warm start on 0.5 s segments"
    # every 10th iteration (and the first) in a log; 2 s per iteration, 9 left: 18 s
    assert lines[1] == ("heli-x: [2.0 s] stage 1, iteration 1/10, cost 100, "
                        "at most 18.0 s left")
    assert lines[2].startswith("heli-x: [20.0 s] stage 1, iteration 10/10, cost 10,")
    assert lines[-1] == "heli-x: fit done in 21.0 s wall time"  # the clock's own time


def test_progress_one_updating_line_on_a_terminal():
    buf = _Tty()
    pr = cli.Progress("heli-x", stream=buf, steps_per_stage=5)
    pr.stage("fitting")
    for i in range(1, 6):
        pr.step(i, 5, cost=1.0 / i)
    pr.done("done")
    text = buf.getvalue()
    assert text.count("\r\x1b[K") >= 6 and text.count("\n") == 2  # stage + done lines


def test_quiet_prints_nothing():
    buf = io.StringIO()
    pr = cli.Progress("heli-x", stream=buf, quiet=True)
    pr("stage")
    pr.step(1, 2)
    pr.done("x")
    assert buf.getvalue() == ""


@pytest.mark.slow
def test_fit_reports_its_real_wall_time(tmp_path, capsys):
    hwlog.save(synthetic.make_log(synthetic.synthetic_rig(), duration=6.0, seed=5),
               tmp_path / "syn.npz")
    t0 = time.monotonic()
    rc = ident_cli.main(["fit", str(tmp_path / "syn.npz"), "--out", str(tmp_path / "f.toml"),
                         "--structure", "lag", "--no-hover", "--json-out",
                         str(tmp_path / "f.json")])
    wall = time.monotonic() - t0
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    shown = float(re.search(r"([0-9.]+) s wall time", cap.out).group(1))
    # the printed time covers the whole job (every stage), not the last solve: within
    # the 0.1 s of its rounding and the time before the reporter starts and after it ends
    assert wall - 1.0 <= shown <= wall + 0.1
    assert wall - 1.0 <= json.loads((tmp_path / "f.json").read_text())["wall_seconds"] <= wall
