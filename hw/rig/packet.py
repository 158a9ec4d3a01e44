"""The datagram layout between the rig's Simulink/QUARC model and helilab.

One UDP datagram per 2 ms sample in each direction, little-endian, no
padding (every field sits on its natural alignment anyway). The exact
table with byte offsets is in ``docs/rig-bridge.md``; ``matlab/heli_pack.m``
and ``matlab/heli_unpack.m`` build the same bytes, and the shared vector
``matlab/heli_packet_vector.txt`` (written by :func:`vector_text`)
binds the two sides.

Measurement (rig -> helilab), :data:`MEAS_SIZE` = 152 bytes::

    magic u32, version u16, kind u16 (= 1), seq u32, flags u32, t f64,
    meas 6 x f64  [p, p_dot, e, e_dot, lambda, lambda_dot]   (rad, rad/s)
    imu  6 x f64  [gx, gy, gz (rad/s), ax, ay, az (m/s^2)]   (raw IMU, body axes)
    ref  4 x f64  [p_ref, e_dot_ref, lambda_ref, e_ref]      (rad, rad/s, rad, rad)

Answer (helilab -> rig), :data:`ANSWER_SIZE` = 32 bytes::

    magic u32, version u16, kind u16 (= 2), seq u32 (echo), status u32, Vf f64, Vb f64

Decoding never raises: a datagram that is short, long, foreign, of another
version, non-finite or out of range comes back as a :class:`Reject` cause,
so the real-time loop counts it and drops it.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from dataclasses import dataclass
from enum import IntEnum, IntFlag

import numpy as np

MAGIC = 0x494C4548  # the bytes b"HELI" read as a little-endian uint32
VERSION = 1
KIND_MEAS = 1
KIND_ANSWER = 2

_HEAD = "<IHHII"  # magic, version, kind, seq, flags|status
MEAS_FORMAT = _HEAD + "d" + "6d" + "6d" + "4d"
ANSWER_FORMAT = _HEAD + "dd"
MEAS_SIZE = struct.calcsize(MEAS_FORMAT)  # 152
ANSWER_SIZE = struct.calcsize(ANSWER_FORMAT)  # 32
_MEAS = struct.Struct(MEAS_FORMAT)
_ANSWER = struct.Struct(ANSWER_FORMAT)

#: Byte offsets of the measurement's fields (the table of docs/rig-bridge.md).
MEAS_OFFSETS = {"magic": 0, "version": 4, "kind": 6, "seq": 8, "flags": 12, "t": 16,
                "meas": 24, "imu": 72, "ref": 120}
ANSWER_OFFSETS = {"magic": 0, "version": 4, "kind": 6, "seq": 8, "status": 12, "Vf": 16,
                  "Vb": 24}

#: Largest magnitude a field may hold: angles (travel winds up over turns), rates,
#: accelerations and references beyond these are sensor or packing faults.
MAX_ANGLE = 1.0e3  # rad
MAX_RATE = 1.0e3  # rad/s
MAX_ACC = 1.0e3  # m/s^2
MAX_TIME = 1.0e7  # s (115 days of uptime)
MAX_VOLTAGE = 1.0e3  # V, an answer beyond this is not a voltage


class Flag(IntFlag):
    """Bits of the measurement's ``flags`` word (set by the rig model)."""

    ARMED = 0x01  # the operator's enable switch: clear -> helilab answers safe voltages
    IMU_VALID = 0x02  # a new IMU sample arrived this tick (imu fields hold it)
    WATCHDOG = 0x04  # the rig is holding its safe voltages (no answer within its watchdog)
    MISSED = 0x08  # the answer to the previous sample did not arrive within its period
    RESET = 0x10  # first sample of a run: controllers start from their initial state


class Status(IntFlag):
    """Bits of the answer's ``status`` word; the low byte is the fallback level."""

    LEVEL_MASK = 0xFF  # 0 = the chosen controller, 1.. = its fallbacks, 0xFF = safe
    V_CLIPPED = 0x100  # the controller asked for voltages outside [v_min, v_max]
    REF_CLIPPED = 0x200  # a reference was outside the rig's envelope
    GAP = 0x400  # samples were lost just before this one
    SAFE = 0x800  # safe voltages: not armed, or stopping
    STOP = 0x1000  # the server is stopping: hold these voltages
    RESTARTED = 0x2000  # the controllers started afresh at this sample (new run, link loss)


SAFE_LEVEL = 0xFF


class Reject(IntEnum):
    """Why a datagram was dropped."""

    SIZE = 1  # not MEAS_SIZE bytes
    MAGIC = 2
    VERSION = 3
    KIND = 4
    NONFINITE = 5  # NaN or inf in a float field
    RANGE = 6  # a field beyond the MAX_* bounds


# --- sequence numbers ------------------------------------------------------------------
#
# seq is a u32 that wraps after 2^32 samples (99 days at 500 Hz), and the rig model
# may start a run at any value: order is decided by serial-number arithmetic
# (RFC 1982, SERIAL_BITS = 32), never by comparing the integers.

