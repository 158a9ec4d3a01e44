"""The server loop on loopback UDP: malformed datagrams, sequence tracking, fallbacks, limits.

The server runs in a thread of the test process (its timing is not under
test here, its decisions are); the client is a plain UDP socket.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from hw import log as hlog
from hw import model, params
from hw.rig import net, server, stalls
from hw.rig import packet as pk

PLANT = params.preset("report_2019")
MEAS = [0.0, 0.0, -0.1, 0.0, 0.0, 0.0]
IMU = [0.0] * 6
REF = [0.1, 0.0, 0.0, 0.0]


class Counting:
    """A controller stage that records what it was given."""

    def __init__(self, answer=(1.0, 2.0)):
        self.calls: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.answer = answer

    def __call__(self, t, x, r):
        self.calls.append((t, x.copy(), r.copy()))
        return self.answer


def _start(chain, tmp_path=None, **cfg):
    conf = server.ServerConfig(port=0, v_min=PLANT.v_min, v_max=PLANT.v_max,
                               safe=(0.5, 0.5), **cfg)
    srv = server.Server(conf, chain, server.envelope_of(PLANT),
                        tmp_path / "s.npz" if tmp_path else None)
    th = threading.Thread(target=srv.serve, daemon=True)
    th.start()
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.settimeout(2.0)
    return srv, th, cli


def _stop(srv, th):
    srv.request_stop("test")
    th.join(5.0)
    assert not th.is_alive()


def _send(cli, srv, seq, flags=pk.Flag.ARMED, meas=MEAS, ref=REF, t=None):
    t = seq * 0.002 if t is None else t
    cli.sendto(pk.pack_measurement(seq, flags, t, meas, IMU, ref), ("127.0.0.1", srv.port))


def _answer(cli):
    data, _ = cli.recvfrom(256)
    return pk.unpack_answer(data)


def test_malformed_datagrams_are_counted_dropped_and_never_acted_on(tmp_path):
    stage = Counting()
    srv, th, cli = _start([server.Stage("c", stage)], tmp_path)
    good = pk.pack_measurement(0, pk.Flag.ARMED, 0.0, MEAS, IMU, REF)
    bad = [good[:100], good + b"x",  # short, long
           good[:4] + (2).to_bytes(2, "little") + good[6:],  # version 2
           b"ABCD" + good[4:],  # foreign
           pk.pack_measurement(1, pk.Flag.ARMED, math.nan, MEAS, IMU, REF),
           pk.pack_measurement(2, pk.Flag.ARMED, 0.0, [0, 0, math.inf, 0, 0, 0], IMU, REF),
           pk.pack_measurement(3, pk.Flag.ARMED, 0.0, [1e5, 0, 0, 0, 0, 0], IMU, REF),
           pk.pack_measurement(4, pk.Flag.ARMED, 0.0, MEAS, IMU, [0, 1e300, 0, 0])]
    for b in bad:
        cli.sendto(b, ("127.0.0.1", srv.port))
    cli.sendto(good, ("127.0.0.1", srv.port))
    seq, status, vf, vb = _answer(cli)  # the only answer: to the good datagram
    assert (seq, vf, vb) == (0, 1.0, 2.0)
    cli.settimeout(0.2)
    with pytest.raises(TimeoutError):
        cli.recvfrom(256)
    _stop(srv, th)
    st = srv.stats
    assert st.rejected == {"size": 2, "magic": 1, "version": 1, "kind": 0, "nonfinite": 2,
                           "range": 2}
    assert (st.received, st.answered, len(stage.calls)) == (9, 1, 1)
    log = hlog.load(tmp_path / "s.npz")
    assert log.n == 1 and log.meta["link"]["rejected"]["nonfinite"] == 2


@pytest.mark.parametrize("seq0", [0, pk.SEQ_MOD - 5])  # from 0, and across the u32 wrap
def test_gaps_reorders_and_duplicates_are_counted(seq0, tmp_path):
    stage = Counting()
    srv, th, cli = _start([server.Stage("c", stage)], tmp_path)
    answered = []
    for i in (0, 1, 2, 5, 4, 6, 6, 9):  # 3, 4 skipped; 4 late; 6 twice; 7, 8 lost
        _send(cli, srv, pk.seq_add(seq0, i), t=i * 0.002)
        if i in (0, 1, 2, 5, 6, 9) and pk.seq_add(seq0, i) not in answered:
            answered.append(_answer(cli)[0])
    _stop(srv, th)
    st = srv.stats
    want = [pk.seq_add(seq0, i) for i in (0, 1, 2, 5, 6, 9)]
    assert answered == want
    assert (st.gaps, st.missing, st.stale, st.recovered) == (2, 4, 2, 1)
    assert st.summary()["lost"] == 3  # 3, 7, 8 never came
    assert [round(c[0] / 0.002) for c in stage.calls] == [0, 1, 2, 5, 6, 9]  # stale: not run
    ses = hlog.load(tmp_path / "s.npz")  # the log keeps the wire's seqs, exact in float64
    np.testing.assert_array_equal(ses["seq"], want)
    np.testing.assert_array_equal(ses["gap"], [0, 0, 0, 2, 0, 2])


def test_failures_fall_back_down_the_chain_with_counters():
    def raises(t, x, r):
        raise RuntimeError("solver crashed")

    chain = [server.Stage("mpc", raises), server.Stage("none", lambda t, x, r: None),
             server.Stage("nan", lambda t, x, r: np.array([np.nan, 1.0])),
             server.Stage("short", lambda t, x, r: np.zeros(3))] + server.last_resort(PLANT)
    srv, th, cli = _start(chain)
    for seq in range(3):
        _send(cli, srv, seq)
        seq_, status, vf, vb = _answer(cli)
        assert status & pk.Status.LEVEL_MASK == 4  # hover
        np.testing.assert_allclose([vf, vb], model.hover_input(PLANT), rtol=0, atol=0)
    _stop(srv, th)
    st = srv.stats
    assert st.levels["hover"] == 3 and st.levels["mpc"] == 0
    assert st.stage_failures == {"mpc": 3, "none": 3, "nan": 3, "short": 3, "hover": 0,
                                 "zero": 0}


def test_voltages_and_references_are_clipped_and_flagged():
    stage = Counting(answer=(100.0, -100.0))
    srv, th, cli = _start([server.Stage("c", stage)])
    env = server.envelope_of(PLANT)
    _send(cli, srv, 0, ref=[2.0, -3.0, 100.0, 5.0])
    _, status, vf, vb = _answer(cli)
    _stop(srv, th)
    assert (vf, vb) == (PLANT.v_max, PLANT.v_min)
    assert status & pk.Status.V_CLIPPED and status & pk.Status.REF_CLIPPED
    r = stage.calls[0][2]
    np.testing.assert_allclose(r, [env.p_max, -env.e_dot_max, env.lambda_max, env.e_max])
    assert srv.stats.v_clipped == 1 and srv.stats.ref_clipped == 1


def test_envelope_follows_the_parameters():
    env = server.envelope_of(PLANT)
    # pitch: Vs0 / cos(p) <= 2 v_max with 20 % kept back (eq. 7a tilted)
    assert env.p_max == pytest.approx(0.8 * math.acos(PLANT.Vs0 / (2 * PLANT.v_max)))
    assert env.e_max - env.e_min == pytest.approx(2 * 0.8 * 1.0)
    weak = PLANT.with_(v_max=PLANT.Vs0 / 2 * 1.01)  # barely enough to hover
    assert server.envelope_of(weak).p_max < 0.15


def test_not_armed_answers_safe_voltages_without_running_the_controller():
    stage = Counting()
    srv, th, cli = _start([server.Stage("c", stage)])
    _send(cli, srv, 0, flags=0)
    _, status, vf, vb = _answer(cli)
    _stop(srv, th)
    assert (vf, vb) == (0.5, 0.5) and status & pk.Status.SAFE
    assert stage.calls == [] and srv.stats.not_armed == 1


def test_stop_answers_safe_voltages_and_closes_the_log(tmp_path):
    srv, th, cli = _start([server.Stage("c", Counting())], tmp_path)
    _send(cli, srv, 0)
    _answer(cli)
    _stop(srv, th)
    seq, status, vf, vb = _answer(cli)
    assert status & pk.Status.STOP and (vf, vb) == (0.5, 0.5) and seq == 0
    log = hlog.load(tmp_path / "s.npz")
    assert log.meta["complete"] and log.meta["link"]["stop_reason"] == "test"


def test_budgets_stop_the_loop_by_themselves():
    srv, th, cli = _start([server.Stage("c", Counting())], max_samples=3)
    for seq in range(3):
        _send(cli, srv, seq)
        _answer(cli)
    th.join(5.0)
    assert not th.is_alive() and srv.stats.stop_reason == "max_samples"
    srv, th, cli = _start([server.Stage("c", Counting())], idle_s=0.2)
    _send(cli, srv, 0)
    th.join(5.0)
    assert not th.is_alive() and srv.stats.stop_reason == "idle"
    assert srv.stats.link_lost == 1  # the 50 ms watchdog saw the silence first


def test_a_probe_record_measures_stalls_and_slowdown():
    rec = stalls.CpuRecord({"stalls": [(100, 200), (500, 900)]},
                           {"stalls": [(150, 250), (1000, 1000)]}, None)
    assert len(rec) == 2 and rec.total_ns == 150 + 400  # merged; the empty one dropped
    assert rec.covered(150, 160) == 10 and rec.covered(50, 120) == 20
    assert rec.covered(0, 2000) == 550 and rec.covered(240, 600) == 10 + 100
    assert rec.covered(850, 1000) == 50
    assert rec.covered(250, 500) == 0  # touching the ends is not overlapping
    assert rec.covered(300, 200) == 0 and stalls.CpuRecord().covered(0, 10) == 0
    assert rec.slowdown(0, 10**9) == 1.0  # no marks: full speed
    ms = 1_000_000
    # marks every 0.5 ms: the yardstick at 1000 ns, 3x slower between 10 and 12 ms
    marks = [(k * ms // 2, 3000 if 20 <= k <= 24 else 1000) for k in range(100)]
    rec = stalls.CpuRecord({"stalls": [(ms, ms + 400_000)], "marks": marks})
    assert rec.usual_ns == 1000 and rec.slowdown_quantile(0.5) == 1.0
    assert rec.slowdown(30 * ms, 31 * ms) == 1.0
    assert rec.slowdown(10 * ms, 12 * ms, reach_ns=0) == 3.0
    assert rec.slowdown(10 * ms, 12 * ms) == 3.0  # widened by 1 ms: 5 of 9 marks slow
    assert rec.slowdown(9 * ms, 10 * ms) == 1.0  # 2 of 7: the median is not slowed
    marks[40] = (20 * ms, 50_000)  # one mark far off: a stall inside the yardstick
    assert stalls.CpuRecord({"stalls": [], "marks": marks}).slowdown_quantile(1.0) == 20.0
    # a 2.3 ms answer with 0.4 ms of it stalled would have kept 2 ms; a 2.5 ms one not
    lim = 2 * ms
    assert rec.usual_case(0, 2_300_000) <= lim < rec.usual_case(0, 2_500_000)
    # 2 ms at a third of the speed are 0.67 ms at the usual speed; 6 ms mostly at full speed not
    assert rec.usual_case(10 * ms, 16 * ms) == 6 * ms
    assert stalls.CpuRecord({"stalls": [], "marks": marks}).usual_case(
        10 * ms, 12 * ms) == pytest.approx(2 * ms / 3)


def test_the_stall_probe_records_what_it_was_not_run():
    """A real probe at SCHED_OTHER beside a SIGSTOP: the stop shows as one stall."""
    p = subprocess.Popen([sys.executable, "-m", "hw.rig.stalls", "--seconds", "1.5"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "probing" in p.stderr.readline()
        time.sleep(0.4)
        t0 = net.realtime_ns()
        p.send_signal(signal.SIGSTOP)
        time.sleep(0.2)
        t1 = net.realtime_ns()  # before the SIGCONT: the probe cannot wake before it
        p.send_signal(signal.SIGCONT)
        out, _ = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    raw = json.loads(out)
    rec = stalls.CpuRecord(raw)
    # the stop is one stall of the record (less the nap it began in): it cannot end
    # before the SIGCONT, and it began once the SIGSTOP took hold
    longest = max(range(len(rec)), key=lambda k: rec.ends[k] - rec.starts[k])
    a, b = rec.starts[longest], rec.ends[longest]
    assert b - a >= 0.2e9 - 1_000_000 and b >= t1 and a <= t0 + 50_000_000
    # a yardstick mark at nearly every wake-up of the 1.3 s it ran
    assert len(raw["marks"]) > 1000 and rec.usual_ns > 0


def test_a_stage_settles_after_its_answer_is_sent():
    # settle() waits until the client holds the answer: were it called before the send,
    # the answer would never come and the client's 2 s timeout would fail the test
    got = threading.Event()
    settled = []

    def settle():
        settled.append(got.wait(5.0))

    chain = [server.Stage("c", Counting(), settle=settle)] + server.last_resort(PLANT)
    srv, th, cli = _start(chain)
    for seq in range(3):
        _send(cli, srv, seq)
        assert _answer(cli)[0] == seq
        got.set()
        while len(settled) <= seq:  # the loop settles in its own thread
            threading.Event().wait(0.001)
        got.clear()
    _stop(srv, th)
    assert settled == [True, True, True]


def test_the_loop_rehearses_the_stage_that_answered_and_survives_a_failing_rehearsal(
        tmp_path):
    # a client on the rig's schedule: each datagram after the first is due, so the loop
    # rehearses the last one's answer (the reference clipped as for the answer) before it
    rehearsals = []

    def rehearse(t, x, r):
        rehearsals.append((t, x.copy(), r.copy()))
        if len(rehearsals) % 2:
            raise RuntimeError("a failing dry run")

    stage = Counting()
    chain = [server.Stage("c", stage, rehearse=rehearse)] + server.last_resort(PLANT)
    srv, th, cli = _start(chain, tmp_path)
    far = [5.0, 0.0, 0.0, 0.0]  # pitch beyond the envelope: clipped
    t0 = time.perf_counter()
    n = 40
    for seq in range(n):
        # a sleep, not a spin: the loop is a thread of this process, it needs the GIL
        time.sleep(max(t0 + seq * 0.002 - time.perf_counter(), 0.0))
        _send(cli, srv, seq, ref=far)
        got, status, vf, _ = _answer(cli)
        # (a machine that holds this process past the 50 ms watchdog adds RESTARTED)
        assert (got, status & pk.Status.REF_CLIPPED, vf) == (seq, pk.Status.REF_CLIPPED, 1.0)
    _stop(srv, th)
    link = hlog.load(tmp_path / "s.npz").meta["link"]
    assert link["rehearsed"] == len(rehearsals) and link["rehearsal_failures"] == (
        len(rehearsals) + 1) // 2
    # a shared machine may hold the client past due times: 5 % is the bar (typically
    # all but the first)
    assert len(rehearsals) >= n // 20, link
    for t, x, r in rehearsals:  # the last answered sample's values, as the stage got them
        k = next(i for i, c in enumerate(stage.calls) if c[0] == t)
        np.testing.assert_array_equal(x, stage.calls[k][1])
        np.testing.assert_array_equal(r, stage.calls[k][2])
    assert [c[0] for c in stage.calls] == [seq * 0.002 for seq in range(n)]
    rows = hlog.load(tmp_path / "s.npz")["rehearsed"]
    # the rows after a rehearsal; the last rehearsal may have waited for a datagram
    # that never came (the client stopped)
    assert len(rehearsals) - rows.sum() in (0, 1) and rows[0] == 0


def test_a_stage_dry_run_over_budget_pauses_the_stage_dry_runs(tmp_path):
    # the first dry run takes twice its budget: the next REHEARSAL_BACKOFF rehearsals run
    # the server's own path only (rehearsed still counts them), the stage's are paused
    calls = []

    def rehearse(t, x, r):
        calls.append(t)
        if len(calls) == 1:
            time.sleep(2 * server.REHEARSAL_BUDGET * 0.002)

    assert server.REHEARSAL_BACKOFF >= 40
    chain = [server.Stage("c", Counting(), rehearse=rehearse)] + server.last_resort(PLANT)
    srv, th, cli = _start(chain, tmp_path)
    t0 = time.perf_counter()
    n = 40  # fewer rehearsals than the pause lasts
    for seq in range(n):
        time.sleep(max(t0 + seq * 0.002 - time.perf_counter(), 0.0))
        _send(cli, srv, seq)
        assert _answer(cli)[0] == seq
    _stop(srv, th)
    link = hlog.load(tmp_path / "s.npz").meta["link"]
    assert (len(calls), link["rehearsal_backoffs"]) == (1, 1), link
    # the server's path went on being rehearsed (5 % of the periods: a shared machine
    # may hold the client past due times)
    assert link["rehearsed"] >= max(n // 20, 2), link


def test_the_queue_replay_gives_a_stall_its_backlog_and_the_loop_its_own_work():
    ms = 1_000_000
    quiet = stalls.CpuRecord()
    # datagrams every 2 ms, each answered 0.3 ms after it came, 0.1 ms of work after that
    rx = np.arange(6) * 2 * ms
    ready = np.r_[-ms, rx[:-1] + 400_000]
    usual = stalls.usual_latency(rx, ready, rx + 50_000, rx + 300_000, quiet)
    np.testing.assert_allclose(usual, 300_000)
    # a 5 ms stall from 2.1 ms: datagrams 1-3 wait, answered back to back after it
    rec = stalls.CpuRecord({"stalls": [(2_100_000, 7_100_000)]})
    recv = np.array([50_000, 7_150_000, 7_500_000, 7_850_000, 8_200_000, 10_050_000])
    sent = recv + 250_000
    ready = np.r_[-ms, sent[:-1] + 100_000]
    usual = stalls.usual_latency(rx, ready, recv, sent, rec)
    assert (sent - rx)[1:4].min() > 2 * ms  # late in the flight, on time in the replay
    # replayed: 0.1 ms before the stall + 0.05 ms after it, then 0.25 ms of work; the next
    # two at their arrival (the replayed loop is free by then), 0.25 ms each
    np.testing.assert_allclose(usual[1:4], [400_000, 250_000, 250_000], atol=1_000)
    np.testing.assert_allclose(usual[[0, 4, 5]], [300_000, 250_000, 300_000], atol=1_000)
    # a loop whose own work after an answer takes 4.5 ms keeps the next one waiting in the
    # replay too: the bridge's own lateness stays
    ready = np.r_[-ms, rx[:-1] + 4_800_000]
    recv = np.maximum(rx + 50_000, ready)
    usual = stalls.usual_latency(rx, ready, recv, recv + 250_000, quiet)
    np.testing.assert_allclose(usual[1:], 3_050_000, atol=1_000)
    # a step whose wall time is twice its CPU time (the host took the CPU in slices too
    # short for the probe) counts at its CPU time, when the loop's CPU clock is logged
    rx, ready, recv, sent = (np.array([v]) for v in (0, -ms, 50_000, 2_550_000))
    assert stalls.usual_latency(rx, ready, recv, sent, quiet)[0] == 2_550_000
    usual = stalls.usual_latency(rx, ready, recv, sent, quiet, np.array([0.0]),
                                 np.array([1_200_000.0]))
    assert usual[0] == 50_000 + 1_200_000
