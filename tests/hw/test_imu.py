"""The simulated IMU: frames, gravity, the head's own acceleration, timing, bias, noise."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from hw import model, params
from hw.errors import ConfigError
from hw.imu import (
    Imu,
    ImuConfig,
    body_acceleration,
    body_rates,
    imu_function,
    specific_force,
)
from hw.sim import PLANT_DT

QUIET = ImuConfig(jitter=0.0, gyro_noise=0.0, acc_noise=0.0, gyro_bias=0.0, acc_bias=0.0,
                  gyro_bias_walk=0.0, acc_bias_walk=0.0)


def euler_matrix(p, e):
    """Eq. (22) of the report, typed from the text, as an independent reference."""
    return np.array([[1, math.sin(p) * math.tan(e), math.cos(p) * math.tan(e)],
                     [0, math.cos(p), -math.sin(p)],
                     [0, math.sin(p) / math.cos(e), math.cos(p) / math.cos(e)]])


def test_body_rates_invert_eq22(rng):
    for _ in range(50):
        p, e = rng.uniform(-1.2, 1.2), rng.uniform(-1.0, 1.0)
        rates = rng.normal(size=3)
        w = body_rates(p, e, rates)
        # eq. (22) maps the body rates back: exact up to rounding
        np.testing.assert_allclose(euler_matrix(p, e) @ w, rates, atol=1e-12)


def test_gravity_at_rest_matches_eq24_and_numeric_rotation(rng):
    g = 9.81
    for _ in range(20):
        p, e = rng.uniform(-1, 1), rng.uniform(-1, 1)
        x = np.array([p, 0, e, 0, rng.uniform(-3, 3), 0.0])
        f = specific_force(x, np.zeros(6), 0.66, g)
        # independent: R = Rz Ry(e) Rx(p) in a z-down world, f = R^T (0, 0, -g)
        cy, sy, cx, sx = math.cos(e), math.sin(e), math.cos(p), math.sin(p)
        ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        np.testing.assert_allclose(f, (ry @ rx).T @ np.array([0, 0, -g]), atol=1e-12)
        # small angles: eq. (24) in magnitude, a_x = g sin e, |a_y| = g sin p
        if abs(e) < 0.05:
            assert abs(f[0] - g * math.sin(e)) < 1e-12
            assert abs(abs(f[1]) - g * abs(math.sin(p))) < 0.002 * g  # cos e ~ 1 term of eq. 24b


def test_head_acceleration_matches_finite_difference(rng):
    """The kinematic part equals the second difference of the head's position."""
    l_h, g = 0.66, 9.81

    def pos(e, lam):
        return l_h * np.array([math.cos(e) * math.cos(lam), math.cos(e) * math.sin(lam),
                               -math.sin(e)])

    e0, ed, edd = 0.2, 0.4, -0.7
    l0, ld, ldd = 0.5, 1.1, 0.3
    h = 1e-4
    traj = [pos(e0 + ed * s + 0.5 * edd * s * s, l0 + ld * s + 0.5 * ldd * s * s)
            for s in (-h, 0.0, h)]
    acc_w = (traj[0] - 2 * traj[1] + traj[2]) / h**2
    p = 0.3
    x = np.array([p, 0.0, e0, ed, l0, ld])
    xdot = np.array([0.0, 0.0, ed, edd, ld, ldd])
    f = specific_force(x, xdot, l_h, g)
    cz, sz = math.cos(l0), math.sin(l0)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    cy, sy, cx, sx = math.cos(e0), math.sin(e0), math.cos(p), math.sin(p)
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ref = (rz @ ry @ rx).T @ (acc_w - np.array([0, 0, g]))
    # second difference with h = 1e-4 s: truncation ~h^2, rounding ~eps/h^2 ~ 1e-8 m/s^2
    np.testing.assert_allclose(f, ref, atol=1e-5)


def test_rate_and_irregular_arrival():
    imu = Imu(params.preset("heli_3_10"), seed=3)
    rng = np.random.default_rng(7)
    imu.reset(rng)
    x = np.zeros(6)
    got = np.array([imu.sample(k * PLANT_DT, x, np.zeros(6), rng) is not None
                    for k in range(20000)])
    frac = got.mean()
    # 390 Hz polled at 500 Hz: 78 % of ticks (the rig's logs: 78.1 %); jitter moves it < 1 %
    assert abs(frac - 0.78) < 0.01
    gaps = np.diff(np.flatnonzero(got))
    assert set(np.unique(gaps)) <= {1, 2, 3}
    assert np.sum(gaps == 2) > 1000  # slower than the loop: many 2-tick gaps
    # irregular: the gap sequence is not the exact 50-tick pattern of a 390 Hz clock
    assert not np.array_equal(gaps[:1000], gaps[39:1039])


def test_bias_is_per_unit_and_noise_per_run():
    design = params.preset("heli_3_10")
    a, b = Imu(design, seed=1), Imu(design, seed=1)
    np.testing.assert_array_equal(a.turn_on_bias, b.turn_on_bias)
    assert not np.allclose(Imu(design, seed=2).turn_on_bias, a.turn_on_bias)
    x = np.zeros(6)
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    a.reset(r1)
    b.reset(r2)
    s1 = [a.sample(k * PLANT_DT, x, np.zeros(6), r1) for k in range(50)]
    s2 = [b.sample(k * PLANT_DT, x, np.zeros(6), r2) for k in range(50)]
    for u, v in zip(s1, s2, strict=True):
        assert (u is None) == (v is None)
        if u is not None:
            np.testing.assert_array_equal(u, v)


