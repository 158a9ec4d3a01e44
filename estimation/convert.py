"""IMU readings back to the filter's measurement (report section 4.2, 4.4).

The measurement vector of the filter is the report's y_IMU (section 4.5)::

    y = [p_dot, e_dot, lambda_dot, p, e]   (rad/s, rad/s, rad/s, rad, rad)

in the order of :func:`hw.linear.imu_output_matrix`. A raw reading of
:class:`hw.imu.Imu` (body rates and specific force, 6 columns) becomes y by
removing the bias, turning the gyro into Euler rates (eq. 22) and the
accelerometer into pitch and elevation (eq. 25, 26, exact form). The bias is
estimated from a recording at rest, never typed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from hw.errors import ConfigError
from hw.imu import body_acceleration


class Y(IntEnum):
    """Index of each signal in the 5-signal IMU measurement."""

    P_DOT = 0
    E_DOT = 1
    LAMBDA_DOT = 2
    P = 3
    E = 4


Y_NAMES = ("p_dot", "e_dot", "lambda_dot", "p", "e")
#: The rig log names of the same five signals (already converted on the rig).
Y_LOG_NAMES = ("p_dot_gyro", "e_dot_gyro", "lambda_dot_gyro", "p_acc", "e_acc")


def euler_rates(gyro: np.ndarray, p: float, e: float) -> np.ndarray:
    """[p_dot, e_dot, lambda_dot] (3,) from body rates (3,) rad/s: eq. (22).

    Singular at cos e = 0 (the arm vertical), which the rig cannot reach.
    """
    sp, cp, te, ce = math.sin(p), math.cos(p), math.tan(e), math.cos(e)
    gx, gy, gz = gyro
    return np.array([gx + sp * te * gy + cp * te * gz,
                     cp * gy - sp * gz,
                     (sp * gy + cp * gz) / ce])


def acc_angles(acc: np.ndarray) -> tuple[float, float]:
    """(p, e) rad from the specific force (3,) m/s^2: eq. (25), (26).

    The body z axis points down, so gravity reads -g on it at rest:
    p = atan2(-a_y, -a_z) (eq. 25 without the cos e ~ 1 step: the ratio
    a_y / a_z is exactly tan p), e = atan2(a_x, sqrt(a_y^2 + a_z^2)) (eq. 26).
    """
    ax, ay, az = acc
    return math.atan2(-ay, -az), math.atan2(ax, math.hypot(ay, az))


@dataclass(frozen=True)
class ImuBias:
    """Bias of the raw readings: gyro (3,) rad/s and accelerometer (3,) m/s^2."""

    gyro: np.ndarray
    acc: np.ndarray

    @staticmethod
    def zero() -> ImuBias:
        return ImuBias(np.zeros(3), np.zeros(3))

    @property
    def vector(self) -> np.ndarray:
        return np.concatenate([self.gyro, self.acc])


def rest_force(p: float, e: float, g: float) -> np.ndarray:
    """Specific force (3,) m/s^2 of the IMU at rest at true angles p, e (eq. 24, exact)."""
    return g * np.array([math.sin(e), -math.sin(p) * math.cos(e), -math.cos(p) * math.cos(e)])


def estimate_bias(raw: np.ndarray, p_rest: float, e_rest: float, g: float) -> ImuBias:
    """Bias from raw readings (N, 6) recorded at rest at known true angles (rad).

    At rest the body rates are zero and the specific force is gravity alone,
    so the bias is the mean reading minus that (the static calibration that
    replaces the report's hand-typed 0.4 m/s^2). Rows with NaN are skipped
    per column. Needs at least 10 samples of each sensor.
    """
    raw = np.asarray(raw, float)
    if raw.ndim != 2 or raw.shape[1] != 6:
        raise ConfigError(f"raw IMU readings must have shape (N, 6), got {raw.shape}")
    counts = np.sum(np.isfinite(raw), axis=0)
    if np.any(counts < 10):
        raise ConfigError(f"bias needs >= 10 samples per IMU column at rest, got {counts.tolist()}")
    mean = np.nanmean(raw, axis=0)
    return ImuBias(mean[:3].copy(), mean[3:] - rest_force(p_rest, e_rest, g))


def kinematic_force(x: np.ndarray, xdot: np.ndarray, l_h: float, g: float) -> np.ndarray:
    """The head's own acceleration in the body frame (3,) m/s^2, for state x and its rate.

    What the accelerometer reads beyond gravity (centripetal l_h lambda_dot^2
    and l_h e_dot^2, tangential l_h e_ddot and l_h lambda_ddot): subtracting
    it before eq. (25, 26) keeps a spinning rig's travel from tilting the
    accelerometer's angles. (g is unused: kept so the signature names the model.)
    """
    return body_acceleration(x, xdot, l_h)


def measurement(raw: np.ndarray, bias: ImuBias, p: float | None = None,
                e: float | None = None, kin: np.ndarray | None = None) -> np.ndarray:
    """The 5-signal measurement (5,) from one raw reading (6,).

    p, e: the angles used in the gyro transform eq. (22); None uses the
    accelerometer's own angles (the raw-IMU observer). The filter passes its
    predicted angles, which are less noisy. kin: the head's own acceleration
    (:func:`kinematic_force`) to remove before the accelerometer angles, or
    None. NaN columns (a sensor without a new sample) give NaN entries.
    Scalar arithmetic throughout: this runs at the IMU's rate in the loop.
    """
    gx, gy, gz, ax, ay, az = raw.tolist()
    bg, ba = bias.gyro.tolist(), bias.acc.tolist()
    ax, ay, az = ax - ba[0], ay - ba[1], az - ba[2]
    if kin is not None:
        k0, k1, k2 = kin.tolist()
        ax, ay, az = ax - k0, ay - k1, az - k2
    nan = math.nan
    yp = ye = nan
    if not (math.isnan(ax) or math.isnan(ay) or math.isnan(az)):
        yp, ye = math.atan2(-ay, -az), math.atan2(ax, math.hypot(ay, az))  # eq. (25), (26)
    if math.isnan(gx) or math.isnan(gy) or math.isnan(gz):
        return np.array([nan, nan, nan, yp, ye])
    pp = yp if p is None else p
    ee = ye if e is None else e
    if math.isnan(pp) or math.isnan(ee):
        pp, ee = 0.0, 0.0  # gyro alone, no angle yet: small-angle transform
    gx, gy, gz = gx - bg[0], gy - bg[1], gz - bg[2]
    sp, cp, te, ce = math.sin(pp), math.cos(pp), math.tan(ee), math.cos(ee)
    # eq. (22)
    return np.array([gx + sp * te * gy + cp * te * gz, cp * gy - sp * gz,
                     (sp * gy + cp * gz) / ce, yp, ye])


@dataclass(frozen=True)
class MeasurementBias:
    """Offset (5,) of a converted measurement y (rig logs carry y, not raw readings)."""

    offset: np.ndarray

    def apply(self, y: np.ndarray) -> np.ndarray:
        return y - self.offset


def estimate_measurement_bias(y: np.ndarray, truth: np.ndarray,
                              mask: np.ndarray | None = None, *,
                              min_samples: int = 5) -> MeasurementBias:
    """Offset of y (N, 5) against a reference (N, 5) on the rows ``mask`` (N,) selects.

    On a rig log the reference is the encoders (angles in the filter's
    coordinates, rates from the rig's derivative filter, whose DC gain is 1).
    The task_3 logs rest on the table for only 9 to 11 IMU samples, hence
    the low default minimum (the mean of 5 samples at rest is within about
    0.003 rad of the bias, the noise at rest being 0.0065 rad at most).
    """
    y = np.asarray(y, float)
    truth = np.asarray(truth, float)
    if y.shape != truth.shape or y.ndim != 2 or y.shape[1] != 5:
        raise ConfigError(f"y and truth must both have shape (N, 5), got {y.shape}, {truth.shape}")
    sel = np.ones(y.shape[0], bool) if mask is None else np.asarray(mask, bool)
    d = (y - truth)[sel]
    d = d[np.all(np.isfinite(d), axis=1)]
    if d.shape[0] < min_samples:
        raise ConfigError(f"measurement bias needs >= {min_samples} samples, got {d.shape[0]}")
    return MeasurementBias(d.mean(axis=0))


def compensate_angles(p_acc: float, e_acc: float, kin: np.ndarray, g: float) -> tuple[float, float]:
    """Accelerometer angles (rad) with the head's own acceleration kin (3,) m/s^2 removed.

    For rig logs, which carry the angles and not the forces: the force is
    rebuilt as gravity-sized along the measured direction (the magnitude is
    lost in eq. 25, 26), kin is subtracted and the angles recomputed.
    """
    f = rest_force(p_acc, e_acc, g) - kin
    return acc_angles(f)
