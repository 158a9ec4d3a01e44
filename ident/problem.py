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
from ident import prior as pri
from ident import shooting
from ident.shooting import simulate_batch

DEFAULT_FREE: tuple[str, ...] = ("Kf", "J_p", "J_e", "J_lambda", "e_offset",
                                 "d_p", "d_e", "d_lambda")
#: Parameters the fit can free (the others are geometry, masses and the clamp).
FITTABLE: tuple[str, ...] = DEFAULT_FREE + ("tau_m", "k_pitch", "c_p", "c_e", "c_lambda",
                                            "k_elev", "k_cf", "Kf2", "J_xz", "p_tilt", "k_rev",
                                            "k_flap")
#: Fitted on a linear scale (may be zero or negative: offsets, the restoring
#: torque, and damping/friction terms whose absence is a physical answer);
#: all others (Kf, inertias, lag) are positive and fitted in log space.
LINEAR = frozenset({"e_offset", "k_pitch", "d_p", "d_e", "d_lambda", "c_p", "c_e", "c_lambda",
                    "k_elev", "k_cf", "Kf2", "J_xz", "p_tilt", "k_rev", "k_flap"})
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
            "k_cf": (0.0, 0.99 * base.J_lambda / base.J_e),
            "J_xz": (-0.3 * je, 0.3 * je), "p_tilt": (-0.3, 0.3), "k_rev": (0.0, 1.5),
            "k_flap": (-0.2, 0.2)}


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
    prior: a :class:`ident.prior.Prior` makes the fit a maximum a posteriori
    estimate (None: maximum likelihood, the logs alone).
    session_offsets: each session (``meta["session"]`` of the experiments)
    gets its own e_offset, since the encoders are zeroed at every start; the
    physics is shared. segment_stride_s: spacing of the segment starts, s
    (None = back to back; larger subsamples the logs for a quick fit).
    effective_samples: weight each channel by its effective number of
    independent samples (lag-1 autocorrelation of the residuals, AR(1)), so
    that model-error residuals sampled every 10 ms do not drown the hover,
    IMU and prior rows; the covariance then uses these weights as the noise
    model.
    drop_inconsistent: leave out the logs whose commands contradict their
    motion (:mod:`ident.consistency`); they are listed in the result.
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
    prior: pri.Prior | None = None
    session_offsets: bool = False
    segment_stride_s: float | None = None
    effective_samples: bool = True
    drop_inconsistent: bool = True
    progress: Callable[[str], None] | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Solution:
    """Raw result of the solver (statistics come from :mod:`ident.stats`).

    params: fitted RigParams; free names; z (nf,) transformed estimate;
    dtheta_dz (nf,); info_z (nf, nf) reduced Gauss-Newton information of the
    weighted residuals (segment states eliminated); sigma per output channel
    (3,) rad and hover (V); x0 (nseg, nx) fitted segment initial states;
    residuals (nseg, M, 3) unweighted; hover_points (k, 4); n_res, n_par.
    sessions: the session names; session_offsets: e_offset per session, rad
    (all equal to params.e_offset without per-session offsets); info_sources:
    the reduced information (nf, nf) of each source of rows ("data" the
    encoder angles, "hover", "imu", "prior", "consistency"), summing to
    info_z; noise_calibrated: the weights are the fitted noise model
    (covariance without the s^2 scale); samples_per_independent (3,) the
    AR(1) variance inflation of each channel's weight.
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
    sessions: tuple[str, ...] = ("",)
    session_offsets: dict[str, float] = field(default_factory=dict)
    info_sources: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    noise_calibrated: bool = False
    samples_per_independent: np.ndarray = field(default_factory=lambda: np.ones(3))
    prior: pri.Prior | None = None

    def start_extra(self) -> dict[str, float]:
        """Start values of the per-session offsets (``e_offset@session``) for a refit."""
        return {k: self.session_offsets[k.split("@", 1)[1]] for k in self.free if "@" in k}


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
        start.update({k: v for k, v in cfg.start.items() if "@" not in k})
        self.start_extra = {k: v for k, v in cfg.start.items() if "@" in k}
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
        # The fit runs without the mechanical stops (hw.model.stop_accel): the samples
        # on the table are cut (ident.experiment.REST_MARGIN), and while e_offset is
        # still far from its value a stop in true elevation would act inside the
        # logged range and trap the solver in a wrong basin. The result keeps the
        # base's stops (they are geometry, not fitted).
        self.theta0[model.THETA_INDEX["k_stop"]] = 0.0
        for k, a, b in zip(self.free, lo, hi, strict=True):
            v = start[k]
            if not (a <= v <= b):
                raise ConfigError(f"start value of {k} = {v} lies outside its bounds [{a}, {b}]")
        self.seg = xp.segments(exps, cfg.segment_s, stride_s=cfg.segment_stride_s)
        self.nx = model.nx_of(self.lag)
        # sessions: each may get its own e_offset (a nuisance term of the fit)
        names = [str(ex.meta.get("session", "")) for ex in exps]
        self.sessions = tuple(dict.fromkeys(names))
        exp_sess = np.array([self.sessions.index(n) for n in names])
        self.seg_sess = exp_sess[self.seg.exp]
        # each session's encoder reading at rest (NaN when no log starts on the table)
        rest = np.array([float(ex.meta.get("e_rest", np.nan)) for ex in exps])
        self.rest = np.array([_nanmean(rest[exp_sess == i]) for i in range(len(self.sessions))])
        self.nphys = len(self.free)
        extra = ()
        if cfg.session_offsets and "e_offset" in self.free and len(self.sessions) > 1:
            extra = tuple(f"e_offset@{s}" for s in self.sessions[1:])
            j = self.free.index("e_offset")
            lo = np.concatenate([lo, np.full(len(extra), lo[j])])
            hi = np.concatenate([hi, np.full(len(extra), hi[j])])
            self.is_log = np.concatenate([self.is_log, np.zeros(len(extra), bool)])
        self.free = self.free + extra
        if not extra:  # one offset for every session: every segment reads slot 0
            exp_sess = np.zeros_like(exp_sess)
            self.seg_sess = exp_sess[self.seg.exp]
        self.zlo = np.where(self.is_log, np.log(np.maximum(lo, 1e-300)), lo)
        self.zhi = np.where(self.is_log, np.log(hi), hi)
        nf = len(self.free)
        self.nf = nf
        hp = [xp.hover_points(ex, self.base) for ex in exps] if cfg.hover else []
        self.hover = np.vstack(hp) if hp else np.zeros((0, 4))
        self.hover_sess = (np.concatenate([np.full(h.shape[0], exp_sess[i])
                                           for i, h in enumerate(hp)]).astype(int)
                           if hp else np.zeros(0, int))
        self.prior = cfg.prior
        self.jp_anchor = point_mass_inertias(base.l_c, base.l_h, base.l_p, base.m_p,
                                             base.m_c)[0]
        self.is_log_of = {k: k not in LINEAR for k in FITTABLE}
        self.w = np.ones(3) / 0.01
        self.w_hover = 1.0 / 0.2
        self.w_off = 0.0 if cfg.offset_ref is None else 1.0 / max(cfg.offset_ref[1], 1e-4)
        self.off_ref = 0.0 if cfg.offset_ref is None else cfg.offset_ref[0]
        self.data = shooting.SegmentData.of(self.seg.u, self.seg.y, self.seg.dt)
        # sensitivity columns of the native kernel: the segment state, then every
        # fittable parameter (one compiled kernel for every free set)
        self.dirs = tuple(model.THETA_INDEX[k] for k in FITTABLE)
        self.session_cols = self._session_cols()
        self._lag_cache: tuple | None = None

    def _session_cols(self) -> list[np.ndarray]:
        """Per session: the kernel column of each of [x0e, z] (n0 + nf,).

        The kernel's columns are [x0e (N_X0), theta[FITTABLE]] and one zero
        column past them (index n0 + len(FITTABLE)). Session 0 reads its offset
        as ``e_offset``; session i > 0 as ``e_offset@<name>`` (z index
        nphys + i - 1); a session's segments see no other session's offset.
        """
        n0 = shooting.N_X0
        zero = n0 + len(FITTABLE)
        k_off = n0 + FITTABLE.index("e_offset")
        phys = [n0 + FITTABLE.index(k) for k in self.free[:self.nphys]]
        n_extra = self.nf - self.nphys
        out = []
        for si in range(1 + n_extra):
            cols = list(range(n0)) + phys
            if si > 0:
                cols[n0 + self.free.index("e_offset")] = zero
            cols += [k_off if si == j + 1 else zero for j in range(n_extra)]
            out.append(np.array(cols))
        return out

    # --- parameter transforms -------------------------------------------------------
    def z_of(self, theta: np.ndarray) -> np.ndarray:
        off = theta[model.THETA_INDEX["e_offset"]]
        v = np.concatenate([theta[self.idx], [self.start_extra.get(k, off)
                                              for k in self.free[self.nphys:]]])
        return np.where(self.is_log, np.log(np.where(self.is_log, v, 1.0)), v)

    def theta_of(self, z: np.ndarray) -> np.ndarray:
        th = self.theta0.copy()
        n = self.nphys
        th[self.idx] = np.where(self.is_log[:n], np.exp(z[:n]), z[:n])
        return th

    def offsets(self, z: np.ndarray) -> np.ndarray:
        """e_offset of each session, rad (nsess,)."""
        base = self.theta_of(z)[model.THETA_INDEX["e_offset"]]
        out = np.full(len(self.sessions), base)
        out[1:1 + self.nf - self.nphys] = z[self.nphys:]
        return out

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

    def _x0_true(self, z: np.ndarray, x0e: np.ndarray):
        """Segment initial true states (nseg, nx) and d lag0 / d tau (nseg, 2)."""
        theta = self.theta_of(z)
        x0 = np.zeros((self.seg.n, self.nx))
        x0[:, :6] = x0e
        x0[:, model.State.E] += self.offsets(z)[self.seg_sess]
        dlag = np.zeros((self.seg.n, 2))
        if self.lag:
            ti = model.THETA_INDEX
            x0[:, 6:8], dlag = self._lag0(theta[ti["tau_m"]], theta[ti["v_min"]],
                                          theta[ti["v_max"]])
        return x0, dlag

    def model_outputs(self, z: np.ndarray, x0e: np.ndarray, sens: bool):
        theta = self.theta_of(z)
        x0, dlag = self._x0_true(z, x0e)
        xs, ss = simulate_batch(theta, x0, self.seg.u, self.seg.dt, lag=self.lag, sens=sens)
        ym = xs[:, :, OUT_STATES].copy()
        ym[:, :, xp.OUT_E] -= self.offsets(z)[self.seg_sess][:, None]
        return ym, ss, dlag

    def hover_res(self, z: np.ndarray) -> np.ndarray:
        """Measured minus model quasi-static Vs at each hover point, V (k,)."""
        if self.hover.size == 0:
            return np.zeros(0)
        theta = self.theta_of(z)
        t = {k: theta[i] for i, k in enumerate(model.THETA_FIELDS)}
        grav = t["g"] * (t["m_c"] * t["l_c"] - 2 * t["m_p"] * t["l_h"])
        vs, e, p, rate = self.hover.T
        off = self.offsets(z)[self.hover_sess]
        # eq. (2b) at rest, with the restoring torque, the thrust curve and the turning arm
        mod = hover_sum_voltage(t["Kf"], t["Kf2"], t["l_h"], grav, t["k_elev"],
                                e + off, p, rate, t["k_cf"], t["J_e"], t["J_xz"], t["p_tilt"])
        # where no positive voltage holds the arm at these parameters, the model says 0 V
        # (a finite residual that pulls away from such parameters, instead of a NaN)
        return vs - np.nan_to_num(mod, nan=0.0)

    def prior_rows(self, z: np.ndarray) -> tuple[np.ndarray, list[str]]:
        """The rows beside the encoder angles, weighted, and the source of each."""
        hr = self.w_hover * self.hover_res(z)
        r, src = list(hr), ["hover"] * hr.size
        offs = self.offsets(z)
        if self.w_off:
            # the accelerometer sees the true elevation at rest: it pins every session's offset
            r += list(self.w_off * (offs - self.off_ref))
            src += ["imu"] * offs.size
        if self.prior is not None:
            pr, ps = pri.rows(self.prior, self.theta_of(z), self.free[:self.nphys],
                              self.is_log_of, offs, self.rest, self.jp_anchor)
            r += pr
            src += ps
        return np.asarray(r, dtype=float), src

    def prior_res(self, z: np.ndarray) -> np.ndarray:
        """Weighted residuals beside the encoder angles (hover Vs, IMU offset, prior), (k,)."""
        return self.prior_rows(z)[0]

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
        initial state, the log scale through dtheta/dz). With per-session
        offsets each segment runs with its session's ``e_offset`` and its offset
        column goes to that session's z. Memory O(nseg).
        """
        th = self.theta_of(z)
        x0, dlag = self._x0_true(z, x0e)
        blocks = self.param_blocks(z, jac)
        th_run = th
        if self.nf > self.nphys:  # one e_offset per session: one parameter set per segment
            th_run = np.tile(th, (self.seg.n, 1))
            th_run[:, model.THETA_INDEX["e_offset"]] = self.offsets(z)[self.seg_sess]
        if not jac:
            r = shooting.shoot(self.data, th_run, x0, self.w, lag=self.lag)
            return Evaluation(r, blocks)
        n0 = shooting.N_X0
        nc = n0 + len(self.dirs)
        s0 = np.zeros((self.seg.n, self.nx, nc))
        s0[:, :n0, :n0] = np.eye(n0)
        # the true initial elevation is the encoder's plus the offset
        s0[:, model.State.E, n0 + FITTABLE.index("e_offset")] = 1.0
        if self.lag:
            s0[:, 6:8, n0 + FITTABLE.index("tau_m")] = dlag
        r, hh, gg = shooting.shoot(self.data, th_run, x0, self.w, lag=self.lag, dirs=self.dirs,
                                   s0=s0, sens=True)
        scale = np.concatenate([np.ones(n0), self.dtheta_dz(z)])
        nz = n0 + self.nf
        hq = np.empty((self.seg.n, nz, nz))
        gq = np.empty((self.seg.n, nz))
        # a zero column for the z a segment does not see (another session's offset)
        hh = np.pad(hh, ((0, 0), (0, 1), (0, 1)))
        gg = np.pad(gg, ((0, 0), (0, 1)))
        for si, cols in enumerate(self.session_cols):
            m = self.seg_sess == si
            if m.any():
                hq[m] = hh[m][:, cols][:, :, cols]
                gq[m] = gg[m][:, cols]
        hq *= np.outer(scale, scale)
        gq *= scale
        return Evaluation(r, blocks, hq[:, :n0, :n0], hq[:, :n0, n0:], hq[:, n0:, n0:].sum(0),
                          gq[:, :n0], gq[:, n0:].sum(0))

    def residuals(self, z, x0e, jac: bool):
        """Dense residuals and, with ``jac``, the full Jacobian rows (the reference form).

        Returns r (nseg, M*3), rp and with ``jac`` also jx (nseg, M*3, 6),
        jz (nseg, M*3, nf), jp: every sensitivity stored, O(N nf) memory. The
        solver uses :meth:`evaluate`; this form checks it and is the baseline.
        """
        ym, ss, dlag = self.model_outputs(z, x0e, jac)
        r = (self.seg.y - ym) * self.w  # (nseg, M, 3)
        rp = self.prior_res(z)
        if not jac:
            return r, rp
        nx = self.nx
        sy = ss[:, :, OUT_STATES, :]  # (nseg, M, 3, nx + N_THETA)
        jx = -self.w[None, None, :, None] * sy[..., :6]
        jt = np.zeros(sy.shape[:3] + (self.nf,))
        jt[..., :self.nphys] = sy[..., nx + self.idx]
        # an offset moves the initial true elevation, and the encoder reads e - e_offset
        d_off = sy[..., model.State.E].copy()
        d_off[:, :, xp.OUT_E] -= 1.0
        sess_cols = [self.free.index("e_offset")] if "e_offset" in self.free else []
        sess_cols += list(range(self.nphys, self.nf))
        for s_i, j in enumerate(sess_cols):
            jt[..., j] += d_off * (self.seg_sess == s_i)[:, None, None]
        for j, k in enumerate(self.free):
            if k == "tau_m":
                jt[..., j] += np.einsum("smok,sk->smo", sy[..., 6:8], dlag)
        jz = -self.w[None, None, :, None] * jt * self.dtheta_dz(z)
        jp = np.vstack([j for _, j in self.param_blocks(z)])
        ns, m = r.shape[0], r.shape[1] * 3
        return (r.reshape(ns, m), rp, jx.reshape(ns, m, 6), jz.reshape(ns, m, self.nf), jp)


