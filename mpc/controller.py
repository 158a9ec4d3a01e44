"""The MPC as a :class:`hw.sim.Controller`: one QP per 2 ms loop step.

Each step: the integral states (eq. 20) and the steady-state target for
the reference give the initial deviation dz_0; the QP of :mod:`mpc.qp` is
updated and solved warm-started; the plan's first move is applied. The
solver status is read every step. On a failed or capped solve the step
falls back, in order, to the previous plan shifted to the current time
(while it still covers it), then to the LQR input u = u_ref - K dz_0 (the
K of :func:`mpc.design.build`, the law the unconstrained MPC reproduces),
clamped to the motor limits; with no usable state, to the hover voltages. A
plan that predicts the rig beyond its stops (a soft-limit violation larger
than the room between the soft limit and the stop) counts as a failed solve
(:attr:`Cause.DIVERGED`). The reference is shaped to the design's envelope
first (:mod:`mpc.envelope`). Every step
is timed (update + solve + read) and every fallback is counted by cause;
:meth:`MpcController.stats` returns them. :meth:`step` never raises.

Integral action uses conditional integration: the integrators hold while
the first move sits on a motor clamp or a soft limit binds anywhere in the
plan, so they do not wind up against a limit that keeps the output from its
reference.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from hw.errors import ConfigError
from hw.params import RigParams
from hw.references import Ref
from hw.sim import Meas
from mpc.design import MODE_STATES, Mode, MpcConfig, build
from mpc.envelope import envelope_of, shape_floats
from mpc.guard import sample_lists
from mpc.qp import MAX_ITER, SOLVED, SOLVED_INACCURATE, CondensedQp

DEADLINE = 0.002  # s, one loop period


class Source(IntEnum):
    """Where a step's input came from."""

    QP = 0
    PLAN = 1  # shifted previous plan
    LQR = 2  # lifted LQR fallback
    HOVER = 3  # the design's hover voltages: no usable state or plan


class Cause(IntEnum):
    """Why a step did not use its own QP solution."""

    NONE = 0
    MAX_ITER = 1  # iteration cap reached
    STATUS = 2  # any other non-solved status (infeasible, non-convex, ...)
    NONFINITE = 3  # solution with NaN/inf
    EXCEPTION = 4  # anything raised inside the step
    BAD_INPUT = 5  # non-finite or malformed state estimate or reference
    DIVERGED = 6  # the plan predicts pitch or elevation beyond the rig's stops


@dataclass(frozen=True)
class MpcStats:
    """Timing and fallback record of the steps since the last reset.

    solve_s (n,): wall time of the whole step (update + solve + read), s;
    cpu_s (n,): CPU time of this thread in the step, s (wall - cpu is the
    time the OS ran something else: preemption on a shared machine);
    iters (n,), source (n,) (:class:`Source`), cause (n,) (:class:`Cause`).
    earlier: steps before these that a bounded record (:class:`StepLog`) no
    longer holds.
    """

    solve_s: np.ndarray
    cpu_s: np.ndarray
    iters: np.ndarray
    source: np.ndarray
    cause: np.ndarray
    earlier: int = 0

    @property
    def n(self) -> int:
        return int(self.solve_s.size)

    def summary(self) -> dict[str, float | int]:
        """Median, p99 and max solve time (us), deadline misses and fallback counts."""
        s = self.solve_s * 1e6
        over = self.solve_s > DEADLINE
        out: dict[str, float | int] = {
            "steps": self.n,
            "steps_not_kept": self.earlier,
            "median_us": float(np.median(s)) if s.size else float("nan"),
            "p99_us": float(np.percentile(s, 99)) if s.size else float("nan"),
            "max_us": float(np.max(s)) if s.size else float("nan"),
            "mean_iters": float(np.mean(self.iters)) if s.size else float("nan"),
            "max_iters": int(np.max(self.iters)) if s.size else 0,
            "over_2ms": int(np.sum(over)),
            "over_2ms_pct": float(100.0 * np.mean(over)) if s.size else 0.0,
            "fallback_plan": int(np.sum(self.source == Source.PLAN)),
            "fallback_lqr": int(np.sum(self.source == Source.LQR)),
            "fallback_hover": int(np.sum(self.source == Source.HOVER)),
        }
        for c in Cause:
            if c != Cause.NONE:
                out[f"cause_{c.name.lower()}"] = int(np.sum(self.cause == c))
                out[f"over_2ms_{c.name.lower()}"] = int(np.sum(over & (self.cause == c)))
        solved = over & (self.cause == Cause.NONE)
        preempted = solved & (self.solve_s - self.cpu_s > 0.5 * DEADLINE)
        out["over_2ms_preempted"] = int(np.sum(preempted))
        out["over_2ms_cpu"] = int(np.sum(self.cpu_s > DEADLINE))  # by CPU time alone
        out["over_2ms_slow_solve"] = int(np.sum(solved & ~preempted))
        # iterations of the late steps: far below the cap means the solver was
        # not the cause (the machine was: preemption, or steal time on a VM)
        out["over_2ms_max_iters"] = int(np.max(self.iters[over])) if np.any(over) else 0
        out["cpu_median_us"] = float(np.median(self.cpu_s) * 1e6) if s.size else float("nan")
        out["cpu_p99_us"] = float(np.percentile(self.cpu_s, 99) * 1e6) if s.size else float("nan")
        out["cpu_max_us"] = float(np.max(self.cpu_s) * 1e6) if s.size else float("nan")
        return out


