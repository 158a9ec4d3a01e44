"""The rig's equations of motion, written once, in CasADi.

State (true angles, rad and rad/s)::

    x = [p, p_dot, e, e_dot, lambda, lambda_dot (, vf, vb)]

The last two states exist only with a motor lag (``tau_m > 0``): they are
the effective motor voltages, which follow the clamped commands through a
first-order lag. Inputs are the commanded motor voltages ``u = [Vf, Vb]``;
each is clamped to ``[v_min, v_max]`` as the rig's amplifier does.

Equations (lab report eq. 2a-2c, with the terms the report left out)::

    J_p p''      = l_p (F(Vb) - F(Vf)) - d_p p' - c_p sgn(p') - k_pitch sin p
                   - k_flap (F(Vf) + F(Vb)) l_h cos e lambda'
    J_e e''      = g (m_c l_c - 2 m_p l_h) cos e + (F(Vf) + F(Vb)) l_h cos p
                   - d_e e' - c_e sgn(e') - k_elev sin e
    J_lambda l'' = (F(Vf) + F(Vb)) l_h sin p cos e - d_lambda l' - c_lambda sgn(l')

with the thrust of one motor ``F(V) = Kf V + Kf2 V|V|`` (the report's eq. 1
when Kf2 = 0), and with ``k_cf`` the arm's centrifugal and Coriolis terms::

    e''      += -k_cf sin e cos e lambda'^2
    lambda'' = (torque + 2 k_cf J_e sin e cos e e' lambda') / (J_lambda - k_cf J_e sin^2 e)

and the mechanical stops of pitch (``+-p_stop``) and elevation
(``[e_stop_low, e_stop_high]``, true angles) as a stiff contact acceleration
added to p'' and e'' (:func:`stop_accel`; ``k_stop = 0`` turns them off).

``sgn`` is smoothed as ``tanh(w / COULOMB_EPS)`` so that the equations stay
differentiable for Gauss-Newton and the FMU's directional derivatives.
The encoder reads ``e_enc = e - e_offset``.

Everything else (simulator, linearization, identification, Kalman model,
FMU C code) is derived from :func:`dynamics`.
"""

from __future__ import annotations

from enum import IntEnum
from functools import cache

import casadi as ca
import numpy as np

from hw.params import RigParams

#: Speed at which the smoothed Coulomb friction reaches 76 % of its full
#: torque, rad/s. Small against the rig's typical rates (0.1-2 rad/s) and
#: large enough that RK4 at 2 ms stays stable (slope c / (eps J) << 1/h).
COULOMB_EPS = 0.05


class State(IntEnum):
    """Index of each state in x."""

    P = 0
    P_DOT = 1
    E = 2
    E_DOT = 3
    LAMBDA = 4
    LAMBDA_DOT = 5
    VF = 6  # only with motor lag
    VB = 7  # only with motor lag


class Input(IntEnum):
    """Index of each commanded motor voltage in u."""

    VF = 0
    VB = 1


STATE_NAMES = ("p", "p_dot", "e", "e_dot", "lambda", "lambda_dot", "vf", "vb")
STATE_UNITS = ("rad", "rad/s", "rad", "rad/s", "rad", "rad/s", "V", "V")

#: RigParams fields in the order of the parameter vector theta.
THETA_FIELDS: tuple[str, ...] = (
    "g", "l_c", "l_h", "l_p", "m_p", "m_c", "Kf", "J_p", "J_e", "J_lambda",
    "e_offset", "d_p", "d_e", "d_lambda", "v_min", "v_max",
    "tau_m", "k_pitch", "c_p", "c_e", "c_lambda", "k_elev", "Kf2", "k_cf",
    "p_stop", "e_stop_low", "e_stop_high", "k_stop", "J_xz", "p_tilt", "k_rev", "k_flap",
)
THETA_INDEX: dict[str, int] = {k: i for i, k in enumerate(THETA_FIELDS)}
N_THETA = len(THETA_FIELDS)
NU = 2
ND = 3  # external disturbance torques [pitch, elevation, travel], N m


