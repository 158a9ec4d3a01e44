"""The MPC's condensed QP, built once, and its OSQP workspace.

Decision variables: the blocked corrections V = [v_0 .. v_{N-1}] (2N, V)
(with pre-stabilization the input inside the prediction is u = u_ref + v -
Kx dz, else u = u_ref + v), and one slack per soft limit (scaled by
``soft_weight``; :meth:`CondensedQp.slack` returns it in rad). The states
are eliminated (condensing: z_k = Phi_k z_0 + Gamma_k V), so the Hessian is
a small dense (2N, 2N) block and the constraint matrix has one row per
limit and constrained block: the KKT system OSQP factors once (rho fixed)
is small, and each ADMM iteration takes a few microseconds.

Only the linear term and the bounds depend on the measured state and the
reference, both affinely in the parameter vector

    pi = [dz_0 (nc), e_0 (true elevation, rad), e_dot_ref, p_ref, u_ref (2), u_prev (2)]

so a step is three small matrix-vector products, ``update`` and ``solve``.

Soft limits (pitch, elevation) use an exact penalty: the slack is the
largest violation over the horizon and enters the cost linearly (weight
``soft_weight``); they constrain the predicted states after the first block
(k = 1..N), never the initial state, so the QP is always feasible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from mpc.design import MpcConfig, Prediction

INF = 1e30  # OSQP_INFTY: a bound beyond it means "no bound"

#: Solver status values (OSQP 1.x), read after every solve.
SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
SOLVED_INACCURATE = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
MAX_ITER = int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED)


@dataclass(frozen=True)
class QpLayout:
    """Where things are in the QP: variable and row ranges, parameter slots."""

    n_blocks: int
    nc: int
    n: int  # variables
    m: int  # rows
    slack_p: int  # variable index of the pitch slack
    slack_e: int  # variable index of the elevation slack, -1 without
    motor_rows: slice  # rows [Vf_k, Vb_k] for k in cfg.motor_points()
    pi_e0: int
    pi_edot: int
    pi_pref: int
    pi_uref: int
    pi_uprev: int
    n_pi: int


class CondensedQp:
    """The MPC's QP in condensed form with a persistent OSQP workspace.

    Parameters
    ----------
    pred : Prediction
        Lifted model and costs (:func:`mpc.design.build`).
    cfg : MpcConfig
        Horizon, limits, penalty weight and solver settings.
    """

    def __init__(self, pred: Prediction, cfg: MpcConfig):
        self.pred, self.cfg = pred, cfg
        N, nc = cfg.n_blocks, pred.A.shape[0]
        nu = 2 * N
        has_e = cfg.e_limits is not None
        n = nu + 1 + int(has_e)
        pi_e0 = nc
        lay = dict(pi_e0=pi_e0, pi_edot=nc + 1, pi_pref=nc + 2, pi_uref=nc + 3,
                   pi_uprev=nc + 5, n_pi=nc + 7)
        n_pi = lay["n_pi"]

        blocks = pred.blocks
        # (N+1, nc, nc), (N+1, nc, 2N); each block with its own length
        phi, gam = _condense([b.A for b in blocks], [b.B for b in blocks])
        phie, game = _condense([b.Ae for b in blocks], [b.Be for b in blocks])

        # cost: sum_k z'Qb_k z + 2 z'Sb_k u + u'Rb_k u + z_N' P z_N  (eq. of the lifted LQR)
        H = np.zeros((nu, nu))
        F = np.zeros((nu, nc))
        for k in range(N):
            ek = np.zeros((2, nu))
            ek[:, 2 * k:2 * k + 2] = np.eye(2)
            g, f, blk = gam[k], phi[k], blocks[k]
            cross = g.T @ blk.Sb @ ek
            H += g.T @ blk.Qb @ g + cross + cross.T + ek.T @ blk.Rb @ ek
            F += g.T @ blk.Qb @ f + ek.T @ blk.Sb.T @ f
        H += gam[N].T @ pred.P @ gam[N]
        F += gam[N].T @ pred.P @ phi[N]
        self.H, self.F = 2 * H, 2 * F  # OSQP minimizes 1/2 x'Px + q'x
        self.U_unc = -np.linalg.solve(self.H, self.F)  # unconstrained dU = U_unc dz_0
        # the input at the start of block k: u_k = Eu_k x + Fu_k dz_0 (deviation);
        # with pre-stabilization u_k = v_k - Kx z_k, else u_k = v_k
        Eu, Fu = np.zeros((nu, n)), np.zeros((nu, nc))
        for k in range(N):
            Eu[2 * k:2 * k + 2, :nu] = -pred.Kx @ gam[k]
            Eu[2 * k:2 * k + 2, 2 * k:2 * k + 2] += np.eye(2)
            Fu[2 * k:2 * k + 2] = -pred.Kx @ phi[k]
        self.Eu, self.Fu = Eu, Fu

        rows, l0, u0, gl, gu = [], [], [], [], []

        def add(row, lo, hi, glo=None, ghi=None):
            rows.append(row)
            l0.append(lo)
            u0.append(hi)
            gl.append(np.zeros(n_pi) if glo is None else glo)
            gu.append(np.zeros(n_pi) if ghi is None else ghi)

        us, ud = lay["pi_uref"], lay["pi_uref"] + 1
        half_vs0 = 0.5 * pred.Vs0
        # per-motor clamp: Vf = (Vs0 + Vs_tilde - Vd) / 2, Vb = (Vs0 + Vs_tilde + Vd) / 2
        for k in cfg.motor_points():
            for sign in (-1.0, 1.0):  # Vf, Vb
                c = np.array([0.5, 0.5 * sign])
                row = c @ Eu[2 * k:2 * k + 2]
                g = np.zeros(n_pi)
                g[us], g[ud] = -0.5, -0.5 * sign
                g[:nc] = -c @ Fu[2 * k:2 * k + 2]
                add(row, pred.v_min - half_vs0, pred.v_max - half_vs0, g, g.copy())
        motor_rows = slice(0, len(rows))

        # soft pitch limit on z_1..z_N: |p_ref + dp_k| <= p_max + s_p. The slack
        # variables are scaled, s = sw * s_var with sw = 1 / soft_weight, so that
        # their cost coefficient and multipliers are O(1): a penalty weight of
        # hundreds would otherwise dominate OSQP's relative tolerances
        slack_p = nu
        sw = 1.0 / cfg.soft_weight
        ip = pred.p_index
        soft_start = len(rows)
        for k in cfg.pitch_points():
            cg, cf = gam[k][ip], phi[k][ip]
            g = np.zeros(n_pi)
            g[:nc], g[lay["pi_pref"]] = -cf, -1.0
            row = np.zeros(n)
            row[:nu], row[slack_p] = cg, sw
            add(row, -cfg.p_max, INF, g, np.zeros(n_pi))
            row = np.zeros(n)
            row[:nu], row[slack_p] = cg, -sw
            add(row, -INF, cfg.p_max, np.zeros(n_pi), g.copy())
        # soft elevation limit: e_k = e_0 + e_dot_ref t_k + de_k (true elevation)
        slack_e = -1
        if has_e:
            slack_e = nu + 1
            t_end = cfg.block_times()  # end of block k: t_end[k], s
            for k in cfg.e_points():
                cg, cf = game[k][nc], phie[k][nc, :nc]
                g = np.zeros(n_pi)
                g[:nc], g[pi_e0], g[lay["pi_edot"]] = -cf, -1.0, -t_end[k]
                row = np.zeros(n)
                row[:nu], row[slack_e] = cg, sw
                add(row, cfg.e_limits[0], INF, g, np.zeros(n_pi))
                row = np.zeros(n)
                row[:nu], row[slack_e] = cg, -sw
                add(row, -INF, cfg.e_limits[1], np.zeros(n_pi), g.copy())
        soft_rows = np.arange(soft_start, len(rows))
        self.slack_rows = np.arange(len(rows), len(rows) + n - nu)
        for j in range(nu, n):  # slacks >= 0
            row = np.zeros(n)
            row[j] = 1.0
            add(row, 0.0, INF)
        # optional input-rate limit: the first move over one loop step, then per block
        if cfg.du_max is not None:
            lengths = cfg.block_lengths()
            for k in range(N):
                for i in range(2):
                    g = np.zeros(n_pi)
                    if k == 0:  # u_0 - u_prev, u_0 = u_ref + Eu_0 x + Fu_0 dz_0
                        row = Eu[i].copy()
                        step = cfg.du_max * cfg.dt
                        g[lay["pi_uprev"] + i], g[lay["pi_uref"] + i] = 1.0, -1.0
                        g[:nc] = -Fu[i]
                    else:  # from the start of block k - 1 to the start of block k
                        row = Eu[2 * k + i] - Eu[2 * (k - 1) + i]
                        step = cfg.du_max * lengths[k - 1] * cfg.dt
                        g[:nc] = -(Fu[2 * k + i] - Fu[2 * (k - 1) + i])
                    add(row, -step, step, g, g.copy())

        self.A = np.array(rows)
        self.l0, self.u0 = np.array(l0), np.array(u0)
        self.Gl, self.Gu = np.array(gl), np.array(gu)
        self.q0 = np.zeros(n)
        self.q0[nu:] = 1.0
        self.layout = QpLayout(n_blocks=N, nc=nc, n=n, m=self.A.shape[0], slack_p=slack_p,
                               slack_e=slack_e, motor_rows=motor_rows, **lay)
        self.soft_rows = soft_rows  # pitch then elevation rows (anti-windup test)
        self._setup()

    def _setup(self) -> None:
        n = self.layout.n
        p = np.zeros((n, n))
        p[:2 * self.layout.n_blocks, :2 * self.layout.n_blocks] = self.H
        # a small curvature on the slacks keeps the KKT system regular; the
        # linear term (soft_weight) is what makes the penalty exact
        for j in range(2 * self.layout.n_blocks, n):
            p[j, j] = 1e-3 / self.cfg.soft_weight**2
        self.solver = osqp.OSQP()
        self._qlu = (self.q0.copy(), np.empty_like(self.l0), np.empty_like(self.u0))
        pi0 = np.zeros(self.layout.n_pi)
        q, lo, hi = self.vectors(pi0)
        self.solver.setup(sp.triu(sp.csc_matrix(p), format="csc"), q,
                          sp.csc_matrix(self.A), lo, hi, **self.cfg.osqp)
        # the compiled solver object behind the wrapper: update/solve/read
        # without the wrapper's per-call Python bookkeeping (~20 us)
        self._ext = self.solver._solver
        self._sol = self._ext.solution  # persistent views: .x/.y read the current solution
        self._info = self._ext.info
        self.x = np.zeros(n)
        self.y = np.zeros(self.layout.m)
        self.iters = 0
        self.status = SOLVED

    def vectors(self, pi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, l, u) of the QP for parameter vector ``pi`` (n_pi,).

        Written into buffers of this QP, reused by the next call (OSQP copies
        what it is given): a step allocates nothing here.
        """
        q, lo, hi = self._qlu
        np.matmul(self.F, pi[:self.layout.nc], out=q[:2 * self.layout.n_blocks])
        np.matmul(self.Gl, pi, out=lo)
        np.maximum(np.add(self.l0, lo, out=lo), -INF, out=lo)
        np.matmul(self.Gu, pi, out=hi)
        np.minimum(np.add(self.u0, hi, out=hi), INF, out=hi)
        return q, lo, hi

    def solve(self, pi: np.ndarray) -> int:
        """Update the workspace for ``pi``, solve (warm-started), read the solution.

        Returns the OSQP status value; ``self.x``, ``self.y``, ``self.iters``
        hold the (possibly unconverged) iterate. Never raises for a bad status.
        """
        q, lo, hi = self.vectors(pi)
        ext = self._ext
        ext.update_data_vec(q=q, l=lo, u=hi)
        ext.solve()
        info = self._info
        self.status = int(info.status_val)
        self.iters = int(info.iter)
        self.x = self._sol.x
        self.y = self._sol.y
        return self.status

    def inputs(self, dz0: np.ndarray) -> np.ndarray:
        """Input deviations at the start of each block of the last plan, (N, 2) V."""
        return (self.Eu @ self.x + self.Fu @ dz0).reshape(self.layout.n_blocks, 2)

    def slack(self) -> tuple[float, float]:
        """Largest soft-limit violations (pitch, elevation) of the last plan, rad."""
        lay, sw = self.layout, 1.0 / self.cfg.soft_weight
        se = self.x[lay.slack_e] * sw if lay.slack_e >= 0 else 0.0
        return float(self.x[lay.slack_p] * sw), float(se)

    def warm_start_unconstrained(self, dz0: np.ndarray) -> None:
        """Start the next solve from the unconstrained optimum for dz_0 (no slack, y = 0).

        Used when there is no previous solution (after a reset). The slack
        bounds start at their multiplier when no limit is active (-soft_weight):
        ADMM would otherwise take hundreds of iterations to build it up.
        """
        lay = self.layout
        x = np.zeros(lay.n)
        x[:2 * lay.n_blocks] = self.U_unc @ dz0
        y = np.zeros(lay.m)
        y[self.slack_rows] = -1.0
        self.solver.warm_start(x=x, y=y)


def _condense(a: list[np.ndarray], b: list[np.ndarray]):
    """Phi_k = A_{k-1} .. A_0 and Gamma_k (z_k = Phi_k z_0 + Gamma_k U), k = 0..N.

    a[k] (nc, nc), b[k] (nc, 2): the lifted model of block k (N blocks).
    """
    n_blocks, nc = len(a), a[0].shape[0]
    phi = np.zeros((n_blocks + 1, nc, nc))
    gam = np.zeros((n_blocks + 1, nc, 2 * n_blocks))
    phi[0] = np.eye(nc)
    for k in range(1, n_blocks + 1):
        phi[k] = a[k - 1] @ phi[k - 1]
        gam[k] = a[k - 1] @ gam[k - 1]
        gam[k][:, 2 * (k - 1):2 * k] = b[k - 1]
    return phi, gam
