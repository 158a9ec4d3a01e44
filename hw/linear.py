"""Linear models derived from the one nonlinear model of :mod:`hw.model`.

Jacobians come from CasADi at the hover equilibrium (p = e = 0 true,
Vs = Vs0), in the report's input coordinates ``u = [Vs_tilde, Vd]``
(Vs_tilde = Vs - Vs0). Nothing here re-types the equations.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import control
import numpy as np
import scipy.linalg

from hw import model
from hw.errors import ConfigError
from hw.params import RigParams

#: State selections of the report's models (indices into the 6-state x).
REPORT3_STATES = (model.State.P, model.State.P_DOT, model.State.E_DOT)  # eq. (14)
REPORT6_STATES = tuple(range(6))  # eq. (23a)


@cache
def _jacobians(motor_lag: bool) -> ca.Function:
    f = model.dynamics(motor_lag)
    nx = model.nx_of(motor_lag)
    x = ca.SX.sym("x", nx)
    w = ca.SX.sym("w", 2)  # [Vs_tilde, Vd]
    th = ca.SX.sym("theta", model.N_THETA)
    vs0 = ca.SX.sym("vs0")
    vf, vb = model.vs_vd_to_vf_vb(vs0 + w[0], w[1])
    xdot = f(x, ca.vertcat(vf, vb), th, ca.DM.zeros(model.ND))
    return ca.Function("heli_jac", [x, w, th, vs0],
                       [ca.jacobian(xdot, x), ca.jacobian(xdot, w)])


def linearize(params: RigParams, states: str = "report6", *,
              x_op: np.ndarray | None = None) -> control.StateSpace:
    """Continuous linear model at hover, inputs [Vs_tilde, Vd] (V).

    states
        ``"report3"``: x = [p, p_dot, e_dot] (eq. 14), output [p, e_dot];
        ``"report6"``: x = [p, p_dot, e, e_dot, lambda, lambda_dot] (eq. 23a),
        output the full state;
        ``"full"``: every state of the model, motor-lag states included.
    x_op
        Operating state (default: hover). Coulomb friction is left out of the
        Jacobian: its smoothed slope at zero speed is an artefact of the
        smoothing, not a damping the rig has.
    """
    lag = model.has_lag(params) and states == "full"
    p_lin = params.with_(c_p=0.0, c_e=0.0, c_lambda=0.0)
    if not lag and params.tau_m > 0:
        p_lin = p_lin.with_(tau_m=0.0)
    nx = model.nx_of(lag)
    x0 = model.hover_state(p_lin) if x_op is None else np.asarray(x_op, float)
    if x0.shape != (nx,):
        raise ConfigError(f"x_op must have shape ({nx},), got {x0.shape}")
    a, b = _jacobians(lag)(x0, np.zeros(2), model.theta_of(p_lin), p_lin.Vs0)
    a, b = np.array(a), np.array(b)
    names = list(model.STATE_NAMES[:nx])
    if states == "report3":
        idx = list(REPORT3_STATES)
        a, b = a[np.ix_(idx, idx)], b[idx, :]
        c = np.array([[1.0, 0, 0], [0, 0, 1.0]])
        names = [model.STATE_NAMES[i] for i in idx]
        outs = ["p", "e_dot"]
    elif states in ("report6", "full"):
        c = np.eye(nx)
        outs = names
    else:
        raise ConfigError(f"states must be 'report3', 'report6' or 'full', got {states!r}")
    return control.ss(a, b, c, np.zeros((c.shape[0], 2)), states=names,
                      inputs=["Vs_tilde", "Vd"], outputs=outs)


def c2d_zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization (section 5.1): A_d = e^{AT}, B_d = int_0^T e^{As} ds B.

    Computed as one matrix exponential of [[A, B], [0, 0]] T (Van Loan).
    """
    if not dt > 0:
        raise ConfigError(f"sample time must be > 0 s, got {dt}")
    n, m = b.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n], blk[:n, n:] = a, b
    e = scipy.linalg.expm(blk * dt)
    return e[:n, :n], e[:n, n:]


def discretize(sys: control.StateSpace, dt: float = 0.002) -> control.StateSpace:
    """ZOH discretization of ``sys`` at sample time dt (s); C, D unchanged (C_d = C)."""
    ad, bd = c2d_zoh(np.asarray(sys.A), np.asarray(sys.B), dt)
    return control.ss(ad, bd, sys.C, sys.D, dt, states=sys.state_labels,
                      inputs=sys.input_labels, outputs=sys.output_labels)


@dataclass(frozen=True)
class RankResult:
    """Rank of a controllability or observability matrix, with what is missing."""

    rank: int
    n: int
    weak_states: tuple[str, ...]  # states with no component in the reachable/observable space

    @property
    def full(self) -> bool:
        return self.rank == self.n


def _rank_result(mat: np.ndarray, names: list[str], tol: float = 1e-9) -> RankResult:
    n = len(names)
    u, s, vh = np.linalg.svd(mat)
    rank = int(np.sum(s > tol * max(1.0, s[0])))
    if mat.shape[0] == n:  # controllability: column space in state space
        basis = u[:, :rank]
    else:  # observability: row space
        basis = vh[:rank, :].T
    weak = tuple(nm for i, nm in enumerate(names) if np.linalg.norm(basis[i, :]) < 1e-9)
    return RankResult(rank, n, weak)


def controllability(sys: control.StateSpace) -> RankResult:
    """Rank of [B AB ... A^{n-1}B] (section 3.1, eq. 15)."""
    return _rank_result(control.ctrb(sys.A, sys.B), list(sys.state_labels))


def observability(a: np.ndarray, c: np.ndarray, names: list[str]) -> RankResult:
    """Rank of [C; CA; ...; CA^{n-1}] and the unobservable states (sections 4.3, 4.5)."""
    return _rank_result(control.obsv(a, c), list(names))


def imu_output_matrix(gyro_only: bool = False) -> np.ndarray:
    """C of the IMU measurement on the 6-state model (eq. 23b; section 4.5, 5.1).

    gyro_only: y = [p_dot, e_dot, lambda_dot]; else y = [p_dot, e_dot, lambda_dot, p, e].
    """
    rows = [model.State.P_DOT, model.State.E_DOT, model.State.LAMBDA_DOT]
    if not gyro_only:
        rows += [model.State.P, model.State.E]
    c = np.zeros((len(rows), 6))
    for i, r in enumerate(rows):
        c[i, r] = 1.0
    return c
