"""Fixed-step simulation of the nonlinear rig, open loop and in closed loop.

The plant is the RK4 step of :mod:`hw.model`, compiled once to native code
(:mod:`hw.native`). The closed-loop runner drives controllers and
estimators through a small protocol, at their own rates, with the rig's
sensors: encoder angles and the rig block's filtered derivatives
50/(s+50) for the rates (what the real logs call ``p_dot`` etc.).

Two paths, same numbers: a controller that exposes :meth:`linear_law` (the
report's PD, LQR and LQR+I) runs in a loop compiled with the plant and the
rate filter; anything else (MPC, Kalman filter) runs in the Python loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from functools import cache
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from hw import model
from hw.errors import ConfigError
from hw.log import Log
from hw.native import NativeFunction
from hw.params import RigParams
from hw.references import REF_NAMES, REF_UNITS, References

PLANT_DT = 0.002  # s, the rig's 500 Hz loop
RATE_FILTER_WC = 50.0  # rad/s, the rig block's derivative filter 50/(s+50)


class Meas(IntEnum):
    """Index of each encoder measurement in the vector controllers see."""

    P = 0
    P_DOT = 1  # filtered derivative
    E = 2  # encoder elevation (true - e_offset)
    E_DOT = 3
    LAMBDA = 4
    LAMBDA_DOT = 5


MEAS_NAMES = ("p", "p_dot", "e", "e_dot", "lambda", "lambda_dot")


# --- controller / estimator protocol ------------------------------------------------

@dataclass(frozen=True)
class LinearLaw:
    """A discrete linear controller in the form the compiled loop runs.

    z+ = A z + B w,  [Vs, Vd] = C z + D w + v0,  w = [meas (6); r (4)].
    Shapes: A (nz, nz), B (nz, 10), C (2, nz), D (2, 10), v0 (2,). nz may be 0.

    Optional, applied by both loops: ``ref_shape(r, meas, ref_env) -> r`` replaces
    the reference before the law sees it (a module-level function that works on
    numpy and CasADi alike, e.g. :func:`mpc.envelope.shape_reference`), and
    ``v_limits`` = (v_min, v_max) clamps each commanded motor voltage.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    v0: np.ndarray
    ref_shape: object = None
    ref_env: np.ndarray | None = None
    v_limits: tuple[float, float] | None = None


