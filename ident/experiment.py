"""Experiments (one log each), their usable samples and their shooting segments.

An :class:`Experiment` holds what the identification needs from a log: the
commanded motor voltages (before the rig's clamp, which the model applies),
the three encoder angles, and which samples may be fitted: the head resting
on the table (contact forces the model lacks) and voltage glitches are cut
out. :func:`segments` splits the usable stretches into equal shooting
segments; :func:`hover_points` finds the quasi-static flight windows whose
mean sum voltage is the absolute reference of eq. (7a)/(2b).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from hw import model
from hw.errors import ConfigError, LogFormatError
from hw.log import Log
from ident.shooting import STEPS

#: The head counts as resting on the table within this margin above the
#: log's lowest elevation, rad (the encoder noise is ~1e-3 rad).
REST_MARGIN = 0.05
#: Start of each log not fitted, s: the motor-lag states are unknown at the
#: first sample and are run from it (1 s = 6 lag time constants of 0.15 s).
WARMUP_S = 1.0
#: Samples cut either side of a voltage glitch, s.
GLITCH_GUARD = 0.1
#: Samples cut either side of one at a mechanical stop, s: a segment then starts
#: clear of the contact (its start rates come from +-30 ms of samples,
#: :func:`rate_guess`), and the samples in contact that the encoder noise shows
#: just off the stop go too (measured on a 60 s bridge session: 0, 0.05, 0.1
#: and 0.2 s all remove the Kf bias; 0.1 s as the glitch guard).
STOP_GUARD = 0.1


#: The fitted outputs (encoder angles) and their column in y.
OUT_NAMES = ("p", "e", "lambda")
OUT_P, OUT_E, OUT_LAMBDA = 0, 1, 2


@dataclass(frozen=True)
class Experiment:
    """One log prepared for identification.

    t (N,) s; u (N, 2) commanded [Vf, Vb], V; y (N, 3) encoder [p, e, lambda],
    rad; usable (N,) bool; dt the sample time, s; vs (N,) commanded Vs, V.
    """

    name: str
    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    usable: np.ndarray
    dt: float
    meta: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.t.size)


def from_log(log: Log, *, name: str | None = None,
             travel_rate_max: float | None = None) -> Experiment:
    """An Experiment from a Log with p, e, lambda and Vf, Vb (see :mod:`hw.logio`).

    ``travel_rate_max`` (rad/s): samples where the arm turns faster are not
    fitted (a rig spun up by a pitch loop without travel control leaves the
    regime the model covers: the rotors then see airspeed).

    Raises LogFormatError when a signal is missing or the sampling is not uniform.
    """
    src = str(log.meta.get("source", name or "<log>"))
    for s in ("p", "e", "lambda", "Vf", "Vb"):
        if s not in log:
            raise LogFormatError(f"{src}: missing required signal {s!r} for identification")
    if log.n < 50:
        raise LogFormatError(f"{src}: only {log.n} samples; identification needs a longer log")
    dt = log.dt
    jitter = np.abs(np.diff(log.t) - dt)
    if jitter.max() > 1e-3 * dt + 1e-9:
        k = int(np.argmax(jitter)) + 1
        raise LogFormatError(f"{src}: signal 't': non-uniform sample time at sample {k} "
                             f"(dt {np.diff(log.t)[k - 1]:.6g} s, median {dt:.6g} s)")
    u = log.matrix(["Vf", "Vb"])
    y = log.matrix(["p", "e", "lambda"])
    e_rest = float(np.min(y[:, OUT_E]))
    usable = np.ones(log.n, dtype=bool)
    if y[0, OUT_E] < e_rest + 0.01:
        # the run starts on the table: cut every sample near the resting elevation
        usable &= y[:, OUT_E] > e_rest + REST_MARGIN
    else:
        e_rest = float("nan")
    # the motor-lag states start unknown; after WARMUP_S the start no longer matters
    usable[: int(round(WARMUP_S / dt))] = False
    if "glitch" in log:
        g = log["glitch"] > 0
        guard = int(round(GLITCH_GUARD / dt))
        bad = np.convolve(g.astype(float), np.ones(2 * guard + 1), mode="same") > 0
        usable &= ~bad
    if travel_rate_max is not None:
        k = max(int(round(0.05 / dt)), 1)  # 50 ms moving average, then a centred slope
        lam = np.convolve(y[:, OUT_LAMBDA], np.ones(2 * k + 1) / (2 * k + 1), mode="same")
        fast = np.abs(np.gradient(lam, dt)) > travel_rate_max
        fast[:k] = fast[-k:] = False
        guard = int(round(0.25 / dt))
        usable &= ~(np.convolve(fast.astype(float), np.ones(2 * guard + 1), mode="same") > 0)
    meta = dict(log.meta) | {"e_rest": e_rest}
    return Experiment(name or src, log.t.copy(), u, y, usable, float(dt), meta)


def cut_stops(ex: Experiment, params, *, offset_known: bool = True) -> Experiment:
    """``ex`` with every sample where a mechanical stop of ``params`` may act not fitted.

    The fit's model has no stops (:mod:`ident.problem`), so a segment through a
    contact would bias it. A sample is at a stop when its pitch is at or beyond
    +-p_stop, or its encoder elevation at or beyond an elevation stop located in
    encoder angles (e_enc = e - e_offset): by ``params.e_offset`` when
    ``offset_known`` (e_offset is not fitted), and for the upper stop also by the
    reading at rest when the log starts on the table (``meta["e_rest"]``, the
    lower stop, with the upper one e_stop_high - e_stop_low above it: geometry
    alone; the table itself :func:`from_log` cuts). A fitted offset and no rest
    reading locate no elevation stop. Samples within :data:`STOP_GUARD` of a
    sample at a stop are cut too. ``params.k_stop == 0`` (no stops): ``ex``.
    """
    if params.k_stop <= 0.0:
        return ex
    p, e = ex.y[:, OUT_P], ex.y[:, OUT_E]
    at = np.abs(p) >= params.p_stop
    span = params.e_stop_high - params.e_stop_low
    lows = [float(ex.meta.get("e_rest", np.nan))]  # encoder readings of the lower stop
    if offset_known:
        lows.append(params.e_stop_low - params.e_offset)
        at |= e <= lows[-1]
    lows = [v for v in lows if np.isfinite(v)]
    if lows:
        at |= e >= min(lows) + span  # the lower of the two readings: the safer cut
    if not at.any():
        return ex
    guard = int(round(STOP_GUARD / ex.dt))
    near = np.convolve(at.astype(float), np.ones(2 * guard + 1), mode="same") > 0
    return replace(ex, usable=ex.usable & ~near)


@dataclass(frozen=True)
class Segments:
    """Equal shooting segments over several experiments.

    u (nseg, nsteps, 2) commanded voltages per plant step; y (nseg, M, 3)
    measured angles every STEPS samples (M = nsteps // STEPS + 1, y[:, 0] at
    the segment start); exp (nseg,) experiment index; k0 (nseg,) start sample;
    x0_guess (nseg, 6) initial [p, p_dot, e_enc, e_dot, lambda, lambda_dot].
    """

    u: np.ndarray
    y: np.ndarray
    exp: np.ndarray
    k0: np.ndarray
    x0_guess: np.ndarray
    dt: float

    @property
    def n(self) -> int:
        return int(self.exp.size)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges [a, b) where mask is True."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def rate_guess(y: np.ndarray, k: int, dt: float, half: int = 15) -> np.ndarray:
    """Angle rates at sample k, rad/s (3,): slope of a local quadratic fit over +-half samples.

    Quantized encoder angles make a plain difference noisy; a quadratic over
    +-30 ms keeps the slope unbiased for smooth motion and its noise ~0.01 rad/s.
    """
    a, b = max(k - half, 0), min(k + half + 1, y.shape[0])
    s = (np.arange(a, b) - k) * dt
    V = np.column_stack([np.ones_like(s), s, s * s])
    coef = np.linalg.lstsq(V, y[a:b], rcond=None)[0]
    return coef[1]


def segments(exps: list[Experiment], seg_s: float, *, stride_s: float | None = None) -> Segments:
    """Cut the usable stretches of each experiment into segments of ``seg_s`` seconds.

    ``stride_s`` (default ``seg_s``) is the spacing of the segment starts.
    Raises ConfigError when no segment fits.
    """
    if not exps:
        raise ConfigError("no experiments to fit")
    dt = exps[0].dt
    for ex in exps:
        if abs(ex.dt - dt) > 1e-9:
            raise ConfigError(f"{ex.name}: sample time {ex.dt} s differs from {dt} s of "
                              f"{exps[0].name}; fit logs of one sample time together")
    n = int(round(seg_s / dt)) // STEPS * STEPS
    if n < STEPS:
        raise ConfigError(f"segment length {seg_s} s is shorter than {STEPS} samples")
    stride = n if stride_s is None else max(int(round(stride_s / dt)), 1)
    us, ys, ei, ks, xg = [], [], [], [], []
    for i, ex in enumerate(exps):
        for a, b in _runs(ex.usable):
            for k0 in range(a, b - n, stride):
                us.append(ex.u[k0:k0 + n])
                ys.append(ex.y[k0:k0 + n + 1:STEPS])
                ei.append(i)
                ks.append(k0)
                r = rate_guess(ex.y, k0, dt)
                y0 = ex.y[k0]
                xg.append([y0[0], r[0], y0[1], r[1], y0[2], r[2]])
    if not us:
        raise ConfigError(f"no usable stretch of {seg_s} s in flight in "
                          f"{[e.name for e in exps]}")
    return Segments(np.array(us), np.array(ys), np.array(ei), np.array(ks), np.array(xg), dt)


def rk4_lag_gain(h: float, tau: float) -> float:
    """Growth factor of RK4 on v' = (u - v) / tau over one step h (matches hw.model.rk4)."""
    z = -h / tau
    return 1.0 + z + z * z / 2.0 + z**3 / 6.0 + z**4 / 24.0


