"""The gray-box identification problem and its Gauss-Newton solver.

Multiple shooting over log segments: every segment of ``segment_s`` seconds
is simulated from its own initial state (a nuisance variable of the fit,
6 per segment) over the logged commanded voltages, through the one model of
:mod:`hw.model` with its per-motor clamp; the physical parameters are shared
by all segments of all logs. Residuals are the three encoder angles every
10 ms (the logged rates are 50/(s+50)-filtered derivatives, so they are not
fitted) plus the absolute references: the quasi-static hover voltage of
eq. (2b) in flight and, where an IMU saw gravity, the elevation offset.

The solver is Levenberg-Marquardt (Gauss-Newton with damping) on
``z = [transformed parameters; segment states]`` with CasADi's exact forward
sensitivities (:mod:`ident.shooting`). The Jacobian is never stored: the
native kernel folds each segment's rows into its blocks of ``J'J`` and
``J'r`` as it simulates (:meth:`_Problem.evaluate`), residual rows in the
parameter space alone (references, priors) come as ``(r, J)`` blocks
(:meth:`_Problem.param_blocks`), and the segment states are eliminated per
iteration by a Schur complement, so an iteration costs O(N) time and
O(nseg) memory. Positive parameters live in log space; every parameter has
bounds and can be fixed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from hw import model
from hw.errors import ConfigError, SolverError
from hw.params import RigParams, hover_sum_voltage, point_mass_inertias
from ident import experiment as xp
from ident import shooting
from ident.shooting import simulate_batch

DEFAULT_FREE: tuple[str, ...] = ("Kf", "J_p", "J_e", "J_lambda", "e_offset",
                                 "d_p", "d_e", "d_lambda")
#: Parameters the fit can free (the others are geometry, masses and the clamp).
FITTABLE: tuple[str, ...] = DEFAULT_FREE + ("tau_m", "k_pitch", "c_p", "c_e", "c_lambda",
                                            "k_elev", "k_cf", "Kf2")
#: Fitted on a linear scale (may be zero or negative: offsets, the restoring
#: torque, and damping/friction terms whose absence is a physical answer);
#: all others (Kf, inertias, lag) are positive and fitted in log space.
LINEAR = frozenset({"e_offset", "k_pitch", "d_p", "d_e", "d_lambda", "c_p", "c_e", "c_lambda",
                    "k_elev", "k_cf", "Kf2"})
#: Starting values for terms a preset leaves at zero (log space cannot start at 0).
START = {"d_p": 0.01, "d_e": 0.05, "d_lambda": 0.05, "tau_m": 0.1, "k_pitch": 0.0, "k_elev": 0.0,
         "c_p": 0.005, "c_e": 0.01, "c_lambda": 0.01}
OUT_STATES = (model.State.P, model.State.E, model.State.LAMBDA)
SIGMA_FLOOR = 1e-7  # rad / V: residual scale floor for noise-free data


def default_bounds(base: RigParams) -> dict[str, tuple[float, float]]:
    """Physical search bounds of each fittable parameter (natural units)."""
    jp, je, jl = point_mass_inertias(base.l_c, base.l_h, base.l_p, base.m_p, base.m_c)
    return {"Kf": (0.01, 2.0), "J_p": (0.1 * jp, 10 * jp), "J_e": (0.1 * je, 10 * je),
            "J_lambda": (0.1 * jl, 10 * jl), "e_offset": (-1.4, 1.4),
            "d_p": (0.0, 10.0), "d_e": (0.0, 10.0), "d_lambda": (0.0, 10.0),
            "tau_m": (0.002, 1.0), "k_pitch": (-2.0, 2.0),
            "c_p": (0.0, 2.0), "c_e": (0.0, 2.0), "c_lambda": (0.0, 2.0),
            "k_elev": (-10.0, 10.0), "Kf2": (0.0, 0.2),
            "k_cf": (0.0, 0.99 * base.J_lambda / base.J_e)}


@dataclass(frozen=True)
class FitConfig:
    """Options of one fit.

    free: parameters to fit (others fixed at the base's values); bounds and
    start override :func:`default_bounds` / the base values; segment_s the
    shooting segment length, s; hover / offset_ref the absolute references
    (offset_ref = (e_offset, std) rad, e.g. from :func:`ident.experiment.imu_offset`);
    arm_rotation: fit with the arm's centrifugal and Coriolis terms (k_cf = 1,
    known physics, see :mod:`hw.model`) unless the base sets k_cf itself;
    travel_rate_max: rad/s, samples of a faster-turning arm are not fitted.
    """

    free: tuple[str, ...] = DEFAULT_FREE
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    start: dict[str, float] = field(default_factory=dict)
    segment_s: float = 2.0
    max_iter: int = 60
    ftol: float = 1e-9
    hover: bool = True
    hover_sigma_min: float = 0.05
    offset_ref: tuple[float, float] | None = None
    arm_rotation: bool = True
    travel_rate_max: float | None = None
    reweight: int = 2
    warm_segments: tuple[float, ...] = (0.5,)
    progress: Callable[[str], None] | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Solution:
    """Raw result of the solver (statistics come from :mod:`ident.stats`).

    params: fitted RigParams; free names; z (nf,) transformed estimate;
    dtheta_dz (nf,); info_z (nf, nf) reduced Gauss-Newton information of the
    weighted residuals (segment states eliminated); sigma per output channel
    (3,) rad and hover (V); x0 (nseg, nx) fitted segment initial states;
    residuals (nseg, M, 3) unweighted; hover_points (k, 4); n_res, n_par.
    """

    params: RigParams
    free: tuple[str, ...]
    z: np.ndarray
    dtheta_dz: np.ndarray
    info_z: np.ndarray
    ssr: float
    n_res: int
    n_par: int
    sigma: np.ndarray
    sigma_hover: float
    x0: np.ndarray
    residuals: np.ndarray
    hover_points: np.ndarray
    hover_residuals: np.ndarray
    z_bounds: np.ndarray
    iterations: int
    converged: bool
    seconds: float
    segments: xp.Segments = field(repr=False, compare=False)


@dataclass(frozen=True)
class Evaluation:
    """The residuals at one point and, with Jacobians, the Gauss-Newton blocks (internal).

    r (nseg, M, 3) weighted encoder residuals; blocks [(r (k,), J (k, nf))]
    in the parameter space (see :meth:`_Problem.param_blocks`); with
    Jacobians A (nseg, 6, 6), B (nseg, 6, nf), C (nf, nf), gx (nseg, 6),
    gz (nf,): the segments' share of ``J'J`` and ``J'r`` over [x0e, z].
    """

    r: np.ndarray
    blocks: list[tuple[np.ndarray, np.ndarray]]
    A: np.ndarray | None = None
    B: np.ndarray | None = None
    C: np.ndarray | None = None
    gx: np.ndarray | None = None
    gz: np.ndarray | None = None

    @property
    def rp(self) -> np.ndarray:
        """The parameter-space residuals, concatenated (k,)."""
        return np.concatenate([b[0] for b in self.blocks] + [np.zeros(0)])

    @property
    def finite(self) -> bool:
        """Whether the residuals and every Gauss-Newton block are finite."""
        parts = [self.r] + [a for a in (self.A, self.B, self.C, self.gx, self.gz)
                            if a is not None] + [b for blk in self.blocks for b in blk]
        return all(np.isfinite(a).all() for a in parts)

    @property
    def cost(self) -> float:
        """Half the weighted sum of squares; inf when the simulation did not stay finite."""
        if not np.isfinite(self.r).all():
            return math.inf
        rp = self.rp
        return 0.5 * (float(np.sum(self.r * self.r)) + float(np.sum(rp * rp)))


class _Problem:
    """Residuals and Jacobians of one fit (internal)."""

    def __init__(self, base: RigParams, exps: list[xp.Experiment], cfg: FitConfig):
        unknown = [k for k in cfg.free if k not in FITTABLE]
        if unknown:
            raise ConfigError(f"cannot fit {unknown}; fittable parameters are {FITTABLE}")
        if not cfg.free:
            raise ConfigError("no free parameters")
        self.cfg = cfg
        self.exps = exps
        self.free = tuple(cfg.free)
        start = {k: getattr(base, k) for k in self.free}
        for k in self.free:
            if k not in LINEAR and start[k] <= 0:
                start[k] = START[k]
        start.update(cfg.start)
        bounds = default_bounds(base) | dict(cfg.bounds)
        self.base = base.with_(**{k: float(v) for k, v in start.items()})
        self.lag = "tau_m" in self.free or self.base.tau_m > 0
        self.theta0 = model.theta_of(self.base)
        self.idx = np.array([model.THETA_INDEX[k] for k in self.free])
        self.is_log = np.array([k not in LINEAR for k in self.free])
        lo = np.array([bounds[k][0] for k in self.free], dtype=float)
        hi = np.array([bounds[k][1] for k in self.free], dtype=float)
        if np.any(lo >= hi):
            bad = [k for k, a, b in zip(self.free, lo, hi, strict=True) if a >= b]
            raise ConfigError(f"empty bounds (lower >= upper) for {bad}")
        for i, k in enumerate(self.free):
            if k not in cfg.start:  # a default start moves inside narrowed bounds
                start[k] = float(np.clip(start[k], lo[i], hi[i]))
        self.base = base.with_(**{k: float(v) for k, v in start.items()})
        self.theta0 = model.theta_of(self.base)
        for k, a, b in zip(self.free, lo, hi, strict=True):
            v = start[k]
            if not (a <= v <= b):
                raise ConfigError(f"start value of {k} = {v} lies outside its bounds [{a}, {b}]")
        self.zlo = np.where(self.is_log, np.log(np.maximum(lo, 1e-300)), lo)
        self.zhi = np.where(self.is_log, np.log(hi), hi)
        self.seg = xp.segments(exps, cfg.segment_s)
        self.nx = model.nx_of(self.lag)
        nf = len(self.free)
        self.nf = nf
        hp = [xp.hover_points(ex, self.base) for ex in exps] if cfg.hover else []
        self.hover = np.vstack(hp) if hp else np.zeros((0, 4))
        self.w = np.ones(3) / 0.01
        self.w_hover = 1.0 / 0.2
        self.w_off = 0.0 if cfg.offset_ref is None else 1.0 / max(cfg.offset_ref[1], 1e-4)
        self.off_ref = 0.0 if cfg.offset_ref is None else cfg.offset_ref[0]
        self.data = shooting.SegmentData.of(self.seg.u, self.seg.y, self.seg.dt)
        # sensitivity columns of the native kernel: the segment state, then every
        # fittable parameter (one compiled kernel for every free set)
        self.dirs = tuple(model.THETA_INDEX[k] for k in FITTABLE)
        self.cols = np.concatenate([np.arange(shooting.N_X0),
                                    shooting.N_X0 + np.array([FITTABLE.index(k)
                                                              for k in self.free])])
        self._lag_cache: tuple | None = None

    # --- parameter transforms -------------------------------------------------------
    def z_of(self, theta: np.ndarray) -> np.ndarray:
        v = theta[self.idx]
        return np.where(self.is_log, np.log(np.where(self.is_log, v, 1.0)), v)

    def theta_of(self, z: np.ndarray) -> np.ndarray:
        th = self.theta0.copy()
        th[self.idx] = np.where(self.is_log, np.exp(z), z)
        return th

    def dtheta_dz(self, z: np.ndarray) -> np.ndarray:
        return np.where(self.is_log, np.exp(z), 1.0)

    # --- residuals ------------------------------------------------------------------
    def _lag0(self, tau: float, vmin: float, vmax: float) -> tuple[np.ndarray, np.ndarray]:
        """Motor-lag states at every segment start (nseg, 2), V, and their d/d tau_m.

        Run over whole logs, so cached for the last (tau, clamp): a trial step
        and the next Jacobian share them.
        """
        key = (tau, vmin, vmax)
        if self._lag_cache is not None and self._lag_cache[0] == key:
            return self._lag_cache[1]
        seg = self.seg
        lag0 = np.zeros((seg.n, 2))
        dlag = np.zeros((seg.n, 2))
        eps = 1e-6 * tau
        for i, ex in enumerate(self.exps):
            m = seg.exp == i
            if not m.any():
                continue
            ks = seg.k0[m]
            lag0[m] = xp.lag_states(ex, tau, vmin, vmax)[ks]
            if "tau_m" in self.free:
                hi = xp.lag_states(ex, tau + eps, vmin, vmax)[ks]
                lo = xp.lag_states(ex, tau - eps, vmin, vmax)[ks]
                dlag[m] = (hi - lo) / (2 * eps)
        self._lag_cache = (key, (lag0, dlag))
        return lag0, dlag

    def _x0_true(self, theta: np.ndarray, x0e: np.ndarray):
        """Segment initial true states (nseg, nx) and d lag0 / d tau (nseg, 2)."""
        x0 = np.zeros((self.seg.n, self.nx))
        x0[:, :6] = x0e
        x0[:, model.State.E] += theta[model.THETA_INDEX["e_offset"]]
        dlag = np.zeros((self.seg.n, 2))
        if self.lag:
            ti = model.THETA_INDEX
            x0[:, 6:8], dlag = self._lag0(theta[ti["tau_m"]], theta[ti["v_min"]],
                                          theta[ti["v_max"]])
        return x0, dlag

    def model_outputs(self, theta: np.ndarray, x0e: np.ndarray, sens: bool):
        x0, dlag = self._x0_true(theta, x0e)
        xs, ss = simulate_batch(theta, x0, self.seg.u, self.seg.dt, lag=self.lag, sens=sens)
        ym = xs[:, :, OUT_STATES].copy()
        ym[:, :, xp.OUT_E] -= theta[model.THETA_INDEX["e_offset"]]
        return ym, ss, dlag

    def hover_res(self, theta: np.ndarray) -> np.ndarray:
        """Measured minus model quasi-static Vs at each hover point, V (k,)."""
        if self.hover.size == 0:
            return np.zeros(0)
        t = {k: theta[i] for i, k in enumerate(model.THETA_FIELDS)}
        grav = t["g"] * (t["m_c"] * t["l_c"] - 2 * t["m_p"] * t["l_h"])
        vs, e, p, rate = self.hover.T
        # eq. (2b) at rest, with the restoring torque, the thrust curve and the turning arm
        return vs - hover_sum_voltage(t["Kf"], t["Kf2"], t["l_h"], grav, t["k_elev"],
                                      e + t["e_offset"], p, rate, t["k_cf"], t["J_e"])

    def prior_res(self, z: np.ndarray) -> np.ndarray:
        """Weighted residuals of the absolute references (hover Vs, IMU offset), (k,)."""
        th = self.theta_of(z)
        r = [self.w_hover * self.hover_res(th)]
        if self.w_off:
            r.append([self.w_off * (th[model.THETA_INDEX["e_offset"]] - self.off_ref)])
        return np.concatenate(r)

    def param_blocks(self, z: np.ndarray, jac: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
        """Residual blocks in the parameter space: ``[(r (k,), dr/dz (k, nf))]``.

        Rows that depend on the parameters alone (references, priors) enter the
        reduced normal equations directly (:func:`_normal`); a new kind of prior
        is one more block here. ``jac=False`` leaves the Jacobians empty.
        """
        rp = self.prior_res(z)
        if not jac:
            return [(rp, np.zeros((rp.size, 0)))]
        # a handful of rows: central differences in z
        jp = np.zeros((rp.size, self.nf))
        for j in range(self.nf):
            dz = np.zeros(self.nf)
            dz[j] = 1e-6
            jp[:, j] = (self.prior_res(z + dz) - self.prior_res(z - dz)) / 2e-6
        return [(rp, jp)]

    def evaluate(self, z: np.ndarray, x0e: np.ndarray, jac: bool) -> Evaluation:
        """Residuals and, with ``jac``, the Gauss-Newton blocks at (z, x0e).

        The streaming form: the native kernel folds every interval's Jacobian
        rows into per-segment blocks over [x0e, theta[FITTABLE]]; here they are
        mapped to [x0e, z] (the elevation offset and the motor lag through the
        initial state, the log scale through dtheta/dz). Memory O(nseg).
        """
        th = self.theta_of(z)
        x0, dlag = self._x0_true(th, x0e)
        blocks = self.param_blocks(z, jac)
        if not jac:
            r = shooting.shoot(self.data, th, x0, self.w, lag=self.lag)
            return Evaluation(r, blocks)
        n0 = shooting.N_X0
        nc = n0 + len(self.dirs)
        s0 = np.zeros((self.seg.n, self.nx, nc))
        s0[:, :n0, :n0] = np.eye(n0)
        # the true initial elevation is the encoder's plus the offset
        s0[:, model.State.E, n0 + FITTABLE.index("e_offset")] = 1.0
        if self.lag:
            s0[:, 6:8, n0 + FITTABLE.index("tau_m")] = dlag
        r, hh, gg = shooting.shoot(self.data, th, x0, self.w, lag=self.lag, dirs=self.dirs,
                                   s0=s0, sens=True)
        scale = np.concatenate([np.ones(n0), self.dtheta_dz(z)])
        hq = hh[:, self.cols][:, :, self.cols] * np.outer(scale, scale)
        gq = gg[:, self.cols] * scale
        return Evaluation(r, blocks, hq[:, :n0, :n0], hq[:, :n0, n0:], hq[:, n0:, n0:].sum(0),
                          gq[:, :n0], gq[:, n0:].sum(0))

    def residuals(self, z, x0e, jac: bool):
        """Dense residuals and, with ``jac``, the full Jacobian rows (the reference form).

        Returns r (nseg, M*3), rp and with ``jac`` also jx (nseg, M*3, 6),
        jz (nseg, M*3, nf), jp: every sensitivity stored, O(N nf) memory. The
        solver uses :meth:`evaluate`; this form checks it and is the baseline.
        """
        th = self.theta_of(z)
        ym, ss, dlag = self.model_outputs(th, x0e, jac)
        r = (self.seg.y - ym) * self.w  # (nseg, M, 3)
        rp = self.prior_res(z)
        if not jac:
            return r, rp
        nx = self.nx
        sy = ss[:, :, OUT_STATES, :]  # (nseg, M, 3, nx + N_THETA)
        jx = -self.w[None, None, :, None] * sy[..., :6]
        jt = sy[..., nx + self.idx].copy()
        for j, k in enumerate(self.free):
            if k == "e_offset":
                jt[..., j] += sy[..., model.State.E]  # through the initial true elevation
                jt[:, :, xp.OUT_E, j] -= 1.0  # the encoder reads e - e_offset
            elif k == "tau_m":
                jt[..., j] += np.einsum("smok,sk->smo", sy[..., 6:8], dlag)
        jz = -self.w[None, None, :, None] * jt * self.dtheta_dz(z)
        jp = np.vstack([j for _, j in self.param_blocks(z)])
        ns, m = r.shape[0], r.shape[1] * 3
        return (r.reshape(ns, m), rp, jx.reshape(ns, m, 6), jz.reshape(ns, m, self.nf), jp)


def _normal_dense(r, rp, jx, jz, jp):
    """Normal-equation blocks from the dense Jacobian rows of :meth:`_Problem.residuals`."""
    A = np.einsum("sij,sik->sjk", jx, jx)
    B = np.einsum("sij,sik->sjk", jx, jz)
    C = np.einsum("sij,sik->jk", jz, jz) + jp.T @ jp
    gx = np.einsum("sij,si->sj", jx, r)
    gz = np.einsum("sij,si->j", jz, r) + jp.T @ rp
    return A, B, C, gx, gz


def _normal(ev: Evaluation):
    """The normal equations' blocks ``(A, B, C, gx, gz)`` of an evaluation with Jacobians.

    A (nseg, 6, 6), B (nseg, 6, nf), gx (nseg, 6) per segment; C (nf, nf) and
    gz (nf,) shared, with every parameter-space block ``(r, J)`` added as
    ``J'J`` and ``J'r``.
    """
    C, gz = ev.C.copy(), ev.gz.copy()
    for r, j in ev.blocks:
        C += j.T @ j
        gz += j.T @ r
    return ev.A, ev.B, C, ev.gx, gz


def _schur(A, B, C, lam_x=None, lam_z=None):
    """Reduced matrix S = C - sum B' A^-1 B and the per-segment A^-1 B."""
    if lam_x is not None:
        A = A + lam_x
        C = C + lam_z
    ainv_b = np.linalg.solve(A, B)
    S = C - np.einsum("sji,sjk->ik", B, ainv_b)
    return S, ainv_b, A, C