@runtime_checkable
class Controller(Protocol):
    """What the loop runner (and a rig loop, and the FMU co-simulation) drives.

    ``dt``: sample period, s (a multiple of the plant's 2 ms).
    ``step(t, x_hat, r)``: x_hat (6,) in encoder coordinates (Meas order),
    r (4,) references (Ref order); returns the commanded [Vf, Vb] (2,) V.
    Must not raise in normal operation.
    """

    dt: float

    def reset(self) -> None: ...

    def step(self, t: float, x_hat: np.ndarray, r: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class Estimator(Protocol):
    """State estimate for the controller, from inputs and sensors.

    ``step(t, u, meas, imu)``: u (2,) the last commanded [Vf, Vb], meas (6,)
    encoder measurement, imu the newest IMU sample or None when none arrived
    this step. Returns x_hat (6,) in encoder coordinates.
    """

    dt: float

    def reset(self) -> None: ...

    def step(self, t: float, u: np.ndarray, meas: np.ndarray, imu) -> np.ndarray: ...


class EncoderFeedback:
    """The default estimator: the encoder angles and filtered rates as they are."""

    dt = PLANT_DT

    def reset(self) -> None:
        pass

    def step(self, t, u, meas, imu):
        return meas


class ImuSensor(Protocol):
    """A sensor sampled by the runner: ``sample(t, x, xdot, rng) -> y or None``.

    ``names``/``units`` label the columns recorded in the log.
    """

    names: tuple[str, ...]
    units: tuple[str, ...]

    def reset(self, rng: np.random.Generator) -> None: ...

    def sample(self, t: float, x: np.ndarray, xdot: np.ndarray,
               rng: np.random.Generator) -> np.ndarray | None: ...


# --- sensors ------------------------------------------------------------------------

def rate_filter_coeffs(dt: float = PLANT_DT, wc: float = RATE_FILTER_WC) -> tuple[float, float]:
    """(c, wc) of the rate filter wc s / (s + wc), discretized by the trapezoidal rule.

    State per axis: the filter's low-passed angle z and the previous angle.
    z_k = ((1 - c) z_{k-1} + c (theta_{k-1} + theta_k)) / (1 + c), c = wc dt / 2;
    rate_k = wc (theta_k - z_k). Tustin keeps the ramp gain exactly 1 (a ZOH
    version reads a 1 rad/s ramp as 1.05 rad/s at 2 ms).
    """
    return wc * dt / 2.0, wc


def filter_init(angles: np.ndarray) -> np.ndarray:
    """Rate-filter state (6,) of a rig at rest at the encoder ``angles`` (3,)."""
    angles = np.asarray(angles, dtype=float)
    return np.concatenate([angles, angles])


def _meas_expr(x, zf, theta, c, wc):
    """Encoder measurement (6,) and next filter state (6,) (CasADi)."""
    eoff = theta[model.THETA_INDEX["e_offset"]]
    ang = ca.vertcat(x[model.State.P], x[model.State.E] - eoff, x[model.State.LAMBDA])
    z = ((1 - c) * zf[0:3] + c * (zf[3:6] + ang)) / (1 + c)
    rate = wc * (ang - z)
    meas = ca.vertcat(ang[0], rate[0], ang[1], rate[1], ang[2], rate[2])
    return meas, ca.vertcat(z, ang)


def encoder_angles(x0: np.ndarray, plant: RigParams) -> np.ndarray:
    return np.array([x0[model.State.P], x0[model.State.E] - plant.e_offset,
                     x0[model.State.LAMBDA]])


# --- compiled functions -------------------------------------------------------------

@cache
def _native_plant(motor_lag: bool) -> NativeFunction:
    return NativeFunction(model.rk4_step(motor_lag))


@cache
def _native_xdot(motor_lag: bool) -> NativeFunction:
    return NativeFunction(model.dynamics(motor_lag))


@cache
def _native_meas() -> NativeFunction:
    x = ca.SX.sym("x", 6)
    zf = ca.SX.sym("zf", 6)
    th = ca.SX.sym("theta", model.N_THETA)
    a = ca.SX.sym("a")
    wc = ca.SX.sym("wc")
    meas, zn = _meas_expr(x, zf, th, a, wc)
    return NativeFunction(ca.Function("heli_meas", [x, zf, th, a, wc], [meas, zn]))


@cache
def _native_loop(motor_lag: bool, nz: int, div: int, m: int, shape=None,
                 n_env: int = 0, clamped: bool = False) -> NativeFunction:
    return NativeFunction(_loop_function(motor_lag, nz, div, m, shape, n_env, clamped))


#: Controller periods per native call of the compiled loop: large enough that
#: the Python overhead per call (~5 us) is spread thin, small enough that the
#: unrolled C code compiles in well under a second.
LOOP_CHUNK = 25


def _loop_function(motor_lag: bool, nz: int, div: int, m: int, shape=None, n_env: int = 0,
                   clamped: bool = False) -> ca.Function:
    """``m`` controller periods of the closed loop: each a controller update,
    then ``div`` plant steps with the command held.

    Inputs: x (nx), zf (6, rate-filter states), zc (nz), r (4 m), d (3 m),
    theta, h, a, wc and the law's A, B, C, D (column-major, flattened), v0,
    the reference envelope (n_env, used by ``shape``) and the clamp (2,).
    Outputs: x+, zf+, zc+, u (2 m, the commands) and the trajectory
    (m div (nx + 6)): true state and measurement at each plant step before it.
    """
    nx = model.nx_of(motor_lag)
    x0 = ca.SX.sym("x", nx)
    zf0 = ca.SX.sym("zf", 6)
    zc0 = ca.SX.sym("zc", nz)
    r = ca.SX.sym("r", 4 * m)
    d = ca.SX.sym("d", model.ND * m)
    th = ca.SX.sym("theta", model.N_THETA)
    h, a, wc = ca.SX.sym("h"), ca.SX.sym("a"), ca.SX.sym("wc")
    A = ca.SX.sym("A", nz * nz)
    B = ca.SX.sym("B", nz * 10)
    C = ca.SX.sym("C", 2 * nz)
    D = ca.SX.sym("D", 2 * 10)
    v0 = ca.SX.sym("v0", 2)
    env = ca.SX.sym("env", n_env)
    vlim = ca.SX.sym("vlim", 2)
    Am, Bm = ca.reshape(A, nz, nz), ca.reshape(B, nz, 10)
    Cm, Dm = ca.reshape(C, 2, nz), ca.reshape(D, 2, 10)
    f = model.dynamics(motor_lag)
    x, zf, zc, traj, us = x0, zf0, zc0, [], []
    for j in range(m):
        meas, _ = _meas_expr(x[:6], zf, th, a, wc)
        rj = r[4 * j:4 * j + 4]
        if shape is not None:
            rj = shape(rj, meas, env)
        w = ca.vertcat(meas, rj)
        v = Dm @ w + v0
        if nz:
            v = v + Cm @ zc
            zc = Am @ zc + Bm @ w
        vf, vb = model.vs_vd_to_vf_vb(v[0], v[1])
        u = ca.vertcat(vf, vb)
        if clamped:
            u = model.clamp(u, vlim[0], vlim[1])
        us.append(u)
        dj = d[3 * j:3 * j + 3]
        for _ in range(div):
            meas_k, zf = _meas_expr(x[:6], zf, th, a, wc)
            traj += [x, meas_k]
            x = model.rk4_expr(f, x, u, th, dj, h)
    return ca.Function(f"heli_loop_{int(motor_lag)}_{nz}_{div}_{m}_{n_env}_{int(clamped)}",
                       [x0, zf0, zc0, r, d, th, h, a, wc, A, B, C, D, v0, env, vlim],
                       [x, zf, zc, ca.vertcat(*us), ca.vertcat(*traj)])


# --- open loop ----------------------------------------------------------------------

def simulate_inputs(params: RigParams, x0: np.ndarray, u: np.ndarray, dt: float = PLANT_DT,
                    d: np.ndarray | None = None) -> np.ndarray:
    """Open-loop RK4 with inputs held over each step.

    x0 (nx,), u (N, 2) commanded [Vf, Vb] in V, d (N, 3) torques or None.
    Returns the states, shape (N + 1, nx), x[0] = x0.
    """
    lag = model.has_lag(params)
    nx = model.nx_of(lag)
    x0 = np.asarray(x0, dtype=float)
    u = np.asarray(u, dtype=float)
    if x0.shape != (nx,):
        raise ConfigError(f"x0 must have shape ({nx},), got {x0.shape}")
    if u.ndim != 2 or u.shape[1] != 2:
        raise ConfigError(f"u must have shape (N, 2), got {u.shape}")
    if not np.all(np.isfinite(u)):
        k = int(np.argmax(~np.isfinite(u).all(axis=1)))
        raise ConfigError(f"u has a non-finite value at sample {k}")
    nf = _native_plant(lag)
    xb, ub, thb, db, hb = nf.inputs
    thb[:] = model.theta_of(params)
    hb[0] = dt
    out = nf.outputs[0]
    xs = np.empty((u.shape[0] + 1, nx))
    xs[0] = xb[:] = x0
    db[:] = 0.0
    for k in range(u.shape[0]):
        ub[:] = u[k]
        if d is not None:
            db[:] = d[k]
        nf.call()
        xb[:] = out
        xs[k + 1] = out
    return xs


# --- closed loop --------------------------------------------------------------------

@dataclass
class Disturbance:
    """External torques (3,) N m as a function of time: ``torque(t) -> (N, 3)``."""

    pitch: object = None
    elevation: object = None
    travel: object = None

    def sample(self, t: np.ndarray) -> np.ndarray:
        cols = []
        for prof in (self.pitch, self.elevation, self.travel):
            cols.append(np.zeros_like(t) if prof is None else np.asarray(prof(t), float))
        return np.column_stack(cols)


@dataclass
class RunConfig:
    """What to run: duration (s), references, initial encoder state, disturbance."""

    duration: float
    references: References = field(default_factory=References)
    e0: float = 0.0  # initial encoder elevation, rad
    p0: float = 0.0
    lambda0: float = 0.0
    disturbance: Disturbance | None = None
    seed: int = 0
    name: str = "run"


def check_rate(name: str, dt: float) -> int:
    """Plant steps per period of a component running every ``dt`` s (ConfigError if not whole)."""
    div = dt / PLANT_DT
    if not (dt > 0 and abs(div - round(div)) < 1e-9):
        raise ConfigError(f"{name}.dt must be a positive multiple of {PLANT_DT} s, got {dt}")
    return int(round(div))


def _grid(cfg: RunConfig, cdiv: int):
    """Time (N,), references (N, 4) and disturbance torques (N, 3) of a run."""
    if not cfg.duration > 0:
        raise ConfigError(f"duration must be > 0 s, got {cfg.duration}")
    n = int(round(cfg.duration / PLANT_DT))
    n = max(cdiv, n - n % cdiv)  # whole controller periods
    t = np.arange(n) * PLANT_DT
    refs = cfg.references.sample(t)
    dist = cfg.disturbance.sample(t) if cfg.disturbance else np.zeros((n, model.ND))
    return t, refs, dist


def run(plant: RigParams, controller: Controller, cfg: RunConfig,
        estimator: Estimator | None = None, imu: ImuSensor | None = None,
        fast: bool | None = None) -> Log:
    """Closed-loop simulation of ``controller`` on the nonlinear plant.

    Returns a Log at the plant rate with the encoder measurements under the
    canonical names, the true states (``x_<name>``), the commands Vf, Vb, Vs,
    Vd (before the clamp), the references, estimator output (``<name>_hat``)
    and IMU columns when those are present.

    ``fast``: use the compiled loop (default: whenever the controller offers
    a :class:`LinearLaw` and no estimator or IMU is attached).
    """
    cdiv = check_rate("controller", controller.dt)
    t, refs, dist = _grid(cfg, cdiv)
    lag = model.has_lag(plant)
    x0 = model.rest_state(plant, e_encoder=cfg.e0, p=cfg.p0, lam=cfg.lambda0)
    law = controller.linear_law() if hasattr(controller, "linear_law") else None
    if fast is None:
        fast = law is not None and estimator is None and imu is None
    if fast and law is None:
        raise ConfigError("fast=True needs a controller with linear_law()")
    if not fast:
        return run_loop(NativePlant(plant), plant, controller, cfg, estimator, imu)
    controller.reset()
    xs, meas, u = _run_compiled(plant, law, cdiv, x0, refs, dist, lag)
    return to_log(t, xs, meas, u, refs, {}, plant, controller, cfg, True)


def _run_compiled(plant, law: LinearLaw, div, x0, refs, dist, lag):
    nz = law.A.shape[0]
    n = refs.shape[0]
    nx = x0.size
    periods = n // div
    xs = np.empty((n, nx))
    meas = np.empty((n, 6))
    us = np.empty((periods, 2))
    a, wc = rate_filter_coeffs()
    state = (x0.copy(), filter_init(encoder_angles(x0, plant)), np.zeros(nz))
    j = 0
    for m in (LOOP_CHUNK, 1):
        if periods - j < m:
            continue
        env = np.zeros(0) if law.ref_shape is None else np.asarray(law.ref_env, float)
        nf = _native_loop(lag, nz, div, m, law.ref_shape, env.size, law.v_limits is not None)
        (xb, zfb, zcb, rb, db, thb, hb, ab, wcb, Ab, Bb, Cb, Db, v0b, envb, vlb) = nf.inputs
        ox, ozf, ozc, ou, otraj = nf.outputs
        thb[:] = model.theta_of(plant)
        hb[0], ab[0], wcb[0] = PLANT_DT, a, wc
        for buf, mat in ((Ab, law.A), (Bb, law.B), (Cb, law.C), (Db, law.D)):
            buf[:] = np.asarray(mat, float).reshape(-1, order="F")
        v0b[:] = law.v0
        envb[:] = env
        vlb[:] = law.v_limits if law.v_limits is not None else (0.0, 0.0)
        xb[:], zfb[:], zcb[:] = state
        ks = np.arange(m) * div
        while periods - j >= m:
            k0 = j * div
            rb[:] = refs[k0 + ks].reshape(-1)
            db[:] = dist[k0 + ks].reshape(-1)
            nf.call()
            tr = otraj.reshape(m * div, nx + 6)
            xs[k0:k0 + m * div] = tr[:, :nx]
            meas[k0:k0 + m * div] = tr[:, nx:]
            us[j:j + m] = ou.reshape(m, 2)
            xb[:], zfb[:], zcb[:] = ox, ozf, ozc
            j += m
        state = (xb.copy(), zfb.copy(), zcb.copy())
    return xs, meas, np.repeat(us, div, axis=0)


class NativePlant:
    """The compiled RK4 plant as the Python loop's stepper.

    A stepper offers ``nx``, ``start(x0)``, ``state() -> (nx,)``, ``sensed()
    -> (6,)`` (the true [p, p_dot, e, e_dot, lambda, lambda_dot] the encoders
    see), ``xdot(u, d) -> (nx,)`` (None when unknown) and ``step(u, d)``
    (one 2 ms step, command held). :mod:`hw.fmuplant` offers the same for an FMU.
    """

    def __init__(self, params: RigParams):
        lag = model.has_lag(params)
        self.nx = model.nx_of(lag)
        self._fn = _native_plant(lag)
        self._x, self._u, th, self._d, h = self._fn.inputs
        th[:] = model.theta_of(params)
        h[0] = PLANT_DT
        self._next = self._fn.outputs[0]
        self._xdot = _native_xdot(lag)
        self._xdot.inputs[2][:] = th

    def start(self, x0: np.ndarray) -> None:
        self._x[:] = x0

    def state(self) -> np.ndarray:
        return self._x

    def sensed(self) -> np.ndarray:
        return self._x[:6]

    def xdot(self, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        xi, ui, _, di = self._xdot.inputs
        xi[:], ui[:], di[:] = self._x, u, d
        self._xdot.call()
        return self._xdot.outputs[0].copy()

    def step(self, u: np.ndarray, d: np.ndarray) -> None:
        self._u[:] = u
        self._d[:] = d
        self._fn.call()
        self._x[:] = self._next


def run_loop(stepper, plant: RigParams, controller: Controller, cfg: RunConfig,
             estimator: Estimator | None = None, imu: ImuSensor | None = None) -> Log:
    """The Python closed loop on any stepper (see :class:`NativePlant`).

    ``plant`` gives the parameters of the sensors (e_offset) and the
    initial state; the loop, sensors, rates and Log layout are those of
    :func:`run`.
    """
    cdiv = check_rate("controller", controller.dt)
    est = estimator or EncoderFeedback()
    ediv = check_rate("estimator", est.dt)
    t, refs, dist = _grid(cfg, cdiv)
    n = t.size
    x0 = model.rest_state(plant, e_encoder=cfg.e0, p=cfg.p0, lam=cfg.lambda0)
    if x0.size != stepper.nx:
        raise ConfigError(f"the plant has {stepper.nx} states but the parameters ask for "
                          f"{x0.size} (the motor-lag structure is fixed)")
    stepper.start(x0)
    controller.reset()
    est.reset()
    rng = np.random.default_rng(cfg.seed)
    if imu is not None:
        imu.reset(rng)
    meas_fn = _native_meas()
    mx, mzf, mth, ma, mwc = meas_fn.inputs
    mout, mzn = meas_fn.outputs
    c, wc = rate_filter_coeffs()
    mth[:], ma[0], mwc[0] = model.theta_of(plant), c, wc
    mzf[:] = filter_init(encoder_angles(x0, plant))
    xs = np.empty((n, stepper.nx))
    meas = np.empty((n, 6))
    us = np.empty((n, 2))
    xhat_log = np.full((n, 6), np.nan)
    imu_log = np.full((n, len(imu.names)), np.nan) if imu is not None else None
    u = model.hover_input(plant)
    x_hat = np.zeros(6)
    for k in range(n):
        tk = k * PLANT_DT
        xs[k] = stepper.state()
        mx[:] = stepper.sensed()
        meas_fn.call()
        meas[k] = mout
        mzf[:] = mzn
        y_imu = None
        if imu is not None:
            xdot = stepper.xdot(u, dist[k])
            if xdot is None:
                raise ConfigError("this plant cannot drive an IMU (no state derivative)")
            y_imu = imu.sample(tk, stepper.state().copy(), xdot, rng)
            if y_imu is not None:
                imu_log[k] = y_imu
        if k % ediv == 0:
            x_hat = np.asarray(est.step(tk, u.copy(), mout.copy(), y_imu), dtype=float)
        xhat_log[k] = x_hat
        if k % cdiv == 0:
            u = np.asarray(controller.step(tk, x_hat, refs[k]), dtype=float)
            if u.shape != (2,) or not np.all(np.isfinite(u)):
                # the real-time loop never passes garbage to the motors
                u = model.hover_input(plant)
        us[k] = u
        stepper.step(u, dist[k])
    extra = {}
    if estimator is not None:
        extra.update({f"{nm}_hat": xhat_log[:, i] for i, nm in enumerate(MEAS_NAMES)})
    if imu is not None:
        extra.update({nm: imu_log[:, i] for i, nm in enumerate(imu.names)})
        extra["_imu_units"] = imu.units
    return to_log(t, xs, meas, us, refs, extra, plant, controller, cfg, False)


def to_log(t, xs, meas, u, refs, extra, plant, controller, cfg, fast) -> Log:
    sig: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    for i, nm in enumerate(MEAS_NAMES):
        sig[nm] = meas[:, i]
    for i in range(xs.shape[1]):
        nm = f"x_{model.STATE_NAMES[i]}"
        sig[nm] = xs[:, i]
        units[nm] = model.STATE_UNITS[i]
    sig["Vf"], sig["Vb"] = u[:, 0], u[:, 1]
    sig["Vs"], sig["Vd"] = model.vf_vb_to_vs_vd(u[:, 0], u[:, 1])
    for i, nm in enumerate(REF_NAMES):
        sig[nm] = refs[:, i]
        units[nm] = REF_UNITS[i]
    imu_units = extra.pop("_imu_units", ())
    sig.update(extra)
    for nm, un in zip([k for k in extra if not k.endswith("_hat")], imu_units, strict=False):
        units[nm] = un
    meta = {"source": f"simulation:{cfg.name}", "rig": plant.name,
            "controller": type(controller).__name__, "compiled_loop": bool(fast),
            "plant_dt": PLANT_DT, "controller_dt": controller.dt, "seed": cfg.seed}
    return Log(t, sig, units, meta)
