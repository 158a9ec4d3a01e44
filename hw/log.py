"""``Log``: a time vector plus named signals with units.

A simulated run and a rig run become the same object, so that every tool
downstream (identification, filtering, metrics, plots) reads one form.
Arrays are time-major, float64, shape (N,).

Canonical signal names (units): ``p, e, lambda`` (rad, encoder angles),
``p_dot, e_dot, lambda_dot`` (rad/s, the rig's 50/(s+50) filtered
derivatives), ``Vf, Vb, Vs, Vd`` (V, commanded, before the clamp),
references ``p_ref, e_dot_ref, lambda_ref, e_ref`` and IMU signals
``p_acc, e_acc, p_dot_gyro, e_dot_gyro, lambda_dot_gyro``.
"""

from __future__ import annotations

import csv
import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hw.errors import LogFormatError
from hw.files import atomic_write_bytes

DEFAULT_UNITS = {
    "p": "rad", "e": "rad", "lambda": "rad",
    "p_dot": "rad/s", "e_dot": "rad/s", "lambda_dot": "rad/s",
    "Vf": "V", "Vb": "V", "Vs": "V", "Vd": "V", "Vs_tilde": "V",
    "p_ref": "rad", "e_ref": "rad", "lambda_ref": "rad", "e_dot_ref": "rad/s",
    "p_acc": "rad", "e_acc": "rad",
    "p_dot_gyro": "rad/s", "e_dot_gyro": "rad/s", "lambda_dot_gyro": "rad/s",
    "p_c": "rad", "e_c": "rad", "lambda_imu_zero": "rad",
    "p_hat": "rad", "e_hat": "rad", "lambda_hat": "rad",
    "p_dot_hat": "rad/s", "e_dot_hat": "rad/s", "lambda_dot_hat": "rad/s",
    "gamma": "rad s", "zeta": "rad",
}


@dataclass
class Log:
    """One recorded or simulated run.

    t: (N,) s, strictly increasing. signals: name -> (N,) array.
    units: name -> unit string. meta: provenance (source file, rig, controller...).
    """

    t: np.ndarray
    signals: dict[str, np.ndarray]
    units: dict[str, str] = field(default_factory=dict)
    meta: dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float).reshape(-1)
        src = self.meta.get("source", "<log>")
        for k, v in list(self.signals.items()):
            arr = np.asarray(v, dtype=float).reshape(-1)
            if arr.shape != self.t.shape:
                raise LogFormatError(f"{src}: signal {k!r} has {arr.size} samples, "
                                     f"time has {self.t.size}")
            self.signals[k] = arr
            self.units.setdefault(k, DEFAULT_UNITS.get(k, ""))

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            src = self.meta.get("source", "<log>")
            raise LogFormatError(f"{src}: missing required signal {name!r} "
                                 f"(has {sorted(self.signals)})") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    @property
    def n(self) -> int:
        return int(self.t.size)

    @property
    def dt(self) -> float:
        """Median sample time, s."""
        return float(np.median(np.diff(self.t))) if self.n > 1 else float("nan")

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.n else 0.0

    def slice(self, t0: float, t1: float) -> Log:
        """The samples with t0 <= t < t1 (a segment, same units and meta)."""
        m = (self.t >= t0) & (self.t < t1)
        return Log(self.t[m], {k: v[m] for k, v in self.signals.items()}, dict(self.units),
                   dict(self.meta) | {"segment": [float(t0), float(t1)]})

    def matrix(self, names: list[str] | tuple[str, ...]) -> np.ndarray:
        """Signals stacked time-major, shape (N, len(names))."""
        return np.column_stack([self[n] for n in names])

    def to_pandas(self):
        """A ``pandas.DataFrame``: one float64 column per signal, indexed by time ``t`` (s).

        Units go to ``df.attrs["units"]`` and the provenance to ``df.attrs["meta"]``, so
        :meth:`from_pandas` gives the same Log back.
        """
        import pandas as pd

        df = pd.DataFrame({k: v.copy() for k, v in self.signals.items()},
                          index=pd.Index(self.t.copy(), name="t"))
        df.attrs["units"] = dict(self.units)
        df.attrs["meta"] = dict(self.meta)
        return df

    @classmethod
    def from_pandas(cls, df, units: dict[str, str] | None = None,
                    meta: dict[str, object] | None = None) -> Log:
        """A Log from a DataFrame indexed by time in s (or with a ``t`` column).

        Every other column becomes a signal (numbers only). ``units``/``meta`` default to
        ``df.attrs`` (as :meth:`to_pandas` writes them), then to the canonical units.
        Raises LogFormatError naming the column that is not numeric.
        """
        src = (meta or df.attrs.get("meta", {})).get("source", "<DataFrame>")
        if "t" in df.columns:
            t, cols = df["t"].to_numpy(dtype=float), [c for c in df.columns if c != "t"]
        else:
            t, cols = np.asarray(df.index, dtype=float), list(df.columns)
        sig = {}
        for c in cols:
            try:
                sig[str(c)] = df[c].to_numpy(dtype=float)
            except (TypeError, ValueError):
                raise LogFormatError(f"{src}: column {c!r} is not numeric "
                                     f"(dtype {df[c].dtype})") from None
        return cls(t, sig, dict(units if units is not None else df.attrs.get("units", {})),
                   dict(meta if meta is not None else df.attrs.get("meta", {})))