def nx_of(motor_lag: bool) -> int:
    """Number of states: 6, or 8 with the motor-lag states."""
    return 8 if motor_lag else 6


def has_lag(params: RigParams) -> bool:
    """Whether ``params`` asks for the motor-lag states (tau_m > 0)."""
    return params.tau_m > 0.0


def theta_of(params: RigParams) -> np.ndarray:
    """Parameter vector theta, shape (N_THETA,), in THETA_FIELDS order."""
    return np.array([getattr(params, k) for k in THETA_FIELDS], dtype=float)


def params_from_theta(theta: np.ndarray, base: RigParams) -> RigParams:
    """Inverse of :func:`theta_of` (validated); ``base`` supplies the name."""
    theta = np.asarray(theta, dtype=float).reshape(-1)
    return base.with_(**{k: float(theta[i]) for i, k in enumerate(THETA_FIELDS)})


def clamp(u, v_min, v_max):
    """Per-motor voltage clamp of the rig's amplifier (works on CasADi and numpy)."""
    if isinstance(u, np.ndarray):
        return np.clip(u, v_min, v_max)
    return ca.fmin(ca.fmax(u, v_min), v_max)


def rhs_expr(x, u, theta, motor_lag: bool, d=None):
    """Symbolic xdot of eq. (2a-2c) with damping, friction, restoring torque and lag.

    x: (nx,), u: (2,) V, theta: (N_THETA,), d: (3,) external torques about the
    pitch, elevation and travel axes, N m (None = 0). CasADi SX or MX.
    Returns (nx,).
    """
    if d is None:
        d = ca.DM.zeros(ND)
    t = {k: theta[i] for i, k in enumerate(THETA_FIELDS)}
    p, pd, e, ed, lam, lamd = (x[i] for i in range(6))
    u_sat = clamp(u, t["v_min"], t["v_max"])
    if motor_lag:
        vf, vb = x[6], x[7]
    else:
        vf, vb = u_sat[0], u_sat[1]
    # thrust per motor Kf v + Kf2 v|v| (Kf2 = 0: the report's linear eq. 1), k_rev times
    # that for a propeller driven backwards (v < 0; k_rev = 1: the report's symmetric curve)
    f_f = thrust(vf, t["Kf"], t["Kf2"], t["k_rev"])
    f_b = thrust(vb, t["Kf"], t["Kf2"], t["k_rev"])
    thrust_sum = f_f + f_b

    def coulomb(c, w):
        return c * ca.tanh(w / COULOMB_EPS)

    # eq. (2a) + viscous damping + Coulomb friction + pendulum restoring torque
    # ... + the rotors' flapping moment: a rotor in edgewise flow tilts its disc back
    # against the flow, a pitch moment k_flap T v proportional to its thrust T and to the
    # in-plane airspeed v; the arm's travel moves the head along the line of its two rotors
    # at v = l_h cos(e) lambda' (k_flap = 0: the report's eq. 2a)
    p_dd = (t["l_p"] * (f_b - f_f) - t["d_p"] * pd - coulomb(t["c_p"], pd)
            - t["k_pitch"] * ca.sin(p)
            - t["k_flap"] * thrust_sum * t["l_h"] * ca.cos(e) * lamd + d[0]) / t["J_p"]
    # eq. (2b)
    grav = t["g"] * (t["m_c"] * t["l_c"] - 2.0 * t["m_p"] * t["l_h"])
    # ... + an elevation restoring torque about the true horizontal (k_elev, default 0)
    # the thrust acts at pitch p + p_tilt (p_tilt = 0: the report's rotors, level at p = 0)
    pt = p + t["p_tilt"]
    e_dd = (grav * ca.cos(e) + thrust_sum * t["l_h"] * ca.cos(pt)
            - t["d_e"] * ed - coulomb(t["c_e"], ed) - t["k_elev"] * ca.sin(e) + d[1]) / t["J_e"]
    # eq. (2c)
    torque_lam = (thrust_sum * t["l_h"] * ca.sin(pt) * ca.cos(e)
                  - t["d_lambda"] * lamd - coulomb(t["c_lambda"], lamd) + d[2])
    # The arm's rotation about the travel axis (k_cf = 1: Lagrange's equations of
    # a rigid arm whose elevation inertia J_e also turns with the travel, so its
    # travel inertia is J_lambda - J_e sin^2 e): centrifugal torque on the
    # elevation, Coriolis torque on the travel. The report's eq. (2) leaves it
    # out (k_cf = 0); a rig spinning at 1-2 rad/s needs it.
    # A product of inertia J_xz (masses off the arm line, e.g. the head's centre of mass
    # below it, the same offset that gives k_elev) adds J_xz sin 2e to the travel inertia:
    # J(e) = J_lambda - k_cf J_e sin^2 e + k_cf J_xz sin 2e, and Lagrange's equations give
    # J_e e'' += J'(e) lambda'^2 / 2 and J(e) lambda'' = torque - J'(e) e' lambda'.
    sc = ca.sin(e) * ca.cos(e)
    c2 = ca.cos(2.0 * e)
    e_dd = e_dd - t["k_cf"] * (sc - t["J_xz"] * c2 / t["J_e"]) * lamd * lamd
    # the mechanical stops (k_stop = 0: none, the report's model)
    p_dd = p_dd + stop_accel(p, pd, -t["p_stop"], t["p_stop"], t["k_stop"])
    e_dd = e_dd + stop_accel(e, ed, t["e_stop_low"], t["e_stop_high"], t["k_stop"])
    lam_dd = ((torque_lam + 2.0 * t["k_cf"] * (t["J_e"] * sc - t["J_xz"] * c2) * ed * lamd)
              / (t["J_lambda"] - t["k_cf"] * t["J_e"] * ca.sin(e) ** 2
                 + t["k_cf"] * t["J_xz"] * ca.sin(2.0 * e)))
    out = [pd, p_dd, ed, e_dd, lamd, lam_dd]
    if motor_lag:
        out += [(u_sat[0] - vf) / t["tau_m"], (u_sat[1] - vb) / t["tau_m"]]
    return ca.vertcat(*out)