def _step(A, B, C, gx, gz, lam, free):
    """The damped Gauss-Newton step over [x0e, z] with the z outside ``free`` held (dz = 0).

    Marquardt damping ``lam * diag`` on every block; the segment states are
    eliminated by the Schur complement (O(nseg) small solves). Returns dz (nf,)
    and the per-segment ``A^-1 gx`` (nseg, 6) and ``A^-1 B`` (nseg, 6, nf) that
    give ``dx = -(A^-1 gx + A^-1 B dz)``.
    """
    dA = np.maximum(np.einsum("sii->si", A), 1e-12)
    dC = np.maximum(np.diag(C), 1e-12)
    S, ainv_b, Al, _ = _schur(A, B, C, lam * dA[:, :, None] * np.eye(A.shape[1]),
                              lam * np.diag(dC))
    ainv_g = np.linalg.solve(Al, gx[..., None])[..., 0]
    rhs = gz - np.einsum("sji,sj->i", B, ainv_g)
    dz = np.zeros(gz.size)
    Sf = S[np.ix_(free, free)]
    try:
        dz[free] = -np.linalg.solve(Sf, rhs[free])
    except np.linalg.LinAlgError:
        dz[free] = -np.linalg.lstsq(Sf, rhs[free], rcond=None)[0]
    return dz, ainv_g, ainv_b


