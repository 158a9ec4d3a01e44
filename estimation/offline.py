"""The filter run offline over a log: rig logs (task_3) and simulated runs alike.

A rig log carries the commanded voltages, the IMU measurement already
converted on the rig (``p_acc, e_acc, *_gyro``, held between samples) and
the encoders; :func:`filter_log` runs the filter on inputs and IMU only and
scores it, and the raw IMU, against the encoders (RMSE per state).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimation.convert import (
    Y_LOG_NAMES,
    MeasurementBias,
    Y,
    compensate_angles,
    estimate_measurement_bias,
    kinematic_force,
)
from estimation.estimators import P0_DEFAULT, model_input
from estimation.kalman import KalmanFilter, KalmanModel
from estimation.noise import arrivals
from hw.errors import ConfigError
from hw.log import Log
from hw.params import RigParams

STATE_NAMES = ("p", "p_dot", "e", "e_dot", "lambda", "lambda_dot")
#: state index -> measurement index, for the states the IMU measures
MEASURED = {0: Y.P, 1: Y.P_DOT, 2: Y.E, 3: Y.E_DOT, 5: Y.LAMBDA_DOT}


def log_measurements(log: Log) -> tuple[np.ndarray, np.ndarray]:
    """(y (N, 5) with NaN where no new sample arrived, arrival mask (N,)) from a rig log."""
    missing = [n for n in Y_LOG_NAMES if n not in log.signals]
    if missing:
        raise ConfigError(f"{log.meta.get('source', '<log>')}: IMU signal(s) {missing} missing")
    y = np.column_stack([log.signals[n] for n in Y_LOG_NAMES])
    m = arrivals(y)
    out = np.full_like(y, np.nan)
    out[m] = y[m]
    return out, m


def log_truth(log: Log) -> np.ndarray:
    """Encoder states (N, 6) [p, p_dot, e, e_dot, lambda, lambda_dot] (rates: the rig's filter)."""
    missing = [n for n in STATE_NAMES if n not in log.signals]
    if missing:
        raise ConfigError(f"{log.meta.get('source', '<log>')}: encoder signal(s) {missing} missing")
    return np.column_stack([log.signals[n] for n in STATE_NAMES])


def log_commands(log: Log) -> np.ndarray:
    """Commanded [Vf, Vb] (N, 2) V."""
    for n in ("Vf", "Vb"):
        if n not in log.signals:
            raise ConfigError(f"{log.meta.get('source', '<log>')}: voltage signal {n!r} missing")
    return np.column_stack([log.signals["Vf"], log.signals["Vb"]])


def rest_mask(log: Log, *, tol: float = 1e-6) -> np.ndarray:
    """Rows (N,) at rest at the start of the log: before any encoder angle first moves.

    (The command is no guide: the rig logs the controller's Vs0 while the
    head still sits on the table.)
    """
    tr = log_truth(log)
    moved = np.any(np.abs(tr[:, [0, 2, 4]] - tr[0, [0, 2, 4]]) > tol, axis=1)
    first = int(np.argmax(moved)) if moved.any() else moved.size
    m = np.zeros(moved.size, bool)
    m[:first] = True
    return m


def truth_in_measurement_order(truth: np.ndarray) -> np.ndarray:
    """Encoder states (N, 6) rearranged as the 5-signal measurement (N, 5)."""
    out = np.empty((truth.shape[0], 5))
    for s, yi in MEASURED.items():
        out[:, yi] = truth[:, s]
    return out


def calibrate_log(y: np.ndarray, truth: np.ndarray, mode: str,
                  rest: np.ndarray | None = None) -> MeasurementBias:
    """Offset of the converted IMU against the encoders.

    mode ``"rest"``: over the rows at rest (``rest`` mask, the static
    calibration); ``"flight"``: over the whole log (the encoders as the
    calibration reference in flight); ``"none"``: zero.
    """
    if mode == "none":
        return MeasurementBias(np.zeros(5))
    ref = truth_in_measurement_order(truth)
    if mode == "rest":
        if rest is None or rest.sum() == 0:
            raise ConfigError("calibration 'rest' needs samples at rest at the start of the log")
        return estimate_measurement_bias(y, ref, rest)
    if mode == "flight":
        return estimate_measurement_bias(y, ref)
    raise ConfigError(f"calibration must be 'rest', 'flight' or 'none', got {mode!r}")


@dataclass(frozen=True)
class FilterRun:
    """States (N, 6) in encoder coordinates; innovations for NIS (per arrival)."""

    x: np.ndarray
    P: np.ndarray  # (N, 6, 6)
    nis: np.ndarray  # (n_arrivals,) nu^T S^-1 nu
    nis_dof: np.ndarray  # (n_arrivals,) rows in each correction
    innovations: np.ndarray  # (n_arrivals, 5), NaN for rows absent


def run_filter(model: KalmanModel, design: RigParams, u_cmd: np.ndarray, y: np.ndarray, *,
               x0: np.ndarray | None = None, P0: np.ndarray | None = None,
               compensate: bool = True) -> FilterRun:
    """Time-varying filter over a log: u_cmd (N, 2) commanded [Vf, Vb] V, y (N, 5) NaN-padded.

    Row k: prediction with the command of row k-1, correction with y[k].
    ``compensate`` removes the head's own acceleration from the accelerometer
    angles (:func:`estimation.convert.compensate_angles`). Returns states in
    encoder coordinates (e - design.e_offset).
    """
    n = y.shape[0]
    kf = KalmanFilter(model, x0=x0, P0=P0_DEFAULT if P0 is None else P0)
    xs = np.empty((n, 6))
    Ps = np.empty((n, 6, 6))
    nis, dof, innov = [], [], []
    u_prev = np.zeros(2)
    xdot = np.zeros(6)
    for k in range(n):
        prev3, prev5 = kf.x[3], kf.x[5]
        if k > 0:
            kf.predict(u_prev)
        yk = y[k]
        if not np.isnan(yk[0]) or not np.isnan(yk[3]):
            if compensate and np.isfinite(yk[Y.P]) and np.isfinite(yk[Y.E]):
                xdot[3] = (kf.x[3] - prev3) / model.dt
                xdot[5] = (kf.x[5] - prev5) / model.dt
                kin = kinematic_force(kf.x, xdot, design.l_h, design.g)
                yk = yk.copy()
                yk[Y.P], yk[Y.E] = compensate_angles(yk[Y.P], yk[Y.E], kin, design.g)
            kf.correct(yk)
            if kf.corrected:
                nis.append(float(kf.nu @ np.linalg.solve(kf.S, kf.nu)))
                dof.append(kf.rows.size)
                row = np.full(5, np.nan)
                row[kf.rows] = kf.nu
                innov.append(row)
        xs[k] = kf.x
        Ps[k] = kf.P
        u_prev = model_input(u_cmd[k], design)
    xs[:, 2] -= design.e_offset
    return FilterRun(xs, Ps, np.array(nis), np.array(dof, int),
                     np.array(innov).reshape(-1, 5))


def raw_imu_states(y: np.ndarray, dt: float, design: RigParams) -> np.ndarray:
    """The raw-IMU observer over a log: the newest sample held, lambda integrated (N, 6)."""
    n = y.shape[0]
    out = np.zeros((n, 6))
    x = np.zeros(6)
    for k in range(n):
        x[4] += x[5] * dt
        for s, yi in MEASURED.items():
            if np.isfinite(y[k, yi]):
                x[s] = y[k, yi]
        out[k] = x
    out[:, 2] -= design.e_offset
    return out


def rmse(est: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Root-mean-square error per column (k,) over the rows ``mask`` selects."""
    d = np.asarray(est, float) - np.asarray(truth, float)
    if mask is not None:
        d = d[mask]
    return np.sqrt(np.mean(d**2, axis=0))


@dataclass(frozen=True)
class LogScore:
    """RMSE per state (6,) of the filter and of the raw IMU against the encoders."""

    rmse_kalman: np.ndarray
    rmse_raw: np.ndarray
    bias: np.ndarray  # (5,) measurement offset removed
    n: int
    run: FilterRun
    raw: np.ndarray
    truth: np.ndarray


def filter_log(log: Log, model: KalmanModel, design: RigParams, *, calibration: str = "rest",
               skip_s: float = 1.0, compensate: bool = True) -> LogScore:
    """Run filter and raw-IMU observer over a rig log and score both against the encoders.

    The first ``skip_s`` seconds (the filter's start from its prior, while
    the rig lifts off the table) are left out of the RMSE.
    """
    y, _ = log_measurements(log)
    truth = log_truth(log)
    u = log_commands(log)
    # the filter's elevation is gravity's; put it in the design's encoder frame
    truth_f = truth.copy()
    truth_f[:, 2] += design.e_offset
    bias = calibrate_log(y, truth_f, calibration, rest_mask(log))
    yc = bias.apply(y)
    run = run_filter(model, design, u, yc, compensate=compensate)
    raw = raw_imu_states(yc, model.dt, design)
    sel = log.t >= log.t[0] + skip_s
    if sel.sum() < 10:
        src = log.meta.get('source', '<log>')
        raise ConfigError(f"{src}: shorter than {skip_s} s + 10 samples")
    return LogScore(rmse(run.x, truth, sel), rmse(raw, truth, sel), bias.offset,
                    int(sel.sum()), run, raw, truth)


def replay(estimator, log: Log, imu_names: tuple[str, ...], u0: np.ndarray) -> np.ndarray:
    """Feed a simulated log (hw.sim.run with an IMU attached) through an in-loop estimator.

    Row k gives the estimator the command of row k-1 (u0 at k = 0), the
    encoder measurement and the IMU sample of row k (None where it is NaN),
    as the loop runner does. Returns its estimates (N, 6).
    """
    missing = [n for n in imu_names if n not in log.signals]
    if missing:
        raise ConfigError(f"{log.meta.get('source', '<log>')}: IMU column(s) {missing} missing")
    imu = np.column_stack([log.signals[n] for n in imu_names])
    meas = log_truth(log)
    u = log_commands(log)
    out = np.empty((log.t.size, 6))
    estimator.reset()
    prev = np.asarray(u0, float)
    for k in range(log.t.size):
        row = imu[k]
        sample = None if np.all(np.isnan(row)) else row
        out[k] = estimator.step(float(log.t[k]), prev, meas[k], sample)
        prev = u[k]
    return out
