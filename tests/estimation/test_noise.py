"""Noise statistics: R, Welch PSD, whiteness; on synthetic data and the rig's task_1 logs."""

from __future__ import annotations

import numpy as np
import pytest

from estimation import noise
from estimation.convert import Y_LOG_NAMES
from hw.errors import ConfigError

TASK1 = "KSteinsland/4_kalman_filter/task_1"


def test_covariance_of_white_noise(rng):
    L = np.array([[0.1, 0, 0], [0.05, 0.2, 0], [0, -0.03, 0.05]])
    y = rng.standard_normal((40000, 3)) @ L.T
    # 40k samples: entries within 3 % of the largest variance
    np.testing.assert_allclose(noise.covariance(y), L @ L.T, atol=0.03 * 0.0425)


def test_detrend_removes_slow_motion_keeps_noise(rng):
    t = np.arange(20000) * 0.0025
    y = (0.5 * np.sin(2 * np.pi * 0.3 * t) + 0.05 * rng.standard_normal(t.size))[:, None]
    plain = noise.covariance(y)[0, 0]
    detr = noise.covariance(y, detrend_window=40)[0, 0]
    assert plain > 50 * 0.05**2  # the manoeuvre dominates the plain covariance
    # a 0.1 s window keeps the white noise (minus 1/40 of it, the window's own mean)
    assert detr == pytest.approx(0.05**2 * (1 - 1 / 40), rel=0.05)


def test_whiteness_accepts_white_and_rejects_ar1(rng):
    w = rng.standard_normal(5000)
    assert noise.whiteness(w).white
    ar = np.empty(5000)
    ar[0] = 0
    for k in range(1, 5000):
        ar[k] = 0.5 * ar[k - 1] + w[k]
    res = noise.whiteness(ar)
    assert not res.white and res.acf[0] == pytest.approx(0.5, abs=0.05)  # AR(1) lag-1 = 0.5


def test_psd_of_white_noise_is_flat(rng):
    f, p = noise.psd(rng.standard_normal(20000), fs=390.0)
    assert f[-1] == pytest.approx(195.0)
    # flat: the density of unit white noise is 2 / fs one-sided, everywhere
    assert np.median(p[1:]) == pytest.approx(2 / 390.0, rel=0.1)
    assert noise.spectral_flatness(p) > 0.9
    tone = np.sin(2 * np.pi * 50 * np.arange(20000) / 390.0)
    assert noise.spectral_flatness(noise.psd(tone, 390.0)[1]) < 0.1


def test_arrivals_of_a_held_signal():
    y = np.repeat(np.arange(10.0), [1, 2, 1, 1, 2, 1, 2, 1, 1, 1])
    m = noise.arrivals(y)
    assert m.sum() == 10 and m[0]


def test_errors():
    with pytest.raises(ConfigError, match="NaN"):
        noise.covariance(np.array([[1.0], [np.nan], [2.0]]))
    with pytest.raises(ConfigError, match="needs > 40 samples"):
        noise.whiteness(np.zeros(30))


@pytest.mark.realdata
def test_rig_noise_ground_vs_flying(real_data):
    from hw.logio import read_log

    ground = read_log(real_data / TASK1 / "R_d_ground.mat", "ksteinsland_task1_ground")
    fly = read_log(real_data / TASK1 / "R_d_higher_lambdad.mat", "ksteinsland_task1_imu")
    reps = []
    for log in (ground, fly):
        y = np.column_stack([log.signals[n] for n in Y_LOG_NAMES])
        reps.append(noise.noise_report(log.t, y, Y_LOG_NAMES, detrend_window=39))
    g, f = reps
    # the rig's IMU delivers about 390 Hz (78 % of the 500 Hz ticks)
    assert 385 < g.rate_hz < 395 and 385 < f.rate_hz < 395
    # R_flying >> R_ground (the report's eq. 27 finding): vibration, > 100x on every signal
    assert np.all(np.diag(f.R) > 100 * np.diag(g.R))
    # at rest the gyros scatter about 1e-3 rad/s (R_ground ~ 1e-6), report eq. 27a
    assert np.all(np.sqrt(np.diag(g.R)[:3]) < 2e-3)
    # measured: the rig's noise is not white at rest (Ljung-Box rejects at 5 % on every
    # signal): the report's whiteness claim from the PSD plot does not hold
    assert not any(w.white for w in g.whiteness)
