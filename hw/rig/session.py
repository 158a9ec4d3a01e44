"""Session logs: every exchanged sample, appended in blocks, readable as a helilab ``Log``.

A session file is a ZIP archive of ``.npy`` members, i.e. an ``.npz``, written
front to back and never rewritten, so that a crash of the server loses at
most the block it was filling:

* ``_header.npy`` first: a 0-d unicode array holding JSON
  ``{"format": "helilab-rig-session", "version": 1, "columns": [...],
  "units": {...}, "meta": {...}}``;
* ``b000000.npy``, ``b000001.npy``, ...: float64 blocks of shape
  (rows, len(columns)), rows in time order, appended as they fill;
* ``_meta.npy`` at a clean stop: JSON with the session's packet statistics;
  then the ZIP central directory, which makes the file an ordinary ``.npz``.

Members are stored uncompressed, each behind its ZIP local header with its
size and CRC-32, so :func:`read` walks the local headers from the start and
does not need the central directory: a file cut short by a crash reads up
to its last whole block (``meta["complete"]`` is then False). ``hw.log.load``
(and so ``heli-ident fit session.npz``) recognizes the format by its first
member. Limits of the classic ZIP format: 4 GiB and 65535 members per file
(at 500 rows per block: 18 hours at 500 Hz).
"""

from __future__ import annotations

import io
import json
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from hw.errors import ConfigError, LogFormatError
from hw.log import DEFAULT_UNITS, Log

FORMAT = "helilab-rig-session"
VERSION = 1
HEADER_NAME = "_header.npy"
META_NAME = "_meta.npy"

_LOCAL = struct.Struct("<IHHHHHIIIHH")  # ZIP local file header, 30 bytes
_CENTRAL = struct.Struct("<IHHHHHHIIIHHHHHII")  # central directory entry, 46 bytes
_END = struct.Struct("<IHHHHIIH")  # end of central directory, 22 bytes
_SIG_LOCAL, _SIG_CENTRAL, _SIG_END = 0x04034B50, 0x02014B50, 0x06054B50
_DOS_DATE = (2026 - 1980) << 9 | 1 << 5 | 1  # members carry a fixed date: runs repeat
_MAX_MEMBERS = 65535
_MAX_BYTES = 2**32 - 1


def _npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asarray(arr), allow_pickle=False)
    return buf.getvalue()


def _json_member(obj: dict) -> bytes:
    return _npy_bytes(np.array(json.dumps(obj, default=str)))