def thrust(v, Kf, Kf2, k_rev):
    """Thrust of one motor at effective voltage v, N (CasADi).

    ``Kf v + Kf2 v|v|`` for v >= 0 (eq. 1 with the rotor's quadratic term) and
    ``k_rev`` times it for v < 0: a fixed-pitch propeller spun backwards
    meets the air with the trailing edge of its blades and pushes a fraction
    of its forward thrust. Continuous at v = 0 (its slope changes from
    k_rev Kf to Kf there).
    """
    vp = ca.fmax(v, 0.0)
    vn = ca.fmin(v, 0.0)
    return Kf * vp + Kf2 * vp * vp + k_rev * (Kf * vn - Kf2 * vn * vn)


#: Contact damping time of the stops, s: the damping acceleration is
#: k_stop STOP_TAU pen w (pen the penetration, w its rate). At the default
#: k_stop (2e4) that is 1000 pen 1/s: about a quarter of critical at the 0.01 rad
#: the head sinks into the table, and small enough against 1/h that RK4 at 2 ms
#: stays stable through a 20 rad/s impact (0.3 rad penetration).
STOP_TAU = 0.05


def stop_accel(angle, rate, lo, hi, k_stop):
    """Angular acceleration of a pair of mechanical stops, rad/s^2 (CasADi).

    A stiff but smooth contact (Hunt-Crossley with exponent 2): with the
    penetrations ``pen_lo = max(lo - angle, 0)`` and ``pen_hi = max(angle - hi, 0)``,
    ``a = k_stop (pen_lo^2 - pen_hi^2) - k_stop STOP_TAU (pen_lo + pen_hi) rate``.
    Exactly zero between the stops and with ``k_stop = 0``; continuously
    differentiable in the angle (Gauss-Newton, directional derivatives), and
    written as an acceleration so that one stiffness suits the pitch and the
    elevation axes whatever their inertias. angle, lo, hi in rad, rate in rad/s.
    """
    pen_lo = ca.fmax(lo - angle, 0.0)
    pen_hi = ca.fmax(angle - hi, 0.0)
    return k_stop * (pen_lo * pen_lo - pen_hi * pen_hi - STOP_TAU * (pen_lo + pen_hi) * rate)


