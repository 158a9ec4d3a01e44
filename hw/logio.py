"""Reading real rig logs through a layout file, with validation.

Every lab group logs a different row order, unit and voltage convention, so a
**layout** (TOML) says how a file maps onto the canonical signal names of
:mod:`hw.log`. Supported containers:

* Simulink/QUARC "To File" ``.mat`` matrix: row 0 is time, one signal per row
  (``orientation = "rows"``; ``"columns"`` for a time-major matrix);
* "To Workspace" structure with time (``format = "struct"``): a struct with a
  ``time`` field and ``signals.values`` (N, k), columns mapped by index;
* one ``.mat`` variable per signal (``format = "vars"``), signals named by
  variable;
* CSV with a header row (``format = "csv"``), signals named by header or index;
* pairs (or more) of files of one run joined by time: a layout with
  ``[[part]]`` tables, one per file, read with ``read_log([f1, f2], layout)``.

Layout keys (all optional but ``signals``)::

    name = "ksteinsland_part1"
    format = "mat"            # mat | struct | vars | csv
    variable = "data"         # the .mat variable (default: the only one)
    orientation = "rows"      # rows | columns
    angle_unit = "rad"        # rad | deg (angles, and their rates per second)
    sum_voltage = "Vs"        # Vs | Vs_tilde: what a row named "Vs" holds
    vs0 = 7.5                 # V, added back to Vs_tilde
    rig = "heli_3_10"         # rig preset the logs come from (provenance)
    required = ["t", "p", "e", "lambda", "Vs", "Vd"]
    voltage_limit = 90.0      # V, |command| above this is a glitch (default: from the rig)
    gap_factor = 1.5          # a time step above gap_factor * median is a gap
    [signals]                 # canonical name -> row/column index or name
    t = 0
    p = 6
    [sign]                    # canonical name -> +1 or -1
    Vd = 1

After reading, ``Vf`` and ``Vb`` always exist when the log has voltages
(derived from Vs, Vd: Vs = Vf + Vb, Vd = Vb - Vf), and so do Vs and Vd.
"""

from __future__ import annotations

import csv
import math
import os
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from hw.errors import LogFormatError
from hw.log import DEFAULT_UNITS, Log
from hw.logcheck import DEGREE_SUSPECT_RAD, angle_problems, check_log, glitch_limit  # noqa: F401

#: Signals that are angles (converted from degrees when ``angle_unit = "deg"``).
ANGLE_SIGNALS = frozenset({"p", "e", "lambda", "p_ref", "e_ref", "lambda_ref", "p_acc",
                           "e_acc", "p_hat", "e_hat", "lambda_hat", "lambda_imu_zero",
                           "p_c", "e_c"})
#: Signals that are angular rates (deg/s -> rad/s with ``angle_unit = "deg"``).
RATE_SIGNALS = frozenset({"p_dot", "e_dot", "lambda_dot", "e_dot_ref", "p_dot_gyro",
                          "e_dot_gyro", "lambda_dot_gyro", "p_dot_hat", "e_dot_hat",
                          "lambda_dot_hat"})
VOLTAGE_SIGNALS = ("Vs_tilde", "Vs", "Vd", "Vf", "Vb")

LAYOUT_DIR = "layouts"
FORMATS = ("mat", "struct", "vars", "csv")


@dataclass(frozen=True)
class Layout:
    """How one family of log files maps onto canonical signals (see module doc)."""

    name: str
    signals: dict[str, int | str]
    format: str = "mat"
    variable: str | None = None
    orientation: str = "rows"
    angle_unit: str = "rad"
    sum_voltage: str = "Vs"
    vs0: float | None = None
    rig: str | None = None
    required: tuple[str, ...] = ()
    voltage_limit: float | None = None
    gap_factor: float = 1.5
    sign: dict[str, float] = field(default_factory=dict)
    parts: tuple[Layout, ...] = ()
    description: str = ""
    source: str = "<layout>"


