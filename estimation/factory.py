"""Estimators by name, each with the IMU it reads, calibrated like on the rig.

``make_estimator(name, design, seed=seed)`` is what ``heli-sim --estimator``
and the MPC comparison call. For every IMU observer the IMU is first
recorded at rest on the table (2 s), as in the lab's task 1: the bias is the
mean reading minus gravity (:func:`estimation.convert.estimate_bias`) and R
is the covariance of the converted samples (:func:`estimation.noise.covariance`).
Nothing about the sensor's bias or noise is copied from its configuration.
"""

from __future__ import annotations

import numpy as np

from estimation import convert, kalman, noise
from estimation.estimators import ImuRaw, KalmanEstimator, PredictOnly
from hw import model as hw_model
from hw.errors import ConfigError
from hw.imu import Imu, ImuConfig
from hw.params import RigParams
from hw.sim import PLANT_DT, Estimator

ESTIMATORS = ("kalman", "encoders", "imu-raw", "predict")

#: Process noise per 2 ms step of the filter in the loop, tuned by
#: :func:`estimation.tuning.tune_q` (RMSE of p, p_dot, e, e_dot against the
#: true states) on a simulated LQR+I run of heli_3_10 with pitch and
#: elevation-rate steps; see tests/estimation/test_tuning.py, which repeats it.
Q_DEFAULT = np.diag([1e-8, 1e-6, 1e-8, 1e-6, 1e-7, 2e-7])

CALIBRATION_S = 2.0


def calibrate(imu: Imu, design: RigParams, *, seconds: float = CALIBRATION_S,
              seed: int = 0) -> tuple[convert.ImuBias, np.ndarray]:
    """Record ``imu`` at rest on the table and estimate its bias and R (5, 5).

    The rest pose is the design's: p = 0, encoder e = 0, so true e = e_offset.
    Returns (bias of the raw readings, covariance of the converted 5-signal
    measurement). The sensor is reset afterwards.
    """
    rng = np.random.default_rng([seed, 1])
    imu.reset(rng)
    x = hw_model.rest_state(design)[:6]
    xdot = np.zeros(6)
    raw = []
    for k in range(int(round(seconds / PLANT_DT))):
        s = imu.sample(k * PLANT_DT, x, xdot, rng)
        if s is not None:
            raw.append(s)
    raw = np.array(raw)
    bias = convert.estimate_bias(raw, 0.0, design.e_offset, design.g)
    ys = np.array([convert.measurement(r, bias) for r in raw])
    imu.reset(np.random.default_rng(seed))
    return bias, _sensor_covariance(ys)


def _sensor_covariance(ys: np.ndarray) -> np.ndarray:
    """R (5, 5) from NaN-padded samples: each sensor's block from all of its own samples
    (gyro and accelerometer may run at different rates), the cross block from the rows
    where both arrived (zero when fewer than 50 did)."""
    gyro, acc = slice(0, 3), slice(3, 5)
    g_ok = np.all(np.isfinite(ys[:, gyro]), axis=1)
    a_ok = np.all(np.isfinite(ys[:, acc]), axis=1)
    R = np.zeros((5, 5))
    R[gyro, gyro] = noise.covariance(ys[g_ok][:, gyro])
    R[acc, acc] = noise.covariance(ys[a_ok][:, acc])
    both = g_ok & a_ok
    if both.sum() >= 50:
        full = noise.covariance(ys[both])
        R[gyro, acc] = full[gyro, acc]
        R[acc, gyro] = full[acc, gyro]
    return R


def make_estimator(name: str, design: RigParams, *, seed: int = 0,
                   imu_config: ImuConfig | None = None, Q: np.ndarray | None = None,
                   fast: bool = False) -> tuple[Estimator | None, Imu | None]:
    """(estimator, IMU) for ``name`` in ESTIMATORS; (None, None) for "encoders".

    design: the parameters the observer believes (the model of the filter
    and prediction, the Vs0 and clamp of the input, the rest pose of the
    calibration). seed: picks the IMU unit (its turn-on bias). Q: the
    filter's process noise (default Q_DEFAULT). fast: run the Kalman filter
    on fixed gains indexed by the gap between samples.
    """
    if name not in ESTIMATORS:
        raise ConfigError(f"unknown estimator {name!r}; choose one of {ESTIMATORS}")
    if name == "encoders":
        return None, None
    imu = Imu(design, imu_config, seed=seed)
    bias, R = calibrate(imu, design, seed=seed)
    km = kalman.model_for(design, Q_DEFAULT if Q is None else Q, R)
    if name == "predict":
        return PredictOnly(km, design), None
    if name == "imu-raw":
        return ImuRaw(design, bias), imu
    gains = None
    if fast:
        gains = kalman.gap_gains(km, kalman.nominal_pattern(imu.config.rate_hz)[:500])
    return KalmanEstimator(km, design, bias, gains=gains), imu