def _model_decrease(A, B, C, gx, gz, dx, dz) -> float:
    """Decrease of the Gauss-Newton model ``-(g'h + h'Hh / 2)`` along h = (dx, dz)."""
    hh = (np.einsum("si,sij,sj->", dx, A, dx) + 2.0 * np.einsum("si,sij,j->", dx, B, dz)
          + dz @ C @ dz)
    return -float(np.sum(gx * dx) + gz @ dz) - 0.5 * float(hh)


def _lm(prob: _Problem, z, x0e, say, lam: float = 1e-3):
    """Levenberg-Marquardt from (z, x0e) within the bounds of z, damping ``lam`` at first.

    Returns (z, x0e, iterations, converged, the evaluation with Jacobians at
    the end point, the last damping). A parameter on a bound whose step points
    out of the box is held there for that step (an active set, so the step is
    the model's minimizer on the face, not a clipped one). The damping follows
    the gain ratio of actual to predicted decrease (Nielsen's rule, Madsen,
    Nielsen & Tingleff 2004, eq. 3.16). Converged: the last step gained less
    than ``ftol`` (relative), or the next one is predicted to.
    """
    cfg = prob.cfg
    ev = prob.evaluate(z, x0e, True)
    if not ev.finite:
        raise SolverError("the fit diverged (non-finite residuals or sensitivities at its "
                          "start); fix some parameters (--free) or give a better start",
                          "diverged")
    cost = ev.cost
    nu = 2.0
    converged = False
    it = 0
    span = prob.zhi - prob.zlo
    for it in range(1, cfg.max_iter + 1):
        A, B, C, gx, gz = _normal(ev)
        first = True
        while True:
            free = np.ones(prob.nf, dtype=bool)
            for _ in range(prob.nf):
                dz, ainv_g, ainv_b = _step(A, B, C, gx, gz, lam, free)
                out = ((z <= prob.zlo + 1e-12 * span) & (dz < 0)) | \
                      ((z >= prob.zhi - 1e-12 * span) & (dz > 0))
                if not (out & free).any():
                    break
                free &= ~out
            z_new = np.clip(z + dz, prob.zlo, prob.zhi)
            clipped = not np.array_equal(z_new, z + dz)
            dz = z_new - z
            # the segment states' best response to the step actually taken
            dx = -(ainv_g + np.einsum("sij,j->si", ainv_b, dz))
            x_new = x0e + dx
            pred = _model_decrease(A, B, C, gx, gz, dx, dz)
            if first and not clipped and lam < 1e-2 and pred < cfg.ftol * cost:
                # the (mildly damped) model has no gain left above the tolerance:
                # this point is the minimum, and its Jacobian is at hand
                return z, x0e, it - 1, True, ev, lam
            first = False
            trial = prob.evaluate(z_new, x_new, False)
            c2 = trial.cost
            if c2 < cost and pred > 0:
                ev_new = prob.evaluate(z_new, x_new, True)
                # a point where the sensitivities overflow is no iterate: a failed step
                if ev_new.finite:
                    rho = (cost - c2) / pred
                    lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-9)
                    nu = 2.0
                    break
            lam *= nu
            nu *= 2.0
            if lam > 1e8:
                return z, x0e, it, True, ev, lam  # no descent direction left: a minimum
        rel = (cost - c2) / max(cost, 1e-300)
        z, x0e, cost = z_new, x_new, c2
        say(f"  iteration {it:2d}: cost {cost:.6g}, lambda {lam:.1e}")
        ev = ev_new
        if rel < cfg.ftol or np.max(np.abs(dz)) < 1e-10:
            converged = True
            break
    return z, x0e, it, converged, ev, lam