def _nanmean(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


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


#: With calibrated weights (one unit of cost = half a chi-square unit), a step
#: that lowers the cost by less than this is statistically nothing: the
#: estimate is within ~0.15 standard deviations of the minimum.
CHI2_TOL = 0.01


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


def _lm(prob: _Problem, z, x0e, say, lam: float = 1e-3, abs_tol: float = 0.0):
    """Levenberg-Marquardt from (z, x0e) within the bounds of z, damping ``lam`` at first.

    Returns (z, x0e, iterations, converged, the evaluation with Jacobians at
    the end point, the last damping). A parameter on a bound whose step points
    out of the box is held there for that step (an active set, so the step is
    the model's minimizer on the face, not a clipped one). The damping follows
    the gain ratio of actual to predicted decrease (Nielsen's rule, Madsen,
    Nielsen & Tingleff 2004, eq. 3.16). Converged: the last step gained less
    than ``ftol`` (relative) or less than ``abs_tol`` (absolute: with calibrated
    weights, :data:`CHI2_TOL`), or the next one is predicted to.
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
        small = cost - c2 < abs_tol
        z, x0e, cost = z_new, x_new, c2
        say(f"  iteration {it:2d}: cost {cost:.6g}, lambda {lam:.1e}")
        ev = ev_new
        if rel < cfg.ftol or small or np.max(np.abs(dz)) < 1e-10:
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
    for i, (e, k) in enumerate(zip(prob.seg.exp, prob.seg.k0, strict=True)):
        j = at.get((int(e), int(k)))
        if j is not None and np.array_equal(old.y[j, 0], prob.seg.y[i, 0]):
            x0e[i] = warm.x0[j, :6]
            # the solution keeps true states: back to encoder ones with the segment's offset
            sess = str(prob.exps[int(e)].meta.get("session", ""))
            x0e[i, model.State.E] -= warm.session_offsets.get(sess, warm.params.e_offset)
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
        cfg = replace(cfg, start=cfg.start | warm.start_extra())
    prob = _Problem(base, exps, cfg)
    say(f"fitting {prob.nf} parameters {list(prob.free)} on {prob.seg.n} segments of "
        f"{cfg.segment_s} s from {len(exps)} log(s), {prob.hover.shape[0]} hover points")
    z = prob.z_of(prob.theta0)
    x0e = _warm_states(prob, warm)
    iters, conv, lam = 0, False, 1e-3
    kappa = np.ones(3)
    for stage in range(1 + max(cfg.reweight, 0)):
        calibrated = stage > 0 and cfg.effective_samples
        # a re-weighted stage starts next to the last minimum: with its damping,
        # unless that ended large (no step found), then afresh
        z, x0e, it, conv, ev, lam = _lm(prob, z, x0e, say, min(lam, 1e-3),
                                        CHI2_TOL if calibrated else 0.0)
        iters += it
        r = ev.r
        if not (np.isfinite(r).all() and np.isfinite(z).all()):
            raise SolverError("identification diverged (non-finite residuals)", status="nan")
        if stage == max(cfg.reweight, 0):
            break
        # re-weight every channel by its residual scale (maximum likelihood for
        # Gaussian errors of unknown, per-channel variance)
        raw = r / prob.w  # (nseg, M, 3)
        sd = np.maximum(np.sqrt(np.mean(raw.reshape(-1, 3) ** 2, axis=0)), SIGMA_FLOOR)
        if cfg.effective_samples:
            kappa = variance_inflation(raw)
        prob.w = 1.0 / (sd * np.sqrt(kappa))
        if prob.hover.size:
            hr = prob.hover_res(z)
            prob.w_hover = 1.0 / max(float(np.sqrt(np.mean(hr**2))), cfg.hover_sigma_min)
        scales = ", ".join(f"{s:.3g}" for s in sd)
        say(f"stage {stage + 1}: residual scales [{scales}] rad, "
            f"hover {1 / prob.w_hover:.3g} V, samples per independent one "
            f"[{', '.join(f'{k:.0f}' for k in kappa)}]")
    # the information matrix at the end point: the last stage's own evaluation
    A, B, C, _, _ = _normal(ev)
    jp = np.vstack([j for _, j in ev.blocks])
    S, _, _, _ = _schur(A, B, C)
    r, rp = ev.r.reshape(ev.r.shape[0], -1), ev.rp
    th = prob.theta_of(z)
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(r)) and np.all(np.isfinite(th))):
        raise SolverError("the fit diverged (non-finite residuals or information matrix); "
                          "fix some parameters (--free) or give a better start", "diverged")
    try:
        params = model.params_from_theta(th, base).with_(name=f"{base.name}-fit",
                                                          k_stop=base.k_stop)
    except ConfigError as exc:
        weak = pri.weakest(S, prob.free)
        raise SolverError(f"the fit ran to unphysical parameters ({exc}); the logs do not "
                          f"pin {weak}: add logs with {pri.manoeuvres(weak)}, or give a prior "
                          f"(--prior on) or fix some (--free)", "unphysical") from None
    _, src = prob.prior_rows(z)
    src = np.asarray(src)
    info = {k: jp[src == k].T @ jp[src == k] for k in dict.fromkeys(src.tolist())}
    info = {"data": S - sum(info.values(), np.zeros_like(S))} | info
    x0, _ = prob._x0_true(z, x0e)
    offs = prob.offsets(z)
    return Solution(params=params, free=prob.free, z=z, dtheta_dz=prob.dtheta_dz(z), info_z=S,
                    ssr=float(np.sum(r**2) + np.sum(rp**2)), n_res=int(r.size + rp.size),
                    n_par=int(prob.nf + x0e.size), sigma=1.0 / (prob.w * np.sqrt(kappa)),
                    sigma_hover=1.0 / prob.w_hover, x0=x0,
                    residuals=(r.reshape(r.shape[0], -1, 3) / prob.w), hover_points=prob.hover,
                    hover_residuals=prob.hover_res(z),
                    z_bounds=np.column_stack([prob.zlo, prob.zhi]), iterations=iters,
                    converged=conv, seconds=time.perf_counter() - t_start, segments=prob.seg,
                    sessions=prob.sessions,
                    session_offsets=dict(zip(prob.sessions, offs.tolist(), strict=True)),
                    info_sources=info,
                    noise_calibrated=cfg.effective_samples and cfg.reweight > 0,
                    samples_per_independent=kappa,
                    prior=cfg.prior)


def variance_inflation(res: np.ndarray, cap: float = 1000.0) -> np.ndarray:
    """Samples per independent one of each channel, (3,): the AR(1) factor (1 + rho) / (1 - rho).

    res (nseg, M, 3) residuals; rho their lag-1 autocorrelation pooled over the
    segments (never across a boundary). White noise gives 1; model error,
    smooth over the 10 ms sampling, gives hundreds.
    """
    num = np.sum(res[:, 1:] * res[:, :-1], axis=(0, 1))
    den = np.maximum(np.sum(res * res, axis=(0, 1)), 1e-300)
    rho = np.clip(num / den, 0.0, 1.0 - 1.0 / cap)
    return np.clip((1.0 + rho) / (1.0 - rho), 1.0, cap)
