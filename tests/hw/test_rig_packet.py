"""The rig datagram layout: offsets, the shared test vector, and every reject path."""

from __future__ import annotations

import math
import shutil
import struct
import subprocess

import numpy as np
import pytest

from hw.rig import packet as pk
from tests.conftest import REPO

VECTOR = REPO / "matlab" / "heli_packet_vector.txt"


def _meas(**over):
    args = dict(seq=7, flags=pk.Flag.ARMED, t=0.014, meas=[0.1, 0.2, -0.3, 0.4, 1.5, -0.6],
                imu=[0.01, 0.02, 0.03, 0.1, 0.2, 9.81], ref=[0.2, 0.1, 0.0, -0.1])
    args.update(over)
    return pk.pack_measurement(args["seq"], args["flags"], args["t"], args["meas"],
                               args["imu"], args["ref"])


def test_sizes_and_documented_offsets():
    assert (pk.MEAS_SIZE, pk.ANSWER_SIZE) == (152, 32)
    data = _meas()
    o = pk.MEAS_OFFSETS
    assert struct.unpack_from("<I", data, o["magic"])[0] == pk.MAGIC
    assert data[:4] == b"HELI"
    assert struct.unpack_from("<H", data, o["version"])[0] == pk.VERSION
    assert struct.unpack_from("<H", data, o["kind"])[0] == pk.KIND_MEAS
    assert struct.unpack_from("<I", data, o["seq"])[0] == 7
    assert struct.unpack_from("<I", data, o["flags"])[0] == pk.Flag.ARMED
    assert struct.unpack_from("<d", data, o["t"])[0] == 0.014
    assert struct.unpack_from("<6d", data, o["meas"])[4] == 1.5
    assert struct.unpack_from("<6d", data, o["imu"])[5] == 9.81
    assert struct.unpack_from("<4d", data, o["ref"])[3] == -0.1
    ans = pk.pack_answer(9, 0x201, 3.5, -1.0)
    a = pk.ANSWER_OFFSETS
    assert struct.unpack_from("<I", ans, a["seq"])[0] == 9
    assert struct.unpack_from("<I", ans, a["status"])[0] == 0x201
    assert struct.unpack_from("<dd", ans, a["Vf"]) == (3.5, -1.0)


def test_round_trip_is_exact():
    m = pk.decode(_meas(seq=2**32 - 1, t=1234.5678))
    assert isinstance(m, pk.Measurement)
    assert (m.seq, m.t) == (2**32 - 1, 1234.5678)
    np.testing.assert_array_equal(m.meas, [0.1, 0.2, -0.3, 0.4, 1.5, -0.6])  # binary64 kept
    assert pk.unpack_answer(pk.pack_answer(5, 3, 1.25, -2.5)) == (5, 3, 1.25, -2.5)


def test_shared_vector_file_is_what_python_packs():
    # the MATLAB side (matlab/heli_packet_selftest.m) checks its bytes against this file
    assert VECTOR.read_text() == pk.vector_text()
    blocks = {}
    for line in VECTOR.read_text().splitlines():
        if line.startswith("name "):
            name = line.split()[1]
        elif line.startswith("hex "):
            blocks[name] = bytes.fromhex(line.split()[1])
    m = pk.decode(blocks["measurement"])
    assert m.seq == 4000000001 and m.t == 12.346
    assert pk.unpack_answer(blocks["answer"]) == (4000000001, 0x201, 3.75, -1.125)


@pytest.mark.parametrize("data, why", [
    (b"", pk.Reject.SIZE),
    (_meas()[:-1], pk.Reject.SIZE),
    (_meas() + b"\0", pk.Reject.SIZE),
    (b"XELI" + _meas()[4:], pk.Reject.MAGIC),
    (_meas()[:4] + struct.pack("<H", 2) + _meas()[6:], pk.Reject.VERSION),
    (_meas()[:6] + struct.pack("<H", pk.KIND_ANSWER) + _meas()[8:], pk.Reject.KIND),
    (_meas(t=math.nan), pk.Reject.NONFINITE),
    (_meas(meas=[0, math.inf, 0, 0, 0, 0]), pk.Reject.NONFINITE),
    (_meas(ref=[0, 0, math.nan, 0]), pk.Reject.NONFINITE),
    (_meas(t=-1.0), pk.Reject.RANGE),
    (_meas(meas=[1e6, 0, 0, 0, 0, 0]), pk.Reject.RANGE),
    (_meas(meas=[0, 0, 0, 5e3, 0, 0]), pk.Reject.RANGE),
    (_meas(imu=[0, 0, 0, 0, 0, -1e300]), pk.Reject.RANGE),
    (_meas(ref=[0, 1e9, 0, 0]), pk.Reject.RANGE),
])
def test_malformed_measurements_are_rejected_with_their_cause(data, why):
    assert pk.decode(data) == why
    assert pk.decode_into(data, np.empty(pk.DECODED_SIZE)) == why


