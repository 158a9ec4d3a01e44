"""``heli-ident inspect``: what a log holds, read through a layout, and advice on the row map.

The first thing to run on a group's own logs. It reads the log as the layout
says and prints each signal with its unit and range, the sample time and
duration, the flight segments the identification would fit (the head off the
table, after the warm-up), voltage glitches and the quasi-static hover
windows (:mod:`ident.experiment`), and draws them.

It also reads every row of the file as it is and checks it against what the
signal the layout maps onto it should look like on this rig: an encoder
elevation starts at its minimum (the head rests on the table when the
encoders are zeroed) and spans less than 2 rad; pitch starts at zero and
stays within the stops (|p| < 2 rad); travel starts at zero and can wind up many radians; a rate
is the time derivative of its angle (the rig's filtered derivative, so the
correlation with a numerical derivative, both averaged over 0.2 s, is above
0.98 on every shipped log);
the sum voltage Vs sits near the hover voltage (6 to 8 V), Vs_tilde = Vs - Vs0
and Vd near zero; and Vd drives the pitch acceleration (eq. 2a: J_p p'' =
L_1 Vd), so of all voltage rows it is the one that correlates best with the
derivative of the pitch rate. A row that fails its signature gets advice
naming the row that fits.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hw import logio
from hw import params as hwp
from hw.errors import LogFormatError
from hw.log import Log
from ident import experiment as xp

#: A rate row correlates above this with the numerical derivative of its angle row.
RATE_CORR = 0.9
#: Averaging window of the rate check, s.
RATE_SMOOTH_S = 0.2
#: Averaging window of the pitch-acceleration check, s (the rig's rate filter is
#: 50/(s+50): 20 ms).
SMOOTH_S = 0.02
#: What each checked signal should look like, in words.
LOOKS = {
    "p": "pitch (starts at 0 rad, |p| < 2 rad)",
    "e": "encoder elevation (starts at its minimum, the head on the table; spans < 2 rad)",
    "lambda": "travel (starts at 0 rad, may wind up many radians)",
    "Vs": "the sum voltage Vs (median at or above the hover voltage, over 3 V)",
    "Vs_tilde": "Vs_tilde = Vs - Vs0 (median within a few volts of 0)",
    "Vd": "the difference voltage Vd (median near 0 V; drives the pitch acceleration)",
}
RATE_OF = {"p_dot": "p", "e_dot": "e", "lambda_dot": "lambda"}


@dataclass(frozen=True)
class Row:
    """Statistics of one raw row (or CSV column) of the file, before any conversion."""

    ref: int | str
    mapped: str  # the canonical name the layout gives it, or ""
    first: float
    min: float
    max: float
    median: float
    std: float


@dataclass(frozen=True)
class SignalInfo:
    """One signal as read (canonical name, converted units)."""

    name: str
    unit: str
    min: float
    max: float
    mean: float
    std: float


@dataclass(frozen=True)
class Inspection:
    """What :func:`inspect` found in one log.

    dt s, duration s; segments: flight stretches the identification fits,
    (t0, t1) s; glitch_times: s; hover: quasi-static windows, rows
    [mean Vs V, mean e rad, mean p rad, travel rate rad/s]; advice: on the row
    map; problems: what a strict read refused (empty when it reads cleanly).
    """

    source: str
    layout: str
    rig: str | None
    n: int
    dt: float
    duration: float
    signals: tuple[SignalInfo, ...]
    segments: tuple[tuple[float, float], ...]
    glitch_times: tuple[float, ...]
    hover: np.ndarray
    rows: tuple[Row, ...]
    advice: tuple[str, ...]
    problems: tuple[str, ...]
    log: Log | None = field(default=None, repr=False, compare=False)

    @property
    def ok(self) -> bool:
        """True when the log reads cleanly and the row map looks right."""
        return not self.advice and not self.problems

    def as_dict(self) -> dict:
        """Plain JSON-able data (NaN as None)."""
        def clean(v):
            if isinstance(v, float):
                return v if math.isfinite(v) else None
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            return v

        return clean({
            "source": self.source, "layout": self.layout, "rig": self.rig, "n": self.n,
            "dt_s": self.dt, "duration_s": self.duration,
            "signals": [asdict(s) for s in self.signals],
            "segments_s": [list(s) for s in self.segments],
            "glitch_times_s": list(self.glitch_times),
            "hover_windows": {"n": int(self.hover.shape[0]),
                              "rows": ["Vs_V", "e_rad", "p_rad", "travel_rate_rad_s"],
                              "values": self.hover.tolist()},
            "rows": [asdict(r) for r in self.rows],
            "advice": list(self.advice), "problems": list(self.problems), "ok": self.ok})


# --- raw rows ------------------------------------------------------------------------------

def _raw_rows(path: Path, lay: logio.Layout) -> dict[int | str, np.ndarray]:
    """Every row of a matrix layout's variable (or every CSV column), unconverted."""
    if lay.format == "csv":
        names, cols = logio._read_csv(path)
        return {i: c for i, c in enumerate(cols)} | {n: c for n, c in zip(names, cols,
                                                                           strict=True)}
    if lay.format != "mat":
        return {}
    mat = np.asarray(logio._pick_variable(path, logio._loadmat(path), lay.variable))
    if mat.dtype.kind not in "fiu" or mat.ndim != 2:
        return {}
    mat = mat.astype(float)
    return {i: r for i, r in enumerate(mat.T if lay.orientation == "columns" else mat)}


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    if a.size < 10 or not (np.std(a) > 0 and np.std(b) > 0):
        return 0.0
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


