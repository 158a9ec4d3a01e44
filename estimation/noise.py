"""Noise statistics of the IMU measurement (report section 4.6, eq. 27).

R from a recording at rest (R_ground) or in flight (R_flying), the power
spectral density (Welch) and a whiteness test (sample autocorrelation with
its 95 % band and the Ljung-Box portmanteau statistic).

The rig's IMU is slower than the 500 Hz log and the log holds each sample
until the next one arrives, so statistics are computed over the arrivals
only (:func:`arrivals`): counting the held copies would fake correlation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal
import scipy.stats

from hw.errors import ConfigError


def arrivals(y: np.ndarray) -> np.ndarray:
    """Mask (N,) of the rows of y (N, k) that hold a new sample (any column changed).

    Row 0 counts as new. NaN rows (a simulated log's ticks without a sample)
    are never new.
    """
    y = np.asarray(y, float)
    if y.ndim == 1:
        y = y[:, None]
    finite = np.all(np.isfinite(y), axis=1)
    changed = np.r_[True, np.any(np.diff(y, axis=0) != 0, axis=1)]
    if not finite.all():  # a NaN-padded log: every finite row is a sample
        return finite
    return changed


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centered moving average (N,) with the window shrunk at the ends."""
    if window <= 1:
        return np.zeros_like(x)
    k = np.ones(window)
    num = np.convolve(x, k, mode="same")
    den = np.convolve(np.ones_like(x), k, mode="same")
    return num / den


def covariance(y: np.ndarray, *, detrend_window: int = 0) -> np.ndarray:
    """Sample covariance (k, k) of the samples y (n, k) (rows = arrivals).

    detrend_window: subtract a centered moving average over that many
    samples first (0 = only the mean). In flight the signals hold the motion
    as well as the noise; the report's R_flying (eq. 27b) took the plain
    covariance and so counted the motion as noise. A window of about 0.1 s
    keeps the vibration and removes the manoeuvre.
    """
    y = np.asarray(y, float)
    if y.ndim != 2 or y.shape[0] < 3:
        raise ConfigError(f"covariance needs samples of shape (n >= 3, k), got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ConfigError("covariance: samples hold NaN or inf")
    if detrend_window > 1:
        y = y - np.column_stack([moving_average(c, detrend_window) for c in y.T])
    return np.atleast_2d(np.cov(y, rowvar=False))


def psd(x: np.ndarray, fs: float, nperseg: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Welch power spectral density of x (n,) sampled at fs Hz: (f Hz, Pxx unit^2/Hz)."""
    x = np.asarray(x, float)
    return scipy.signal.welch(x - x.mean(), fs=fs, nperseg=min(nperseg, x.size))


def spectral_flatness(pxx: np.ndarray) -> float:
    """Geometric over arithmetic mean of a PSD: 1 for flat (white), near 0 for a tone."""
    p = np.asarray(pxx, float)[1:]  # leave out DC, which the mean removal zeroes
    p = p[p > 0]
    return float(np.exp(np.mean(np.log(p))) / np.mean(p)) if p.size else 0.0


@dataclass(frozen=True)
class Whiteness:
    """Whiteness test of one sequence.

    acf: sample autocorrelation at lags 1..L; bound: the 95 % band
    1.96 / sqrt(n) of white noise; frac_outside: share of lags outside it;
    q, p_value: Ljung-Box statistic over the L lags and its chi-square(L)
    p-value; white: p_value >= alpha.
    """

    acf: np.ndarray
    bound: float
    frac_outside: float
    q: float
    p_value: float
    white: bool


def autocorrelation(x: np.ndarray, lags: int) -> np.ndarray:
    """Sample autocorrelation (lags,) of x (n,) at lags 1..lags."""
    x = np.asarray(x, float)
    x = x - x.mean()
    d = float(np.dot(x, x))
    if d == 0:
        return np.zeros(lags)
    return np.array([np.dot(x[:-k], x[k:]) / d for k in range(1, lags + 1)])


def whiteness(x: np.ndarray, lags: int = 20, alpha: float = 0.05) -> Whiteness:
    """Ljung-Box test and autocorrelation band of x (n,), n > 2 lags."""
    x = np.asarray(x, float)
    n = x.size
    if n <= 2 * lags:
        raise ConfigError(f"whiteness test with {lags} lags needs > {2 * lags} samples, got {n}")
    r = autocorrelation(x, lags)
    q = float(n * (n + 2) * np.sum(r**2 / (n - np.arange(1, lags + 1))))
    pv = float(scipy.stats.chi2.sf(q, lags))
    bound = 1.96 / np.sqrt(n)
    return Whiteness(r, float(bound), float(np.mean(np.abs(r) > bound)), q, pv, pv >= alpha)


@dataclass(frozen=True)
class NoiseReport:
    """Noise statistics of a recording: R (k, k), per signal the PSD and whiteness."""

    names: tuple[str, ...]
    R: np.ndarray
    mean: np.ndarray
    n_samples: int
    rate_hz: float
    freqs: np.ndarray
    psd: np.ndarray  # (k, n_freq)
    flatness: np.ndarray  # (k,)
    whiteness: tuple[Whiteness, ...]


def noise_report(t: np.ndarray, y: np.ndarray, names: tuple[str, ...], *,
                 detrend_window: int = 0, lags: int = 20) -> NoiseReport:
    """Statistics of the signals y (N, k) logged at times t (N,) s.

    Uses the arrivals only; the sample rate is their mean rate. The
    whiteness test and PSD run on the (detrended) deviations from the mean.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    if y.ndim != 2 or y.shape[0] != t.size or y.shape[1] != len(names):
        raise ConfigError(f"y must have shape ({t.size}, {len(names)}), got {y.shape}")
    m = arrivals(y)
    ys, ts = y[m], t[m]
    if ys.shape[0] < 3 * lags:
        raise ConfigError(f"noise statistics need >= {3 * lags} samples, got {ys.shape[0]}")
    rate = (ys.shape[0] - 1) / (ts[-1] - ts[0])
    R = covariance(ys, detrend_window=detrend_window)
    dev = ys - ys.mean(axis=0)
    if detrend_window > 1:
        dev = ys - np.column_stack([moving_average(c, detrend_window) for c in ys.T])
    spectra, flat, white = [], [], []
    f = None
    for c in dev.T:
        f, p = psd(c, rate)
        spectra.append(p)
        flat.append(spectral_flatness(p))
        white.append(whiteness(c, lags))
    return NoiseReport(tuple(names), R, ys.mean(axis=0), int(ys.shape[0]), float(rate),
                       f, np.array(spectra), np.array(flat), tuple(white))
