"""Observers for the closed loop, behind the :class:`hw.sim.Estimator` protocol.

The report's four ways to fly (section 5.8): encoders (:class:`hw.sim.EncoderFeedback`),
raw IMU (:class:`ImuRaw`), prediction only (:class:`PredictOnly`) and the
Kalman filter (:class:`KalmanEstimator`). All take the commanded [Vf, Vb] of
the last period, apply the rig's per-motor clamp, turn it into the model's
[Vs_tilde, Vd] with the design's Vs0, and return the estimate in encoder
coordinates (e_enc = e - e_offset of the design). None of them reads the
encoder measurement.

Bad samples (NaN or inf) never enter their state: a non-finite command is
taken as the hover voltages (what the loop sends the motors instead,
:func:`model_input`), and a non-finite IMU entry is left out like a missing
one, so each estimate stays finite through a burst of them and converges
back once good samples return.
"""

from __future__ import annotations

import math

import numpy as np

from estimation.convert import ImuBias, Y, kinematic_force, measurement
from estimation.kalman import FixedGainFilter, KalmanFilter, KalmanModel
from hw.params import RigParams
from hw.sim import PLANT_DT

#: Prior of the filter at start: hover, with the angles uncertain by a rest
#: pose (0.6 rad of elevation, the largest table-to-hover offset of the rigs)
#: and lambda known (the encoder is zeroed at start).
P0_DEFAULT = np.diag([0.3**2, 0.2**2, 0.6**2, 0.2**2, 1e-6, 0.2**2])


def model_input(u_cmd: np.ndarray, design: RigParams) -> np.ndarray:
    """[Vs_tilde, Vd] (2,) V of the linear model from the commanded [Vf, Vb] (2,) V.

    Each motor voltage is clamped to [v_min, v_max] first, as the rig's
    amplifier does before the motors see it. A command with a non-finite
    entry gives [0, 0], the hover voltages the loop runner sends instead
    (:func:`hw.sim.run_loop`).
    """
    lo, hi = design.v_min, design.v_max
    vf, vb = float(u_cmd[0]), float(u_cmd[1])
    if not math.isfinite(vf + vb):
        return np.zeros(2)
    vf = min(max(vf, lo), hi)
    vb = min(max(vb, lo), hi)
    return np.array([vf + vb - design.Vs0, vb - vf])


def clean_imu(raw):
    """The raw IMU reading (6,) with each non-finite entry replaced by NaN (missing).

    An infinite accelerometer reading would otherwise pass the conversion as
    a finite but wrong angle (atan2 of an infinity); None stays None.
    """
    if raw is None:
        return None
    raw = np.asarray(raw, dtype=float)
    if math.isfinite(float(np.sum(raw))):
        return raw
    return np.where(np.isfinite(raw), raw, np.nan)


class KalmanEstimator:
    """The Kalman filter in the loop (report section 5.8).

    Each step: prediction from the clamped command, then, when an IMU
    sample arrived, its conversion (bias removed; gyro through eq. 22 at
    the filter's own angles) and the correction. ``fast=True`` runs the
    fixed gains ``gains`` (:func:`estimation.kalman.gap_gains`) instead of
    the time-varying filter.
    """

    dt = PLANT_DT

    def __init__(self, model: KalmanModel, design: RigParams, bias: ImuBias, *,
                 P0: np.ndarray | None = None, gains: np.ndarray | None = None):
        self.model, self.design, self.bias = model, design, bias
        self.fast = gains is not None
        if self.fast:
            self.filter = FixedGainFilter(model, gains)
        else:
            self.filter = KalmanFilter(model, P0=P0_DEFAULT if P0 is None else P0)
        self._out = np.empty(6)
        self._prev = np.empty(6)
        self._xdot = np.zeros(6)

    def reset(self) -> None:
        self.filter.reset()
        self._xdot[:] = 0.0

    def step(self, t: float, u: np.ndarray, meas: np.ndarray, imu) -> np.ndarray:
        w = model_input(u, self.design)
        imu = clean_imu(imu)
        f = self.filter
        if self.fast:
            # the fused step needs y before it runs: convert at the prediction, with the
            # model's accelerations over the step (not the corrections, which are noise)
            y = None
            if imu is not None:
                xp = self.model.A @ f.x + self.model.B @ w
                self._xdot[3] = (xp[3] - f.x[3]) / self.dt
                self._xdot[5] = (xp[5] - f.x[5]) / self.dt
                kin = kinematic_force(xp, self._xdot, self.design.l_h, self.design.g)
                y = measurement(imu, self.bias, xp[0], xp[2], kin)
            f.step(w, y)
        else:
            self._prev[:] = f.x
            f.predict(w)
            if imu is not None:
                # accelerations of the predicted motion: the rate change over the step
                self._xdot[3] = (f.x[3] - self._prev[3]) / self.dt
                self._xdot[5] = (f.x[5] - self._prev[5]) / self.dt
                kin = kinematic_force(f.x, self._xdot, self.design.l_h, self.design.g)
                # eq. (22) needs p and e: the prediction's are far less noisy than the
                # accelerometer's (the report used the encoders, which a flying craft lacks)
                f.correct(measurement(imu, self.bias, f.x[0], f.x[2], kin))
        self._out[:] = f.x
        self._out[2] -= self.design.e_offset
        return self._out.copy()


class ImuRaw:
    """Raw IMU feedback: the newest converted sample, held; lambda integrated from its rate."""

    dt = PLANT_DT

    def __init__(self, design: RigParams, bias: ImuBias):
        self.design, self.bias = design, bias
        self.reset()

    def reset(self) -> None:
        self._x = np.zeros(6)

    def step(self, t: float, u: np.ndarray, meas: np.ndarray, imu) -> np.ndarray:
        x = self._x
        x[4] += x[5] * self.dt
        imu = clean_imu(imu)
        if imu is not None:
            y = measurement(imu, self.bias)
            for col, state in ((Y.P, 0), (Y.P_DOT, 1), (Y.E, 2), (Y.E_DOT, 3),
                               (Y.LAMBDA_DOT, 5)):
                if np.isfinite(y[col]):
                    x[state] = y[col]
        out = x.copy()
        out[2] -= self.design.e_offset
        return out


class PredictOnly:
    """Open-loop prediction (eq. 29) from hover, the report's model-only observer."""

    dt = PLANT_DT

    def __init__(self, model: KalmanModel, design: RigParams):
        self.model, self.design = model, design
        self.reset()

    def reset(self) -> None:
        self._x = np.zeros(6)

    def step(self, t: float, u: np.ndarray, meas: np.ndarray, imu) -> np.ndarray:
        self._x = self.model.A @ self._x + self.model.B @ model_input(u, self.design)
        out = self._x.copy()
        out[2] -= self.design.e_offset
        return out