def row_stats(raw: dict[int | str, np.ndarray], lay: logio.Layout) -> tuple[Row, ...]:
    """:class:`Row` statistics of the numbered rows."""
    inv = {v: k for k, v in lay.signals.items()}
    out = []
    for j in (k for k in raw if isinstance(k, int)):
        v = raw[j]
        f = v[np.isfinite(v)]
        nan = float("nan")
        out.append(Row(ref=j, mapped=inv.get(j, ""), first=float(v[0]) if v.size else nan,
                       min=float(f.min()) if f.size else nan,
                       max=float(f.max()) if f.size else nan,
                       median=float(np.median(f)) if f.size else nan,
                       std=float(f.std()) if f.size else nan))
    return tuple(out)


def _time_step(raw: dict, lay: logio.Layout) -> float | None:
    """The median sample time of the mapped time row, s (None when too short or broken)."""
    t = raw.get(lay.signals.get("t", 0))
    if t is None or t.size < 50:
        return None
    dt = float(np.median(np.diff(t)))
    return dt if math.isfinite(dt) and dt > 0 else None


def _smooth(v: np.ndarray, k: int) -> np.ndarray:
    """Moving average over k samples, the k samples at either end dropped."""
    return np.convolve(v, np.ones(k) / k, mode="same")[k:-k]


def _numbered(raw: dict, k: int) -> dict:
    return {j: _smooth(v, k) for j, v in raw.items()
            if isinstance(j, int) and np.isfinite(v).all()}


def rate_corr(raw: dict[int | str, np.ndarray], lay: logio.Layout) -> dict[str, dict]:
    """For each mapped angle (p, e, lambda): the correlation of every numbered row with the
    angle's time derivative, both averaged over RATE_SMOOTH_S (the encoder's quantization
    makes a plain derivative noisy; over 0.2 s the true rate rows of every shipped log
    correlate above 0.98)."""
    dt = _time_step(raw, lay)
    k = 0 if dt is None else max(int(round(RATE_SMOOTH_S / dt)), 1)
    if dt is None or raw[lay.signals.get("t", 0)].size < 4 * k:
        return {}
    rows = _numbered(raw, k)
    out = {}
    for ang in ("p", "e", "lambda"):
        ref = lay.signals.get(ang)
        if ref in rows:
            g = _smooth(np.gradient(raw[ref], dt), k)
            out[ang] = {j: _corr(g, v) for j, v in rows.items() if j != ref}
    return out