@cache
def dynamics(motor_lag: bool = False) -> ca.Function:
    """The named CasADi function ``heli_rhs(x, u, theta, d) -> xdot``.

    Shapes: x (nx,), u (2,) V, theta (N_THETA,), d (3,) N m -> xdot (nx,).
    """
    nx = nx_of(motor_lag)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", NU)
    th = ca.SX.sym("theta", N_THETA)
    d = ca.SX.sym("d", ND)
    return ca.Function("heli_rhs", [x, u, th, d], [rhs_expr(x, u, th, motor_lag, d)],
                       ["x", "u", "theta", "d"], ["xdot"])


def rk4_expr(f: ca.Function, x, u, theta, d, h, substeps: int = 1):
    """Classical RK4 over one step h (inputs held), ``substeps`` equal sub-steps."""
    dt = h / substeps
    for _ in range(substeps):
        k1 = f(x, u, theta, d)
        k2 = f(x + dt / 2 * k1, u, theta, d)
        k3 = f(x + dt / 2 * k2, u, theta, d)
        k4 = f(x + dt * k3, u, theta, d)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@cache
def rk4_step(motor_lag: bool = False, substeps: int = 1) -> ca.Function:
    """``heli_rk4(x, u, theta, d, h) -> x_next``: one fixed RK4 step of :func:`dynamics`."""
    nx = nx_of(motor_lag)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", NU)
    th = ca.SX.sym("theta", N_THETA)
    d = ca.SX.sym("d", ND)
    h = ca.SX.sym("h")
    xn = rk4_expr(dynamics(motor_lag), x, u, th, d, h, substeps)
    return ca.Function("heli_rk4", [x, u, th, d, h], [xn], ["x", "u", "theta", "d", "h"],
                       ["x_next"])


@cache
def encoders() -> ca.Function:
    """``heli_encoders(x, theta) -> [p, e_enc, lambda]``, e_enc = e - e_offset (rad)."""
    x = ca.SX.sym("x", 6)
    th = ca.SX.sym("theta", N_THETA)
    y = ca.vertcat(x[State.P], x[State.E] - th[THETA_INDEX["e_offset"]], x[State.LAMBDA])
    return ca.Function("heli_encoders", [x, th], [y], ["x", "theta"], ["y"])


def rest_state(params: RigParams, e_encoder: float = 0.0, p: float = 0.0,
               lam: float = 0.0) -> np.ndarray:
    """State of the rig at rest with the given encoder angles, shape (nx,)."""
    x = np.zeros(nx_of(has_lag(params)))
    x[State.P] = p
    x[State.E] = e_encoder + params.e_offset
    x[State.LAMBDA] = lam
    return x


def hover_input(params: RigParams) -> np.ndarray:
    """Motor voltages [Vf, Vb] that hold p = e = 0 (true), V: Vs0/2 each (eq. 7a)."""
    return np.full(NU, params.Vs0 / 2.0)


def hover_state(params: RigParams) -> np.ndarray:
    """Equilibrium state at p = e = 0 (true), shape (nx,); lag states at Vs0/2."""
    x = np.zeros(nx_of(has_lag(params)))
    if has_lag(params):
        x[State.VF] = x[State.VB] = params.Vs0 / 2.0
    return x


def vs_vd_to_vf_vb(vs, vd):
    """(Vs, Vd) -> (Vf, Vb) with Vs = Vf + Vb, Vd = Vb - Vf."""
    return (vs - vd) / 2.0, (vs + vd) / 2.0


def vf_vb_to_vs_vd(vf, vb):
    """(Vf, Vb) -> (Vs, Vd) with Vs = Vf + Vb, Vd = Vb - Vf."""
    return vf + vb, vb - vf
