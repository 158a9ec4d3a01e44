"""The lab report's controllers, the baseline every MPC run is compared with.

All act in the report's input coordinates [Vs_tilde, Vd] on encoder
feedback (or an estimate in the same coordinates) and add the design's
Vs0 back before converting to motor voltages, as on the rig:

* :class:`PDPitch`: PD pitch control by pole placement (eq. 8-11), with a
  PID elevation loop standing in for the one the lab's Simulink file supplies;
* :class:`LQR`: state feedback with reference feed-forward (eq. 17-19);
* :class:`LQRI`: LQR with integral action (eq. 20, 40).

Each exposes :meth:`linear_law` so the simulator can run it compiled, and
:meth:`step` (same matrices) for any other loop. Both shape the reference to
the design's envelope first (:mod:`mpc.envelope`) and clamp each motor
command to the design's voltage limits; :meth:`step` also holds a safe
output through bad samples (:mod:`mpc.guard`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import control
import numpy as np
import scipy.linalg

from hw import linear
from hw.errors import ConfigError
from hw.model import vs_vd_to_vf_vb
from hw.params import RigParams
from hw.references import Ref
from hw.sim import PLANT_DT, LinearLaw, Meas
from mpc.envelope import envelope_of, shape_floats, shape_reference
from mpc.guard import OutputHold, sample_lists

#: Weights of the report, section 3.2 and 3.3.
Q_REPORT = np.diag([100.0, 1.0, 40.0])
R_REPORT = np.eye(2)
Q_REPORT_I = np.diag([100.0, 1.0, 40.0, 1.0, 100.0])


def pd_gains_for_poles(k1: float, poles: tuple[complex, complex]) -> tuple[float, float]:
    """(K_pp, K_pd) placing the closed-loop poles of eq. (9).

    s^2 + K1 K_pd s + K1 K_pp = (s - l1)(s - l2), so K_pd = -(l1 + l2) / K1,
    K_pp = l1 l2 / K1 (eq. 10-11). Poles must be a real pair or a conjugate pair.
    """
    l1, l2 = complex(poles[0]), complex(poles[1])
    if abs((l1 + l2).imag) > 1e-12 or abs((l1 * l2).imag) > 1e-12:
        raise ConfigError(f"poles must be real or a conjugate pair, got {poles}")
    return float((l1 * l2).real / k1), float(-(l1 + l2).real / k1)


def omega_zeta(k1: float, k_pp: float, k_pd: float) -> tuple[float, float]:
    """Undamped frequency and damping ratio of eq. (9): w0 = sqrt(K1 K_pp) (eq. 12),
    zeta = K1 K_pd / (2 sqrt(K1 K_pp)) (eq. 13)."""
    if k1 * k_pp <= 0:
        raise ConfigError(f"K1 K_pp must be > 0 for an oscillator, got {k1 * k_pp}")
    w0 = math.sqrt(k1 * k_pp)
    return w0, k1 * k_pd / (2.0 * w0)


def gains_for_omega_zeta(k1: float, w0: float, zeta: float) -> tuple[float, float]:
    """Inverse of :func:`omega_zeta`: (K_pp, K_pd) = (w0^2 / K1, 2 zeta w0 / K1)."""
    return w0**2 / k1, 2.0 * zeta * w0 / k1


def _nonzeros(m: np.ndarray) -> tuple[tuple[tuple[int, float], ...], ...]:
    """Each row of m as its nonzero (column, value) pairs."""
    return tuple(tuple((j, float(c)) for j, c in enumerate(row) if c != 0.0)
                 for row in np.asarray(m, dtype=float))


def _dot(row: tuple[tuple[int, float], ...], x: list[float]) -> float:
    s = 0.0
    for j, c in row:
        s += c * x[j]
    return s


class _FloatLaw:
    """A :class:`LinearLaw`'s matrices as the nonzero terms of their rows.

    One step of the law on Python floats: on the 2 x 10 matrices of the
    report's controllers numpy's per-call cost outweighs the arithmetic many
    times over (the rig bridge answers at 500 Hz). Same grouping as the
    matrix form, (D w + v0) + C z and A z + B w; the sums differ from BLAS's
    only in rounding order (about 1e-15 V). The envelope vector is read here
    once: a law is replaced, not changed (:func:`mpc.envelope.unshaped`).
    """

    def __init__(self, law: LinearLaw):
        self.law = law
        self.a, self.b = _nonzeros(law.A), _nonzeros(law.B)
        self.c, self.d = _nonzeros(law.C), _nonzeros(law.D)
        self.v0 = [float(v) for v in law.v0]
        self.env = None if law.ref_env is None else np.asarray(law.ref_env, float).tolist()

    def step(self, w: list[float], z: list[float]) -> tuple[float, float, list[float]]:
        """(Vs, Vd, z+) for w = [meas (6); r (4)] and the state z (nz,)."""
        vs = (_dot(self.d[0], w) + self.v0[0]) + _dot(self.c[0], z)
        vd = (_dot(self.d[1], w) + self.v0[1]) + _dot(self.c[1], z)
        return vs, vd, [_dot(ra, z) + _dot(rb, w) for ra, rb in zip(self.a, self.b,
                                                                     strict=True)]


class _LinearController:
    """Runs a :class:`LinearLaw` in Python, identical to the compiled loop."""

    dt: float = PLANT_DT
    law: LinearLaw

    def _guard(self, design: RigParams, law: LinearLaw) -> None:
        """Attach the envelope, the clamp and the bad-sample hold of ``design`` to ``law``."""
        self.envelope = envelope_of(design)
        self.law = replace(law, ref_shape=shape_reference, ref_env=self.envelope.as_vector(),
                           v_limits=(design.v_min, design.v_max))
        self._hold = OutputHold(design.Vs0, design.v_min, design.v_max)
        self._float = _FloatLaw(self.law)
        self.reset()

    def reset(self) -> None:
        self._z = [0.0] * self.law.A.shape[0]
        self._hold.reset()

    def linear_law(self) -> LinearLaw:
        return self.law

    def step(self, t: float, x_hat: np.ndarray, r: np.ndarray) -> np.ndarray:
        good = sample_lists(np.asarray(x_hat, dtype=float), np.asarray(r, dtype=float))
        if good is None:
            return self._hold.bad(t)  # no integrator update on a bad sample
        xs, rs = good
        law = self._float
        if law.law is not self.law:  # replaced since (mpc.envelope.unshaped)
            law = self._float = _FloatLaw(self.law)
        w = xs + shape_floats(rs, xs, law.env)
        vs, vd, self._z = law.step(w, self._z)
        return self._hold.good(t, vs_vd_to_vf_vb(vs, vd))

    def rehearse(self, t: float, x_hat: np.ndarray, r: np.ndarray) -> None:
        """A dry run of :meth:`step`: the same code on the same data, no lasting effect.

        For a real-time loop, just before its next sample (hw.rig.net.PolledReceiver):
        on a shared CPU the step's code and data leave the cache while the loop
        waits, and the dry run brings them back for the real step.
        """
        z, hold = self._z, self._hold.state()  # step replaces them, never mutates
        try:
            self.step(t, x_hat, r)
        finally:
            self._z = z
            self._hold.restore(hold)

    def vs_vd(self, x_hat: np.ndarray, r: np.ndarray, z: np.ndarray | None = None) -> np.ndarray:
        """[Vs, Vd] for a state, reference and controller state (no side effects)."""
        w = np.concatenate([x_hat, r])
        v = self.law.D @ w + self.law.v0
        if self.law.A.shape[0]:
            v = v + self.law.C @ (np.zeros(self.law.A.shape[0]) if z is None else z)
        return v


def _sel(rows: list[tuple[int, int, float]], shape=(2, 10)) -> np.ndarray:
    m = np.zeros(shape)
    for i, j, val in rows:
        m[i, j] += val
    return m


R_OFF = 6  # w = [meas (6); r (4)]


class PDPitch(_LinearController):
    """PD pitch control (eq. 8) with a PID elevation loop.

    Vd = K_pp (p_c - p) - K_pd p_dot; Vs = Vs0 + K_ep (e_c - e) - K_ed e_dot
    + K_ei int(e_c - e). Default gains place the pitch poles at -2, -2 and
    the elevation poles at -1.2 (triple) on the design model.
    """

    def __init__(self, design: RigParams, poles=(-2.0, -2.0), elevation_pole: float = 1.2,
                 dt: float = PLANT_DT):
        self.k_pp, self.k_pd = pd_gains_for_poles(design.K1, poles)
        a, k2 = elevation_pole, design.K2
        self.k_ed, self.k_ep, self.k_ei = 3 * a / k2, 3 * a * a / k2, a**3 / k2
        self.dt = dt
        d = _sel([(1, Meas.P, -self.k_pp), (1, Meas.P_DOT, -self.k_pd),
                  (1, R_OFF + Ref.P, self.k_pp),
                  (0, Meas.E, -self.k_ep), (0, Meas.E_DOT, -self.k_ed),
                  (0, R_OFF + Ref.E, self.k_ep)])
        b = _sel([(0, R_OFF + Ref.E, dt), (0, Meas.E, -dt)], (1, 10))
        self._guard(design, LinearLaw(A=np.eye(1), B=b, C=np.array([[self.k_ei], [0.0]]), D=d,
                                      v0=np.array([design.Vs0, 0.0])))


@dataclass(frozen=True)
class LqrDesign:
    """Gains of an LQR design and the model they were computed on."""

    K: np.ndarray  # (2, n)
    F: np.ndarray  # (2, 2)
    P: np.ndarray  # (n, n) Riccati solution
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray


def lqr_design(design: RigParams, Q=Q_REPORT, R=R_REPORT) -> LqrDesign:
    """Continuous LQR on eq. (14): K = R^-1 B^T P with P from eq. (18); F from eq. (19)."""
    sys = linear.linearize(design, "report3")
    a, b, c = np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C)
    Q, R = _check_weights(Q, R, 3)
    p = scipy.linalg.solve_continuous_are(a, b, Q, R)
    k = np.linalg.solve(R, b.T @ p)
    f = np.linalg.inv(c @ np.linalg.solve(b @ k - a, b))
    return LqrDesign(K=k, F=f, P=p, A=a, B=b, C=c)


def lqri_design(design: RigParams, Q=Q_REPORT_I, R=R_REPORT) -> LqrDesign:
    """LQR on the augmented model of eq. (20); F_bar = (C (B K1 - A)^-1 B)^-1 (eq. 40)."""
    sys = linear.linearize(design, "report3")
    a, b, c = np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C)
    a_bar = np.block([[a, np.zeros((3, 2))], [c, np.zeros((2, 2))]])
    b_bar = np.vstack([b, np.zeros((2, 2))])
    Q, R = _check_weights(Q, R, 5)
    k_bar, p, _ = control.lqr(a_bar, b_bar, Q, R)
    k1 = np.asarray(k_bar)[:, :3]
    f = np.linalg.inv(c @ np.linalg.solve(b @ k1 - a, b))
    return LqrDesign(K=np.asarray(k_bar), F=f, P=np.asarray(p), A=a_bar, B=b_bar, C=c)


def _check_weights(Q, R, n):
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    if Q.shape != (n, n):
        raise ConfigError(f"Q must have shape ({n}, {n}), got {Q.shape}")
    if R.shape != (2, 2):
        raise ConfigError(f"R must have shape (2, 2), got {R.shape}")
    if not (np.all(np.isfinite(Q)) and np.all(np.isfinite(R))):
        raise ConfigError("Q and R must be finite")
    if np.min(np.linalg.eigvalsh((Q + Q.T) / 2)) < -1e-12:
        raise ConfigError("Q must be positive semidefinite")
    if np.min(np.linalg.eigvalsh((R + R.T) / 2)) <= 0:
        raise ConfigError("R must be positive definite")
    return Q, R


_X3 = (Meas.P, Meas.P_DOT, Meas.E_DOT)  # eq. (14) state from the measurement
_R2 = (R_OFF + Ref.P, R_OFF + Ref.E_DOT)  # r_c = [p_c, e_dot_c]


class LQR(_LinearController):
    """u = F r_c - K x (eq. 17), x = [p, p_dot, e_dot], r_c = [p_c, e_dot_c];
    Vs = Vs_tilde + Vs0 of the design."""

    def __init__(self, design: RigParams, Q=Q_REPORT, R=R_REPORT, dt: float = PLANT_DT):
        self.design = lqr_design(design, Q, R)
        self.dt = dt
        d = np.zeros((2, 10))
        d[:, list(_X3)] = -self.design.K
        d[:, list(_R2)] = self.design.F
        self._guard(design, LinearLaw(A=np.zeros((0, 0)), B=np.zeros((0, 10)),
                                      C=np.zeros((2, 0)), D=d, v0=np.array([design.Vs0, 0.0])))


class LQRI(_LinearController):
    """LQR with integral action (eq. 20): u = F_bar r_c - K1 x - K2 x_a,
    x_a' = C x - r_c integrated at the controller rate (forward Euler)."""

    def __init__(self, design: RigParams, Q=Q_REPORT_I, R=R_REPORT, dt: float = PLANT_DT):
        self.design = lqri_design(design, Q, R)
        self.dt = dt
        k1, k2 = self.design.K[:, :3], self.design.K[:, 3:]
        d = np.zeros((2, 10))
        d[:, list(_X3)] = -k1
        d[:, list(_R2)] = self.design.F
        b = np.zeros((2, 10))
        b[0, Meas.P], b[0, _R2[0]] = dt, -dt
        b[1, Meas.E_DOT], b[1, _R2[1]] = dt, -dt
        self._guard(design, LinearLaw(A=np.eye(2), B=b, C=-k2, D=d,
                                      v0=np.array([design.Vs0, 0.0])))
