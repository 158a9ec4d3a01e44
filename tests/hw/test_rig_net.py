"""The polled receive of the rig bridge (hw.rig.net.PolledReceiver) on real loopback UDP.

A sender thread stands in for the rig's once-a-period datagrams; the checks are
on what is received and how (polled or blocked), never on timing figures.
"""

from __future__ import annotations

import socket
import struct
import subprocess
import sys
import time

import pytest

from hw.errors import ConfigError
from hw.rig import net
from hw.rig.server import ServerConfig
from hw.rig.standin import RigConfig

PERIOD_NS = 2_000_000


@pytest.fixture()
def link():
    rx = net.open_udp("127.0.0.1", 0, timeout=2.0)  # the sender's start: an interpreter
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield rx, tx
    rx.close()
    tx.close()


_SENDER = """
import socket, sys, time
from hw.rig import net
port, n, skip = int(sys.argv[1]), int(sys.argv[2]), {int(i) for i in sys.argv[3:]}
tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
t0 = time.perf_counter_ns() + 20 * 2_000_000
for i in range(n):
    net.wait_until(t0 + i * 2_000_000)
    if i not in skip:
        tx.sendto(i.to_bytes(4, "little"), ("127.0.0.1", port))
"""


def _send_every_period(rx, n, skip=()):
    """Datagrams 0..n-1 (4 bytes little-endian), one per period, none for i in ``skip``,
    from a process of their own (a thread would share the receiver's interpreter lock)."""
    return subprocess.Popen([sys.executable, "-c", _SENDER, str(rx.getsockname()[1]), str(n),
                             *map(str, skip)])


def _take(recv, n):
    return [int.from_bytes(recv()[0], "little") for _ in range(n)]


def test_periodic_datagrams_are_taken_in_order_and_most_while_polling(link):
    rx, _tx = link
    recv = net.PolledReceiver(rx, PERIOD_NS, 300_000)
    n = 200
    proc = _send_every_period(rx, n)
    got = _take(recv, n)
    assert proc.wait(timeout=30) == 0
    assert got == list(range(n))  # nothing lost, duplicated or reordered by the poll
    assert recv.polled + recv.blocked == n
    # only the first datagram has no due time, but a shared machine that stops either
    # process for longer than the window makes it miss: 5 % polled is the bar (typically
    # all but the first)
    assert recv.polled >= n // 20, (recv.polled, recv.blocked)


def test_a_missing_datagram_falls_back_to_the_blocking_receive(link):
    rx, _tx = link
    recv = net.PolledReceiver(rx, PERIOD_NS, 200_000)
    n = 12
    proc = _send_every_period(rx, n, skip={5})
    got = _take(recv, n - 1)
    assert proc.wait(timeout=30) == 0
    assert got == [i for i in range(n) if i != 5]
    assert recv.blocked >= 2  # the first one, and the one after the gap (due a period late)


def test_the_stamp_is_the_kernels_and_the_timeout_raises(link):
    rx, tx = link
    recv = net.PolledReceiver(rx, PERIOD_NS, 300_000)
    before = net.realtime_ns()
    tx.sendto(b"x", rx.getsockname())
    data, addr, k_ns = recv()
    assert data == b"x" and addr[0] == "127.0.0.1"
    assert before <= k_ns <= net.realtime_ns()
    assert recv.due == k_ns + PERIOD_NS
    # the fixture's 2 s receive timeout waits for a sender's start; 50 ms here
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", 0, 50_000))
    t0 = time.perf_counter()
    with pytest.raises(BlockingIOError):  # nothing more: a 50 ms receive timeout
        recv()
    # the window (0.3 ms) then the timeout; 2 s is far above both on any machine
    assert time.perf_counter() - t0 < 2.0


def test_a_zero_window_never_polls(link):
    rx, _tx = link
    recv = net.PolledReceiver(rx, PERIOD_NS, 0)
    proc = _send_every_period(rx, 3)
    assert _take(recv, 3) == [0, 1, 2]
    assert proc.wait(timeout=30) == 0
    assert (recv.polled, recv.blocked) == (0, 3)