SEQ_MOD = 1 << 32
_SEQ_HALF = 1 << 31
#: How far behind the newest seq a skipped one is remembered, so that its late
#: arrival counts as a reorder rather than a loss (samples, 2 s at 500 Hz).
SEQ_MEMORY = 1000


def seq_add(seq: int, n: int) -> int:
    """``seq + n`` on the 32-bit sequence circle."""
    return (seq + n) % SEQ_MOD


def seq_diff(a: int, b: int) -> int:
    """How far ``a`` lies ahead of ``b`` (negative: behind), in [-2^31, 2^31).

    RFC 1982 leaves a distance of exactly 2^31 undefined; it counts as behind
    here (such a datagram is stale, never acted on).
    """
    d = (a - b) % SEQ_MOD
    return d - SEQ_MOD if d >= _SEQ_HALF else d


class SeqTracker:
    """Order of one run's measurement datagrams: gaps, stale ones and reorders.

    :meth:`observe` takes each arriving seq and returns the number of seqs
    skipped just before it (0: in order) when it is the newest so far, or
    :data:`STALE` / :data:`REORDERED` when it is not (older than, or equal to,
    the newest: to be dropped; REORDERED when it was one of the skipped ones,
    within :data:`SEQ_MEMORY`). :meth:`reset` starts a new run.
    """

    STALE = -1
    REORDERED = -2

    def __init__(self) -> None:
        self.newest: int | None = None
        self._missing: set[int] = set()
        self._order: deque[int] = deque()  # the skipped seqs, oldest first

    def reset(self) -> None:
        self.newest = None
        self._missing.clear()
        self._order.clear()

    def observe(self, seq: int) -> int:
        if self.newest is None:
            self.newest = seq
            return 0
        ahead = seq_diff(seq, self.newest)
        if ahead <= 0:
            if seq in self._missing:
                self._missing.discard(seq)
                return self.REORDERED
            return self.STALE
        gap = ahead - 1
        if 0 < gap < SEQ_MEMORY:
            skipped = [seq_add(self.newest, i) for i in range(1, ahead)]
            self._missing.update(skipped)
            self._order.extend(skipped)
        # forget the skipped ones far behind (a few per gap, never a sweep in the loop):
        # after a wrap their seqs come round again as new samples
        order = self._order
        while order and seq_diff(seq, order[0]) > SEQ_MEMORY:
            self._missing.discard(order.popleft())
        self.newest = seq
        return gap


@dataclass(frozen=True)
class Measurement:
    """One decoded measurement datagram (shapes: meas (6,), imu (6,), ref (4,))."""

    seq: int
    flags: int
    t: float
    meas: np.ndarray
    imu: np.ndarray
    ref: np.ndarray


def pack_measurement(seq: int, flags: int, t: float, meas, imu, ref) -> bytes:
    """The measurement datagram (MEAS_SIZE bytes); meas (6,), imu (6,), ref (4,)."""
    return _MEAS.pack(MAGIC, VERSION, KIND_MEAS, seq & 0xFFFFFFFF, int(flags), float(t),
                      *map(float, meas), *map(float, imu), *map(float, ref))


def pack_answer(seq: int, status: int, vf: float, vb: float) -> bytes:
    """The answer datagram (ANSWER_SIZE bytes)."""
    return _ANSWER.pack(MAGIC, VERSION, KIND_ANSWER, seq & 0xFFFFFFFF, int(status),
                        float(vf), float(vb))


def unpack_answer(data: bytes) -> tuple[int, int, float, float] | None:
    """(seq, status, Vf, Vb) of an answer, None when it is not a valid answer."""
    if len(data) != ANSWER_SIZE:
        return None
    magic, ver, kind, seq, status, vf, vb = _ANSWER.unpack(data)
    if magic != MAGIC or ver != VERSION or kind != KIND_ANSWER:
        return None
    if not (math.isfinite(vf) and math.isfinite(vb)) or max(abs(vf), abs(vb)) > MAX_VOLTAGE:
        return None
    return seq, status, vf, vb


#: Positions in the tuple :func:`unpack_measurement` returns (the struct's fields in order).
F_SEQ, F_FLAGS, F_T = 3, 4, 5
F_MEAS, F_IMU, F_REF = slice(6, 12), slice(12, 18), slice(18, 22)
_F_NUM = slice(5, 22)  # t, meas, imu, ref: the floats
_F_FIELDS = slice(6, 22)  # meas, imu, ref
#: The bound every meas/imu/ref field is within when none needs its own check.
_MAX_FIELD = min(MAX_ANGLE, MAX_RATE, MAX_ACC)


