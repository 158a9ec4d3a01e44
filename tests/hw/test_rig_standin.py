"""The stand-in rig's side of the sequence numbers: which answer a tick applies, across the wrap.

Real datagrams on loopback UDP into the stand-in's own receive path
(:func:`hw.rig.standin._drain`); no plant, no timing.
"""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from hw.errors import ConfigError
from hw.rig import net, standin
from hw.rig import packet as pk

TOP = pk.SEQ_MOD - 5  # five samples before the counter wraps


@pytest.fixture()
def pair():
    rig = net.open_udp("127.0.0.1", 0, timeout=None)
    rig.setblocking(False)
    srv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield rig, srv
    rig.close()
    srv.close()


def _drain_answers(pair, answers, k, seq_k):
    rig, srv = pair
    sent = net.realtime_ns()  # the earlier ticks' measurements left before the answers
    for seq, vf in answers:
        srv.sendto(pk.pack_answer(seq, 0, vf, vf), rig.getsockname())
    time.sleep(0.05)  # loopback delivers well within this
    st = standin.RigStats()
    rtt = np.full(k + 1, np.nan)
    # tick k's measurement counts as sent now: its answer is on time however long the
    # machine took to deliver the datagrams above
    got, stop = standin._drain(rig, k, seq_k, [sent] * k + [net.realtime_ns()], st, False,
                               np.random.default_rng(0), 0.0, None, rtt)
    return got, stop, st


@pytest.mark.parametrize("i", [3, 4, 5, 6])  # the tick's seq: 2^32 - 2, 2^32 - 1, 0, 1
def test_a_tick_applies_only_its_own_answer_across_the_wrap(pair, i):
    seq = pk.seq_add(TOP, i)
    before, after = pk.seq_add(seq, -1), pk.seq_add(seq, 1)
    got, stop, st = _drain_answers(pair, [(before, 1.0), (after, 2.0), (seq, 3.0)], i, seq)
    assert got == (3.0, 3.0) and not stop
    assert st.late == 1 and st.late_seqs == [before]  # the previous tick's, come late
    (seq_l, sent, arrival), = st.late_trips  # its round trip, from its own tick's send
    assert seq_l == before and 0 < sent <= arrival <= net.realtime_ns()
    assert st.bad_answers == 1  # an answer to a seq not sent yet is never applied


def test_the_first_seq_is_checked():
    with pytest.raises(ConfigError, match=r"seq0 must be in \[0, 2\^32\)"):
        standin.RigConfig(seq0=pk.SEQ_MOD)
    with pytest.raises(ConfigError, match="seq0"):
        standin.RigConfig(seq0=-1)