def test_the_schedule_follows_the_sender_not_each_delay():
    p = PERIOD_NS
    assert net.next_due(0, 5_000, p) == 5_000 + p  # unknown: from the arrival
    assert net.next_due(10_000, 9_000, p) == 9_000 + p  # early: the schedule moves to it
    # late by 80 us (on its way): an eighth of it, the next one is still expected on time
    assert net.next_due(10_000, 90_000, p) == 20_000 + p
    # late by more than half a period (a loss, a pause): afresh from the arrival
    assert net.next_due(10_000, 10_000 + p, p) == 10_000 + 2 * p
    # a sender on time after one delay of 0.4 ms: the due time is back within 50 us
    due, t = net.next_due(0, 0, p), 0
    for k in range(1, 20):
        t = k * p + (400_000 if k == 3 else 0)
        due = net.next_due(due, t, p)
        assert k < 3 or due - (k + 1) * p <= (50_000 if k == 3 else 0)


def test_a_rehearsal_runs_before_each_datagram_due_and_not_when_one_waits(link):
    rx, tx = link
    times = []
    recv = net.PolledReceiver(rx, PERIOD_NS, 0, rehearse=lambda: times.append(net.realtime_ns()),
                              lead_ns=100_000)
    n = 100
    proc = _send_every_period(rx, n)
    stamps, fresh = [0], 0
    for _ in range(n):
        data, _addr, k_ns = recv()
        assert int.from_bytes(data, "little") == len(stamps) - 1
        if recv.fresh:  # this datagram's rehearsal: after the one before was received
            fresh += 1
            assert times[-1] > stamps[-1]
        stamps.append(k_ns)
    assert proc.wait(timeout=30) == 0
    assert recv.rehearsed == len(times) == fresh and recv.rehearsed + recv.early <= n - 1
    # a shared machine may stop either process past a due time: 5 % is the bar
    # (typically all but the first)
    assert recv.rehearsed >= n // 20, (recv.rehearsed, recv.early)
    # two datagrams at once: the second is there when its rehearsal is due
    early, done = recv.early, len(times)
    tx.sendto(b"a", rx.getsockname())
    tx.sendto(b"b", rx.getsockname())
    recv.due = 0
    assert recv()[0] == b"a" and recv()[0] == b"b"
    assert (recv.early, len(times), recv.fresh) == (early + 1, done, False)


def test_the_rehearsal_estimate_remembers_a_slow_one():
    # a slow rehearsal (0.3 ms) among quick ones (0.05 ms): the next ones start as early,
    # less a sixteenth a period, until the quick ones' own duration; one longer than a
    # quarter period (preempted) counts as a quarter period
    est, seen = PERIOD_NS // 10, []
    for took in [50_000] * 3 + [300_000] + [50_000] * 40 + [900_000]:
        est = net.rehearsal_estimate(took, est, PERIOD_NS)
        seen.append(est)
    assert seen[2] >= 50_000 and seen[3] == 300_000
    assert seen[4] == 300_000 - 300_000 // 16 and all(
        a > b for a, b in zip(seen[3:30], seen[4:31], strict=True))
    assert seen[-2] == 50_000 and seen[-1] == PERIOD_NS // 4


@pytest.mark.parametrize("period, window, lead", [(0, 0, 0), (-1, 10, 0), (PERIOD_NS, -1, 0),
                                                  (PERIOD_NS, 0, -1)])
def test_bad_poll_settings_are_refused(link, period, window, lead):
    with pytest.raises(ConfigError, match="poll period"):
        net.PolledReceiver(link[0], period, window, rehearse=lambda: None, lead_ns=lead)


@pytest.mark.parametrize("kw, match", [({"poll_s": 0.001}, "poll_s must be in"),
                                       ({"poll_s": -1e-6}, "poll_s must be in"),
                                       ({"rehearse_s": 0.001}, "rehearse_s must be in"),
                                       ({"rehearse_s": -1e-6}, "rehearse_s must be in"),
                                       ({"period_s": 0.0}, "period_s must be > 0")])
def test_server_poll_settings_are_checked(kw, match):
    with pytest.raises(ConfigError, match=match):
        ServerConfig(**kw)


@pytest.mark.parametrize("value", [-1e-6, 0.002])
def test_stand_in_answer_poll_is_checked(value):
    with pytest.raises(ConfigError, match="answer_poll_s must be in"):
        RigConfig(answer_poll_s=value)