def _layout_from_mapping(d: dict, source: str, *, is_part: bool = False) -> Layout:
    """Parse and check a layout table; ``is_part`` for a ``[[part]]`` of a joined run."""
    def err(msg: str) -> LogFormatError:
        return LogFormatError(f"{source}: layout {msg}")

    known = {"name", "signals", "format", "variable", "orientation", "angle_unit",
             "sum_voltage", "vs0", "rig", "required", "voltage_limit", "gap_factor",
             "sign", "part", "description"}
    unknown = set(d) - known
    if unknown:
        raise err(f"has unknown key(s) {sorted(unknown)}")
    if "part" in d and not (isinstance(d["part"], list)
                            and all(isinstance(x, dict) for x in d["part"])):
        raise err("part must be [[part]] tables")
    # a part inherits the run-wide keys (units, vs0, sign...) unless it sets its own
    inherit = {k: v for k, v in d.items() if k not in ("part", "signals", "required", "name")}
    parts = tuple(_layout_from_mapping(inherit | p, f"{source} [[part]] {i}", is_part=True)
                  for i, p in enumerate(d.get("part", [])))
    signals = d.get("signals", {})
    if not parts and not signals:
        raise err("needs a [signals] table (canonical name -> row index or name)")
    if not isinstance(signals, dict):
        raise err("[signals] must be a table")
    for k, v in signals.items():
        if isinstance(v, bool) or not isinstance(v, (int, str)):
            raise err(f"signal {k!r} must map to a row index or a name, got {v!r}")
    for k, v in signals.items():
        if isinstance(v, int) and v < 0:
            raise err(f"signal {k!r}: row/column index must be >= 0, got {v}")
    for key in ("name", "variable", "rig", "description"):
        if key in d and not isinstance(d[key], str):
            raise err(f"{key} must be a string, got {d[key]!r}")
    if "rig" in d:
        from hw.params import PRESETS

        if d["rig"] not in PRESETS:
            raise err(f"rig must be one of {PRESETS}, got {d['rig']!r}")
    for key, lo in (("voltage_limit", 0.0), ("gap_factor", 1.0), ("vs0", None)):
        if key in d:
            v = d[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise err(f"{key} must be a finite number, got {v!r}")
            if lo is not None and not v > lo:
                raise err(f"{key} must be > {lo:g}, got {v!r}")
    if "sign" in d and not isinstance(d["sign"], dict):
        raise err(f"sign must be a table ([sign] with name = 1 or -1), got {d['sign']!r}")
    if "required" in d and not (isinstance(d["required"], list)
                                and all(isinstance(x, str) for x in d["required"])):
        raise err(f"required must be a list of signal names, got {d['required']!r}")
    fmt = d.get("format", "mat")
    if fmt not in FORMATS:
        raise err(f"format must be one of {FORMATS}, got {fmt!r}")
    orient = d.get("orientation", "rows")
    if orient not in ("rows", "columns"):
        raise err(f"orientation must be 'rows' or 'columns', got {orient!r}")
    unit = d.get("angle_unit", "rad")
    if unit not in ("rad", "deg"):
        raise err(f"angle_unit must be 'rad' or 'deg', got {unit!r}")
    sumv = d.get("sum_voltage", "Vs")
    if sumv not in ("Vs", "Vs_tilde"):
        raise err(f"sum_voltage must be 'Vs' or 'Vs_tilde', got {sumv!r}")
    vs0 = d.get("vs0")
    uses_tilde = sumv == "Vs_tilde" or "Vs_tilde" in signals
    if uses_tilde and vs0 is None:
        raise err("logs Vs_tilde = Vs - Vs0 but gives no vs0 (V) to add back")
    sign = d.get("sign", {})
    for k, v in sign.items():
        if isinstance(v, bool) or v not in (1, -1):
            raise err(f"sign of {k!r} must be 1 or -1, got {v!r}")
    req = tuple(d.get("required", ()))
    return Layout(name=str(d.get("name", Path(source).stem)), signals=dict(signals),
                  format=fmt, variable=d.get("variable"), orientation=orient,
                  angle_unit=unit, sum_voltage=sumv,
                  vs0=None if vs0 is None else float(vs0), rig=d.get("rig"),
                  required=req,
                  voltage_limit=(None if d.get("voltage_limit") is None
                                 else float(d["voltage_limit"])),
                  gap_factor=float(d.get("gap_factor", 1.5)),
                  sign={k: float(v) for k, v in sign.items()}, parts=parts,
                  description=str(d.get("description", "")), source=source)


def shipped_layouts() -> tuple[str, ...]:
    """Short names of the layout files shipped with helilab."""
    root = resources.files("hw") / LAYOUT_DIR
    return tuple(sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml")))


def load_layout(spec: str | os.PathLike | Layout) -> Layout:
    """A Layout from a shipped short name (``"ksteinsland_part1"``) or a TOML path."""
    if isinstance(spec, Layout):
        return spec
    s = str(spec)
    path = Path(s)
    if not path.exists():
        shipped = resources.files("hw") / LAYOUT_DIR / f"{s}.toml"
        if not shipped.is_file():
            raise LogFormatError(f"{s}: layout not found (neither a file nor one of "
                                 f"{shipped_layouts()})")
        text, source = shipped.read_text(encoding="utf-8"), f"layout:{s}"
    else:
        text, source = read_text(path, "layout"), str(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise LogFormatError(f"{source}: layout is not valid TOML ({exc})") from None
    return _layout_from_mapping(data, source)


def read_text(path: Path, what: str) -> str:
    """A text file's content; LogFormatError for a folder, non-UTF-8 bytes, no access."""
    try:
        return path.read_text(encoding="utf-8")
    except IsADirectoryError:
        raise LogFormatError(f"{path}: {what} is a folder, expected a file") from None
    except UnicodeDecodeError as exc:
        raise LogFormatError(f"{path}: {what} is not UTF-8 text (byte {exc.start}: "
                             f"{exc.reason})") from None
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read the {what} ({exc.strerror})") from None


# --- raw reading ----------------------------------------------------------------------

def _loadmat(path: Path) -> dict:
    import scipy.io

    from hw import mat73

    if mat73.is_hdf5(path):  # MATLAB v7.3 (HDF5), the default of newer MATLAB
        return mat73.loadmat(path)
    try:
        return scipy.io.loadmat(path, squeeze_me=False, struct_as_record=True)
    except (ValueError, OSError, TypeError, IndexError, NotImplementedError) as exc:
        # scipy raises any of these on a truncated or foreign file
        raise LogFormatError(f"{path}: cannot read as a MATLAB .mat file ({exc})") from None


def _pick_variable(path: Path, data: dict, name: str | None):
    keys = [k for k in data if not k.startswith("__")]
    if name is not None:
        if name not in data:
            raise LogFormatError(f"{path}: no variable {name!r} in the file (has {keys})")
        return data[name]
    if len(keys) != 1:
        raise LogFormatError(f"{path}: layout names no variable and the file holds {keys}")
    return data[keys[0]]


def _read_raw(path: Path, lay: Layout) -> tuple[dict[str, np.ndarray], list[str]]:
    """Signals as read (no conversion) plus the problems met while reading."""
    problems: list[str] = []
    if not path.exists():
        raise LogFormatError(f"{path}: log file not found")
    if path.is_dir():
        raise LogFormatError(f"{path}: is a folder, expected a log file")
    out: dict[str, np.ndarray] = {}
    if lay.format == "csv":
        names, cols = _read_csv(path)
        for sig, ref in lay.signals.items():
            if isinstance(ref, int):
                if ref >= len(cols):
                    problems.append(f"{path}: signal {sig!r}: column {ref} does not exist "
                                    f"(file has {len(cols)} columns)")
                    continue
                out[sig] = cols[ref]
            elif ref in names:
                out[sig] = cols[names.index(ref)]
            else:
                problems.append(f"{path}: signal {sig!r}: no column {ref!r} (has {names})")
        return out, problems
    data = _loadmat(path)
    if lay.format == "vars":
        keys = [k for k in data if not k.startswith("__")]
        for sig, ref in lay.signals.items():
            name = ref if isinstance(ref, str) else sig
            if name not in data:
                problems.append(f"{path}: signal {sig!r}: no variable {name!r} (has {keys})")
                continue
            out[sig] = np.asarray(data[name], dtype=float).reshape(-1)
        return out, problems
    var = _pick_variable(path, data, lay.variable)
    if lay.format == "struct":
        return _read_struct(path, var, lay)
    mat = np.asarray(var)
    if mat.dtype.kind not in "fiu" or mat.ndim != 2:
        raise LogFormatError(f"{path}: variable is not a numeric matrix "
                             f"(dtype {mat.dtype}, shape {mat.shape})")
    mat = mat.astype(float)
    if lay.orientation == "columns":
        mat = mat.T
    for sig, ref in lay.signals.items():
        if not isinstance(ref, int):
            problems.append(f"{path}: signal {sig!r}: a matrix layout needs a row index, "
                            f"got {ref!r}")
        elif ref >= mat.shape[0]:
            problems.append(f"{path}: signal {sig!r}: row {ref} does not exist "
                            f"(matrix has {mat.shape[0]} rows)")
        else:
            out[sig] = mat[ref]
    return out, problems


def _field(path: Path, s, name: str):
    if s.dtype.names is None or name not in s.dtype.names:
        raise LogFormatError(f"{path}: structure has no field {name!r} "
                             f"(has {s.dtype.names})")
    return s[name].flat[0]


def _read_struct(path: Path, var, lay: Layout):
    """"To Workspace" structure with time: time (N,1), signals(k).values (N, m)."""
    s = np.asarray(var)
    if s.dtype.names is None:
        raise LogFormatError(f"{path}: layout says 'struct' but the variable is not a structure")
    time = np.asarray(_field(path, s, "time"), dtype=float).reshape(-1)
    sigs = np.asarray(_field(path, s, "signals"))
    cols = []
    for item in sigs.flat:  # a struct array: one entry per logged block
        vals = np.asarray(item["values"], dtype=float)
        vals = vals.reshape(vals.shape[0], -1) if vals.ndim > 1 else vals.reshape(-1, 1)
        cols += [vals[:, j] for j in range(vals.shape[1])]
    out = {"t": time}
    problems = []
    for sig, ref in lay.signals.items():
        if sig == "t":
            continue
        if not isinstance(ref, int) or ref >= len(cols):
            problems.append(f"{path}: signal {sig!r}: no value column {ref!r} "
                            f"(structure has {len(cols)})")
            continue
        out[sig] = cols[ref]
    return out, problems


def _read_csv(path: Path) -> tuple[list[str], list[np.ndarray]]:
    lines = [ln for ln in read_text(path, "CSV log").splitlines()
             if ln.strip() and not ln.startswith("#")]
    rows = list(csv.reader(lines))
    if len(rows) < 2:
        raise LogFormatError(f"{path}: CSV needs a header row and data rows")
    names = [h.strip() for h in rows[0]]
    body = rows[1:]
    if body and not _is_number(body[0][0]):
        body = body[1:]  # a units row
    data = np.full((len(body), len(names)), np.nan)
    for i, row in enumerate(body):
        if len(row) != len(names):
            raise LogFormatError(f"{path}: data row {i} has {len(row)} columns, header has "
                                 f"{len(names)} (rows of different lengths)")
        for j, cell in enumerate(row):
            try:
                data[i, j] = float(cell)
            except ValueError:
                raise LogFormatError(f"{path}: signal {names[j]!r}, sample {i}: not a "
                                     f"number ({cell!r})") from None
    return names, [data[:, j] for j in range(len(names))]


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


# --- conversion and validation -----------------------------------------------------------

def _first(mask: np.ndarray) -> int:
    return int(np.argmax(mask))


def _check_lengths(src: str, sig: dict[str, np.ndarray]) -> list[str]:
    if "t" not in sig:
        return []
    n = sig["t"].size
    return [f"{src}: signal {k!r} has {v.size} samples, time has {n} "
            f"(rows of different lengths; first unmatched sample {min(n, v.size)})"
            for k, v in sig.items() if v.size != n]


def _convert(src: str, sig: dict[str, np.ndarray], lay: Layout) -> dict[str, np.ndarray]:
    out = {}
    for k, v in sig.items():
        v = np.asarray(v, dtype=float).reshape(-1).copy()
        if lay.angle_unit == "deg" and (k in ANGLE_SIGNALS or k in RATE_SIGNALS):
            v = np.deg2rad(v)
        v *= lay.sign.get(k, 1.0)
        out[k] = v
    if lay.sum_voltage == "Vs_tilde" and "Vs" in out:
        out["Vs_tilde"] = out.pop("Vs")
    if "Vs_tilde" in out:
        out["Vs"] = out["Vs_tilde"] + lay.vs0  # Vs = Vs_tilde + Vs0 (eq. 7a shift)
    has_fb = "Vf" in out and "Vb" in out
    has_sd = "Vs" in out and "Vd" in out
    if has_sd and not has_fb:
        out["Vf"], out["Vb"] = (out["Vs"] - out["Vd"]) / 2, (out["Vs"] + out["Vd"]) / 2
    elif has_fb and not has_sd:
        out["Vs"], out["Vd"] = out["Vf"] + out["Vb"], out["Vb"] - out["Vf"]
    return out


def validate(sig: dict[str, np.ndarray], lay: Layout, src: str,
             *, required: tuple[str, ...] | None = None,
             allow_glitches: bool = False) -> tuple[list[str], np.ndarray | None]:
    """Every problem of a converted signal set, and the glitch mask.

    Checks: missing required signals, NaN/inf, time not strictly increasing,
    gaps (a step above ``gap_factor`` times the median), rows of different
    lengths, angles that look like degrees when the layout says radians, and
    voltage glitches (|V| above ``voltage_limit``). Glitches are problems
    unless ``allow_glitches``; then they come back as a boolean mask (N,).
    Returns (problems, glitch mask or None).
    """
    problems: list[str] = []
    req = tuple(lay.required) if required is None else tuple(required)
    for name in req:
        if name not in sig:
            problems.append(f"{src}: missing required signal {name!r} "
                            f"(has {sorted(sig)})")
    problems += _check_lengths(src, sig)
    if problems and any("different lengths" in p for p in problems):
        return problems, None
    for k, v in sig.items():
        bad = ~np.isfinite(v)
        if bad.any():
            i = _first(bad)
            problems.append(f"{src}: signal {k!r}: non-finite value ({v[i]}) at sample {i}"
                            f" ({int(bad.sum())} bad samples)")
    t = sig.get("t")
    if t is not None and t.size > 1 and np.isfinite(t).all():
        dt = np.diff(t)
        bad = dt <= 0
        if bad.any():
            i = _first(bad) + 1
            problems.append(f"{src}: signal 't': time not increasing at sample {i} "
                            f"(t = {t[i - 1]!r} then {t[i]!r})")
        else:
            med = float(np.median(dt))
            gap = dt > lay.gap_factor * med
            if gap.any():
                i = _first(gap) + 1
                problems.append(f"{src}: signal 't': gap of {dt[i - 1]:.6g} s before sample "
                                f"{i} (t = {t[i]!r}; sample time {med:.6g} s; "
                                f"{int(gap.sum())} gaps)")
    if lay.angle_unit == "rad":
        problems += angle_problems(sig, src)
    glitch = None
    limit = glitch_limit(lay)
    for k in VOLTAGE_SIGNALS:
        v = sig.get(k)
        if v is None:
            continue
        g = np.abs(np.nan_to_num(v)) > limit
        if g.any():
            glitch = g if glitch is None else glitch | g
            if not allow_glitches:
                i = _first(g)
                problems.append(f"{src}: signal {k!r}: voltage glitch {v[i]:.4g} V at sample "
                                f"{i} (|V| > {limit:g} V; {int(g.sum())} samples); "
                                f"pass allow_glitches to fit around them")
    return problems, glitch


def _raise(problems: list[str]) -> None:
    if problems:
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise LogFormatError(problems[0] + more, problems)


def _join_by_time(parts: list[dict[str, np.ndarray]], srcs: list[str]) -> dict[str, np.ndarray]:
    """Join the signal sets of several files of one run onto the first file's time.

    The later files are interpolated linearly onto the common time span
    (the overlap of all files); their own time rows are dropped.
    """
    t0 = parts[0]["t"]
    lo = max(p["t"][0] for p in parts)
    hi = min(p["t"][-1] for p in parts)
    if hi <= lo:
        raise LogFormatError(f"{srcs[1]}: signal 't': no time overlap with {srcs[0]} "
                             f"(cannot join the files of one run)")
    keep = (t0 >= lo - 1e-9) & (t0 <= hi + 1e-9)
    out = {k: v[keep] for k, v in parts[0].items()}
    tk = out["t"]
    for p, src in zip(parts[1:], srcs[1:], strict=True):
        for k, v in p.items():
            if k == "t":
                continue
            if k in out:
                raise LogFormatError(f"{src}: signal {k!r} also comes from {srcs[0]}")
            out[k] = np.interp(tk, p["t"], v)
    return out


def read_log(path: str | os.PathLike | list | tuple, layout: str | os.PathLike | Layout,
             *, required: tuple[str, ...] | None = None,
             allow_glitches: bool = False) -> Log:
    """Read one rig run into a :class:`hw.log.Log` with canonical names.

    Parameters
    ----------
    path : a file, or a list of files of one run (one per ``[[part]]`` of the layout).
    layout : a shipped short name, a TOML path or a :class:`Layout`.
    required : signals that must be present (default: the layout's ``required``).
    allow_glitches : report voltage glitches in ``meta["glitches"]`` and as the
        0/1 signal ``glitch`` instead of raising.

    Raises LogFormatError naming the file, the signal and the first bad
    sample; ``.problems`` lists every problem found.
    """
    lay = load_layout(layout)
    paths = [Path(p) for p in path] if isinstance(path, (list, tuple)) else [Path(path)]
    if lay.parts:
        if len(paths) != len(lay.parts):
            raise LogFormatError(f"{lay.source}: layout joins {len(lay.parts)} files per run, "
                                 f"got {len(paths)}: {[str(p) for p in paths]}")
        subs = list(lay.parts)
    else:
        if len(paths) != 1:
            raise LogFormatError(f"{lay.source}: layout reads one file per run, got "
                                 f"{len(paths)} (add [[part]] tables to join files)")
        subs = [lay]
    raw, problems = [], []
    for p, sub in zip(paths, subs, strict=True):
        sig, probs = _read_raw(p, sub)
        problems += probs
        if "t" not in sig:
            problems.append(f"{p}: missing required signal 't' (time)")
        else:
            problems += _check_lengths(str(p), sig)
        raw.append(_convert(str(p), sig, sub))
    _raise(problems)
    srcs = [str(p) for p in paths]
    for sig, p, sub in zip(raw, srcs, subs, strict=True):
        # time of every part must be clean before it can be joined
        probs, _ = validate({"t": sig["t"]}, sub, p, required=())
        problems += probs
    _raise(problems)
    sig = raw[0] if len(raw) == 1 else _join_by_time(raw, srcs)
    src = " + ".join(srcs)
    problems, glitch = validate(sig, lay, src, required=required,
                                allow_glitches=allow_glitches)
    _raise(problems)
    t = sig.pop("t")
    meta: dict[str, object] = {"source": src, "layout": lay.name, "files": srcs}
    if lay.rig:
        meta["rig"] = lay.rig
    if lay.vs0 is not None:
        meta["vs0_used_by_source"] = lay.vs0
    if glitch is not None:
        idx = np.flatnonzero(glitch)
        meta["glitches"] = [int(i) for i in idx]
        sig["glitch"] = glitch.astype(float)
    units = {k: DEFAULT_UNITS.get(k, "") for k in sig}
    return Log(t, sig, units, meta)
