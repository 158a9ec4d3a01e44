"""Discrete Kalman filter on the 6-state model (report section 5).

Model: eq. (23a) linearized at hover by :func:`hw.linear.linearize`
(``"report6"``), ZOH-discretized at T = 0.002 s (section 5.1), with the
5-signal IMU measurement y = [p_dot, e_dot, lambda_dot, p, e] (section 4.5)::

    x_{k+1} = A x_k + B u_k + w_k,   w ~ N(0, Q)          (28a, 28c)
    y_k     = C x_k + v_k,           v ~ N(0, R)          (28b, 28c)

State x = [p, p_dot, e, e_dot, lambda, lambda_dot] in true angles
(deviation from hover), inputs u = [Vs_tilde, Vd] V.

Three implementations that must agree:

* :class:`KalmanFilter`, time-varying: prediction (eq. 29, 30), and when a
  measurement arrived, correction (eq. 31) with the gain (eq. 36) and the
  Joseph-form covariance (eq. 33); prediction only otherwise (eq. 32, 34).
  Entries of y that are NaN did not arrive: the correction uses the rows
  that did, with their own block of R (sensors at different rates).
* :func:`steady_state_gain` / :func:`periodic_gains`: the gains the
  recursion converges to for a measurement every step, or for a repeating
  arrival pattern; :func:`gap_gains` turns them into gains indexed by the
  number of steps since the last measurement, for the rig's irregular IMU.
* :class:`FixedGainFilter`: the fast path that runs those gains.

lambda is not observable from the IMU (section 4.5): its variance grows
without bound while the gains still converge (they depend on lambda only
through its covariance with the observed states), so the fixed gains are
found by iterating the recursion, not by a Riccati solver that would need
detectability.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from hw import linear
from hw.errors import ConfigError
from hw.params import RigParams
from hw.sim import PLANT_DT

NX = 6
NY = 5
NU = 2


@dataclass(frozen=True)
class KalmanModel:
    """Discrete model of the filter: A (6, 6), B (6, 2), C (5, 6), Q (6, 6), R (5, 5), dt s."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    dt: float = PLANT_DT

    def __post_init__(self) -> None:
        shapes = {"A": (NX, NX), "B": (NX, NU), "C": (NY, NX), "Q": (NX, NX), "R": (NY, NY)}
        for name, shape in shapes.items():
            m = np.asarray(getattr(self, name), dtype=float)
            if m.shape != shape:
                raise ConfigError(f"KalmanModel.{name} must have shape {shape}, got {m.shape}")
            if not np.all(np.isfinite(m)):
                raise ConfigError(f"KalmanModel.{name} must be finite")
            object.__setattr__(self, name, m)
        for name in ("Q", "R"):
            m = getattr(self, name)
            if not np.allclose(m, m.T, atol=1e-12 * max(1.0, np.abs(m).max())):
                raise ConfigError(f"KalmanModel.{name} must be symmetric")
        if np.linalg.eigvalsh(self.Q).min() < -1e-15:
            raise ConfigError("KalmanModel.Q must be positive semidefinite")
        if np.linalg.eigvalsh(self.R).min() <= 0:
            raise ConfigError("KalmanModel.R must be positive definite")

    def with_noise(self, Q: np.ndarray | None = None, R: np.ndarray | None = None) -> KalmanModel:
        return KalmanModel(self.A, self.B, self.C, self.Q if Q is None else Q,
                           self.R if R is None else R, self.dt)


def model_for(design: RigParams, Q: np.ndarray, R: np.ndarray,
              dt: float = PLANT_DT) -> KalmanModel:
    """The filter's model for a rig design: eq. (23a) from :mod:`hw.linear`, ZOH at dt."""
    sys = linear.linearize(design, "report6")
    a, b = linear.c2d_zoh(np.asarray(sys.A), np.asarray(sys.B), dt)
    return KalmanModel(a, b, linear.imu_output_matrix(), np.asarray(Q, float),
                       np.asarray(R, float), dt)


# --- the recursion as pure functions -----------------------------------------------

