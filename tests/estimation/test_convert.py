"""IMU conversions back: eq. (22), (25), (26), the bias from rest, motion compensation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation import convert
from hw import params
from hw.errors import ConfigError
from hw.imu import Imu, ImuConfig, body_rates, specific_force
from hw.sim import PLANT_DT


def test_euler_rates_round_trip(rng):
    for _ in range(100):
        p, e = rng.uniform(-1.3, 1.3), rng.uniform(-1.2, 1.2)
        r = rng.normal(size=3)
        # eq. (22) undoes hw.imu.body_rates: exact up to rounding
        np.testing.assert_allclose(convert.euler_rates(body_rates(p, e, r), p, e), r,
                                   atol=1e-11)


def test_acc_angles_exact_at_rest(rng):
    for _ in range(100):
        p, e = rng.uniform(-1.5, 1.5), rng.uniform(-1.4, 1.4)
        got = convert.acc_angles(convert.rest_force(p, e, 9.81))
        np.testing.assert_allclose(got, (p, e), atol=1e-12)  # exact inverse of eq. (24)


def test_bias_estimated_from_a_rest_recording():
    design = params.preset("heli_3_10")
    imu = Imu(design, ImuConfig(gyro_bias_walk=0, acc_bias_walk=0), seed=11)
    rng = np.random.default_rng(2)
    imu.reset(rng)
    e_rest = -0.5
    x = np.array([0.0, 0, e_rest, 0, 0, 0])
    raw = np.array([v for k in range(2000)
                    if (v := imu.sample(k * PLANT_DT, x, np.zeros(6), rng)) is not None])
    b = convert.estimate_bias(raw, 0.0, e_rest, design.g)
    n = raw.shape[0]
    tol = 4 * np.r_[[imu.config.gyro_noise] * 3, [imu.config.acc_noise] * 3] / math.sqrt(n)
    # recovered within 4 standard errors of the mean of n noisy samples
    assert np.all(np.abs(b.vector - imu.turn_on_bias) < tol)
    y = np.array([convert.measurement(r, b) for r in raw]).mean(axis=0)
    # after correction the angles read the rest pose (0.5 m/s^2 noise / sqrt(1560) / g)
    np.testing.assert_allclose(y[[convert.Y.P, convert.Y.E]], [0.0, e_rest], atol=0.005)


def test_kinematic_compensation_recovers_angles_of_a_spinning_rig():
    design = params.preset("heli_3_10")
    x = np.array([0.2, 0.1, -0.2, 0.3, 1.0, 1.2])  # travel at 1.2 rad/s
    xdot = np.array([0.1, 0.4, 0.3, -0.5, 1.2, 0.3])
    f = specific_force(x, xdot, design.l_h, design.g)
    raw = np.r_[body_rates(x[0], x[2], x[[1, 3, 5]]), f]
    plain = convert.measurement(raw, convert.ImuBias.zero())
    kin = convert.kinematic_force(x, xdot, design.l_h, design.g)
    comp = convert.measurement(raw, convert.ImuBias.zero(), x[0], x[2], kin)
    # centripetal l_h lambda_dot^2 ~ 0.9 m/s^2 tilts the plain elevation by > 0.05 rad
    assert abs(plain[convert.Y.E] - x[2]) > 0.05
    np.testing.assert_allclose(comp[[convert.Y.P, convert.Y.E]], [x[0], x[2]], atol=1e-12)
    np.testing.assert_allclose(comp[:3], x[[1, 3, 5]], atol=1e-12)
    # the angle-domain version (rig logs) is exact too when |f - kin| = g
    got = convert.compensate_angles(plain[convert.Y.P], plain[convert.Y.E], kin, design.g)
    assert abs(got[1] - x[2]) < 0.01  # magnitude of f lost in the angles: small residual


def test_nan_columns_stay_nan():
    raw = np.r_[0.1, 0.0, 0.0, np.nan, np.nan, np.nan]
    y = convert.measurement(raw, convert.ImuBias.zero(), 0.0, 0.0)
    assert np.all(np.isfinite(y[:3])) and np.all(np.isnan(y[3:]))


def test_bias_input_errors():
    with pytest.raises(ConfigError, match=r"shape \(N, 6\)"):
        convert.estimate_bias(np.zeros((20, 5)), 0, 0, 9.81)
    with pytest.raises(ConfigError, match=">= 10 samples"):
        convert.estimate_bias(np.zeros((5, 6)), 0, 0, 9.81)
    with pytest.raises(ConfigError, match=">= 5 samples"):
        convert.estimate_measurement_bias(np.zeros((3, 5)), np.zeros((3, 5)))