def pitch_acc_corr(raw: dict, lay: logio.Layout) -> dict:
    """|corr| of every numbered row with the derivative of the mapped pitch rate (both
    averaged over SMOOTH_S)."""
    dt = _time_step(raw, lay)
    p_dot = lay.signals.get("p_dot")
    if dt is None or p_dot not in raw or not np.isfinite(raw[p_dot]).all():
        return {}
    k = max(int(round(SMOOTH_S / dt)), 1)
    acc = _smooth(np.gradient(raw[p_dot], dt), k)
    return {j: abs(_corr(acc, v)) for j, v in _numbered(raw, k).items()}


# --- signatures and advice -------------------------------------------------------------------

def looks_like(r: Row, sig: str, scale: float = 1.0, is_rate: bool = False) -> bool:
    """Whether raw row ``r`` (times ``scale`` to rad) fits the signature of ``sig``."""
    lo, hi, first, med = r.min * scale, r.max * scale, r.first * scale, r.median * scale
    span = hi - lo
    if not math.isfinite(span):
        return False
    if sig == "p":
        return not is_rate and abs(first) < 0.05 and span > 0.03 and max(abs(lo), abs(hi)) < 3.5
    if sig == "e":
        return not is_rate and 0.03 < span < 2.0 and first <= lo + 0.05 * span
    if sig == "lambda":
        return not is_rate and abs(first) < 0.05 and span > 0.05
    if sig == "Vs":
        return 3.0 <= med <= 25.0
    if sig in ("Vs_tilde", "Vd"):
        return abs(med) < 3.0 and span > 0
    return True


def _describe(r: Row, scale: float = 1.0, unit: str = "rad") -> str:
    return (f"starts at {r.first * scale:.3g}, range {r.min * scale:.3g} .. "
            f"{r.max * scale:.3g} {unit}, median {r.median * scale:.3g}")


def advise(rows: tuple[Row, ...], lay: logio.Layout, rc: dict | None = None,
           acc: dict | None = None) -> list[str]:
    """Advice on the row map: each mapped row that does not fit its signal, with the row that
    does (see the module doc). ``rc``: :func:`rate_corr`, ``acc``: :func:`pitch_acc_corr`
    of the same file."""
    by = {r.ref: r for r in rows}
    if not by:
        return []
    rc = rc or {}
    sig = {k: v for k, v in lay.signals.items() if v in by}
    rates = {j for c in rc.values() for j, v in c.items() if v > RATE_CORR}
    deg = math.pi / 180 if lay.angle_unit == "deg" else 1.0
    out: list[str] = []
    wrong: dict[str, int | str] = {}
    for name in ("p", "e", "lambda"):
        if name not in sig:
            continue
        r = by[sig[name]]
        if looks_like(r, name, deg, r.ref in rates):
            continue
        wrong[name] = r.ref
        fits = [x.ref for x in rows if x.ref != r.ref and x.mapped != "t"
                and looks_like(x, name, deg, x.ref in rates)]
        others = [n for n in ("p", "e", "lambda") if n != name and looks_like(r, n, deg)]
        msg = (f"row {r.ref} mapped as {name!r} does not look like {LOOKS[name]}: it "
               f"{_describe(r, deg)}")
        if others:
            msg += f"; it looks like {LOOKS[others[0]].split(' (')[0]}"
        if name == "p" and lay.angle_unit == "rad" and max(abs(r.min), abs(r.max)) > 3.5 \
                and looks_like(r, "p", math.pi / 180) and not others:
            msg += "; in degrees it would be a pitch: set angle_unit = \"deg\""
        elif fits:
            pick = _prefer(fits, by)
            msg += f"; row {pick} does ({_describe(by[pick], deg)}): set {name} = {pick}"
        out.append(msg)
    for rate, ang in RATE_OF.items():
        if rate not in sig or ang not in rc:
            continue
        c = rc[ang]
        if c.get(sig[rate], 0.0) > RATE_CORR:
            continue
        best = max(c, key=c.get)
        msg = (f"row {sig[rate]} mapped as {rate!r} is not the derivative of row {sig[ang]} "
               f"({ang!r}): correlation {c.get(sig[rate], 0.0):.2f}")
        if c[best] > RATE_CORR:
            msg += f"; row {best} is (correlation {c[best]:.2f}): set {rate} = {best}"
        out.append(msg)
    out += _voltage_advice(by, sig, lay, acc or {})
    return out