def predict(x: np.ndarray, P: np.ndarray, A: np.ndarray, B: np.ndarray, u: np.ndarray,
            Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Prediction: x = A x + B u (eq. 29), P = A P A^T + Q (eq. 30)."""
    return A @ x + B @ u, A @ P @ A.T + Q


def correct(x: np.ndarray, P: np.ndarray, y: np.ndarray, C: np.ndarray,
            R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Correction with all of y: returns (x_hat, P_hat, innovation, S).

    K = P C^T (C P C^T + R)^-1 (eq. 36), x_hat = x + K (y - C x) (eq. 31),
    P_hat = (I - K C) P (I - K C)^T + K R K^T (eq. 33, Joseph form).
    """
    S = C @ P @ C.T + R
    K = np.linalg.solve(S, C @ P).T  # S and P symmetric: (S^-1 C P)^T = P C^T S^-1
    nu = y - C @ x
    ikc = np.eye(P.shape[0]) - K @ C
    return x + K @ nu, ikc @ P @ ikc.T + K @ R @ K.T, nu, S


def safe_input(u: np.ndarray) -> np.ndarray:
    """u (2,) [Vs_tilde, Vd] itself when both entries are finite, else zeros (hover).

    What the filters predict with through a bad input sample: the model's
    input at the operating point, the same rule as the hover voltages the
    loop runner sends to the motors when a controller returns garbage.
    """
    if math.isfinite(float(u[0]) + float(u[1])):
        return u
    return np.zeros(NU)


# --- time-varying filter -----------------------------------------------------------

class KalmanFilter:
    """Time-varying multirate Kalman filter with preallocated work arrays.

    ``step(u, y)``: u (2,) [Vs_tilde, Vd] held over the last period, y (5,)
    the new measurement (NaN entries missing) or None. Returns the state
    estimate (6,) (a view: copy it to keep it). After a correction,
    ``nu``/``S`` hold the innovation and its covariance over the rows that
    arrived (``rows``), for NIS tests.
    """

    def __init__(self, model: KalmanModel, x0: np.ndarray | None = None,
                 P0: np.ndarray | None = None):
        self.model = model
        self._A, self._At, self._B, self._Q = model.A, model.A.T.copy(), model.B, model.Q
        self._x0 = np.zeros(NX) if x0 is None else np.asarray(x0, float).copy()
        self._P0 = np.eye(NX) if P0 is None else np.asarray(P0, float).copy()
        if self._x0.shape != (NX,) or self._P0.shape != (NX, NX):
            raise ConfigError(f"x0 must be ({NX},) and P0 ({NX}, {NX}), "
                              f"got {self._x0.shape}, {self._P0.shape}")
        self.x = np.empty(NX)
        self.P = np.empty((NX, NX))
        self._tmp = np.empty((NX, NX))
        self._xt = np.empty(NX)
        self._eye = np.eye(NX)
        self._blocks: dict[bytes, tuple] = {}
        self._C, self._Ct, self._R = model.C, model.C.T.copy(), model.R
        self._ones = np.ones(NY)
        self._all_rows = np.arange(NY)
        self._dx = np.empty(NX)
        self._CP = np.empty((NY, NX))
        self._S = np.empty((NY, NY))
        self._cx = np.empty(NY)
        self._nu = np.empty(NY)
        self._ikc = np.empty((NX, NX))
        self._KR = np.empty((NX, NY))
        self.reset()

    def reset(self, x0: np.ndarray | None = None, P0: np.ndarray | None = None) -> None:
        self.x[:] = self._x0 if x0 is None else x0
        self.P[:] = self._P0 if P0 is None else P0
        self.nu = np.zeros(0)
        self.S = np.zeros((0, 0))
        self.rows = np.zeros(0, int)
        self.corrected = False

    def _block(self, present: np.ndarray) -> tuple:
        key = present.tobytes()
        blk = self._blocks.get(key)
        if blk is None:
            rows = np.flatnonzero(present)
            c = self.model.C[rows]
            blk = (rows, c, c.T.copy(), self.model.R[np.ix_(rows, rows)].copy())
            self._blocks[key] = blk
        return blk

    def predict(self, u: np.ndarray) -> None:
        """eq. (29), (30); without a correction after it, eq. (32), (34) hold.

        A non-finite input (a bad sample) predicts with u = 0, the hover input
        of the model (:func:`safe_input`), so that it cannot poison x.
        """
        u = safe_input(u)
        np.dot(self._A, self.x, out=self._xt)
        np.dot(self._B, u, out=self._dx)
        np.add(self._xt, self._dx, out=self.x)
        np.dot(self._A, self.P, out=self._tmp)
        np.dot(self._tmp, self._At, out=self.P)
        self.P += self._Q

    def correct(self, y: np.ndarray) -> None:
        """eq. (31), (33), (36) on the entries of y that are finite.

        NaN marks a row that did not arrive; an infinite entry is a bad sample
        and is skipped the same way. ``nu`` and ``S`` are work buffers: read
        them before the next step.
        """
        total = np.dot(self._ones, y)
        if not math.isfinite(total):  # some entry missing or bad
            present = np.isfinite(y)
            if not present.any():
                self.corrected = False
                return
            self._correct_rows(y, *self._block(present))
            return
        # all rows arrived: preallocated buffers, no allocation but LAPACK's result
        P, c = self.P, self._C
        np.dot(c, P, out=self._CP)
        np.dot(self._CP, self._Ct, out=self._S)
        self._S += self._R
        # eq. (36) through one Cholesky solve (LAPACK dposv): K^T = S^-1 C P
        _, kt, info = _dposv(self._S, self._CP)
        if info != 0:  # S not positive definite: skip the correction, never raise
            self.corrected = False
            return
        K = kt.T
        np.dot(c, self.x, out=self._cx)
        np.subtract(y, self._cx, out=self._nu)
        np.dot(K, self._nu, out=self._dx)
        self.x += self._dx  # eq. (31)
        # eq. (33), Joseph form: (I - K C) P (I - K C)^T + K R K^T
        np.dot(K, c, out=self._tmp)
        np.subtract(self._eye, self._tmp, out=self._ikc)
        np.dot(self._ikc, P, out=self._tmp)
        np.dot(self._tmp, self._ikc.T, out=P)
        np.dot(K, self._R, out=self._KR)
        np.dot(self._KR, kt, out=self._tmp)
        P += self._tmp
        self.nu, self.S, self.rows, self.corrected = self._nu, self._S, self._all_rows, True

    def _correct_rows(self, y, rows, c, ct, r) -> None:
        cp = c @ self.P
        S = cp @ ct
        S += r
        _, kt, info = _dposv(S, cp)
        if info != 0:
            self.corrected = False
            return
        K = kt.T
        nu = y[rows] - c @ self.x
        self.x += K @ nu
        ikc = self._eye - K @ c
        self.P[:] = ikc @ self.P @ ikc.T + K @ r @ K.T
        self.nu, self.S, self.rows, self.corrected = nu, S, rows, True

    def step(self, u: np.ndarray, y: np.ndarray | None) -> np.ndarray:
        self.predict(u)
        if y is not None:
            self.correct(y)
        else:
            self.corrected = False
        return self.x


# --- fixed gains -------------------------------------------------------------------

def riccati_gains(model: KalmanModel, pattern: np.ndarray, *, tol: float = 1e-10,
                  max_steps: int = 2_000_000) -> tuple[np.ndarray, np.ndarray]:
    """Gains the recursion converges to under a repeating arrival pattern.

    pattern: (T,) bool, whether a full measurement arrives at each step of
    the period (at least one True). Iterates eq. (30), (33), (36) period by
    period until the gains change by less than ``tol`` (relative).
    Returns (gains (T, 6, 5), zero where no measurement; prior covariances
    (T, 6, 6) of the last period; lambda's entry keeps growing).
    """
    pattern = np.asarray(pattern, bool).reshape(-1)
    if pattern.size == 0 or not pattern.any():
        raise ConfigError("arrival pattern needs at least one step with a measurement")
    A, C, Q, R = model.A, model.C, model.Q, model.R
    T = pattern.size
    P = np.eye(NX)
    gains = np.zeros((T, NX, NY))
    priors = np.zeros((T, NX, NX))
    last = None
    for _ in range(max(1, max_steps // T)):
        for j in range(T):
            P = A @ P @ A.T + Q
            priors[j] = P
            if pattern[j]:
                S = C @ P @ C.T + R
                K = np.linalg.solve(S, C @ P).T
                ikc = np.eye(NX) - K @ C
                P = ikc @ P @ ikc.T + K @ R @ K.T
                gains[j] = K
        if last is not None and np.max(np.abs(gains - last)) <= tol * max(1.0, np.abs(gains).max()):
            return gains, priors
        last = gains.copy()
    raise ConfigError(f"filter gains did not converge within {max_steps} steps")


def steady_state_gain(model: KalmanModel) -> np.ndarray:
    """Steady-state gain (6, 5) for a measurement every step."""
    return riccati_gains(model, np.ones(1, bool))[0][0]


def periodic_gains(model: KalmanModel, pattern: np.ndarray) -> np.ndarray:
    """Periodic gains (T, 6, 5) for a repeating arrival pattern (T,) bool."""
    return riccati_gains(model, pattern)[0]


def nominal_pattern(rate_hz: float, dt: float = PLANT_DT, ticks: int = 500) -> np.ndarray:
    """Arrival pattern (ticks,) of a sensor with an exact clock at rate_hz, polled every dt."""
    t = np.arange(ticks) * dt
    n = np.floor(t * rate_hz + 1e-9)
    return np.r_[True, np.diff(n) > 0]


def gap_gains(model: KalmanModel, pattern: np.ndarray, max_gap: int = 4) -> np.ndarray:
    """Gains indexed by the steps since the last measurement, (max_gap + 1, 6, 5).

    From the periodic gains of ``pattern`` (the sensor's nominal arrivals):
    entry g is the mean gain over the phases reached after a gap of g steps.
    Gaps the pattern lacks get the gain of a pattern with that gap alone
    (one measurement every g steps). Entry 0 is unused.
    """
    pattern = np.asarray(pattern, bool)
    gains = periodic_gains(model, pattern)
    idx = np.flatnonzero(pattern)
    gaps = np.diff(np.r_[idx, idx[0] + pattern.size])  # gap *before* each arrival, cyclic
    gaps = np.roll(gaps, 1)
    out = np.zeros((max_gap + 1, NX, NY))
    for g in range(1, max_gap + 1):
        sel = idx[np.minimum(gaps, max_gap) == g]
        if sel.size:
            out[g] = gains[sel].mean(axis=0)
        else:
            pat = np.zeros(g, bool)
            pat[-1] = True
            out[g] = periodic_gains(model, pat)[-1]
    return out


class FixedGainFilter:
    """The fast path: eq. (29) and (31) with precomputed gains, no covariance.

    ``gains``: (G + 1, 6, 5) indexed by the number of steps since the last
    measurement (:func:`gap_gains`; for a measurement every step use
    ``np.stack([0, K_ss])``), or with ``phase=True`` (T, 6, 5) indexed by the
    step within a repeating pattern (:func:`periodic_gains`), phase 0 being
    the first step after :meth:`reset`.

    Prediction and correction are fused into one product: with
    M = I - K C, x_hat = M A x + M B u + K y, so each step is one
    (6, 13) matrix times [x; u; y]. A measurement with NaN entries uses the
    gain columns of the rows present (no longer optimal; the time-varying
    filter handles that case exactly).
    """

    def __init__(self, model: KalmanModel, gains: np.ndarray, *, phase: bool = False,
                 x0: np.ndarray | None = None):
        gains = np.asarray(gains, float)
        if gains.ndim != 3 or gains.shape[1:] != (NX, NY):
            raise ConfigError(f"gains must have shape (G, {NX}, {NY}), got {gains.shape}")
        self.model = model
        A, B, C = model.A, model.B, model.C
        self._gains = gains
        self._phase_mode = phase
        self._gmax = gains.shape[0] - 1
        # fused step matrices: H[j] = [M A, M B, K] with M = I - K_j C; H_pred = [A, B, 0]
        self._H = np.empty((gains.shape[0], NX, NX + NU + NY))
        for j, K in enumerate(gains):
            M = np.eye(NX) - K @ C
            self._H[j] = np.hstack([M @ A, M @ B, K])
        self._Hp = np.hstack([A, B, np.zeros((NX, NY))])
        self._x0 = np.zeros(NX) if x0 is None else np.asarray(x0, float).copy()
        self._z = np.zeros(NX + NU + NY)
        self._out = np.empty(NX)
        self.x = self._z[:NX]
        self.reset()

    def reset(self, x0: np.ndarray | None = None) -> None:
        self._z[:] = 0.0
        self._z[:NX] = self._x0 if x0 is None else x0
        self._count = 0  # steps since the last measurement (gap mode) or since reset (phase)

    def _partial(self, j: int, u: np.ndarray, y: np.ndarray) -> None:
        A, B, C = self.model.A, self.model.B, self.model.C
        xp = A @ self._z[:NX] + B @ u
        ok = np.isfinite(y)
        K = self._gains[j][:, ok]
        self._z[:NX] = xp + K @ (y[ok] - C[ok] @ xp)

    def step(self, u: np.ndarray, y: np.ndarray | None) -> np.ndarray:
        """One fused step; a non-finite u predicts with u = 0 (:func:`safe_input`)
        and a non-finite entry of y is left out like a missing one."""
        z = self._z
        z[NX:NX + NU] = safe_input(u)
        if self._phase_mode:
            j = self._count % self._gains.shape[0]
            self._count += 1
        else:
            self._count += 1
            j = self._count if self._count < self._gmax else self._gmax
        if y is None:
            np.dot(self._Hp, z, out=self._out)
            z[:NX] = self._out
            return self.x
        z[NX + NU:] = y
        np.dot(self._H[j], z, out=self._out)
        if not math.isfinite(self._out[0]):  # NaN or inf in y reaches every output entry
            self._partial(j, z[NX:NX + NU].copy(), np.asarray(y, float))
            z[NX + NU:] = 0.0  # the prediction-only product must not see it (0 * inf)
        else:
            z[:NX] = self._out
        if not self._phase_mode:
            self._count = 0
        return self.x
