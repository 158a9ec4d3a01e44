"""Reference profiles: steps, ramps, square waves, sines and a joystick-like script.

A profile is a vectorized function of time, ``profile(t) -> r`` with t and r
of shape (N,). :class:`References` bundles one profile per reference channel
(:class:`Ref`), which is what the loop runner hands to controllers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from hw.errors import ConfigError


class Ref(IntEnum):
    """Index of each reference channel in the reference vector r (shape (4,))."""

    P = 0  # pitch, rad
    E_DOT = 1  # elevation rate, rad/s
    LAMBDA = 2  # travel, rad
    E = 3  # encoder elevation, rad


REF_NAMES = ("p_ref", "e_dot_ref", "lambda_ref", "e_ref")
REF_UNITS = ("rad", "rad/s", "rad", "rad")


@dataclass(frozen=True)
class Profile:
    """Sum of elementary pieces; ``kind`` in constant/step/ramp/square/sine/joystick."""

    pieces: tuple[tuple, ...] = ()

    def __call__(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.zeros_like(t)
        for piece in self.pieces:
            out = out + _eval_piece(piece, t)
        return out

    def __add__(self, other: Profile) -> Profile:
        return Profile(self.pieces + other.pieces)


def _eval_piece(piece: tuple, t: np.ndarray) -> np.ndarray:
    kind = piece[0]
    if kind == "constant":
        return np.full_like(t, piece[1])
    if kind == "step":
        _, t0, amp = piece
        return np.where(t >= t0, amp, 0.0)
    if kind == "ramp":
        _, t0, slope, t1 = piece
        return slope * (np.clip(t, t0, t1) - t0)
    if kind == "square":
        _, amp, period, t0 = piece
        phase = np.mod(t - t0, period) / period
        return np.where(t < t0, 0.0, np.where(phase < 0.5, amp, -amp))
    if kind == "sine":
        _, amp, freq, t0 = piece
        return np.where(t >= t0, amp * np.sin(2 * np.pi * freq * (t - t0)), 0.0)
    if kind == "table":
        _, times, values = piece
        return np.interp(t, times, values)
    raise ConfigError(f"unknown profile piece {kind!r}")


def constant(value: float) -> Profile:
    return Profile((("constant", float(value)),))


def step(amplitude: float, t0: float = 1.0) -> Profile:
    """``amplitude`` from t0 (s) on."""
    return Profile((("step", float(t0), float(amplitude)),))


def ramp(slope: float, t0: float = 1.0, t1: float = np.inf) -> Profile:
    """Rises at ``slope`` per second from t0 to t1, then holds."""
    if t1 <= t0:
        raise ConfigError(f"ramp end t1 must be after t0, got {t1} <= {t0}")
    return Profile((("ramp", float(t0), float(slope), float(t1)),))


def square(amplitude: float, period: float, t0: float = 1.0) -> Profile:
    """+/- amplitude with the given period (s), from t0 on."""
    if period <= 0:
        raise ConfigError(f"square period must be > 0 s, got {period}")
    return Profile((("square", float(amplitude), float(period), float(t0)),))


def sine(amplitude: float, freq_hz: float, t0: float = 1.0) -> Profile:
    if freq_hz <= 0:
        raise ConfigError(f"sine frequency must be > 0 Hz, got {freq_hz}")
    return Profile((("sine", float(amplitude), float(freq_hz), float(t0)),))


def joystick(duration: float, amplitude: float, *, seed: int = 0, hold: tuple = (0.5, 2.5),
             t0: float = 1.0, smooth: float = 0.3) -> Profile:
    """A scripted, repeatable joystick-like sequence.

    Random levels in [-amplitude, amplitude] held for random times in ``hold``
    (s), moved between with ramps of ``smooth`` s, as a hand on a stick does.
    Same seed, same sequence.
    """
    rng = np.random.default_rng(seed)
    times, values = [0.0, t0], [0.0, 0.0]
    t = t0
    while t < duration:
        level = float(rng.uniform(-amplitude, amplitude))
        times += [t + smooth, t + smooth + float(rng.uniform(*hold))]
        values += [level, level]
        t = times[-1]
    times.append(t + smooth)
    values.append(0.0)
    return Profile((("table", tuple(times), tuple(values)),))


@dataclass(frozen=True)
class References:
    """One profile per channel of :class:`Ref` (missing channels are zero)."""

    p: Profile = field(default_factory=Profile)
    e_dot: Profile = field(default_factory=Profile)
    lam: Profile = field(default_factory=Profile)
    e: Profile = field(default_factory=Profile)

    def sample(self, t) -> np.ndarray:
        """Reference matrix, shape (N, 4), columns in :class:`Ref` order."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return np.column_stack([self.p(t), self.e_dot(t), self.lam(t), self.e(t)])