def _warm_states(prob: _Problem, warm: Solution | None) -> np.ndarray:
    """Segment states to start from: a previous solution's where a segment starts at the
    same sample of the same log (same measurement there), else the data's guess."""
    x0e = prob.seg.x0_guess.copy()
    if warm is None:
        return x0e
    old = warm.segments
    at = {(int(e), int(k)): i for i, (e, k) in enumerate(zip(old.exp, old.k0, strict=True))}
    e_off = warm.params.e_offset
    for i, (e, k) in enumerate(zip(prob.seg.exp, prob.seg.k0, strict=True)):
        j = at.get((int(e), int(k)))
        if j is not None and np.array_equal(old.y[j, 0], prob.seg.y[i, 0]):
            x0e[i] = warm.x0[j, :6]
            x0e[i, model.State.E] -= e_off  # the solution keeps true states
    return x0e


def solve(base: RigParams, exps: list[xp.Experiment], cfg: FitConfig | None = None, *,
          warm: Solution | None = None) -> Solution:
    """Fit the free parameters of ``base`` to the experiments.

    ``warm``: a previous solution on the same experiments; its segment states
    start the segments that begin where its own did (a refit with other free
    parameters then starts at the previous optimum).
    Raises ConfigError for an impossible request (unknown parameter, bounds,
    no usable data) and SolverError when the fit produces non-finite values.
    """
    t_start = time.perf_counter()
    cfg = cfg or FitConfig()
    say = cfg.progress or (lambda s: None)
    for seg_s in cfg.warm_segments:
        # continuation: short segments make a nearly convex problem whose solution
        # starts the longer segments inside their basin of attraction
        if seg_s >= cfg.segment_s:
            continue
        say(f"warm start on {seg_s} s segments")
        warm = solve(base, exps, replace(cfg, segment_s=seg_s, warm_segments=(), reweight=0,
                                         max_iter=min(cfg.max_iter, 30)), warm=warm)
        base = base.with_(**{k: getattr(warm.params, k) for k in cfg.free})
    prob = _Problem(base, exps, cfg)
    say(f"fitting {prob.nf} parameters {list(prob.free)} on {prob.seg.n} segments of "
        f"{cfg.segment_s} s from {len(exps)} log(s), {prob.hover.shape[0]} hover points")
    z = prob.z_of(prob.theta0)
    x0e = _warm_states(prob, warm)
    iters, conv, lam = 0, False, 1e-3
    for stage in range(1 + max(cfg.reweight, 0)):
        # a re-weighted stage starts next to the last minimum: with its damping,
        # unless that ended large (no step found), then afresh
        z, x0e, it, conv, ev, lam = _lm(prob, z, x0e, say, min(lam, 1e-3))
        iters += it
        r = ev.r
        if not (np.isfinite(r).all() and np.isfinite(z).all()):
            raise SolverError("identification diverged (non-finite residuals)", status="nan")
        if stage == max(cfg.reweight, 0):
            break
        # re-weight every channel by its residual scale (maximum likelihood for
        # Gaussian errors of unknown, per-channel variance)
        raw = r / prob.w
        prob.w = 1.0 / np.maximum(np.sqrt(np.mean(raw.reshape(-1, 3) ** 2, axis=0)), SIGMA_FLOOR)
        if prob.hover.size:
            hr = prob.hover_res(prob.theta_of(z))
            prob.w_hover = 1.0 / max(float(np.sqrt(np.mean(hr**2))), cfg.hover_sigma_min)
        scales = ", ".join(f"{s:.3g}" for s in 1 / prob.w)
        say(f"stage {stage + 1}: residual scales [{scales}] rad, "
            f"hover {1 / prob.w_hover:.3g} V")
    # the information matrix at the end point: the last stage's own evaluation
    A, B, C, _, _ = _normal(ev)
    S, _, _, _ = _schur(A, B, C)
    r, rp = ev.r.reshape(ev.r.shape[0], -1), ev.rp
    th = prob.theta_of(z)
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(r)) and np.all(np.isfinite(th))):
        raise SolverError("the fit diverged (non-finite residuals or information matrix); "
                          "fix some parameters (--free) or give a better start", "diverged")
    try:
        params = model.params_from_theta(th, base).with_(name=f"{base.name}-fit")
    except ConfigError as exc:
        raise SolverError(f"the fit ran to unphysical parameters ({exc}); the logs do not "
                          f"pin them: fix some (--free) or add other manoeuvres",
                          "unphysical") from None
    x0, _ = prob._x0_true(th, x0e)
    return Solution(params=params, free=prob.free, z=z, dtheta_dz=prob.dtheta_dz(z), info_z=S,
                    ssr=float(np.sum(r**2) + np.sum(rp**2)), n_res=int(r.size + rp.size),
                    n_par=int(prob.nf + x0e.size), sigma=1.0 / prob.w,
                    sigma_hover=1.0 / prob.w_hover, x0=x0,
                    residuals=(r.reshape(r.shape[0], -1, 3) / prob.w), hover_points=prob.hover,
                    hover_residuals=prob.hover_res(th),
                    z_bounds=np.column_stack([prob.zlo, prob.zhi]), iterations=iters,
                    converged=conv, seconds=time.perf_counter() - t_start, segments=prob.seg)