def test_bad_answers_are_none():
    good = pk.pack_answer(1, 0, 1.0, 1.0)
    assert pk.unpack_answer(good[:-1]) is None
    assert pk.unpack_answer(b"XELI" + good[4:]) is None
    assert pk.unpack_answer(pk.pack_answer(1, 0, math.nan, 1.0)) is None
    assert pk.unpack_answer(pk.pack_answer(1, 0, 1e4, 1.0)) is None
    assert pk.unpack_answer(_meas()) is None


@pytest.mark.skipif(shutil.which("octave") is None, reason="GNU Octave not installed")
def test_matlab_functions_pack_the_same_bytes():
    """matlab/heli_pack.m and heli_unpack.m against the shared vector, in GNU Octave."""
    proc = subprocess.run(["octave", "--no-gui", "--quiet", "--no-window-system", "--eval",
                           f"heli_packet_selftest('{VECTOR}')"], cwd=VECTOR.parent,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "heli_packet_selftest: ok" in proc.stdout


# --- sequence numbers across the u32 wrap ---------------------------------------------

TOP = pk.SEQ_MOD - 5  # five samples before the counter wraps


def test_serial_number_distance_across_the_wrap():
    assert pk.seq_add(TOP, 4) == pk.SEQ_MOD - 1 and pk.seq_add(TOP, 5) == 0
    assert pk.seq_add(TOP, 7) == 2
    assert pk.seq_diff(2, TOP) == 7 and pk.seq_diff(TOP, 2) == -7
    assert pk.seq_diff(0, pk.SEQ_MOD - 1) == 1
    assert pk.seq_diff(5, 5) == 0
    # the far side of the circle: up to 2^31 - 1 ahead, exactly 2^31 counts as behind
    assert pk.seq_diff(pk.seq_add(TOP, 2**31 - 1), TOP) == 2**31 - 1
    assert pk.seq_diff(pk.seq_add(TOP, 2**31), TOP) == -(2**31)


def _tracked(seqs):
    tr = pk.SeqTracker()
    return [tr.observe(s) for s in seqs], tr


def test_in_order_samples_cross_the_wrap_without_a_gap():
    seqs = [pk.seq_add(TOP, i) for i in range(12)]  # ..., 2^32 - 1, 0, 1, ...
    out, tr = _tracked(seqs)
    assert out == [0] * 12 and tr.newest == 6


def test_gaps_reorders_duplicates_and_stale_across_the_wrap():
    s = [pk.seq_add(TOP, i) for i in range(12)]
    # TOP+3 (2^32 - 2) and TOP+5 (0) lost, then TOP+5 late; TOP+7 (2) twice;
    # TOP+4 (2^32 - 1) again after the wrap; TOP+9 skipped for good
    arrive = [s[0], s[1], s[2], s[4], s[6], s[5], s[7], s[7], s[4], s[8], s[10]]
    out, _ = _tracked(arrive)
    S, R = pk.SeqTracker.STALE, pk.SeqTracker.REORDERED
    assert out == [0, 0, 0, 1, 1, R, 0, S, S, 0, 1]


def test_a_forward_jump_longer_than_the_memory_is_counted_but_not_remembered():
    out, tr = _tracked([TOP, pk.seq_add(TOP, pk.SEQ_MEMORY + 1), pk.seq_add(TOP, 1)])
    assert out == [0, pk.SEQ_MEMORY, pk.SeqTracker.STALE]  # a late one: stale, not reordered
    # skipped seqs are forgotten once SEQ_MEMORY behind: the next lap's numbers are new
    out, tr = _tracked([TOP, pk.seq_add(TOP, 2)] + [pk.seq_add(TOP, 3 + i)
                                                    for i in range(pk.SEQ_MEMORY + 1)])
    assert out[:2] == [0, 1] and not any(out[2:])
    assert tr.observe(pk.seq_add(TOP, 1)) == pk.SeqTracker.STALE  # forgotten


def test_finite_fields_whose_sum_overflows_are_out_of_range_not_nonfinite():
    # the finiteness check sums the floats first; 2 x 1e308 overflows that sum although
    # every field is finite: the datagram is then rejected for its range
    data = _meas(meas=[1e308, 0, 1e308, 0, 0, 0])
    assert pk.unpack_measurement(data) == pk.Reject.RANGE
    good = _meas()
    fields = pk.unpack_measurement(good)
    assert isinstance(fields, tuple) and fields[pk.F_SEQ] == pk.decode(good).seq