def unpack_measurement(data: bytes) -> tuple | int:
    """The fields of a good measurement datagram, else its :class:`Reject` cause.

    A good one comes back as the tuple of the layout's fields in order
    (magic, version, kind, seq, flags, t, meas (6), imu (6), ref (4)); index
    it with :data:`F_SEQ`, :data:`F_MEAS` ... A bad one as the cause (an int
    > 0). Plain Python on the tuple ``struct`` returns, no numpy: this is
    the server's per-sample path, where numpy on 17 numbers costs more than
    the checks themselves.
    """
    if len(data) != MEAS_SIZE:
        return Reject.SIZE
    v = _MEAS.unpack(data)
    if v[0] != MAGIC:
        return Reject.MAGIC
    if v[1] != VERSION:
        return Reject.VERSION
    if v[2] != KIND_MEAS:
        return Reject.KIND
    f = v[_F_NUM]
    # a sum of floats is finite only if each one is (NaN and inf propagate); a finite
    # but overflowing sum falls through to the per-field look, which finds the range
    if not math.isfinite(sum(f)):
        for x in f:
            if not math.isfinite(x):
                return Reject.NONFINITE
    if not 0.0 <= f[0] <= MAX_TIME:
        return Reject.RANGE
    g = v[_F_FIELDS]  # all finite now: max and min are exact
    if (max(g) > _MAX_FIELD or min(g) < -_MAX_FIELD) and (
            max(abs(f[1]), abs(f[3]), abs(f[5]), abs(f[13]), abs(f[15]), abs(f[16]))
            > MAX_ANGLE
            or max(abs(f[2]), abs(f[4]), abs(f[6]), abs(f[7]), abs(f[8]), abs(f[9]),
                   abs(f[14])) > MAX_RATE
            or max(abs(f[10]), abs(f[11]), abs(f[12])) > MAX_ACC):
        return Reject.RANGE
    return v


def decode_into(data: bytes, out: np.ndarray) -> int:
    """Check a measurement datagram and write its numbers into ``out``.

    ``out`` (DECODED_SIZE = 19,) float64 receives [t, meas (6), imu (6), ref (4),
    seq, flags] in that order (seq and flags as floats, exact). Returns 0
    for a good datagram, else the :class:`Reject` cause (``out`` is then
    undefined). The checks are those of :func:`unpack_measurement`.
    """
    v = unpack_measurement(data)
    if isinstance(v, int):
        return v
    out[:17] = v[_F_NUM]
    out[17] = v[F_SEQ]
    out[18] = v[F_FLAGS]
    return 0


#: Column slices of the array :func:`decode_into` fills.
D_T, D_MEAS, D_IMU, D_REF, D_SEQ, D_FLAGS = 0, slice(1, 7), slice(7, 13), slice(13, 17), 17, 18
DECODED_SIZE = 19


def decode(data: bytes) -> Measurement | Reject:
    """A :class:`Measurement`, or the :class:`Reject` cause (convenient, allocating)."""
    buf = np.empty(DECODED_SIZE)
    why = decode_into(data, buf)
    if why:
        return Reject(why)
    return Measurement(int(buf[D_SEQ]), int(buf[D_FLAGS]), float(buf[D_T]),
                       buf[D_MEAS].copy(), buf[D_IMU].copy(), buf[D_REF].copy())


# --- the vector both sides check ---------------------------------------------------------

def vector_samples() -> list[tuple[str, bytes]]:
    """Named datagrams with awkward values (negative, fractional, large seq, all flags)."""
    meas = (0.125, -1.5, -0.3125, 2.0 ** -20, 123.456, -7.0)
    imu = (0.01, -0.02, 0.03, -0.5, 0.25, -9.80665)
    ref = (0.3, -0.15, 3.141592653589793, -0.0625)
    return [
        ("measurement", pack_measurement(4000000001, Flag.ARMED | Flag.IMU_VALID | Flag.MISSED,
                                         12.346, meas, imu, ref)),
        ("answer", pack_answer(4000000001, 0x201, 3.75, -1.125)),
    ]


def vector_text() -> str:
    """The shared test vector: field values and the hex bytes of each datagram.

    Format, one datagram per block: ``name <NAME>``, then ``field <NAME>
    <values...>`` lines (decimal, exact in binary64), then ``hex <bytes>``.
    """
    lines = [f"# helilab rig packet test vector (version {VERSION}); written by",
             "# hw.rig.packet.vector_text(), checked by tests/hw/test_rig_packet.py",
             "# and matlab/heli_packet_selftest.m"]
    for name, data in vector_samples():
        lines.append(f"name {name}")
        if name == "measurement":
            m = decode(data)
            fields = [("seq", [m.seq]), ("flags", [m.flags]), ("t", [m.t]),
                      ("meas", list(m.meas)), ("imu", list(m.imu)), ("ref", list(m.ref))]
        else:
            seq, status, vf, vb = unpack_answer(data)
            fields = [("seq", [seq]), ("status", [status]), ("Vf", [vf]), ("Vb", [vb])]
        for fname, vals in fields:
            lines.append(f"field {fname} " + " ".join(
                str(int(v)) if fname in ("seq", "flags", "status") else repr(float(v))
                for v in vals))
        lines.append("hex " + data.hex())
    return "\n".join(lines) + "\n"
