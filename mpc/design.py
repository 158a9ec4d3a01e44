"""The MPC's prediction model, weights, targets and terminal cost.

The prediction model is the report's linearization at hover (eq. 23a,
:func:`hw.linear.linearize`), with inputs ``u = [Vs_tilde, Vd]``, augmented
with the integral of the tracking error as in the LQR+I baseline (eq. 20):
``gamma' = C x - r_c``. It is discretized at the 500 Hz loop (ZOH, section
5.1) and *lifted* to blocks of ``block`` loop steps (move blocking), or of
the lengths ``blocks`` (non-uniform, as the lean design :data:`LEAN`). By
default the prediction is pre-stabilized: inside the prediction the input
at each 2 ms step is ``u = v - K z`` with K the 2 ms LQR of the same
weights, and the decision v is held over each block. The stage cost of a
block is the sum of the 2 ms stage costs ``dt (z' Q z + u' R u)`` over it,
and the terminal cost is the 2 ms LQR's Riccati solution, so without active
limits v = 0 is optimal and the MPC's first move is exactly that LQR's,
whatever the block length (the test); ``K`` is what :func:`build` returns.
Without pre-stabilization the input itself is blocked, the terminal cost
is the lifted system's DARE (with the cross term the lifting produces) and
the first move is the lifted system's LQR.

Two modes (:class:`Mode`):

* ``PITCH_ERATE``: the report's loop, x = [p, p_dot, e_dot], tracked
  [p_c, e_dot_c], default weights those of the LQR+I baseline;
* ``TRAVEL``: travel tracking with pitch as the travel actuator, x = [p,
  p_dot, e_dot, lambda, lambda_dot], tracked [lambda_c, e_dot_c].

The elevation angle is not in the cost (its mode is a pure integrator the
cost does not see, so the Riccati equation would have no stabilizing
solution); it is predicted alongside for its soft limit only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import scipy.linalg

from hw import linear
from hw.errors import ConfigError
from hw.model import State
from hw.params import RigParams
from hw.references import Ref
from hw.sim import PLANT_DT
from mpc.baseline import Q_REPORT_I, R_REPORT


class Mode(IntEnum):
    """Which outputs the MPC tracks."""

    PITCH_ERATE = 0  # report section 3.2: [p, e_dot]
    TRAVEL = 1  # travel through pitch: [lambda, e_dot]


#: Physical states of each mode (indices into the 6-state model of eq. 23a).
MODE_STATES = {
    Mode.PITCH_ERATE: (State.P, State.P_DOT, State.E_DOT),
    Mode.TRAVEL: (State.P, State.P_DOT, State.E_DOT, State.LAMBDA, State.LAMBDA_DOT),
}
#: Tracked states and the reference channel each follows.
MODE_TRACKED = {
    Mode.PITCH_ERATE: ((State.P, Ref.P), (State.E_DOT, Ref.E_DOT)),
    Mode.TRAVEL: ((State.LAMBDA, Ref.LAMBDA), (State.E_DOT, Ref.E_DOT)),
}
#: Travel weights on [p, p_dot, e_dot, lambda, lambda_dot, gamma_lambda, gamma_e]:
#: pitch is an internal state here, so it is weighted lightly; travel and its
#: rate set a well-damped travel loop (poles near -0.8 +- 0.6j rad/s, like the
#: cascade of :class:`mpc.travel.TravelLQR`). The travel integral is weighted
#: only enough for the Riccati equation (1e-3): on a 3 rad step it winds up
#: while pitch sits at its limit, and with weight 1 it overshot by 1.4 rad.
Q_TRAVEL = np.diag([10.0, 1.0, 40.0, 20.0, 20.0, 1e-3, 100.0])


@dataclass(frozen=True)
class MpcConfig:
    """Everything that defines one MPC.

    block, n_blocks
        Move blocking: the input is held for ``block`` loop steps (of dt s),
        ``n_blocks`` times: horizon ``block * n_blocks * dt`` s.
    Q, R
        Weights on z = [x; gamma] and u = [Vs_tilde, Vd] (per second: the
        stage cost is integrated over time). None: the mode's default.
    p_max
        Soft pitch limit |p| <= p_max, rad.
    e_limits
        Soft limits on the true elevation (rad), or None.
    soft_weight
        Exact-penalty weight on the largest violation of each soft limit over
        the horizon (cost units per rad): above the constraint multipliers,
        the soft limit holds whenever it can. 300 held the pitch limit in the
        pitch steps but let a 3 rad travel step reach 0.95 rad of pitch
        (its multipliers grow with the travel error); 3000 holds both.
    soft_dense, soft_stride, e_stride
        Where the soft limits are imposed: pitch after each of the first
        ``soft_dense`` blocks, then every ``soft_stride``-th block and the last;
        elevation (slower) every ``e_stride``-th block and the last. Fewer
        rows make each solver iteration cheaper.
    prestabilize
        Predict with the 2 ms LQR in the loop, u = v - K z, and block the
        correction v (the closed-loop paradigm). The unconstrained optimum is
        then v = 0: the first move is the 2 ms LQR whatever the block length,
        and the terminal cost is its Riccati solution. False: block the input
        itself; the unconstrained first move is then the LQR of the lifted
        (block * dt) system, whose gains are 8 % softer at 50 ms blocks.
    du_max
        Optional rate limit on [Vs, Vd], V/s (None: no rate constraint).
    osqp
        Solver settings; fixed rho (no adaptation), so runs repeat exactly.
    blocks
        Non-uniform move blocking: the length of each block in loop steps
        (``n_blocks`` of them; needs ``prestabilize``), in place of ``block``
        repeated. None: uniform blocks of ``block`` steps.
    pitch_at, e_at, motor_at
        Explicit blocks carrying the soft pitch limit (end states, 1..N), the
        soft elevation limit (1..N) and the per-motor clamp (starting inputs,
        0..N-1, always 0), in place of the ``soft_dense`` / ``soft_stride`` /
        ``e_stride`` rules. None: the rules.

    :meth:`lean` is the small design of :data:`LEAN` (see there);
    :func:`config_for` builds either design by name.
    """

    mode: Mode = Mode.PITCH_ERATE
    block: int = 25
    n_blocks: int = 30
    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    p_max: float = 0.5
    e_limits: tuple[float, float] | None = (-0.45, 0.45)
    soft_weight: float = 3000.0
    soft_dense: int = 8
    soft_stride: int = 2
    e_stride: int = 3
    prestabilize: bool = True
    du_max: float | None = None
    dt: float = PLANT_DT
    osqp: dict = field(default_factory=lambda: dict(OSQP_SETTINGS))
    blocks: tuple[int, ...] | None = None
    pitch_at: tuple[int, ...] | None = None
    e_at: tuple[int, ...] | None = None
    motor_at: tuple[int, ...] | None = None

    def block_lengths(self) -> tuple[int, ...]:
        """Length of each block, loop steps (N,): ``blocks``, else ``block`` N times."""
        return tuple(self.blocks) if self.blocks is not None else (self.block,) * self.n_blocks

    def block_times(self) -> tuple[float, ...]:
        """Start time of each block and the horizon's end, s (N + 1,), from now.

        Uniform blocking: ``k * (block * dt)``, the products the design has
        always used; non-uniform: the step count before block k times dt.
        """
        if self.blocks is None:
            tb = self.block * self.dt
            return tuple(k * tb for k in range(self.n_blocks + 1))
        return tuple(float(s) * self.dt for s in np.concatenate([[0], np.cumsum(self.blocks)]))

    def pitch_points(self) -> tuple[int, ...]:
        """Blocks k (1..N) whose end state carries the soft pitch limit."""
        if self.pitch_at is not None:
            return tuple(self.pitch_at)
        n = self.n_blocks
        return tuple(k for k in range(1, n + 1)
                     if k <= self.soft_dense or k % self.soft_stride == 0 or k == n)

    def motor_points(self) -> tuple[int, ...]:
        """Blocks k (0..N-1) whose starting input carries the per-motor clamp.

        Every block when the input itself is blocked (the rows are plain bounds);
        pre-stabilized, the input depends on the predicted state (dense rows), so
        the clamp is imposed like the pitch limit: on the first ``soft_dense``
        blocks, then every ``soft_stride``-th. The first move is always clamped.
        """
        n = self.n_blocks
        if self.motor_at is not None:
            return tuple(self.motor_at)
        if not self.prestabilize:
            return tuple(range(n))
        return tuple(k for k in range(n) if k < self.soft_dense or k % self.soft_stride == 0)

    def e_points(self) -> tuple[int, ...]:
        """Blocks k (1..N) whose end state carries the soft elevation limit."""
        if self.e_at is not None:
            return tuple(self.e_at)
        n = self.n_blocks
        return tuple(k for k in range(1, n + 1) if k % self.e_stride == 0 or k == n)

    @property
    def horizon(self) -> float:
        """Prediction horizon, s."""
        if self.blocks is not None:
            return sum(self.blocks) * self.dt
        return self.block * self.n_blocks * self.dt

    @classmethod
    def lean(cls, **changes) -> MpcConfig:
        """The lean design (:data:`LEAN`), with ``changes`` to its other fields."""
        return cls(**{**LEAN, **changes})

    def describe(self) -> str:
        """The blocking in words, e.g. ``"30 blocks x 25 steps of 2 ms (horizon 1.5 s)"``."""
        ms = f"{self.dt * 1e3:g} ms"
        if self.blocks is None:
            head = f"{self.n_blocks} blocks x {self.block} steps of {ms}"
        else:
            head = f"{self.n_blocks} blocks of {', '.join(map(str, self.blocks))} steps of {ms}"
        return f"{head} (horizon {self.horizon:g} s)"


#: The MPC designs by name: ``present`` (the defaults of :class:`MpcConfig`)
#: and ``lean`` (:data:`LEAN`).
DESIGNS = ("present", "lean")

#: The lean design: the same weights, limits, soft-limit penalty, solver
#: settings and 2 ms LQR as the present one, in a QP of 8 variables and 12
#: rows (the present: 62 and 98), for a C step under 10 us.
#:
#: * Blocks of 10, 40 and 150 steps (20 ms, 80 ms, 300 ms: short first,
#:   long last; horizon 0.4 s against 1.5 s). Pre-stabilized, the decision
#:   v_k is the correction to the 2 ms LQR u = -K z inside the prediction,
#:   and the terminal cost is that LQR's DARE solution P. Whatever the block
#:   lengths, z_N' P z_N is then the exact cost of the LQR running on from
#:   the end of the horizon, so the finite-horizon cost is the infinite-horizon
#:   cost of "corrections over the horizon, the LQR after it", and v = 0 (the
#:   LQR) is optimal wherever no limit binds. P is a Lyapunov function of the
#:   LQR loop with equality in its decrease condition, the terminal-cost
#:   ingredient of Mayne, Rawlings, Rao & Scokaert (2000), "Constrained model
#:   predictive control: stability and optimality", Automatica 36, 789-814:
#:   the closed loop is stable wherever the limits no longer bind at the
#:   horizon's end, and the horizon only has to cover the time the limits
#:   bind, not the loop's settling (the constrained LQR of Scokaert &
#:   Rawlings (1998), IEEE TAC 43, 1163-1169). Here the clamp binds for the
#:   first tens of ms of a step and the pitch limit while the travel loop
#:   accelerates; 0.4 s covers both (2 blocks of 10 + 190 steps did not: IAE
#:   up to 6.5 % off on pitch_erate_large). The soft limits keep every QP
#:   feasible, so no terminal set is imposed; move blocking gives up the
#:   shifted-plan argument of recursive feasibility (Cagienard, Grieder,
#:   Kerrigan & Morari (2007), J. Process Control 17, 563-570), which the
#:   fallback chain of :mod:`mpc.controller` covers.
#: * Clamp rows (both motors, lower and upper bound in one row) on the inputs
#:   at the start of blocks 0 and 1 (now and 20 ms ahead): 4 rows. With the
#:   clamp only now, the plan's second input ran into the clamp unseen and
#:   pitch_erate_large's IAE rose 2.4 %.
#: * Soft pitch limit at the ends of blocks 2 and 3 (100 ms and 400 ms): 4
#:   rows; the pitch moves too little in 20 ms for a row there to matter (with
#:   one: the same IAE). The 100 ms row holds the overshoot of a 0.45 rad step
#:   under the limit (without it: pitch_large IAE +4.6 %, travel_large 7 mrad
#:   past the limit); the 400 ms row keeps the travel loop's pitch at the
#:   limit in view (without it the primary IAE stays within 0.42 %, but
#:   travel_large's elevation-rate IAE rises 21 %).
#: * Soft elevation limit at the horizon's end (400 ms): 2 rows; the slacks
#:   >= 0: 2 rows.
#:
#: Measured on every scenario of heli-compare (report_2019, the documented
#: perturbed plant): primary IAE within 0.42 % of the present design's with
#: the solver checking termination every 5 iterations, the same limit
#: excursions (tests/mpc/test_lean.py holds it to 2 %); the present design
#: checking every 2 (OSQP_SETTINGS) is 1.7 % better on pitch_erate_large.
LEAN = dict(blocks=(10, 40, 150), n_blocks=3, motor_at=(0, 1), pitch_at=(2, 3), e_at=(3,))


def config_for(name: str, **changes) -> MpcConfig:
    """The MPC design ``name`` (one of :data:`DESIGNS`) with ``changes`` to its fields."""
    if name == "present":
        return MpcConfig(**changes)
    if name == "lean":
        return MpcConfig.lean(**changes)
    raise ConfigError(f"unknown MPC design {name!r}; choose one of {', '.join(DESIGNS)}")


def options_config(name: str, p_max: float, block: int, n_blocks: int, **changes) -> MpcConfig:
    """The MPC of ``--mpc-design`` with the blocking and limit options, checked.

    The lean design has its own blocks: ``--block`` / ``--n-blocks`` other
    than the defaults are refused with it.
    """
    if name == "present":
        cfg = MpcConfig(p_max=p_max, block=block, n_blocks=n_blocks, **changes)
    elif (block, n_blocks) != (MpcConfig.block, MpcConfig.n_blocks):
        raise ConfigError("--block and --n-blocks set the present design's uniform blocks; "
                          "--mpc-design lean has its own (mpc.design.LEAN)")
    else:
        cfg = config_for(name, p_max=p_max, **changes)
    check_config(cfg)
    return cfg


#: Fixed solver settings: no rho adaptation (adaptive_rho off) so a run is
#: repeatable; no polishing (its extra factorization is a latency spike);
#: no duality-gap test; an iteration cap after which the controller falls
#: back. rho and the tolerances were chosen on the report's pitch/elevation-rate
#: steps into the clamp (10 s, 5000 steps, pre-stabilized): rho 0.05 and eps
#: 1e-3 gave no capped step (rho 0.3: 12 capped; 1.0: 40 capped); eps 1e-4
#: doubled the iterations for an IAE change under 1 %.
#: Termination is checked every second iteration: warm-started from the
#: previous sample (2 ms before), the second iterate mostly meets the
#: tolerances. Against a check every 5 iterations (report_2019 design, replayed
#: QP sequences of 10 s runs, 4000 solves each, 3 times): iterations median 5 -> 2, OSQP's
#: solve median 98-104 -> 62-63 us (joystick), 77 -> 47 us (pitch square); every
#: scenario of heli-compare within 0.24 % of its MPC IAE, both designs. A check
#: at every iteration (1 iteration, 34 us) cost the lean design 3-4 % IAE on the
#: large pitch scenarios (pitch_erate_large 0.739 -> 0.762).
OSQP_SETTINGS = dict(
    eps_abs=1e-3, eps_rel=1e-3, max_iter=80, rho=0.05, sigma=1e-6, alpha=1.6,
    adaptive_rho=False, polishing=False, warm_starting=True, check_termination=2,
    check_dualgap=False,
    scaling=10, verbose=False,
)


@dataclass(frozen=True)
class LiftedBlock:
    """One block of the prediction (deviation form), over its own number of loop steps.

    A (nc, nc), B (nc, 2): z_{k+1} = A z_k + B v_k; Qb (nc, nc), Sb (nc, 2),
    Rb (2, 2): its stage cost z'Qb z + 2 z'Sb v + v'Rb v; Ae (nc + 1, nc + 1),
    Be (nc + 1, 2): the same with the elevation deviation appended.
    """

    steps: int
    A: np.ndarray
    B: np.ndarray
    Qb: np.ndarray
    Sb: np.ndarray
    Rb: np.ndarray
    Ae: np.ndarray
    Be: np.ndarray


@dataclass(frozen=True)
class Prediction:
    """The lifted model of the blocks and its quadratic cost (deviation form).

    Shapes: nc core states z = [x; gamma], 2 inputs.
    blocks (N,): :class:`LiftedBlock` of each block, in order (uniform
    blocking: one object N times). A, B, Qb, Sb, Rb, Ae, Be: those of the
    first block (every block's under uniform blocking):
    A (nc, nc), B (nc, 2): z_{k+1} = A z_k + B u_k over one block;
    Qb (nc, nc), Sb (nc, 2), Rb (2, 2): block stage cost z'Qb z + 2 z'Sb u + u'Rb u;
    P (nc, nc): terminal cost, K (2, nc): the LQR gain u = -K z the unconstrained
    MPC reproduces; Kx (2, nc): the feedback inside the prediction (K when
    pre-stabilized, else zero): the input at each 2 ms step is u = v - Kx z;
    Ae, Be: the same with the elevation deviation appended as last state;
    target (nc + 2, 2): [z_ref; u_ref] = target @ r_tracked (steady state).
    """

    mode: Mode
    A: np.ndarray
    B: np.ndarray
    Qb: np.ndarray
    Sb: np.ndarray
    Rb: np.ndarray
    P: np.ndarray
    K: np.ndarray
    Kx: np.ndarray
    Ae: np.ndarray
    Be: np.ndarray
    target: np.ndarray
    nx: int  # physical states in z
    tracked: tuple[int, ...]  # indices in z of the tracked states
    ref_channels: tuple[int, ...]  # Ref index of each tracked state
    e_dot_index: int  # index of e_dot in z
    p_index: int  # index of p in z
    Vs0: float
    e_offset: float
    v_min: float
    v_max: float
    blocks: tuple[LiftedBlock, ...] = ()


def weights(cfg: MpcConfig) -> tuple[np.ndarray, np.ndarray]:
    """The (Q, R) of ``cfg``, defaults filled in and checked."""
    nz = len(MODE_STATES[cfg.mode]) + 2
    q = (Q_REPORT_I if cfg.mode == Mode.PITCH_ERATE else Q_TRAVEL) if cfg.Q is None else cfg.Q
    r = R_REPORT if cfg.R is None else cfg.R
    q, r = np.atleast_2d(np.asarray(q, float)), np.atleast_2d(np.asarray(r, float))
    if q.shape != (nz, nz):
        raise ConfigError(f"MPC Q must have shape ({nz}, {nz}) in mode {cfg.mode.name}, "
                          f"got {q.shape}")
    if r.shape != (2, 2):
        raise ConfigError(f"MPC R must have shape (2, 2), got {r.shape}")
    if np.min(np.linalg.eigvalsh((q + q.T) / 2)) < -1e-12:
        raise ConfigError("MPC Q must be positive semidefinite")
    if np.min(np.linalg.eigvalsh((r + r.T) / 2)) <= 0:
        raise ConfigError("MPC R must be positive definite")
    return (q + q.T) / 2, (r + r.T) / 2


def check_config(cfg: MpcConfig) -> None:
    """Raise ConfigError naming the first invalid field of ``cfg``."""
    if cfg.block < 1 or cfg.n_blocks < 1:
        raise ConfigError(f"block and n_blocks must be >= 1, got {cfg.block}, {cfg.n_blocks}")
    if not (cfg.p_max > 0 and np.isfinite(cfg.p_max)):
        raise ConfigError(f"p_max must be a finite angle > 0 rad, got {cfg.p_max}")
    if cfg.e_limits is not None and not cfg.e_limits[0] < cfg.e_limits[1]:
        raise ConfigError(f"e_limits must be (low, high) with low < high, got {cfg.e_limits}")
    if not cfg.soft_weight > 0:
        raise ConfigError(f"soft_weight must be > 0, got {cfg.soft_weight}")
    if min(cfg.soft_dense, cfg.soft_stride, cfg.e_stride) < 1:
        raise ConfigError("soft_dense, soft_stride and e_stride must be >= 1, got "
                          f"{cfg.soft_dense}, {cfg.soft_stride}, {cfg.e_stride}")
    if cfg.du_max is not None and not cfg.du_max > 0:
        raise ConfigError(f"du_max must be > 0 V/s or None, got {cfg.du_max}")
    if not cfg.dt > 0:
        raise ConfigError(f"dt must be > 0 s, got {cfg.dt}")
    if cfg.blocks is not None:
        if len(cfg.blocks) != cfg.n_blocks or any(
                isinstance(b, bool) or not isinstance(b, (int, np.integer)) or b < 1
                for b in cfg.blocks):
            raise ConfigError(f"blocks must be {cfg.n_blocks} (n_blocks) integers >= 1 loop "
                              f"steps, got {cfg.blocks}")
        if not cfg.prestabilize and len(set(cfg.blocks)) > 1:
            raise ConfigError("non-uniform blocks need prestabilize = True: the terminal "
                              "cost of plain blocking is the DARE of one block length")
    n = cfg.n_blocks
    for name, pts, lo, hi in (("pitch_at", cfg.pitch_at, 1, n), ("e_at", cfg.e_at, 1, n),
                              ("motor_at", cfg.motor_at, 0, n - 1)):
        if pts is not None and (list(pts) != sorted(set(pts))
                                or not all(lo <= k <= hi for k in pts)):
            raise ConfigError(f"{name} must be increasing block indices in {lo}..{hi}, "
                              f"got {pts}")
    if cfg.motor_at is not None and (not cfg.motor_at or cfg.motor_at[0] != 0):
        raise ConfigError(f"motor_at must start with block 0 (the first move is always "
                          f"clamped), got {cfg.motor_at}")
    if cfg.pitch_at is not None and not cfg.pitch_at:
        raise ConfigError("pitch_at must name at least one block (the soft pitch limit)")
    if cfg.e_at is not None and not cfg.e_at and cfg.e_limits is not None:
        raise ConfigError("e_at must name at least one block while e_limits are set")


def _augmented(design: RigParams, mode: Mode):
    """Continuous (A, B) of z = [x; gamma] and of [z; e] (eq. 23a + eq. 20)."""
    sys6 = linear.linearize(design, "report6")
    a6, b6 = np.asarray(sys6.A), np.asarray(sys6.B)
    idx = list(MODE_STATES[mode])
    nx = len(idx)
    tracked = [idx.index(s) for s, _ in MODE_TRACKED[mode]]
    nc = nx + 2
    a = np.zeros((nc, nc))
    a[:nx, :nx] = a6[np.ix_(idx, idx)]
    for i, j in enumerate(tracked):  # gamma_i' = x_j - r_i (eq. 20)
        a[nx + i, j] = 1.0
    b = np.zeros((nc, 2))
    b[:nx] = b6[idx]
    # elevation deviation: e' = e_dot (its own dynamics at hover are e'' only)
    ae = np.zeros((nc + 1, nc + 1))
    ae[:nc, :nc] = a
    ae[nc, idx.index(State.E_DOT)] = 1.0
    be = np.vstack([b, np.zeros((1, 2))])
    return a, b, ae, be, a6, b6, idx, tracked


def _lift(ad, bd, q, r, block, dt, kx=None):
    """Lifted block (A, B) and block cost (Qb, Sb, Rb) over ``block`` steps.

    The decision v is held over the block; the input at each 2 ms step is
    u_j = v - kx z_j (kx None: u = v, plain move blocking).
    """
    n = ad.shape[0]
    kx = np.zeros((2, n)) if kx is None else kx
    acl = ad - bd @ kx
    ak = np.eye(n)
    gk = np.zeros((n, 2))
    qb, sb, rb = np.zeros((n, n)), np.zeros((n, 2)), np.zeros((2, 2))
    for _ in range(block):
        # z_j = ak z + gk v, u_j = ku z + hu v: add dt (z_j' Q z_j + u_j' R u_j)
        ku, hu = -kx @ ak, np.eye(2) - kx @ gk
        qb += dt * (ak.T @ q @ ak + ku.T @ r @ ku)
        sb += dt * (ak.T @ q @ gk + ku.T @ r @ hu)
        rb += dt * (gk.T @ q @ gk + hu.T @ r @ hu)
        gk = acl @ gk + bd
        ak = acl @ ak
    return ak, gk, qb, sb, rb


def lifted_lqr(a, b, qb, sb, rb) -> tuple[np.ndarray, np.ndarray]:
    """(P, K) of the discrete LQR with cross term: u = -K z (DARE)."""
    p = scipy.linalg.solve_discrete_are(a, b, qb, rb, s=sb)
    k = np.linalg.solve(rb + b.T @ p @ b, b.T @ p @ a + sb.T)
    return (p + p.T) / 2, k


def build(design: RigParams, cfg: MpcConfig) -> Prediction:
    """The lifted prediction model of ``cfg`` on the design parameters."""
    check_config(cfg)
    q, r = weights(cfg)
    a, b, ae, be, a6, b6, idx, tracked = _augmented(design, cfg.mode)
    ad, bd = linear.c2d_zoh(a, b, cfg.dt)
    aed, bed = linear.c2d_zoh(ae, be, cfg.dt)
    nc = a.shape[0]
    try:
        if cfg.prestabilize:
            # the 2 ms LQR of the dt-weighted cost (eq. 18 in discrete time)
            P, K = lifted_lqr(ad, bd, cfg.dt * q, np.zeros((nc, 2)), cfg.dt * r)
        else:
            P = K = None
        kx = K if cfg.prestabilize else np.zeros((2, nc))
        lengths = cfg.block_lengths()
        lifted = {}
        for steps in dict.fromkeys(lengths):  # each distinct length once, in order
            A, B, qb, sb, rb = _lift(ad, bd, q, r, steps, cfg.dt, kx)
            Ae, Be, *_ = _lift(aed, bed, np.zeros_like(aed), r, steps, cfg.dt,
                               np.hstack([kx, np.zeros((2, 1))]))
            lifted[steps] = LiftedBlock(steps, A, B, qb, sb, rb, Ae, Be)
        first = lifted[lengths[0]]
        A, B, qb, sb, rb, Ae, Be = (first.A, first.B, first.Qb, first.Sb, first.Rb,
                                    first.Ae, first.Be)
        if not cfg.prestabilize:
            P, K = lifted_lqr(A, B, qb, sb, rb)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigError(f"MPC terminal cost: no stabilizing Riccati solution ({exc}); "
                          "check that every tracked state is weighted in Q") from exc
    nx = len(idx)
    # steady state (target calculation): A x + B u = 0, x_tracked = r
    m = np.zeros((nx + 2, nx + 2))
    m[:nx, :nx] = a6[np.ix_(idx, idx)]
    m[:nx, nx:] = b6[idx]
    for i, j in enumerate(tracked):
        m[nx + i, j] = 1.0
    rhs = np.zeros((nx + 2, 2))
    rhs[nx:, :] = np.eye(2)
    try:
        sol = np.linalg.solve(m, rhs)  # [x_ref; u_ref] per unit reference
    except np.linalg.LinAlgError as exc:
        raise ConfigError(f"MPC target: no steady state for the tracked outputs ({exc})") from exc
    target = np.zeros((nx + 2 + 2, 2))
    target[:nx] = sol[:nx]
    target[nx + 2:] = sol[nx:]  # gamma_ref = 0
    return Prediction(
        mode=cfg.mode, A=A, B=B, Qb=qb, Sb=sb, Rb=rb, P=P, K=K, Kx=kx, Ae=Ae, Be=Be,
        target=target, nx=nx, tracked=tuple(tracked),
        ref_channels=tuple(int(c) for _, c in MODE_TRACKED[cfg.mode]),
        e_dot_index=idx.index(State.E_DOT), p_index=idx.index(State.P),
        Vs0=design.Vs0, e_offset=design.e_offset, v_min=design.v_min, v_max=design.v_max,
        blocks=tuple(lifted[n] for n in lengths))
