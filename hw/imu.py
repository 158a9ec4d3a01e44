"""The rig's IMU: gyro and accelerometer on the helicopter head (report section 4).

The sensor implements :class:`hw.sim.ImuSensor`. It returns the **raw**
readings in its own body frame, six columns::

    [gx, gy, gz]  rad/s   body angular rate (inverse of eq. 22)
    [ax, ay, az]  m/s^2   specific force (eq. 24, plus the head's own acceleration)

each with a bias (a turn-on part drawn once per sensor, plus a slow random
walk per run) and white noise (eq. 21). Samples come from the sensor's own
clock, slower than the 500 Hz loop and jittered, and are delivered at the
first loop tick after they were taken; a tick with no new sample returns
None. On the KSteinsland rig the IMU delivers a new sample on 78 % of the
2 ms ticks (gaps of 1 or 2 ticks, about 390 Hz), which the defaults copy.

Frames. World: x, y horizontal, z down. Body: x along the arm towards the
head, y to the side, z down at hover. The body attitude is
R = Rz(lambda) Ry(e) Rx(p), the Z-Y-X Euler sequence for which eq. (22)
is the exact map from body rates to [p_dot, e_dot, lambda_dot]; e > 0 lifts
the head. At rest the specific force is
g [sin e, -sin p cos e, -cos p cos e], the exact form of eq. (24).
The conversions back (eq. 22, 25, 26) live in :mod:`estimation.convert`.

The noise-free equations take floats/numpy or CasADi expressions, and
:func:`imu_function` makes them a CasADi function of the model's inputs, so
the FMU (:mod:`hw.fmu`) generates its IMU outputs from this same code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from hw import model
from hw.errors import ConfigError
from hw.params import RigParams

IMU_NAMES = ("imu_gx", "imu_gy", "imu_gz", "imu_ax", "imu_ay", "imu_az")
IMU_UNITS = ("rad/s", "rad/s", "rad/s", "m/s^2", "m/s^2", "m/s^2")


@dataclass(frozen=True)
class ImuConfig:
    """Noise, bias and timing of the simulated IMU (SI units).

    Defaults: the in-flight noise of the KSteinsland task_3 logs (accelerometer
    angles scatter about 0.06 rad around the encoders, so about 0.5 m/s^2 of
    vibration on each axis; the gyro about 0.05 rad/s), the report's 0.4 m/s^2
    accelerometer offset as the scale of the turn-on bias, and the rig's
    390 Hz sample rate with jitter.
    """

    rate_hz: float = 390.0  # gyro (and, by default, accelerometer) sample rate
    acc_rate_hz: float | None = None  # accelerometer at its own rate; None = with the gyro
    jitter: float = 0.1  # std of each sample interval, fraction of the period
    gyro_noise: float = 0.05  # rad/s, white noise std per sample (eq. 21b)
    acc_noise: float = 0.5  # m/s^2, white noise std per sample (eq. 21a)
    gyro_bias: float = 0.01  # rad/s, std of the turn-on bias per axis
    acc_bias: float = 0.3  # m/s^2, std of the turn-on bias per axis
    gyro_bias_walk: float = 1e-4  # rad/s per sqrt(s), slow bias drift
    acc_bias_walk: float = 1e-3  # m/s^2 per sqrt(s)

    def __post_init__(self) -> None:
        for name in ("rate_hz", "jitter", "gyro_noise", "acc_noise", "gyro_bias", "acc_bias",
                     "gyro_bias_walk", "acc_bias_walk"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"ImuConfig.{name} must be a finite number >= 0, got {v!r}")
        for name in ("rate_hz", "acc_rate_hz"):
            v = getattr(self, name)
            if v is not None and not (0 < v <= 500.0):
                raise ConfigError(f"ImuConfig.{name} must lie in (0, 500] Hz, got {v}")
        if self.jitter >= 0.5:
            raise ConfigError(f"ImuConfig.jitter must be < 0.5 of the period, got {self.jitter}")


#: CasADi types: given one of them, the equations build an expression instead of a
#: number. An exact-type test (a set lookup, ~15 ns) keeps the float path fast.
_SYMBOLIC = frozenset((ca.SX, ca.MX, ca.DM))


# The equations are written once, as arithmetic on scalars plus sin/cos of
# the angles (_rates, _head_terms, _rotate). The public functions only pick
# the scalars out and take sin/cos with math (floats, numpy: the 500 Hz
# path) or with CasADi (SX/MX/DM: the FMU's generated code, hw.fmu).

def _rates(pd, ed, ld, sp, cp, se, ce):
    """Inverse of eq. (22): [p_dot, e_dot, lambda_dot] -> body rates."""
    return pd - ld * se, ed * cp + ld * ce * sp, -ed * sp + ld * ce * cp


def _head_terms(ed, ld, edd, ldd, l_h, se, ce):
    """Head acceleration in the frame turned by lambda (x along the arm, z down)."""
    return (l_h * (-ce * ed * ed - se * edd - ld * ld * ce),
            l_h * (ldd * ce - 2.0 * ld * ed * se),
            l_h * (se * ed * ed - ce * edd))


def _rotate(v0, v1, v2, sp, cp, se, ce):
    """A vector of the lambda-turned frame in the body frame: Rx(p)^T Ry(e)^T v."""
    fx = ce * v0 - se * v2
    fz = se * v0 + ce * v2
    return fx, cp * v1 + sp * fz, -sp * v1 + cp * fz


def _sym_sincos(p, e):
    return ca.sin(p), ca.cos(p), ca.sin(e), ca.cos(e)


def body_rates(p, e, euler_rates):
    """Body angular rate (3,) rad/s from [p_dot, e_dot, lambda_dot]: the inverse of eq. (22).

    Floats/numpy give an ndarray (3,); CasADi SX/MX/DM give a (3, 1) expression.
    """
    if type(euler_rates) in _SYMBOLIC or type(p) in _SYMBOLIC or type(e) in _SYMBOLIC:
        w = _rates(euler_rates[0], euler_rates[1], euler_rates[2], *_sym_sincos(p, e))
        return ca.vertcat(*w)
    pd, ed, ld = euler_rates
    return np.array(_rates(pd, ed, ld, math.sin(p), math.cos(p), math.sin(e), math.cos(e)))


def _force(x, xdot, l_h, g):
    """Specific force (3-tuple or (3, 1) expression) in the body frame, gravity g along z."""
    if (type(x) in _SYMBOLIC or type(xdot) in _SYMBOLIC or type(l_h) in _SYMBOLIC
            or type(g) in _SYMBOLIC):
        trig = _sym_sincos(x[0], x[2])
        a0, a1, a2 = _head_terms(x[3], x[5], xdot[3], xdot[5], l_h, trig[2], trig[3])
        return ca.vertcat(*_rotate(a0, a1, a2 - g, *trig))
    p, e = float(x[0]), float(x[2])
    se, ce = math.sin(e), math.cos(e)
    a0, a1, a2 = _head_terms(float(x[3]), float(x[5]), float(xdot[3]), float(xdot[5]),
                             l_h, se, ce)
    return np.array(_rotate(a0, a1, a2 - g, math.sin(p), math.cos(p), se, ce))


def body_acceleration(x, xdot, l_h):
    """The head's own acceleration in the body frame (3,) m/s^2, gravity excluded.

    The head is a point on the pitch axis at l_h from the elevation axis,
    which crosses the travel axis: tangential (l_h e_ddot, l_h lambda_ddot
    cos e), centripetal (l_h e_dot^2, l_h lambda_dot^2 cos e) and Coriolis
    (2 l_h lambda_dot e_dot sin e) terms. x, xdot: the model's state and its
    derivative (at least 6 entries), floats/numpy (-> ndarray (3,)) or
    CasADi (-> (3, 1) expression).
    """
    return _force(x, xdot, l_h, 0.0)


def specific_force(x, xdot, l_h, g):
    """Accelerometer reading (3,) m/s^2 without bias or noise, in the body frame.

    Gravity (eq. 24, exact) plus :func:`body_acceleration`; floats/numpy or
    CasADi as there.
    """
    return _force(x, xdot, l_h, g)


@cache
def imu_function(motor_lag: bool = False) -> ca.Function:
    """The noise-free IMU as a CasADi function of the model's own inputs.

    ``heli_imu(x, u, theta, d) -> imu`` with imu = [gx, gy, gz] rad/s
    (:func:`body_rates`) and [ax, ay, az] m/s^2 (:func:`specific_force`),
    shape (6, 1); x (nx,), u (2,) commanded V, theta (N_THETA,), d (3,) N m
    as in :func:`hw.model.dynamics`, whose xdot gives the accelerations and
    whose theta gives l_h and g. The FMU generates C code from it.
    """
    nx = model.nx_of(motor_lag)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", model.NU)
    th = ca.SX.sym("theta", model.N_THETA)
    d = ca.SX.sym("d", model.ND)
    xdot = model.dynamics(motor_lag)(x, u, th, d)
    l_h, g = th[model.THETA_INDEX["l_h"]], th[model.THETA_INDEX["g"]]
    y = ca.vertcat(body_rates(x[model.State.P], x[model.State.E],
                              x[[model.State.P_DOT, model.State.E_DOT,
                                 model.State.LAMBDA_DOT]]),
                   specific_force(x, xdot, l_h, g))
    return ca.Function("heli_imu", [x, u, th, d], [y], ["x", "u", "theta", "d"], ["imu"])


def noise_free(params: RigParams, xs: np.ndarray, u: np.ndarray,
               d: np.ndarray | None = None) -> np.ndarray:
    """The noise- and bias-free readings (N, 6) along a trajectory.

    Row k: :func:`body_rates` and :func:`specific_force` at state xs[k]
    (N, nx) with the commanded inputs u[k] (N, 2) V and torques d[k] (N, 3)
    N m (None: zero) held, xdot from :func:`hw.model.dynamics`. What the
    FMU's IMU outputs read at the same points (:mod:`hw.fmu`).
    """
    xs = np.atleast_2d(np.asarray(xs, float))
    u = np.atleast_2d(np.asarray(u, float))
    n = xs.shape[0]
    d = np.zeros((n, model.ND)) if d is None else np.atleast_2d(np.asarray(d, float))
    if u.shape != (n, model.NU) or d.shape != (n, model.ND):
        raise ConfigError(f"noise_free: u must be ({n}, 2) and d ({n}, 3), got {u.shape} "
                          f"and {d.shape}")
    lag = model.has_lag(params)
    if xs.shape[1] != model.nx_of(lag):
        raise ConfigError(f"noise_free: states must have {model.nx_of(lag)} columns for "
                          f"{params.name}, got {xs.shape[1]}")
    xdot = model.dynamics(lag).map(n)(xs.T, u.T, model.theta_of(params), d.T).full().T
    out = np.empty((n, 6))
    for k in range(n):
        x = xs[k]
        out[k, :3] = body_rates(x[0], x[2], x[[1, 3, 5]])
        out[k, 3:] = specific_force(x, xdot[k], params.l_h, params.g)
    return out


class Imu:
    """Simulated IMU on the head of the rig (see the module docstring).

    Parameters
    ----------
    params : the rig (uses l_h and g).
    config : noise, bias and timing.
    seed : draws the turn-on bias of this sensor (a property of the unit,
        the same on every run); each run's drift, noise and clock phase come
        from the rng that :meth:`reset` receives.
    """

    names = IMU_NAMES
    units = IMU_UNITS

    def __init__(self, params: RigParams, config: ImuConfig | None = None, seed: int = 0):
        self.config = config or ImuConfig()
        self.l_h, self.g = params.l_h, params.g
        r0 = np.random.default_rng([seed, 4115])
        self.turn_on_bias = np.concatenate([r0.normal(0, self.config.gyro_bias, 3),
                                            r0.normal(0, self.config.acc_bias, 3)])
        self.reset(np.random.default_rng(seed))

    def reset(self, rng: np.random.Generator) -> None:
        """Start a run: zero the drift, pick the clock phases."""
        c = self.config
        self._walk = np.zeros(6)
        self._t_walk = 0.0
        self._next_g = rng.uniform(0.0, 1.0 / c.rate_hz)
        self._next_a = (self._next_g if c.acc_rate_hz is None
                        else rng.uniform(0.0, 1.0 / c.acc_rate_hz))

    def _interval(self, rate: float, rng: np.random.Generator) -> float:
        per = 1.0 / rate
        return per * max(0.5, 1.0 + self.config.jitter * rng.standard_normal())

    def bias(self) -> np.ndarray:
        """Current total bias (6,): turn-on plus drift."""
        return self.turn_on_bias + self._walk

    def sample(self, t: float, x: np.ndarray, xdot: np.ndarray,
               rng: np.random.Generator) -> np.ndarray | None:
        """Reading (6,) [gyro rad/s, acc m/s^2] if a sample is due by time t, else None.

        With ``acc_rate_hz`` set, the columns of the sensor that has no new
        sample are NaN.
        """
        c = self.config
        got_g = t >= self._next_g
        got_a = t >= self._next_a if c.acc_rate_hz is not None else got_g
        if not (got_g or got_a):
            return None
        while self._next_g <= t:  # samples taken within one tick: only the newest is seen
            self._next_g += self._interval(c.rate_hz, rng)
        if c.acc_rate_hz is not None:
            while self._next_a <= t:
                self._next_a += self._interval(c.acc_rate_hz, rng)
        dt = t - self._t_walk
        if dt > 0:
            scale = np.repeat([c.gyro_bias_walk, c.acc_bias_walk], 3)
            self._walk += scale * math.sqrt(dt) * rng.standard_normal(6)
            self._t_walk = t
        x = np.asarray(x, float)
        xdot = np.asarray(xdot, float)
        y = np.empty(6)
        y[:3] = body_rates(x[0], x[2], x[[1, 3, 5]]) + c.gyro_noise * rng.standard_normal(3)
        y[3:] = (specific_force(x, xdot, self.l_h, self.g)
                 + c.acc_noise * rng.standard_normal(3))
        y += self.bias()
        if not got_g:
            y[:3] = np.nan
        if not got_a:
            y[3:] = np.nan
        return y
