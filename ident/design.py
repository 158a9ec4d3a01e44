"""Experiment design: reference plans for the rig's LQR+I loop that pin the weak parameters.

A plan is a sequence of equal segments, each holding a pitch reference
``p_ref`` and an elevation-rate reference ``e_dot_ref`` (the references of
the report's LQR+I, eq. 20), after a lead-in at zero. It is flown, on the
current model, in closed loop with the loop the rig already runs (any
:class:`hw.sim.Controller`, normally :class:`mpc.baseline.LQRI`), and scored
by the Fisher information the identification would draw from it
(:func:`information`): the multiple-shooting Jacobian of the encoder angles
with respect to the free parameters, from CasADi's forward sensitivities
(:func:`ident.shooting.simulate_batch`), with each segment's initial state
eliminated as the fit eliminates it (Schur complement, :mod:`ident.problem`).
Parameters are scaled as the fit's statistics scale them (relative for the
positive ones, :data:`ident.stats.LINEAR_SCALE` for the others), so the
criterion weighs a 10 % error in an inertia like a 0.1 rad error in the
elevation offset.

:func:`optimize` is a coordinate search over the segment levels: segment
by segment, every pair of levels from the candidate sets is flown and the
one that raises the criterion most while the predicted flight stays inside
the rig's limits (:class:`Limits`) is kept; a few sweeps. The criterion is
D-optimal (log det of the information, all directions) or E-optimal (its
smallest eigenvalue, the weakest direction).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from hw import model, sim
from hw import references as R
from hw.errors import ConfigError
from hw.log import Log
from hw.params import RigParams
from ident import experiment as xp
from ident.problem import LINEAR
from ident.shooting import simulate_batch
from ident.stats import LINEAR_SCALE

#: Candidate pitch reference levels, rad (both ways, within the LQR's linear range).
P_LEVELS = (-0.3, -0.15, 0.0, 0.15, 0.3)
#: Candidate elevation-rate reference levels, rad/s (a 2.5 s segment at 0.1 moves 0.25 rad).
E_DOT_LEVELS = (-0.1, -0.05, 0.0, 0.05, 0.1)
CRITERIA = ("D", "E")
OUT_STATES = (model.State.P, model.State.E, model.State.LAMBDA)


@dataclass(frozen=True)
class Limits:
    """The envelope a plan must stay in (predicted on the current model).

    p_max: |pitch|, rad; e_min/e_max: true elevation, rad (above the table,
    below the top stop); rate_max: |travel rate|, rad/s; sat_max: the
    fraction of samples any motor command may spend beyond its clamp (a 0.3 rad
    pitch step of the report's LQR+I saturates a motor for a few tenths of a second).
    """

    p_max: float = 0.6
    e_min: float = -0.4
    e_max: float = 0.4
    rate_max: float = 1.5
    sat_max: float = 0.1


@dataclass(frozen=True)
class Plan:
    """Piecewise-constant references: ``lead_s`` at zero, then one level pair per segment.

    p_levels (rad) and e_dot_levels (rad/s) have one entry per segment of seg_s seconds.
    """

    p_levels: tuple[float, ...]
    e_dot_levels: tuple[float, ...]
    seg_s: float = 2.5
    lead_s: float = 1.0

    def __post_init__(self):
        if len(self.p_levels) != len(self.e_dot_levels) or not self.p_levels:
            raise ConfigError(f"a plan needs as many pitch as elevation-rate levels (>= 1), "
                              f"got {len(self.p_levels)} and {len(self.e_dot_levels)}")
        if not (self.seg_s > 0 and self.lead_s >= 0):
            raise ConfigError(f"segment {self.seg_s} s and lead-in {self.lead_s} s must be "
                              f"positive")

    @property
    def n(self) -> int:
        return len(self.p_levels)

    @property
    def duration(self) -> float:
        return self.lead_s + self.n * self.seg_s

    def with_segment(self, i: int, p: float, e_dot: float) -> Plan:
        ps, es = list(self.p_levels), list(self.e_dot_levels)
        ps[i], es[i] = float(p), float(e_dot)
        return replace(self, p_levels=tuple(ps), e_dot_levels=tuple(es))

    def references(self) -> R.References:
        """The plan as reference profiles (steps at the segment starts)."""
        def profile(levels) -> R.Profile:
            prof, last = R.Profile(), 0.0
            for i, v in enumerate(levels):
                if v != last:
                    prof = prof + R.step(v - last, self.lead_s + i * self.seg_s)
                last = v
            return prof
        return R.References(p=profile(self.p_levels), e_dot=profile(self.e_dot_levels))

    def sample(self, dt: float = sim.PLANT_DT) -> tuple[np.ndarray, np.ndarray]:
        """(t (N,), [p_ref, e_dot_ref] (N, 2)) over the whole plan at ``dt``."""
        t = np.arange(int(round(self.duration / dt)) + 1) * dt
        r = self.references().sample(t)
        return t, r[:, [R.Ref.P, R.Ref.E_DOT]]


def part1_like(duration: float = 31.0, seg_s: float = 2.5, p_step: float = 0.15) -> Plan:
    """The lab's part-1 manoeuvre in this loop: pitch steps both ways, the elevation held.

    Pitch alternates 0, +p_step, 0, -p_step, ... per segment; e_dot_ref stays 0.
    """
    n = max(int(round((duration - 1.0) / seg_s)), 1)
    cycle = (0.0, p_step, 0.0, -p_step)
    return Plan(tuple(cycle[i % 4] for i in range(n)), (0.0,) * n, seg_s)


def fly(plan: Plan, plant: RigParams, loop, *, noise: float = 0.0, seed: int = 0,
        e0_true: float = 0.0) -> Log:
    """The plan flown in closed loop with ``loop`` on ``plant`` from hover at ``e0_true``.

    ``noise``: std of Gaussian encoder noise added to the logged angles, rad
    (0: the noise-free prediction). The Log is the simulator's (true states
    ``x_*``, commands, references).
    """
    cfg = sim.RunConfig(duration=plan.duration, references=plan.references(),
                        e0=e0_true - plant.e_offset, seed=seed, name="plan")
    log = sim.run(plant, loop, cfg)
    if noise > 0:
        rng = np.random.default_rng(20_000 + seed)
        sig = dict(log.signals)
        for k in ("p", "e", "lambda"):
            sig[k] = sig[k] + noise * rng.standard_normal(log.n)
        log = Log(log.t, sig, dict(log.units), dict(log.meta) | {"noise_rad": noise})
    return log


def within(log: Log, plant: RigParams, limits: Limits) -> tuple[bool, str]:
    """Whether a flown plan stays inside ``limits``; (ok, the first limit broken or "")."""
    x = {k: log[f"x_{k}"] for k in ("p", "e", "lambda_dot")}
    if not all(np.all(np.isfinite(v)) for v in x.values()):
        return False, "the flight diverged"
    if np.max(np.abs(x["p"])) > limits.p_max:
        return False, f"|pitch| {np.max(np.abs(x['p'])):.2f} rad > {limits.p_max}"
    if x["e"].min() < limits.e_min or x["e"].max() > limits.e_max:
        return False, (f"elevation [{x['e'].min():.2f}, {x['e'].max():.2f}] rad leaves "
                       f"[{limits.e_min}, {limits.e_max}]")
    if np.max(np.abs(x["lambda_dot"])) > limits.rate_max:
        return False, f"|travel rate| {np.max(np.abs(x['lambda_dot'])):.2f} rad/s > " \
                      f"{limits.rate_max}"
    u = log.matrix(["Vf", "Vb"])
    sat = float(np.mean(((u < plant.v_min) | (u > plant.v_max)).any(axis=1)))
    if sat > limits.sat_max:
        return False, f"motors beyond their clamp {100 * sat:.0f} % of the time"
    return True, ""


def param_scale(params: RigParams, free: tuple[str, ...]) -> np.ndarray:
    """Scale of each free parameter in the criterion: its value (relative) or LINEAR_SCALE."""
    return np.array([LINEAR_SCALE.get(k, 1.0) if k in LINEAR else abs(getattr(params, k))
                     for k in free])


def information(params: RigParams, log: Log, free: tuple[str, ...], *, seg_s: float = 2.0,
                sigma: float = 1e-3) -> np.ndarray:
    """Fisher information (nf, nf) of the scaled free parameters from one flown log.

    The identification's multiple-shooting residuals (encoder angles every
    STEPS samples over ``seg_s`` s segments of the usable samples) with
    noise ``sigma`` rad; the segment initial states (6 each, encoder
    coordinates) are nuisance, eliminated per segment. ``log`` must hold
    the true states (a simulated log, :func:`fly`); the sensitivities are
    taken at ``params``.
    """
    unknown = [k for k in free if k not in model.THETA_INDEX]
    if unknown or not free:
        raise ConfigError(f"cannot design for parameters {unknown or '(none)'}")
    ex = xp.from_log(log)
    seg = xp.segments([ex], seg_s)
    lag = model.has_lag(params)
    nx = model.nx_of(lag)
    states = np.column_stack([log[f"x_{n}"] for n in model.STATE_NAMES[:nx]])
    _, ss = simulate_batch(model.theta_of(params), states[seg.k0], seg.u, seg.dt, lag=lag,
                           sens=True)
    sy = ss[:, :, OUT_STATES, :]  # (nseg, M, 3, nx + N_THETA)
    jx = sy[..., :6]
    jt = sy[..., [nx + model.THETA_INDEX[k] for k in free]].copy()
    for j, k in enumerate(free):
        if k == "e_offset":
            # the fit's initial states are encoder elevations (true = encoder + e_offset),
            # and the encoder reads e - e_offset (as in ident.problem)
            jt[..., j] += sy[..., model.State.E]
            jt[:, :, xp.OUT_E, j] -= 1.0
        elif k == "tau_m" and lag:
            # the segments' lag states are run from the log's commands with tau_m
            eps = 1e-6 * params.tau_m
            hi = xp.lag_states(ex, params.tau_m + eps, params.v_min, params.v_max)[seg.k0]
            lo = xp.lag_states(ex, params.tau_m - eps, params.v_min, params.v_max)[seg.k0]
            jt[..., j] += np.einsum("smok,sk->smo", sy[..., 6:8], (hi - lo) / (2 * eps))
    ns = jx.shape[0]
    jx = jx.reshape(ns, -1, 6) / sigma
    jt = jt.reshape(ns, -1, len(free)) * param_scale(params, free) / sigma
    a = np.einsum("sij,sik->sjk", jx, jx) + 1e-12 * np.eye(6)
    b = np.einsum("sij,sik->sjk", jx, jt)
    c = np.einsum("sij,sik->jk", jt, jt)
    return c - np.einsum("sji,sjk->ik", b, np.linalg.solve(a, b))


def criterion(info: np.ndarray, kind: str = "D") -> float:
    """D: log det of the information; E: its smallest eigenvalue (larger is better)."""
    ev = np.linalg.eigvalsh((info + info.T) / 2)
    if kind == "D":
        return float(np.sum(np.log(np.maximum(ev, 1e-300))))
    if kind == "E":
        return float(ev[0])
    raise ConfigError(f"unknown criterion {kind!r}; choose one of {CRITERIA}")


def relative_sd(info: np.ndarray) -> np.ndarray:
    """Predicted standard deviation of each scaled parameter (nf,), sqrt diag of the inverse."""
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(info)
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


@dataclass(frozen=True)
class Evaluation:
    """One plan flown on the model: feasible, why not, the criterion and the information."""

    plan: Plan
    ok: bool
    reason: str
    value: float
    info: np.ndarray
    log: Log


def evaluate(plan: Plan, params: RigParams, loop, free: tuple[str, ...], *,
             kind: str = "D", limits: Limits = Limits(), sigma: float = 1e-3) -> Evaluation:
    """Fly ``plan`` on ``params`` with ``loop`` and score it (``value`` -inf when infeasible)."""
    log = fly(plan, params, loop)
    ok, why = within(log, params, limits)
    if not ok:
        return Evaluation(plan, False, why, -math.inf, np.zeros((len(free),) * 2), log)
    info = information(params, log, free, sigma=sigma)
    return Evaluation(plan, True, "", criterion(info, kind), info, log)


@dataclass(frozen=True)
class Design:
    """Result of :func:`optimize`: the start and the designed plan, evaluated."""

    free: tuple[str, ...]
    kind: str
    start: Evaluation
    best: Evaluation
    evaluations: int

    def summary(self) -> dict:
        sd0, sd1 = relative_sd(self.start.info), relative_sd(self.best.info)
        return {"criterion": self.kind, "free": list(self.free),
                "duration_s": self.best.plan.duration, "segment_s": self.best.plan.seg_s,
                "p_ref_rad": list(self.best.plan.p_levels),
                "e_dot_ref_rad_s": list(self.best.plan.e_dot_levels),
                "value": {"start": self.start.value, "designed": self.best.value},
                "predicted_scaled_sd": {k: {"start": float(a), "designed": float(b)}
                                        for k, a, b in zip(self.free, sd0, sd1, strict=True)},
                "envelope": coverage(self.best.log), "evaluations": self.evaluations}


def coverage(log: Log) -> dict:
    """What a flight spans: true elevation range, pitch both ways, travel rates."""
    e, p, r = log["x_e"], log["x_p"], np.abs(log["x_lambda_dot"])
    return {"elevation_rad": [float(e.min()), float(e.max())],
            "pitch_rad": [float(p.min()), float(p.max())],
            "travel_rate_max_rad_s": float(r.max())}


def optimize(params: RigParams, loop, free: tuple[str, ...], *, start: Plan | None = None,
             kind: str = "D", p_levels=P_LEVELS, e_dot_levels=E_DOT_LEVELS,
             limits: Limits = Limits(), sweeps: int = 2, sigma: float = 1e-3,
             progress: Callable[[str], None] | None = None) -> Design:
    """Coordinate search for the plan of ``start``'s length that maximizes the criterion.

    ``start`` (default :func:`part1_like`) must be feasible. Each sweep visits
    every segment and tries every pair of ``p_levels`` x ``e_dot_levels``
    there, keeping the best feasible improvement. Raises ConfigError when
    the start leaves the limits.
    """
    if kind not in CRITERIA:
        raise ConfigError(f"unknown criterion {kind!r}; choose one of {CRITERIA}")
    plan = start or part1_like()
    first = evaluate(plan, params, loop, free, kind=kind, limits=limits, sigma=sigma)
    if not first.ok:
        raise ConfigError(f"the start plan leaves the rig's limits on the model: {first.reason}")
    best, n_eval = first, 1
    pairs = list(itertools.product(p_levels, e_dot_levels))
    for sweep in range(sweeps):
        improved = False
        for i in range(plan.n):
            for p, ed in pairs:
                cand = best.plan.with_segment(i, p, ed)
                if cand == best.plan:
                    continue
                ev = evaluate(cand, params, loop, free, kind=kind, limits=limits, sigma=sigma)
                n_eval += 1
                if ev.ok and ev.value > best.value + 1e-9 * abs(best.value):
                    best, improved = ev, True
            if progress:
                progress(f"sweep {sweep + 1}, segment {i + 1}/{plan.n}: criterion "
                         f"{best.value:.4g} ({n_eval} flights)")
        if not improved:
            break
    return Design(tuple(free), kind, first, best, n_eval)


@dataclass(frozen=True)
class Benefit:
    """A plan's benefit on a known rig: two fits, one from each flight, compared.

    widths: {param: (start width, designed width)} of the 95 % intervals
    (natural units); held_out: {"start"/"designed": (3,) 0.5 s change fit %
    on the held-out logs}; results: the two FitResults; design: the Design.
    """

    widths: dict[str, tuple[float, float]]
    held_out: dict[str, np.ndarray]
    results: dict
    design: Design

    def as_dict(self) -> dict:
        return {"ci95_width": {k: {"start": a, "designed": b} for k, (a, b)
                               in self.widths.items()},
                "held_out_ahead_change": {k: dict(zip(xp.OUT_NAMES, v.tolist(), strict=True))
                                          for k, v in self.held_out.items()},
                "plan": self.design.summary()}


def benefit(truth: RigParams, rig: RigParams, make_loop: Callable[[RigParams], object],
            held_out: list, *, structure: str, start: Plan | None = None,
            noise: float = 1e-3, kind: str = "D", sweeps: int = 1, limits: Limits = Limits(),
            max_iter: int = 40, progress: Callable[[str], None] | None = None) -> Benefit:
    """The designed experiment's benefit on a rig whose truth is known (the synthetic rig).

    1. ``start`` (default :func:`part1_like`) is flown on ``truth`` with the
       rig's loop ``make_loop(rig)`` (``rig`` a RigParams, the nominal model the
       loop was designed on), and fitted from ``rig`` with ``structure``;
    2. a plan of the same length is designed on that fit for the same loop,
       flown on ``truth`` and fitted;
    3. both fits' 95 % intervals and their held-out 0.5 s change fit on
       ``held_out`` (Experiments or Logs of other sessions) are returned.

    Fits are not pruned, so both report every parameter of ``structure``.
    """
    from ident import fitting, metrics, problem

    cfg = problem.FitConfig(max_iter=max_iter, progress=None)
    start = start or part1_like()
    loop = make_loop(rig)
    log_a = fly(start, truth, loop, noise=noise, seed=1)
    fit_a = fitting.fit([log_a], rig, cfg, structure=structure, prune=False)
    free = tuple(fit_a.solution.free)
    if progress:
        progress(f"fitted the start plan's flight: designing on {fit_a.params.name}")
    des = optimize(fit_a.params, loop, free, start=start, kind=kind, limits=limits,
                   sweeps=sweeps, sigma=max(noise, 1e-6), progress=progress)
    log_b = fly(des.best.plan, truth, loop, noise=noise, seed=2)
    fit_b = fitting.fit([log_b], rig, cfg, structure=structure, prune=False)
    wa = {p.name: p.ci_high - p.ci_low for p in fit_a.stats.params}
    wb = {p.name: p.ci_high - p.ci_low for p in fit_b.stats.params}
    exps = fitting.experiments(held_out)
    held = {"start": metrics.pooled_fit(fit_a.params, exps).ahead_change,
            "designed": metrics.pooled_fit(fit_b.params, exps).ahead_change}
    return Benefit({k: (float(wa[k]), float(wb.get(k, np.nan))) for k in wa}, held,
                   {"start": fit_a, "designed": fit_b}, des)