class StepLog:
    """The per-step record of a controller: (source, cause, iterations, wall s, CPU s).

    keep: the newest steps kept, in a ring of that many rows (constant time
    and memory per step: a rig session of hours at 500 Hz would otherwise grow
    by ~100 MB an hour); None keeps every step since the reset (offline runs).
    ``n`` counts every step since the reset, kept or not.
    """

    def __init__(self, keep: int | None = None):
        if keep is not None and (int(keep) != keep or keep < 1):
            raise ConfigError(f"steps to keep must be a whole number >= 1 or None, got {keep}")
        self.keep = None if keep is None else int(keep)
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self._rows: list = [] if self.keep is None else [None] * self.keep

    def add(self, row: tuple) -> None:
        """Record one step: (source, cause, iterations, wall s, CPU s)."""
        if self.keep is None:
            self._rows.append(row)
        else:
            self._rows[self.n % self.keep] = row
        self.n += 1

    def rows(self) -> np.ndarray:
        """(k, 5) the kept steps, oldest first (k = min(n, keep))."""
        rows = self._rows
        if self.keep is not None:
            i = self.n % self.keep
            rows = rows[:self.n] if self.n <= self.keep else rows[i:] + rows[:i]
        return np.array(rows, dtype=float).reshape(-1, 5)

    def stats(self) -> MpcStats:
        rec = self.rows()
        return MpcStats(solve_s=rec[:, 3], cpu_s=rec[:, 4], iters=rec[:, 2].astype(int),
                        source=rec[:, 0].astype(int), cause=rec[:, 1].astype(int),
                        earlier=self.n - rec.shape[0])