class SessionWriter:
    """Appends rows to a session file, one block at a time.

    Parameters
    ----------
    path : the ``.npz`` to create (it must not exist: a session never
        overwrites a file).
    columns : names of the row's values, in order (the first must be ``t``).
    units : unit of each column (defaults from :data:`hw.log.DEFAULT_UNITS`).
    meta : provenance stored in the header (controller, rig, ports...).
    block_rows : rows per block; a crash loses at most this many samples.

    ``row()`` hands out the next row (a view, length len(columns)) to fill
    in place and ``commit()`` keeps it; ``append(values)`` keeps a row given
    whole. Either way the row lands in the preallocated block buffer.
    """

    def __init__(self, path: str | os.PathLike, columns: list[str], *,
                 units: dict[str, str] | None = None, meta: dict | None = None,
                 block_rows: int = 500):
        self.path = Path(path)
        if self.path.suffix != ".npz":
            raise ConfigError(f"{self.path}: a session log must end in .npz")
        if not columns or columns[0] != "t":
            raise ConfigError(f"session columns must start with 't', got {columns[:1]}")
        if block_rows < 1:
            raise ConfigError(f"block_rows must be >= 1, got {block_rows}")
        self.columns = list(columns)
        self.block_rows = int(block_rows)
        self._buf = np.full((self.block_rows, len(columns)), np.nan)
        self._n = 0
        self.rows_written = 0
        self.blocks = 0
        self._members: list[tuple[bytes, int, int, int]] = []  # name, crc, size, offset
        self._offset = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise ConfigError(f"{self.path}: already exists (a session never overwrites a "
                              f"file; choose another name)") from None
        except OSError as exc:
            raise ConfigError(f"{self.path}: cannot create the session log ({exc})") from None
        u = {c: (units or {}).get(c, DEFAULT_UNITS.get(c, "")) for c in self.columns}
        self._write_member(HEADER_NAME, _json_member(
            {"format": FORMAT, "version": VERSION, "columns": self.columns, "units": u,
             "meta": meta or {}}))

    # -- per sample ----------------------------------------------------------------
    def row(self) -> np.ndarray:
        """The next row to fill (NaN-initialized view into the block buffer)."""
        return self._buf[self._n]

    def commit(self) -> bool:
        """Keep the filled row; True when that filled the block (call :meth:`flush`)."""
        self._n += 1
        return self._n == self.block_rows

    def append(self, values) -> bool:
        """Keep one row given whole (len(columns) numbers, in order); True when that
        filled the block (call :meth:`flush`). One copy into the block buffer."""
        self._buf[self._n] = values
        self._n += 1
        return self._n == self.block_rows

    def flush(self) -> None:
        """Append the rows kept so far as one block (nothing when there are none)."""
        if self._n == 0:
            return
        self._write_member(f"b{self.blocks:06d}.npy", _npy_bytes(self._buf[:self._n]))
        self.blocks += 1
        self.rows_written += self._n
        self._n = 0
        self._buf.fill(np.nan)

    def close(self, meta: dict | None = None) -> None:
        """Flush, append the final metadata and the central directory."""
        if self._fd < 0:
            return
        self.flush()
        self._write_member(META_NAME, _json_member(meta or {}))
        cd = bytearray()
        for name, crc, size, off in self._members:
            cd += _CENTRAL.pack(_SIG_CENTRAL, 20, 20, 0, 0, 0, _DOS_DATE, crc, size, size,
                                len(name), 0, 0, 0, 0, 0, off) + name
        cd += _END.pack(_SIG_END, 0, 0, len(self._members), len(self._members), len(cd) - 0,
                        self._offset, 0)
        self._write(bytes(cd))
        os.fsync(self._fd)
        os.close(self._fd)
        self._fd = -1

    def abandon(self) -> None:
        """Close the file as a crash would leave it (no final block, no directory)."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    # -- internals -----------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._offset += len(data)

    def _write_member(self, name: str, data: bytes) -> None:
        if len(self._members) >= _MAX_MEMBERS - 2 or self._offset + len(data) > _MAX_BYTES:
            raise LogFormatError(f"{self.path}: session log full (ZIP limits: "
                                 f"{_MAX_MEMBERS} members, 4 GiB)")
        bname = name.encode()
        crc = zlib.crc32(data)
        head = _LOCAL.pack(_SIG_LOCAL, 20, 0, 0, 0, _DOS_DATE, crc, len(data), len(data),
                           len(bname), 0)
        self._members.append((bname, crc, len(data), self._offset))
        # one write per member: the page cache holds it even if the process dies next
        self._write(head + bname + data)


def is_session(path: str | os.PathLike) -> bool:
    """True when ``path`` starts with a session header member."""
    try:
        with open(path, "rb") as f:
            head = f.read(_LOCAL.size + len(HEADER_NAME))
    except OSError:
        return False
    if len(head) < _LOCAL.size + len(HEADER_NAME):
        return False
    fields = _LOCAL.unpack_from(head)
    return fields[0] == _SIG_LOCAL and head[_LOCAL.size:] == HEADER_NAME.encode()


def _members(data: bytes):
    """(name, payload) of each whole member from the start; stops at the first torn one."""
    pos = 0
    while pos + _LOCAL.size <= len(data):
        sig, _, _, comp, _, _, crc, csize, usize, nlen, xlen = _LOCAL.unpack_from(data, pos)
        if sig != _SIG_LOCAL or comp != 0 or csize != usize:
            return
        start = pos + _LOCAL.size + nlen + xlen
        end = start + csize
        if end > len(data):
            return  # cut short by a crash
        payload = data[start:end]
        if zlib.crc32(payload) != crc:
            return
        yield data[pos + _LOCAL.size:pos + _LOCAL.size + nlen].decode(errors="replace"), payload
        pos = end


def read(path: str | os.PathLike) -> Log:
    """The session as a :class:`hw.log.Log` (all whole blocks, even after a crash).

    ``meta`` holds the header's metadata, the final statistics when the
    session stopped cleanly, ``complete`` (bool) and ``blocks``. Raises
    LogFormatError naming the file when it is not a readable session.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read the session log ({exc})") from None
    header = None
    blocks: list[np.ndarray] = []
    final = None
    for name, payload in _members(data):
        try:
            arr = np.lib.format.read_array(io.BytesIO(payload), allow_pickle=False)
        except ValueError as exc:
            raise LogFormatError(f"{path}: member {name}: not an .npy array ({exc})") from None
        if name == HEADER_NAME:
            header = json.loads(str(arr))
        elif name == META_NAME:
            final = json.loads(str(arr))
        elif name.startswith("b") and header is not None:
            if arr.ndim != 2 or arr.shape[1] != len(header["columns"]):
                raise LogFormatError(f"{path}: member {name}: block of shape {arr.shape}, "
                                     f"expected (rows, {len(header['columns'])})")
            blocks.append(arr)
    if header is None or header.get("format") != FORMAT:
        raise LogFormatError(f"{path}: not a helilab rig session log (no {HEADER_NAME})")
    if header.get("version") != VERSION:
        raise LogFormatError(f"{path}: session log version {header.get('version')}, this "
                             f"helilab reads version {VERSION}")
    cols = header["columns"]
    mat = np.concatenate(blocks) if blocks else np.empty((0, len(cols)))
    meta = dict(header.get("meta", {}))
    if final is not None:
        meta.update(final)
    meta.update({"source": str(path), "complete": final is not None, "blocks": len(blocks),
                 "format": FORMAT})
    sig = {c: mat[:, i] for i, c in enumerate(cols) if c != "t"}
    return Log(mat[:, cols.index("t")], sig, dict(header.get("units", {})), meta)