def test_noise_and_bias_statistics():
    design = params.preset("heli_3_10")
    cfg = ImuConfig(gyro_bias_walk=0.0, acc_bias_walk=0.0)
    imu = Imu(design, cfg, seed=4)
    rng = np.random.default_rng(9)
    imu.reset(rng)
    x = np.zeros(6)
    s = np.array([v for k in range(30000)
                  if (v := imu.sample(k * PLANT_DT, x, np.zeros(6), rng)) is not None])
    clean = np.r_[0, 0, 0, 0, 0, -design.g]
    n = s.shape[0]
    # mean = truth + turn-on bias within 4 standard errors of the white noise
    tol = 4 * np.r_[[cfg.gyro_noise] * 3, [cfg.acc_noise] * 3] / math.sqrt(n)
    assert np.all(np.abs(s.mean(0) - clean - imu.turn_on_bias) < tol)
    # std within 3 % of the configured one (n ~ 23000 samples: standard error 0.5 %)
    np.testing.assert_allclose(s.std(0), np.r_[[cfg.gyro_noise] * 3, [cfg.acc_noise] * 3],
                               rtol=0.03)


def test_separate_accelerometer_rate_gives_nan_columns():
    imu = Imu(params.preset("heli_3_10"), ImuConfig(acc_rate_hz=100.0), seed=0)
    rng = np.random.default_rng(1)
    imu.reset(rng)
    rows = [v for k in range(5000)
            if (v := imu.sample(k * PLANT_DT, np.zeros(6), np.zeros(6), rng)) is not None]
    rows = np.array(rows)
    # per 2 ms tick: the gyro at 390 Hz arrives on 78 %, the accelerometer at 100 Hz on 20 %
    # (jitter and the finite run: +-2 %)
    assert abs(np.sum(np.isfinite(rows[:, 0])) / 5000 - 0.78) < 0.02
    assert abs(np.sum(np.isfinite(rows[:, 3])) / 5000 - 0.20) < 0.02
    # every row delivered carries at least one sensor
    assert np.all(np.isfinite(rows[:, 0]) | np.isfinite(rows[:, 3]))


def test_quiet_sensor_reads_the_model_exactly():
    design = params.preset("heli_3_10")
    imu = Imu(design, QUIET, seed=0)
    rng = np.random.default_rng(0)
    imu.reset(rng)
    x = np.array([0.1, 0.2, -0.1, 0.3, 0.0, 0.5])
    xdot = np.array([0.2, 0.1, 0.3, -0.2, 0.5, 0.05])
    for k in range(10):
        s = imu.sample(k * PLANT_DT, x, xdot, rng)
        if s is not None:
            np.testing.assert_allclose(s[:3], body_rates(0.1, -0.1, x[[1, 3, 5]]), atol=1e-15)
            np.testing.assert_allclose(s[3:], specific_force(x, xdot, design.l_h, design.g),
                                       atol=1e-15)


@pytest.mark.parametrize("kw, match", [
    ({"rate_hz": 600.0}, "rate_hz"),
    ({"gyro_noise": -1.0}, "gyro_noise"),
    ({"jitter": 0.7}, "jitter"),
    ({"acc_rate_hz": 0.0}, "acc_rate_hz"),
])
def test_config_rejects_bad_values(kw, match):
    with pytest.raises(ConfigError, match=match):
        ImuConfig(**kw)


@pytest.mark.parametrize("lag", [False, True])
def test_casadi_function_equals_the_float_path(lag, rng):
    """heli_imu (the FMU's IMU code) is the float equations on the model's own xdot."""
    design = params.preset("heli_3_10").with_(tau_m=0.05 if lag else 0.0, d_e=0.05,
                                              c_lambda=0.01, k_pitch=0.02)
    theta = model.theta_of(design)
    f, rhs = imu_function(lag), model.dynamics(lag)
    nx = model.nx_of(lag)
    worst = 0.0
    for _ in range(200):
        x = np.r_[rng.uniform(-1.2, 1.2), rng.normal(0, 2), rng.uniform(-1, 1), rng.normal(0, 2),
                  rng.uniform(-4, 4), rng.normal(0, 2), rng.uniform(0, 10, nx - 6)]
        u, d = rng.uniform(-2, 12, 2), rng.normal(0, 0.1, 3)  # beyond the clamp too
        got = f(x, u, theta, d).full().ravel()
        xdot = rhs(x, u, theta, d).full().ravel()
        ref = np.r_[body_rates(x[0], x[2], x[[1, 3, 5]]),
                    specific_force(x, xdot, design.l_h, design.g)]
        worst = max(worst, float(np.max(np.abs(got - ref))))
    # the same arithmetic in the same order; only libm vs CasADi's evaluation may round apart
    assert worst <= 1e-12


def test_symbolic_calls_give_casadi_expressions(rng):
    """Every noise-free equation accepts SX and MX and evaluates to the float result."""
    x, xdot = rng.normal(size=6), rng.normal(size=6)
    for sym in (ca.SX, ca.MX):
        xs, xds = sym.sym("x", 6), sym.sym("xd", 6)
        lh = sym.sym("l_h")
        exprs = [body_rates(xs[0], xs[2], xs[[1, 3, 5]]), specific_force(xs, xds, lh, 9.81),
                 body_acceleration(xs, xds, lh)]
        assert all(isinstance(e, sym) and e.shape == (3, 1) for e in exprs)
        f = ca.Function("f", [xs, xds, lh], exprs)
        vals = [v.full().ravel() for v in f(x, xdot, 0.66)]
        np.testing.assert_allclose(vals[0], body_rates(x[0], x[2], x[[1, 3, 5]]), atol=1e-14)
        np.testing.assert_allclose(vals[1], specific_force(x, xdot, 0.66, 9.81), atol=1e-14)
        np.testing.assert_allclose(vals[2], body_acceleration(x, xdot, 0.66), atol=1e-14)
