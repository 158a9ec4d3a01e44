"""The checks every log passes whatever its container: angles and voltage glitches.

:func:`hw.logio.validate` runs them on a rig log read through a layout;
:func:`check_log` runs the same validation on a :class:`hw.log.Log` from any
other source (the native ``.npz``/``.csv`` of :mod:`hw.log`). An angle out of
the rig's range gets advice that points the right way: a log in degrees, or
a wrong row in the layout's ``[signals]`` map (a swapped row must not be told
to change the unit).
"""

from __future__ import annotations

import numpy as np

from hw.errors import LogFormatError
from hw.log import Log

#: |p| or |e| above these (rad) cannot be a rig angle: degrees, or a wrong row.
#: The pitch hits its stops near 1.9 rad (a real log reaches 1.84), the
#: elevation near 1.2 rad.
DEGREE_SUSPECT_RAD = {"p": 3.5, "e": 2.0, "p_ref": 3.5, "e_acc": 2.0, "p_acc": 3.5}

#: A logged command (before the per-motor clamp) beyond this many times the
#: rig's clamp span (v_max - v_min, 10 V) is no command but a glitch. The
#: largest real command in the 79 shared rig logs is 74.4 V of Vd (a PD loop
#: at the edge of stability, KSteinsland part 1); 9 x 10 V = 90 V leaves it
#: and catches a 98 V glitch.
GLITCH_CLAMP_FACTOR = 9.0
#: Signals of a native log that mark "no sample at this tick" with NaN.
IMU_PREFIX = "imu_"
#: Key of a native log's meta: the names of further signals whose NaN means "no
#: sample" (a rig session's round-trip time of a datagram that got no answer).
MISSING_KEY = "nan_means_missing"


def glitch_limit(lay) -> float:
    """|V| above which a logged voltage is a glitch: the layout's, or the rig's.

    Without ``voltage_limit`` in the layout: GLITCH_CLAMP_FACTOR times the
    clamp span of the layout's rig (the default rig's when it names none).
    """
    if lay.voltage_limit is not None:
        return float(lay.voltage_limit)
    from hw.params import preset

    # every preset shares the report's clamp; a layout naming no rig gets the report's
    rig = preset(lay.rig or "report_2019")
    return GLITCH_CLAMP_FACTOR * (rig.v_max - rig.v_min)


def _voltage_swap(k: str, sig: dict[str, np.ndarray]) -> str | None:
    """Whether the rows of angle ``k`` and of Vs look swapped (each like the other)."""
    v, vs = sig.get(k), sig.get("Vs")
    if v is None or vs is None or not (np.isfinite(v).any() and np.isfinite(vs).any()):
        return None
    mean, lo = float(np.nanmean(v)), float(np.nanmin(v))
    vs_mean, vs_peak = float(np.nanmean(vs)), float(np.nanmax(np.abs(vs)))
    if lo >= -0.5 and 2.0 <= mean <= 30.0 and vs_mean < 2.0 and vs_peak <= DEGREE_SUSPECT_RAD[k]:
        return (f"a voltage (all >= {lo:.2g} V, mean {mean:.3g} V) while the row mapped to "
                f"'Vs' looks like an angle (|Vs| <= {vs_peak:.3g}, mean {vs_mean:.3g}): "
                f"the two rows look swapped")
    return None


def angle_problems(sig: dict[str, np.ndarray], src: str) -> list[str]:
    """Angles out of a rig's range, with advice that points the right way.

    A log in degrees puts every moving angle out of range, each within range
    once read as degrees: then "set angle_unit". A signal out of range even in
    degrees, one that swapped rows with Vs, or one out of range while the
    other angles read fine as radians, is a wrong row in the [signals] map.
    """
    sus: dict[str, tuple[int, float, float, str | None]] = {}
    for k, lim in DEGREE_SUSPECT_RAD.items():
        v = sig.get(k)
        if v is None or not np.isfinite(v).any():
            continue
        big = np.abs(np.nan_to_num(v)) > lim
        if big.any():
            i = int(np.argmax(big))
            peak = float(np.nanmax(np.abs(v)))
            kind = ("no angle in rad nor in deg" if np.deg2rad(peak) > lim
                    else _voltage_swap(k, sig))
            sus[k] = (i, float(v[i]), lim, kind)
    fine = [k for k in ("p", "e") if k in sig and k not in sus and np.isfinite(sig[k]).all()
            and float(np.ptp(sig[k])) > 0.01]
    degrees = bool(sus) and not fine and all(kind is None for *_, kind in sus.values())
    probs = []
    for k, (i, val, lim, kind) in sus.items():
        head = (f"{src}: signal {k!r}: {val:.4g} at sample {i} is beyond a rig's range "
                f"(|{k}| <= {lim} rad)")
        if degrees:
            probs.append(f"{head}; it looks like degrees: set angle_unit = \"deg\"")
        elif kind:
            probs.append(f"{head}; the row mapped to {k!r} looks like {kind}: check the "
                         f"[signals] row map (angle_unit would not fix it)")
        else:
            probs.append(f"{head}, while {fine} read as radians (a log in degrees would put "
                         f"every angle out of range): check the [signals] row map")
    return probs


def check_log(log: Log, *, required: tuple[str, ...] = (),
              allow_glitches: bool = False) -> Log:
    """Run :func:`validate` on a Log from any source (a native ``.npz``/``.csv``...).

    The same checks as :func:`read_log` (non-finite samples, time, angles in
    degrees or a wrong row, glitches beyond the rig's limit), with the rig
    the log's ``meta["rig"]`` names. Raises LogFormatError; with
    ``allow_glitches`` the glitches go to ``meta["glitches"]`` and the signal
    ``glitch``. Returns ``log``.
    """
    from hw.logio import Layout, validate
    from hw.params import PRESETS

    src = str(log.meta.get("source", "<log>"))
    rig = log.meta.get("rig")
    lay = Layout(name="native", signals={}, rig=rig if rig in PRESETS else None, source=src)
    # IMU rows of a simulated run hold NaN at the ticks without a new IMU sample
    # (hw.sim), and a log may name other such signals in its meta; every other
    # signal must be finite
    missing = set(log.meta.get(MISSING_KEY, ()))
    sig = {"t": log.t, **{k: v for k, v in log.signals.items()
                          if k != "glitch" and not k.startswith(IMU_PREFIX)
                          and k not in missing}}
    if log.n == 0:
        raise LogFormatError(f"{src}: signal 't': the log holds no samples")
    problems, glitch = validate(sig, lay, src, required=required,
                                allow_glitches=allow_glitches)
    if problems:
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise LogFormatError(problems[0] + more, problems)
    if glitch is not None:
        log.meta["glitches"] = [int(i) for i in np.flatnonzero(glitch)]
        log.signals["glitch"] = glitch.astype(float)
    return log