def as_applied(log: Log) -> tuple[Log, np.ndarray]:
    """The session with ``Vf Vb Vs Vd`` as the rig applied them, and the rows whose
    applied voltages the session cannot tell, (log, unknown (n,) bool).

    A row holds the voltages the server sent; when the next datagram carries
    the rig's MISSED flag the answer came too late and the rig held the
    voltages it applied over the tick before, which replace the sent ones
    (``held`` = 1 in the returned log). When that datagram also carries
    WATCHDOG, the rig applied its own safe voltages, which only the rig's
    configuration knows: such rows are unknown, as is a missed row right
    after a gap (what the rig held came from a sample the session lacks). A
    log without missed answers comes back as it is, ``held`` all 0.
    """
    from hw.rig.packet import Flag  # lazy: packet does not need the log modules

    n = log.n
    unknown = np.zeros(n, bool)
    held = np.zeros(n)
    if n < 2 or not {"flags", "gap", "Vf", "Vb"} <= log.signals.keys():
        return log, unknown
    flags = log["flags"].astype(np.int64)
    follows = np.r_[log["gap"][1:] == 0, False]  # the next row is the very next sample
    nxt = np.r_[flags[1:], 0]
    missed = follows & ((nxt & Flag.MISSED) != 0)
    if not missed.any():
        return log, unknown
    vf, vb = log["Vf"].copy(), log["Vb"].copy()
    gap = log["gap"]
    for i in np.flatnonzero(missed):  # in order: a held voltage may itself have been held
        if nxt[i] & Flag.WATCHDOG or i == 0 or gap[i] != 0 or unknown[i - 1]:
            unknown[i] = True
        else:
            vf[i], vb[i], held[i] = vf[i - 1], vb[i - 1], 1.0
    sig = dict(log.signals) | {"Vf": vf, "Vb": vb, "Vs": vf + vb, "Vd": vb - vf,
                               "held": held}
    return Log(log.t, sig, dict(log.units) | {"held": "1"}, dict(log.meta)), unknown


def stretches(log: Log, min_s: float = 0.0) -> list[Log]:
    """The gap-free stretches of a session log longer than ``min_s`` seconds, in order.

    A lost or stale measurement leaves no row (the server never answered it,
    so the rig held its last voltages over that tick): a row whose ``gap`` is
    not 0 starts a new stretch, and so does one the controllers restarted at
    (``status`` RESTARTED: a new run of the rig model, or the link back after
    a loss). Within a stretch the rows are consecutive 2 ms samples, so each
    is a log of uniform time that :mod:`ident` fits as it fits any log; each
    keeps the session's metadata plus ``stretch`` = [first, last] t, s.
    A log that is not a session, or a session without a gap, comes back as
    ``[log]``. The voltages are the ones the rig applied (:func:`as_applied`); a
    row whose applied voltages are unknown ends its stretch and is left out.
    Raises LogFormatError naming the file and its longest stretch when no
    stretch is longer than ``min_s``.
    """
    if log.meta.get("format") != FORMAT or log.n == 0:
        return [log]
    from hw.rig.packet import Status  # lazy: packet does not need the log modules

    log, unknown = as_applied(log)
    new = log["gap"] != 0
    new |= (log["status"].astype(np.int64) & Status.RESTARTED) != 0
    new |= np.r_[False, unknown[:-1]]  # the row after an unknown one starts afresh
    new[0] = False
    if not new.any() and not unknown.any():
        return [log]
    starts = np.concatenate([[0], np.flatnonzero(new), [log.n]])
    out, longest = [], (0.0, 0.0)
    for a, b in zip(starts[:-1], starts[1:], strict=True):
        if unknown[b - 1]:
            b -= 1  # the stretch ends before the row the session cannot tell
        if b - a < 2:
            continue
        t = log.t[a:b]
        span = float(t[-1] - t[0])
        longest = max(longest, (span, float(t[0])))
        if span > min_s:
            out.append(Log(t.copy(), {k: v[a:b].copy() for k, v in log.signals.items()},
                           dict(log.units), dict(log.meta) | {"stretch": [float(t[0]),
                                                                        float(t[-1])]}))
    if not out:
        lost = int(np.sum(log["gap"]))
        raise LogFormatError(
            f"{log.meta.get('source', '<session>')}: {lost} lost samples split the session "
            f"into {starts.size - 1} gap-free stretches, none longer than {min_s:g} s (the "
            f"longest {longest[0]:.3f} s from t {longest[1]:.3f} s); fit a session with "
            f"fewer losses")
    return out