def save(log: Log, path: str | os.PathLike) -> None:
    """Write ``log`` as ``.npz`` or ``.csv`` (by suffix), atomically."""
    path = Path(path)
    if path.suffix == ".npz":
        buf = io.BytesIO()
        np.savez_compressed(buf, t=log.t, **{f"s_{k}": v for k, v in log.signals.items()},
                            _units=json.dumps(log.units), _meta=json.dumps(log.meta, default=str))
        atomic_write_bytes(path, buf.getvalue())
    elif path.suffix == ".csv":
        names = list(log.signals)
        out = io.StringIO()
        out.write(f"# helilab log; meta: {json.dumps(log.meta, default=str)}\n")
        w = csv.writer(out)
        w.writerow(["t"] + names)
        w.writerow(["s"] + [log.units.get(n, "") for n in names])
        for i in range(log.n):
            w.writerow([repr(float(log.t[i]))] + [repr(float(log.signals[n][i])) for n in names])
        atomic_write_bytes(path, out.getvalue().encode())
    else:
        raise LogFormatError(f"{path}: unknown log format {path.suffix!r} (use .npz or .csv)")


def load(path: str | os.PathLike, *, check: bool = True, allow_glitches: bool = False) -> Log:
    """Read a log written by :func:`save` (``.npz`` or ``.csv`` with a units row),
    or a rig session log (:mod:`hw.rig.session`).

    With ``check`` (default) the log passes the same validation as a rig log
    (:func:`hw.logio.check_log`: non-finite samples, time, degrees, glitches).
    Raises LogFormatError naming the file (and the signal and first bad sample).
    """
    path = Path(path)
    if not path.exists():
        raise LogFormatError(f"{path}: log file not found")
    if path.is_dir():
        raise LogFormatError(f"{path}: is a folder, expected a log file")
    if path.suffix == ".npz":
        from hw.rig import session  # lazy: hw.rig imports this module

        # a rig session is written in blocks (a crash loses at most the last one)
        if session.is_session(path):
            # its samples passed the server's packet checks (a malformed, non-finite or
            # out-of-range datagram is dropped, never logged); lost packets are gaps in
            # its time and a killed session may hold no sample: both are its record
            return session.read(path)
        log = _load_npz(path)
    elif path.suffix == ".csv":
        log = _load_csv(path)
    else:
        raise LogFormatError(f"{path}: unknown log format {path.suffix!r} (use .npz or .csv)")
    if check:
        from hw.logio import check_log

        check_log(log, allow_glitches=allow_glitches)
    return log


def _load_npz(path: Path) -> Log:
    if path.stat().st_size == 0:
        raise LogFormatError(f"{path}: empty file, not a helilab .npz log")
    try:
        with np.load(path, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise LogFormatError(f"{path}: a single .npy array, not a helilab .npz log")
            if "t" not in z.files:
                raise LogFormatError(f"{path}: not a helilab .npz log (no time array 't'; "
                                     f"has {sorted(z.files)})")
            t = z["t"]
            sig = {k[2:]: z[k] for k in z.files if k.startswith("s_")}
            units = json.loads(str(z["_units"])) if "_units" in z.files else {}
            meta = json.loads(str(z["_meta"])) if "_meta" in z.files else {}
    except LogFormatError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        # numpy raises any of these on a file that is not a zip, or a truncated one
        raise LogFormatError(f"{path}: not a readable helilab .npz log "
                             f"({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict) or not isinstance(units, dict):
        raise LogFormatError(f"{path}: not a helilab .npz log (bad _meta or _units)")
    meta["source"] = str(path)
    try:
        return Log(t, sig, units, meta)
    except (ValueError, TypeError) as exc:
        raise LogFormatError(f"{path}: not a helilab .npz log (arrays are not numeric "
                             f"vectors: {exc})") from None


def _load_csv(path: Path) -> Log:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise LogFormatError(f"{path}: CSV log is not UTF-8 text (byte {exc.start}: "
                             f"{exc.reason})") from None
    lines = [ln for ln in text.splitlines() if not ln.startswith("#") and ln.strip()]
    rows = list(csv.reader(lines))
    if len(rows) < 2:
        raise LogFormatError(f"{path}: CSV log needs a header row and data rows")
    header = [h.strip() for h in rows[0]]
    if "t" not in header:
        raise LogFormatError(f"{path}: CSV header has no 't' column (got {header})")
    units = {}
    body = rows[1:]
    if body and not _is_number(body[0][0]):
        units = dict(zip(header, (u.strip() for u in body[0]), strict=False))
        body = body[1:]
    data = np.full((len(body), len(header)), np.nan)
    for i, row in enumerate(body):
        if len(row) != len(header):
            raise LogFormatError(f"{path}: row {i} has {len(row)} columns, header has "
                                 f"{len(header)}")
        for j, cell in enumerate(row):
            try:
                data[i, j] = float(cell)
            except ValueError:
                raise LogFormatError(f"{path}: signal {header[j]!r}, sample {i}: "
                                     f"not a number ({cell!r})") from None
    ti = header.index("t")
    sig = {h: data[:, j] for j, h in enumerate(header) if j != ti}
    units.pop("t", None)
    return Log(data[:, ti], sig, units, {"source": str(path)})


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False