def _prefer(fits: list, by: dict) -> int | str:
    """Among rows fitting a signal: one mapped to another angle (a swap), else one the layout
    leaves unmapped, else the first."""
    rank = {f: (0 if by[f].mapped in ("p", "e", "lambda") else 1 if not by[f].mapped else 2)
            for f in fits}
    return min(fits, key=lambda f: rank[f])


def _voltage_advice(by: dict, sig: dict, lay: logio.Layout, acc: dict) -> list[str]:
    vs_name = "Vs_tilde" if lay.sum_voltage == "Vs_tilde" or "Vs_tilde" in sig else "Vs"
    vs_row, vd_row = sig.get("Vs_tilde", sig.get("Vs")), sig.get("Vd")
    if vs_row is not None and vd_row is not None:
        vs, vd = by[vs_row], by[vd_row]
        # a sum voltage sits near hover, a difference near 0 V (decisive for Vs); eq. (2a):
        # the pitch acceleration follows Vd, so the row that tracks the derivative of the
        # pitch rate is Vd (decides Vs_tilde against Vd, both near 0 V)
        c_vs, c_vd = acc.get(vs_row, 0.0), acc.get(vd_row, 0.0)
        by_level = (vs_name == "Vs" and not looks_like(vs, "Vs") and looks_like(vd, "Vs"))
        by_physics = c_vs > 2.0 * c_vd + 0.05
        if by_level or by_physics:
            why = (f"row {vd_row} has median {vd.median:.3g} V, row {vs_row} "
                   f"{vs.median:.3g} V" if by_level else
                   f"row {vs_row} follows the pitch acceleration (corr {c_vs:.2f} against "
                   f"{c_vd:.2f}; eq. 2a: J_p p'' = L_1 Vd)")
            return [f"rows {vs_row} (mapped as {vs_name!r}) and {vd_row} (mapped as 'Vd') look "
                    f"swapped: {why}: set Vd = {vs_row}, {vs_name} = {vd_row}"]
    if vs_row is not None and not looks_like(by[vs_row], vs_name):
        r = by[vs_row]
        other = "Vs" if vs_name == "Vs_tilde" else "Vs_tilde"
        msg = (f"row {r.ref} mapped as {vs_name!r} does not look like {LOOKS[vs_name]}: "
               f"median {r.median:.3g} V, range {r.min:.3g} .. {r.max:.3g} V")
        if looks_like(r, other):
            msg += (f"; it looks like {other}: set sum_voltage = \"{other}\""
                    + (" and vs0 (V)" if other == "Vs_tilde" else ""))
        return [msg]
    return []


# --- the inspection ----------------------------------------------------------------------------

def _read(paths: list[Path], lay: logio.Layout) -> tuple[Log | None, list[str]]:
    """The log as the identification would read it (glitches kept), and what a strict read
    refuses."""
    problems: list[str] = []
    try:
        logio.read_log(paths if lay.parts else paths[0], lay)
    except LogFormatError as exc:
        problems = list(exc.problems)
    try:
        return logio.read_log(paths if lay.parts else paths[0], lay, allow_glitches=True,
                              required=()), problems
    except LogFormatError as exc:
        return None, problems or list(exc.problems)


