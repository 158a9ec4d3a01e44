"""The polled receive of the rig bridge (hw.rig.net.PolledReceiver) on real loopback UDP.

A sender thread stands in for the rig's once-a-period datagrams; the checks are
on what is received and how (polled or blocked), never on timing figures.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest

from hw.errors import ConfigError
from hw.rig import net
from hw.rig.server import ServerConfig
from hw.rig.standin import RigConfig

PERIOD_NS = 2_000_000


@pytest.fixture()
def link():
    rx = net.open_udp("127.0.0.1", 0, timeout=0.05)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield rx, tx
    rx.close()
    tx.close()


def _send_every_period(tx, dest, payloads, skip=()):
    """Send payloads[i] at t0 + i periods (none for i in ``skip``), in a thread."""
    def run():
        t0 = time.perf_counter_ns() + 5 * PERIOD_NS
        for i, p in enumerate(payloads):
            net.wait_until(t0 + i * PERIOD_NS)
            if i not in skip:
                tx.sendto(p, dest)
    th = threading.Thread(target=run)
    th.start()
    return th


def test_periodic_datagrams_are_taken_in_order_and_most_while_polling(link):
    rx, tx = link
    recv = net.PolledReceiver(rx, PERIOD_NS, 300_000)
    n = 200
    th = _send_every_period(tx, rx.getsockname(), [i.to_bytes(4, "little") for i in range(n)])
    got = [int.from_bytes(recv()[0], "little") for _ in range(n)]
    th.join()
    assert got == list(range(n))  # nothing lost, duplicated or reordered by the poll
    assert recv.polled + recv.blocked == n
    # only the first datagram has no due time; a thread on a shared machine may miss a
    # window now and then, so a quarter polled is the bar (typically all but one)
    assert recv.polled >= n // 4, (recv.polled, recv.blocked)


def test_a_missing_datagram_falls_back_to_the_blocking_receive(link):
    rx, tx = link
    recv = net.PolledReceiver(rx, PERIOD_NS, 200_000)
    n = 12
    th = _send_every_period(tx, rx.getsockname(), [bytes([i]) for i in range(n)], skip={5})
    got = [recv()[0][0] for _ in range(n - 1)]
    th.join()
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
    t0 = time.perf_counter()
    with pytest.raises(BlockingIOError):  # nothing more: the socket's 50 ms timeout
        recv()
    # the window (0.3 ms) then the timeout; 2 s is far above both on any machine
    assert time.perf_counter() - t0 < 2.0


def test_a_zero_window_never_polls(link):
    rx, tx = link
    recv = net.PolledReceiver(rx, PERIOD_NS, 0)
    th = _send_every_period(tx, rx.getsockname(), [b"a", b"b", b"c"])
    assert [recv()[0] for _ in range(3)] == [b"a", b"b", b"c"]
    th.join()
    assert (recv.polled, recv.blocked) == (0, 3)


@pytest.mark.parametrize("period, window", [(0, 0), (-1, 10), (PERIOD_NS, -1)])
def test_bad_poll_settings_are_refused(link, period, window):
    with pytest.raises(ConfigError, match="poll period"):
        net.PolledReceiver(link[0], period, window)


@pytest.mark.parametrize("kw, match", [({"poll_s": 0.001}, "poll_s must be in"),
                                       ({"poll_s": -1e-6}, "poll_s must be in"),
                                       ({"period_s": 0.0}, "period_s must be > 0")])
def test_server_poll_settings_are_checked(kw, match):
    with pytest.raises(ConfigError, match=match):
        ServerConfig(**kw)


@pytest.mark.parametrize("value", [-1e-6, 0.002])
def test_stand_in_answer_poll_is_checked(value):
    with pytest.raises(ConfigError, match="answer_poll_s must be in"):
        RigConfig(answer_poll_s=value)