class MpcController:
    """Linear MPC with move blocking on the report's model, OSQP inside.

    Parameters
    ----------
    design : RigParams
        Parameters the prediction model is built on.
    cfg : MpcConfig
        Mode, horizon, weights, limits and solver settings.
    keep_steps : int or None
        Steps whose record :meth:`stats` keeps (the newest; :class:`StepLog`);
        None: all since the reset.
    """

    def __init__(self, design: RigParams, cfg: MpcConfig | None = None,
                 keep_steps: int | None = None):
        self.cfg = cfg or MpcConfig()
        self._log = StepLog(keep_steps)
        self.design = design
        self.pred = build(design, self.cfg)
        self.qp = CondensedQp(self.pred, self.cfg)
        self.dt = self.cfg.dt
        self._idx = [int(s) for s in MODE_STATES[self.cfg.mode]]  # State == Meas order
        self._trk = list(self.pred.tracked)
        self._ch = list(self.pred.ref_channels)
        # per integrator: (its tracked state in z, its reference channel, a travel channel?)
        self._integrators = [(int(j), int(c), bool(c == Ref.LAMBDA))
                             for j, c in zip(self._trk, self._ch, strict=True)]
        self._t_blocks = np.array(self.cfg.block_times())  # block starts and the end, s
        lay = self.qp.layout
        self._soft = self.qp.soft_rows
        soft = np.asarray(self._soft)
        # consecutive rows (the layout's): a slice reads them without a gather
        self._soft_rows = (slice(int(soft[0]), int(soft[-1]) + 1)
                           if soft.size and np.array_equal(soft, np.arange(soft[0], soft[-1] + 1))
                           else soft)
        self._nc = lay.nc
        self._pi = np.zeros(lay.n_pi)
        self.envelope = envelope_of(design)
        self._env = self.envelope.as_vector()
        self._diverge = divergence_limits(design, self.cfg)
        self.reset()

    # -- protocol ------------------------------------------------------------------
    def reset(self) -> None:
        self.gamma = np.zeros(2)
        self._plan: np.ndarray | None = None
        self._plan_t = 0.0
        self._u_prev = np.zeros(2)  # [Vs_tilde, Vd] last applied
        self._log.reset()
        self.last_source = Source.QP
        self._cold = True
        self._pending = None  # the integrator update of the last answer, not yet done

    def step(self, t: float, x_hat: np.ndarray, r: np.ndarray) -> np.ndarray:
        u = self.answer(t, x_hat, r)
        self.settle()
        return u

    def answer(self, t: float, x_hat: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The motor command [Vf, Vb] of a step, leaving its integrator update pending.

        :meth:`step` is ``answer`` then :meth:`settle`. A real-time loop sends the
        answer first and settles in the slack of its period; an answer settles the
        previous one first, so the commands are the same either way.
        """
        if self._pending is not None:
            self.settle()
        t0 = time.perf_counter()
        c0 = time.thread_time()
        iters, cause = 0, Cause.NONE
        try:
            v, src, cause, iters = self._step(t, x_hat, r)
        except Exception:  # noqa: BLE001 - the real-time step must not raise
            self._pending = None
            v, src, cause = self._safe_input(), Source.HOVER, Cause.EXCEPTION
        self._log.add((int(src), int(cause), iters, time.perf_counter() - t0,
                       time.thread_time() - c0))
        self.last_source = src
        return v

    def rehearse(self, t: float, x_hat: np.ndarray, r: np.ndarray) -> None:
        """A dry run of :meth:`answer` short of its QP solve; no lasting effect.

        For a real-time loop, just before its next sample (hw.rig.net.PolledReceiver):
        on a shared CPU the step's code and data leave the cache while the loop
        waits. The same calls as :meth:`_step` on the same data, the last solution
        standing in for the solve's: a dry solve would move OSQP's warm start, so
        the answers would change. The buffers it writes (the QP's parameter and
        data vectors) are rewritten whole by the next step. Measured offline
        (report_2019 design, joystick references, 1.5 ms sleep before each step,
        2-CPU virtual machine): the step 306-309 -> 278-282 us, the dry run itself
        126-132 us.
        """
        prep = self._prepared(x_hat, r)
        if prep is None:
            return
        _, _, _, (dz, _, u_ref, _, _), pi = prep
        self.qp.vectors(pi)
        u_prev = self._u_prev
        try:
            self._to_motors((self.qp.inputs(dz) + u_ref)[0])
        finally:
            self._u_prev = u_prev

    def settle(self) -> None:
        """The pending part of the last answer: conditional integration (anti-windup).

        The integrators hold while the first move sits on a motor clamp or a soft
        limit binds in the plan; otherwise eq. (20) by forward Euler. Never raises.
        """
        pending, self._pending = self._pending, None
        if pending is None:
            return
        x, r_t, r, r_in, v = pending
        try:
            if not (self._on_clamp(v) or self._soft_active()):
                self.gamma = self._integrate(x, r_t, r, r_in)
        except Exception:  # noqa: BLE001 - real-time code: the integrators hold
            pass

    # -- internals -----------------------------------------------------------------
    def _deviation(self, xs: list, rs: list):
        """(dz, z_ref, u_ref, r_t, x) for the measurement xs (6) and reference rs (4),
        lists of floats: dz, z_ref, u_ref arrays, r_t and x lists. Small-vector
        arithmetic on floats (the same IEEE operations as numpy's, elementwise);
        numpy for the product with the target matrix."""
        pr, nc = self.pred, self._nc
        r_t = [rs[c] for c in self._ch]
        if self.cfg.mode == Mode.PITCH_ERATE:
            # a pitch reference beyond the soft limit is not a steady state the
            # MPC may aim for: aim at the limit (reference governor)
            r_t[0] = min(max(r_t[0], -self.cfg.p_max), self.cfg.p_max)
        ref = pr.target @ np.array(r_t)
        z_ref, u_ref = ref[:nc], ref[nc:]
        zl = ref.tolist()
        x = [xs[i] for i in self._idx]
        dz = np.array([x[i] - zl[i] for i in range(pr.nx)] + self.gamma.tolist())
        return dz, z_ref, u_ref, r_t, x

    def _fill(self, dz, z_ref, u_ref, xs: list) -> np.ndarray:
        """The QP's parameter vector (see :mod:`mpc.qp`), in a reused buffer."""
        pr, lay, pi = self.pred, self.qp.layout, self._pi
        pi[:self._nc] = dz
        pi[lay.pi_e0] = xs[Meas.E] + pr.e_offset  # true elevation
        pi[lay.pi_edot] = z_ref[pr.e_dot_index]
        pi[lay.pi_pref] = z_ref[pr.p_index]
        pi[lay.pi_uref:lay.pi_uref + 2] = u_ref
        pi[lay.pi_uprev:lay.pi_uprev + 2] = self._u_prev
        return pi

    def _prepared(self, x_hat, r):
        """The QP data of a sample, for :meth:`_step` and :meth:`rehearse`; None if bad.

        (xs, r_in, rs, (dz, z_ref, u_ref, r_t, x), pi): the sample x_hat (6,) and
        r (4,) as float lists, the reference shaped to the envelope (4), the
        deviation of :meth:`_deviation` and the QP's parameter vector (:meth:`_fill`).
        """
        good = sample_lists(np.asarray(x_hat, float), np.asarray(r, float))
        if good is None:
            return None
        xs, r_in = good
        rs = shape_floats(r_in, xs, np.asarray(self._env, dtype=float).tolist())
        dev = self._deviation(xs, rs)
        return xs, r_in, rs, dev, self._fill(dev[0], dev[1], dev[2], xs)

    def _step(self, t, x_hat, r):
        pr, lay = self.pred, self.qp.layout
        prep = self._prepared(x_hat, r)
        if prep is None:
            # never feed garbage to the solver (it would poison the warm start)
            return (*self._plan_or_hover(t), Cause.BAD_INPUT, 0)
        xs, r_in, r, (dz, z_ref, u_ref, r_t, x), pi = prep
        if self._cold:
            self.qp.warm_start_unconstrained(dz)
            self._cold = False
        status = self.qp.solve(pi)
        sol = self.qp.x
        cause = Cause.NONE
        # "solved inaccurate" met 10x the tolerances: a usable move, not a failure
        if status != SOLVED and status != SOLVED_INACCURATE:
            cause = Cause.MAX_ITER if status == MAX_ITER else Cause.STATUS
        elif not math.isfinite(float(sol @ sol)):
            cause = Cause.NONFINITE
        elif self._diverging(pi[lay.pi_e0]):
            cause = Cause.DIVERGED
        if cause == Cause.NONE:
            self._plan = self.qp.inputs(dz) + u_ref
            self._plan_t = t
            u, src = self._plan[0].copy(), Source.QP
        else:
            k = self._plan_block(t)
            if k >= 0:
                u, src = self._plan[k].copy(), Source.PLAN
            else:
                u, src = u_ref - pr.K @ dz, Source.LQR
        v = self._to_motors(u)
        if not math.isfinite(float(v[0] + v[1])):
            return (*self._plan_or_hover(t), Cause.NONFINITE, self.qp.iters)
        # conditional integration (anti-windup) in settle(): never on a fallback, and
        # not while a limit binds (it reads this solve's multipliers: before the next)
        if src == Source.QP:
            self._pending = (x, r_t, r, r_in, (float(v[0]), float(v[1])))
        return v, src, cause, self.qp.iters

    def _integrate(self, x: list, r_t: list, r: list, r_in: list) -> np.ndarray:
        """gamma + dt (x_tracked - r_t), eq. (20) by forward Euler, on Python floats.

        The travel carrot keeps the travel error at its bound while the rig is on
        its way: integrating it would wind the travel integrator up, so a travel
        channel whose reference the envelope moved adds 0 (a clipped pitch or rate
        reference is a reachable target and is integrated as usual).
        """
        g, dt = self.gamma.tolist(), self.dt
        return np.array([g[i] + (0.0 if travel and r[ch] != r_in[ch] else dt * (x[j] - r_t[i]))
                         for i, (j, ch, travel) in enumerate(self._integrators)])

    def _to_motors(self, u: np.ndarray) -> np.ndarray:
        """[Vs_tilde, Vd] -> clamped [Vf, Vb]; remembers the applied [Vs_tilde, Vd]."""
        pr = self.pred
        vs, vd = pr.Vs0 + float(u[0]), float(u[1])
        # scalar clamps: cheaper than numpy on two numbers (NaN passes through)
        vf = min(max((vs - vd) / 2.0, pr.v_min), pr.v_max)
        vb = min(max((vs + vd) / 2.0, pr.v_min), pr.v_max)
        self._u_prev = np.array([vf + vb - pr.Vs0, vb - vf])
        return np.array([vf, vb])

    def _on_clamp(self, v: np.ndarray) -> bool:
        lo, hi = self.pred.v_min + 1e-3, self.pred.v_max - 1e-3
        vf, vb = float(v[0]), float(v[1])
        return vf <= lo or vb <= lo or vf >= hi or vb >= hi

    def _diverging(self, e0: float) -> bool:
        """The plan's largest soft-limit violations reach the rig's stops.

        e0: the true elevation now, rad. An arm that already lies outside the
        elevation limits (at rest on the table) may be predicted there.
        """
        sp, se = self.qp.slack()
        lim = self.cfg.e_limits
        now = 0.0 if lim is None else max(lim[0] - e0, e0 - lim[1], 0.0)
        return sp > self._diverge[0] or se > self._diverge[1] + now

    def _soft_active(self) -> bool:
        """A soft limit binding anywhere in the plan (its multiplier is nonzero)."""
        if self._soft.size == 0:
            return False
        y = self.qp.y[self._soft_rows]
        return float(y @ y) > 1e-4  # some |multiplier| above ~1e-2

    def _plan_block(self, t: float) -> int:
        """Block of the stored plan that covers time t, or -1 (none, or it ran out).

        The 1e-9 s keeps a step that lands on a block start (up to rounding) in
        the block it starts.
        """
        if self._plan is None:
            return -1
        s = t - self._plan_t + 1e-9
        if not (s >= 0.0 and s < self._t_blocks[-1]):
            return -1
        return int(np.searchsorted(self._t_blocks, s, side="right")) - 1

    def _plan_or_hover(self, t: float) -> tuple[np.ndarray, Source]:
        """The previous plan at time t while it lasts, else the design's hover input."""
        k = self._plan_block(t)
        if k >= 0:
            return self._to_motors(self._plan[k]), Source.PLAN
        return self._safe_input(), Source.HOVER

    def _safe_input(self) -> np.ndarray:
        """Hover voltages of the design: the input of last resort."""
        return np.full(2, self.pred.Vs0 / 2.0)

    # -- reporting -----------------------------------------------------------------
    def stats(self) -> MpcStats:
        """Solve times, iterations and fallbacks of the steps since :meth:`reset` (the
        newest ``keep_steps`` of them)."""
        return self._log.stats()

    def first_move(self, x_hat: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(QP first move, lifted-LQR move), both [Vs_tilde, Vd], for the current
        integrator state, without applying anything (for tests and benchmarks)."""
        self.settle()  # the last answer's integration reads the solve this one replaces
        xs = np.asarray(x_hat, float).tolist()
        dz, z_ref, u_ref, _, _ = self._deviation(xs, np.asarray(r, float).tolist())
        self.qp.solve(self._fill(dz, z_ref, u_ref, xs))
        return self.qp.inputs(dz)[0] + u_ref, u_ref - self.pred.K @ dz



def divergence_limits(design: RigParams, cfg: MpcConfig) -> tuple[float, float]:
    """Soft-limit violations (pitch, elevation), rad, at which a plan reaches the stops.

    Pitch: p_stop - p_max. Elevation: the smaller room between the soft
    elevation limits and the stops (inf without elevation limits).
    """
    dp = design.p_stop - cfg.p_max
    if cfg.e_limits is None:
        return dp, math.inf
    de = min(cfg.e_limits[0] - design.e_stop_low, design.e_stop_high - cfg.e_limits[1])
    return dp, max(de, 0.0)