def lag_states(ex: Experiment, tau: float, v_min: float, v_max: float) -> np.ndarray:
    """Motor-lag states [vf, vb] at every sample, (N, 2) V, for a given tau_m.

    The lag is linear in the clamped command and independent of the mechanics,
    so it is run over the whole log (exactly as the model's RK4 would) and the
    segments start from its value. Starts at the first clamped command.
    """
    from scipy.signal import lfilter

    us = model.clamp(ex.u, v_min, v_max)
    g = rk4_lag_gain(ex.dt, tau)
    # v[k] = g v[k-1] + (1 - g) us[k-1], v[0] = us[0]: a one-pole filter of the delayed input
    v = np.empty_like(us)
    v[0] = us[0]
    zi = (g * us[0])[None, :]
    v[1:] = lfilter([1.0 - g], [1.0, -g], us[:-1], axis=0, zi=zi)[0]
    return v


def hover_points(ex: Experiment, params, *, window_s: float = 0.5,
                 e_range: float = 0.02, p_max: float = 0.35, p_range: float = 0.05,
                 accel_max: float = 0.015, travel_rate_max: float = 1.0) -> np.ndarray:
    """Quasi-static flight windows: rows [mean Vs, mean e_enc, mean p, travel rate], (k, 4).

    A window qualifies when it is usable, its elevation moves less than
    ``e_range`` rad and accelerates by less than ``accel_max`` rad/s^2 (one
    volt of Vs accelerates the arm by 0.07-0.3 rad/s^2 on the lab's rigs, so
    0.015 rad/s^2 is 0.05-0.2 V, 1-3 % of the hover voltage, and 5 sd of the
    curvature that 1.5e-3 rad encoder steps leave over 0.5 s), |p| stays
    below ``p_max`` rad and swings by less than ``p_range`` rad, neither motor command
    reaches the clamp (so the mean commanded Vs is the applied one), and the
    travel turns steadily and slower than ``travel_rate_max`` rad/s (the
    centrifugal torque of a turning arm enters the balance, see
    :func:`hw.params.hover_sum_voltage`).
    """
    n = max(int(round(window_s / ex.dt)), 2)
    rows = []
    vs = ex.u[:, 0] + ex.u[:, 1]
    in_clamp = (ex.u > params.v_min).all(axis=1) & (ex.u < params.v_max).all(axis=1)
    for k0 in range(0, ex.n - n, n):
        sl = slice(k0, k0 + n)
        e = ex.y[sl, OUT_E]
        p = ex.y[sl, OUT_P]
        lam = ex.y[sl, OUT_LAMBDA]
        if not (ex.usable[sl].all() and in_clamp[sl].all() and np.ptp(e) < e_range
                and np.abs(p).max() < p_max and np.ptp(p) < p_range):
            continue
        tt = ex.t[sl] - ex.t[sl].mean()
        # still, not just slow: an arm at the top of a swing moves little in the window
        # but accelerates (its thrust is not the hover thrust); the curvature of a
        # least-squares quadratic of e(t) is its acceleration
        if abs(2.0 * np.polyfit(tt, e, 2)[0]) > accel_max:
            continue
        rate = float(np.dot(tt, lam - lam.mean()) / np.dot(tt, tt))  # least-squares slope
        # steady: the rate changes by less than 20 % over the window (no travel acceleration)
        half = n // 2
        r1 = (lam[half - 1] - lam[0]) / (tt[half - 1] - tt[0])
        r2 = (lam[-1] - lam[half]) / (tt[-1] - tt[half])
        if abs(rate) < travel_rate_max and abs(r2 - r1) < 0.2 * abs(rate) + 0.05:
            rows.append([vs[sl].mean(), e.mean(), p.mean(), rate])
    return np.array(rows).reshape(-1, 4)


def imu_offset(log: Log) -> tuple[float, float] | None:
    """Elevation offset (true - encoder) from the accelerometer at rest, (rad, std rad).

    The accelerometer's elevation angle sees gravity, an absolute reference
    the encoders lack; at rest on the table it is not disturbed by
    acceleration. None when the log has no ``e_acc`` or no rest samples.
    """
    if "e_acc" not in log or "e" not in log:
        return None
    e = log["e"]
    rest = e < np.min(e) + 0.005
    if rest.sum() < 50:
        return None
    d = log["e_acc"][rest] - e[rest]
    # the median: the first samples can hold a filter's start value
    return float(np.median(d)), float(np.std(d) / np.sqrt(rest.sum()))