def inspect(path: str | Path | list, layout: str | Path | logio.Layout,
            rig: str | hwp.RigParams | None = None) -> Inspection:
    """Inspect one run (a file, or the files of a ``[[part]]`` layout).

    ``rig``: the parameters the hover windows are judged with (their voltage clamp);
    default the layout's ``rig``, else heli_3_10. Raises LogFormatError only when the file
    cannot be read at all (missing, not a log of this format).
    """
    lay = logio.load_layout(layout)
    paths = [Path(p) for p in path] if isinstance(path, (list, tuple)) else [Path(path)]
    for p in paths:
        if not p.exists():
            raise LogFormatError(f"{p}: log file not found")
    rows: tuple[Row, ...] = ()
    rc: dict = {}
    acc: dict = {}
    if not lay.parts:
        raw = _raw_rows(paths[0], lay)
        rows = row_stats(raw, lay)
        rc, acc = rate_corr(raw, lay), pitch_acc_corr(raw, lay)
    log, problems = _read(paths, lay)
    advice = advise(rows, lay, rc, acc)
    src = " + ".join(str(p) for p in paths)
    params = hwp.resolve(rig or lay.rig or "heli_3_10")
    if log is None:
        return Inspection(src, lay.name, lay.rig, 0, float("nan"), 0.0, (), (), (),
                          np.zeros((0, 4)), rows, tuple(advice), tuple(problems))
    infos = tuple(SignalInfo(k, log.units.get(k, ""), *_stats(v))
                  for k, v in log.signals.items() if k != "glitch")
    glitches = tuple(float(log.t[i]) for i in log.meta.get("glitches", []))
    segs: tuple[tuple[float, float], ...] = ()
    hover = np.zeros((0, 4))
    if all(s in log for s in ("p", "e", "lambda", "Vf", "Vb")) and log.n >= 50 \
            and np.isfinite(log.matrix(["p", "e", "lambda", "Vf", "Vb"])).all():
        try:
            ex = xp.from_log(log)
        except LogFormatError as exc:
            problems.append(str(exc))
        else:
            segs = tuple((float(ex.t[a]), float(ex.t[b - 1])) for a, b in xp._runs(ex.usable))
            hover = xp.hover_points(ex, params)
    return Inspection(src, lay.name, lay.rig, log.n, log.dt, log.duration, infos, segs,
                      glitches, hover, rows, tuple(advice), tuple(dict.fromkeys(problems)),
                      log)


def _stats(v: np.ndarray) -> tuple[float, float, float, float]:
    f = v[np.isfinite(v)]
    if not f.size:
        return (float("nan"),) * 4
    return float(f.min()), float(f.max()), float(f.mean()), float(f.std())


def to_text(ins: Inspection) -> str:
    """The report a person reads (what ``heli-ident inspect`` prints)."""
    lines = [f"{ins.source}: layout {ins.layout}" + (f", rig {ins.rig}" if ins.rig else "")]
    if ins.n:
        lines.append(f"  {ins.n} samples, sample time {ins.dt * 1e3:.4g} ms "
                     f"({1 / ins.dt:.1f} Hz), duration {ins.duration:.3f} s")
        lines.append(f"  {'signal':16s} {'unit':6s} {'min':>10s} {'max':>10s} {'mean':>10s} "
                     f"{'std':>9s}")
        for s in ins.signals:
            lines.append(f"  {s.name:16s} {s.unit:6s} {s.min:10.4g} {s.max:10.4g} "
                         f"{s.mean:10.4g} {s.std:9.3g}")
        fl = sum(b - a for a, b in ins.segments)
        lines.append(f"  flight segments (fitted by heli-ident fit): {len(ins.segments)}, "
                     f"{fl:.1f} s" + "".join(f"\n    {a:8.3f} .. {b:8.3f} s"
                                               for a, b in ins.segments))
        lines.append("  glitches: " + (
            f"{len(ins.glitch_times)} sample(s), first at {ins.glitch_times[0]:.3f} s "
            f"(fit with --allow-glitches)" if ins.glitch_times else "none"))
        h = ins.hover
        lines.append(f"  hover windows (0.5 s quasi-static): {h.shape[0]}" + (
            f", mean Vs {h[:, 0].mean():.3f} V at e {h[:, 1].min():.3f} .. "
            f"{h[:, 1].max():.3f} rad" if h.shape[0] else ""))
    for a in ins.advice:
        lines.append(f"  advice: {a}")
    wrong = {m.group(1) for a in ins.advice
             if (m := re.match(r"row \S+ mapped as '([^']+)' does not look like", a))}
    for p in ins.problems:
        m = re.search(r"signal '([^']+)'.*looks like degrees", p)
        if m and m.group(1) in wrong:
            # the unit is not the trouble when the row is another signal altogether
            p += f" (but the row mapped as {m.group(1)!r} is another signal: see the advice)"
        lines.append(f"  problem: {p}")
    if ins.ok:
        lines.append("  the row map looks right")
    return "\n".join(lines)


#: Plot panels: (title, unit, signals).
PANELS = (("angles", "rad", ("p", "e", "lambda", "p_ref", "e_ref", "lambda_ref")),
          ("rates", "rad/s", ("p_dot", "e_dot", "lambda_dot", "e_dot_ref")),
          ("voltages", "V", ("Vf", "Vb", "Vs", "Vd")),
          ("IMU", "rad, rad/s", ("p_acc", "e_acc", "p_dot_gyro", "e_dot_gyro",
                                 "lambda_dot_gyro")))


def plot(ins: Inspection):
    """A matplotlib Figure of the log: one panel per signal kind, flight segments shaded,
    glitches marked. Never touches pyplot or the caller's backend."""
    from matplotlib.figure import Figure

    log = ins.log
    panels = [(t, u, [s for s in sigs if log is not None and s in log])
              for t, u, sigs in PANELS]
    panels = [p for p in panels if p[2]] or [("no signals", "", [])]
    fig = Figure(figsize=(10, 2.3 * len(panels) + 0.6))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (title, unit, sigs) in zip(axes, panels, strict=True):
        for s in sigs:
            ax.plot(log.t, log[s], lw=0.8, label=f"{s} [{log.units.get(s) or unit}]",
                    ls="--" if s.endswith("_ref") else "-")
        for i, (a, b) in enumerate(ins.segments):
            ax.axvspan(a, b, color="tab:green", alpha=0.08,
                       label="flight (fitted)" if i == 0 else None)
        for i, tg in enumerate(ins.glitch_times):
            ax.axvline(tg, color="tab:red", lw=0.6, label="glitch" if i == 0 else None)
        ax.set_ylabel(f"{title} [{unit}]")
        ax.grid(alpha=0.3)
        if sigs:
            ax.legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(f"{Path(ins.source.split(' + ')[0]).name} (layout {ins.layout})")
    fig.tight_layout()
    return fig


# --- the command ---------------------------------------------------------------------------------

def add_parser(sub) -> None:
    """Register ``inspect`` on ``heli-ident``'s subparsers."""
    p = sub.add_parser(
        "inspect", help="what a log holds, and advice on its layout",
        description="Print the signals (units, ranges), sample time, duration, flight\n"
                    "segments, glitches and hover windows of one log read through a layout,\n"
                    "and advice when a row does not look like the signal it is mapped to.\n"
                    "Exit 0 when the log reads cleanly and the row map looks right, 1 when\n"
                    "there is advice or a problem, 2 when the file cannot be read.",
        epilog="example:\n  heli-ident inspect data.m25__ang45.mat --layout ksteinsland_part1 "
               "--plot log.png",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", help="the log file (files of one run joined by time: a.mat+b.mat)")
    p.add_argument("--layout", required=True, help="layout: shipped name or TOML path")
    p.add_argument("--rig", help="preset or TOML judging the hover windows (default: the "
                                 "layout's rig, else heli_3_10)")
    p.add_argument("--plot", metavar="PNG", help="write a plot of the log")
    p.add_argument("--json", action="store_true", help="print the inspection as JSON")
    p.set_defaults(func=_cmd)


def _cmd(a) -> int:
    from hw.files import save_figure

    parts = a.log.split("+") if "+" in a.log and not Path(a.log).exists() else a.log
    ins = inspect(parts, a.layout, a.rig)
    if a.plot:
        save_figure(plot(ins), a.plot, dpi=90)
    if a.json:
        print(json.dumps(ins.as_dict(), indent=2))
    else:
        print(to_text(ins) + (f"\n  wrote {a.plot}" if a.plot else ""))
    return 0 if ins.ok else 1

