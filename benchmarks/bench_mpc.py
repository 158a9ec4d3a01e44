"""MPC step time: the condensed OSQP QP of :mod:`mpc.qp` against its peers.

Usage::

    .venv/bin/python benchmarks/bench_mpc.py [--quick]

One QP, three implementations, the same sequence of problems:

* ``condensed`` (ours): the 2 ms LQR inside the prediction, move blocking
  of its correction, states eliminated, dense (60, 60) Hessian, scaled
  slacks, fixed rho = 0.05, eps 1e-3, warm start, no polishing, the
  compiled OSQP object called directly;
* ``plain OSQP``: the textbook sparse form (states as variables, dynamics as
  equality rows, unscaled slacks) with OSQP's default settings and warm start;
* ``CVXPY``: the sparse form written with ``cp.Parameter`` (compiled once,
  DPP), solved by OSQP through CVXPY with warm start and eps 1e-3.

All three have the same lifted model (30 blocks of 25 steps of 2 ms: 1.5 s),
weights, terminal cost (lifted DARE), per-motor clamps and soft limits; the
script first checks that they give the same first move at tight
tolerances on states where limits are active. The problems replayed are
those of a closed-loop MPC run on the nonlinear plant (pitch steps of
0.45 rad into the motor clamp, elevation-rate steps). Finally the MPC runs
60 s in closed loop (joystick-like pitch and elevation-rate references) and
the steps over the 2 ms deadline are counted with their cause.

do-mpc (IPOPT) is not installed; it would be the fourth peer.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import time

import numpy as np
import osqp
import scipy.sparse as sp

from hw import params, sim
from hw import references as R
from mpc.controller import MpcController
from mpc.design import OSQP_SETTINGS, MpcConfig
from mpc.qp import INF, CondensedQp

DEADLINE = 0.002


# --- the plain sparse form ---------------------------------------------------------

class PlainSparse:
    """The same QP with the states as variables (OSQP's textbook MPC form)."""

    def __init__(self, qp: CondensedQp, settings: dict):
        pr, cfg, lay = qp.pred, qp.cfg, qp.layout
        self.qp, self.N, self.nc = qp, cfg.n_blocks, lay.nc
        N, nc, ne = self.N, self.nc, self.nc + 1
        self.ne = ne
        nz, nu = (N + 1) * ne, 2 * N
        self.iz = lambda k: slice(k * ne, (k + 1) * ne)
        self.iu = lambda k: slice(nz + 2 * k, nz + 2 * k + 2)
        has_e = cfg.e_limits is not None
        n = nz + nu + 1 + int(has_e)
        self.isp, self.ise = nz + nu, nz + nu + 1
        P = sp.lil_matrix((n, n))
        for k in range(N):
            z, u = self.iz(k), self.iu(k)
            P[z.start:z.start + nc, z.start:z.start + nc] = 2 * pr.Qb
            P[z.start:z.start + nc, u] = 2 * pr.Sb
            P[u, z.start:z.start + nc] = 2 * pr.Sb.T
            P[u, u] = 2 * pr.Rb
        zN = self.iz(N)
        P[zN.start:zN.start + nc, zN.start:zN.start + nc] = 2 * pr.P
        for j in range(nz + nu, n):
            P[j, j] = 1e-3  # same curvature on the slack as the condensed form
        q = np.zeros(n)
        q[nz + nu:] = cfg.soft_weight
        lo, hi = [], []
        blocks = []

        def row(entries, lo_, hi_):
            r = sp.lil_matrix((1, n))
            for j, v in entries:
                r[0, j] = v
            blocks.append(r)
            lo.append(lo_)
            hi.append(hi_)
            return len(lo) - 1

        # initial state (the elevation deviation starts at 0)
        self.r_init = [row([(j, 1.0)], 0.0, 0.0) for j in range(ne)]
        # dynamics z_{k+1} = Ae z_k + Be u_k
        for k in range(N):
            for i in range(ne):
                ent = [(self.iz(k + 1).start + i, -1.0)]
                ent += [(self.iz(k).start + j, pr.Ae[i, j]) for j in range(ne) if pr.Ae[i, j]]
                ent += [(self.iu(k).start + j, pr.Be[i, j]) for j in range(2) if pr.Be[i, j]]
                row(ent, 0.0, 0.0)
        # per-motor clamp on u_k = v_k - Kx z_k (Kx = 0 without pre-stabilization)
        self.r_motor = []
        for k in cfg.motor_points():
            for sign in (-1.0, 1.0):
                c = np.array([0.5, 0.5 * sign])
                cz = -c @ pr.Kx
                ent = [(self.iu(k).start, c[0]), (self.iu(k).start + 1, c[1])]
                ent += [(self.iz(k).start + j, cz[j]) for j in range(nc) if cz[j]]
                self.r_motor.append(row(ent, 0.0, 0.0))
        ip = pr.p_index
        self.r_p = []
        for k in cfg.pitch_points():
            zk = self.iz(k).start + ip
            self.r_p.append((row([(zk, 1.0), (self.isp, 1.0)], -cfg.p_max, INF),
                             row([(zk, 1.0), (self.isp, -1.0)], -INF, cfg.p_max)))
        self.r_e = []
        if has_e:
            for k in cfg.e_points():
                zk = self.iz(k).start + nc
                self.r_e.append((k, row([(zk, 1.0), (self.ise, 1.0)], 0.0, INF),
                                 row([(zk, 1.0), (self.ise, -1.0)], -INF, 0.0)))
        for j in range(nz + nu, n):
            row([(j, 1.0)], 0.0, INF)
        A = sp.vstack(blocks).tocsc()
        self.l0, self.u0 = np.array(lo), np.array(hi)
        self.cfg, self.pr = cfg, pr
        self.solver = osqp.OSQP()
        self.solver.setup(sp.triu(P.tocsc(), format="csc"), q, A, self.l0, self.u0,
                          **settings)
        self.n = n

    def bounds(self, pi: np.ndarray):
        """(l, u) for the condensed form's parameter vector pi."""
        lay, cfg = self.qp.layout, self.cfg
        lo, hi = self.l0.copy(), self.u0.copy()
        dz = pi[:self.nc]
        for i, r in enumerate(self.r_init[:self.nc]):
            lo[r] = hi[r] = dz[i]
        # motor rows: the condensed form's bounds without its state term (here
        # the state is a variable of the row)
        nc = self.nc
        ml = self.qp.l0[lay.motor_rows] + self.qp.Gl[lay.motor_rows, nc:] @ pi[nc:]
        mu = self.qp.u0[lay.motor_rows] + self.qp.Gu[lay.motor_rows, nc:] @ pi[nc:]
        lo[self.r_motor], hi[self.r_motor] = ml, mu
        pref = pi[lay.pi_pref]
        for r_lo, r_hi in self.r_p:
            lo[r_lo] = -cfg.p_max - pref
            hi[r_hi] = cfg.p_max - pref
        tb = cfg.block * cfg.dt
        for k, r_lo, r_hi in self.r_e:
            off = pi[lay.pi_e0] + pi[lay.pi_edot] * k * tb
            lo[r_lo] = cfg.e_limits[0] - off
            hi[r_hi] = cfg.e_limits[1] - off
        return lo, hi

    def solve(self, pi: np.ndarray) -> np.ndarray:
        lo, hi = self.bounds(pi)
        self.solver.update(l=lo, u=hi)
        res = self.solver.solve(raise_error=False)
        return res.x[self.iu(0)] - self.pr.Kx @ pi[:self.nc], res.info.status_val


# --- CVXPY with parameters ---------------------------------------------------------

class CvxpyMpc:
    """The sparse form in CVXPY, compiled once with parameters (DPP)."""

    def __init__(self, qp: CondensedQp, **solve_kw):
        import cvxpy as cp

        pr, cfg, lay = qp.pred, qp.cfg, qp.layout
        self.qp, self.cp, self.kw = qp, cp, solve_kw
        N, nc = cfg.n_blocks, lay.nc
        ne = nc + 1
        Z = cp.Variable((N + 1, ne))
        U = cp.Variable((N, 2))
        s = cp.Variable(2, nonneg=True)
        self.dz0 = cp.Parameter(nc)
        mp = list(cfg.motor_points())
        self.mlo = cp.Parameter(2 * len(mp))
        self.mhi = cp.Parameter(2 * len(mp))
        self.pref = cp.Parameter()
        self.eoff = cp.Parameter(len(cfg.e_points()))
        M = np.block([[pr.Qb, pr.Sb], [pr.Sb.T, pr.Rb]])
        M = (M + M.T) / 2 + 1e-12 * np.eye(nc + 2)  # PSD up to rounding
        cost = 0
        cons = [Z[0, :nc] == self.dz0, Z[0, nc] == 0]
        for k in range(N):
            cost += cp.quad_form(cp.hstack([Z[k, :nc], U[k]]), M)
            cons.append(Z[k + 1] == pr.Ae @ Z[k] + pr.Be @ U[k])
        cost += cp.quad_form(Z[N, :nc], (pr.P + pr.P.T) / 2)
        cost += cfg.soft_weight * cp.sum(s) + 0.5e-3 * cp.sum_squares(s)
        uu = U[mp] - Z[mp, :nc] @ pr.Kx.T  # inputs at the clamped block starts
        vf = 0.5 * (uu[:, 0] - uu[:, 1])
        vb = 0.5 * (uu[:, 0] + uu[:, 1])
        cons += [vf >= self.mlo[0::2], vf <= self.mhi[0::2],
                 vb >= self.mlo[1::2], vb <= self.mhi[1::2]]
        for k in cfg.pitch_points():
            cons += [Z[k, pr.p_index] + self.pref <= cfg.p_max + s[0],
                     Z[k, pr.p_index] + self.pref >= -cfg.p_max - s[0]]
        for i, k in enumerate(cfg.e_points()):
            cons += [Z[k, nc] + self.eoff[i] <= cfg.e_limits[1] + s[1],
                     Z[k, nc] + self.eoff[i] >= cfg.e_limits[0] - s[1]]
        self.U = U
        self.prob = cp.Problem(cp.Minimize(cost), cons)
        self.cfg, self.lay = cfg, lay

    def solve(self, pi: np.ndarray):
        lay, cfg, qp = self.lay, self.cfg, self.qp
        self.dz0.value = pi[:lay.nc]
        nc = lay.nc
        self.mlo.value = qp.l0[lay.motor_rows] + qp.Gl[lay.motor_rows, nc:] @ pi[nc:]
        self.mhi.value = qp.u0[lay.motor_rows] + qp.Gu[lay.motor_rows, nc:] @ pi[nc:]
        self.pref.value = float(pi[lay.pi_pref])
        tb = cfg.block * cfg.dt
        self.eoff.value = np.array([pi[lay.pi_e0] + pi[lay.pi_edot] * k * tb
                                    for k in cfg.e_points()])
        self.prob.solve(**self.kw)
        return self.U.value[0] - self.qp.pred.Kx @ pi[:self.lay.nc], self.prob.status


# --- runs --------------------------------------------------------------------------

def record_problems(design, cfg: MpcConfig) -> tuple[list[np.ndarray], MpcController]:
    """Parameter vectors of every QP of a closed-loop MPC run (10 s, 5000 steps)."""
    c = MpcController(design, cfg)
    pis: list[np.ndarray] = []
    orig = c.qp.solve

    def solve(pi):
        pis.append(pi.copy())
        return orig(pi)

    c.qp.solve = solve
    refs = R.References(p=R.step(0.45, 1.0) + R.step(-0.9, 4.0) + R.step(0.45, 7.0),
                        e_dot=R.step(0.2, 2.0) + R.step(-0.4, 5.0) + R.step(0.2, 8.0))
    sim.run(design, c, sim.RunConfig(duration=10.0, references=refs, e0=-design.e_offset))
    return pis, c


def time_replay(solve, pis) -> tuple[np.ndarray, np.ndarray]:
    """(wall, thread CPU) time of each solve, s."""
    ts, cs = np.empty(len(pis)), np.empty(len(pis))
    for i, pi in enumerate(pis):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        solve(pi)
        ts[i] = time.perf_counter() - t0
        cs[i] = time.thread_time() - c0
    return ts, cs


def stats(tc: tuple[np.ndarray, np.ndarray]) -> str:
    ts, cs = tc
    us, cu = ts * 1e6, cs * 1e6
    return (f"wall median {np.median(us):7.1f} us p99 {np.percentile(us, 99):8.1f} us "
            f"max {us.max():9.1f} us, over 2 ms {np.sum(ts > DEADLINE):4d}/{ts.size} | "
            f"CPU median {np.median(cu):7.1f} us p99 {np.percentile(cu, 99):8.1f} us")


def check_first_moves(qp_tight: CondensedQp, plain: PlainSparse, cvx: CvxpyMpc, pis) -> float:
    """Largest difference of the first move (V) over states where limits bind."""
    worst = 0.0
    for pi in pis:
        qp_tight.solve(pi)
        u_c = qp_tight.inputs(pi[:qp_tight.layout.nc])[0]
        u_p, _ = plain.solve(pi)
        u_x, _ = cvx.solve(pi)
        d = max(np.abs(u_c - u_p).max(), np.abs(u_c - u_x).max())
        worst = max(worst, float(d))
        print(f"  first move condensed {np.round(u_c, 4)}  plain {np.round(u_p, 4)}  "
              f"cvxpy {np.round(u_x, 4)}   max diff {d:.1e} V")
    return worst


def closed_loop(design, cfg: MpcConfig, duration: float):
    """The MPC on the nonlinear plant with joystick-like references (heli-sim's)."""
    refs = R.References(p=R.joystick(duration, math.radians(25), seed=7),
                        e_dot=R.joystick(duration, 0.15, seed=8))
    c = MpcController(design, cfg)
    t0 = time.perf_counter()
    sim.run(design, c, sim.RunConfig(duration=duration, references=refs, e0=-design.e_offset))
    return c.stats(), time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer CVXPY solves, 20 s loop")
    args = ap.parse_args(argv)
    design = params.preset("report_2019")
    cfg = MpcConfig()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs (wall-clock "
          "figures include the time other processes hold the CPU)")
    print(f"QP: {cfg.n_blocks} blocks x {cfg.block} steps x {cfg.dt * 1e3:g} ms = "
          f"{cfg.horizon:g} s horizon at the 500 Hz loop; soft pitch {cfg.p_max} rad, "
          f"elevation {cfg.e_limits} rad, per-motor clamp [-5, 5] V")
    pis, rec = record_problems(design, cfg)
    lay = rec.qp.layout
    print(f"condensed QP: {lay.n} variables, {lay.m} rows; replaying {len(pis)} problems "
          "of a closed-loop run (pitch 0.45 rad steps into the clamp, e_dot steps)")

    tight = dict(OSQP_SETTINGS, eps_abs=1e-7, eps_rel=1e-7, max_iter=100000)
    qp_tight = CondensedQp(rec.pred, MpcConfig(osqp=tight))
    plain_tight = PlainSparse(qp_tight, dict(eps_abs=1e-7, eps_rel=1e-7, max_iter=100000,
                                             verbose=False))
    cvx_tight = CvxpyMpc(qp_tight, solver="OSQP", eps_abs=1e-7, eps_rel=1e-7,
                         max_iter=100000, warm_start=True)
    # states where the clamp or a soft limit binds: the 0.45 rad steps
    active = [pis[k] for k in (500, 502, 1000, 2000, 2010, 3500)]
    print("same QP check (eps 1e-7, states with active limits):")
    worst = check_first_moves(qp_tight, plain_tight, cvx_tight, active)
    print(f"  largest first-move difference: {worst:.2e} V")

    gc.collect()
    ours = CondensedQp(rec.pred, cfg)
    ours.warm_start_unconstrained(pis[0][:lay.nc])
    t_ours = time_replay(ours.solve, pis)
    plain = PlainSparse(ours, dict(verbose=False, warm_starting=True))
    t_plain = time_replay(plain.solve, pis)
    n_cvx = 300 if args.quick else 1000
    cvx = CvxpyMpc(ours, solver="OSQP", eps_abs=1e-3, eps_rel=1e-3, warm_start=True)
    cvx.solve(pis[0])  # compile once, outside the timing
    t_cvx = time_replay(cvx.solve, pis[:n_cvx])

    print("\nMPC step (update + solve + read), same problems, this machine (shared CPU):")
    print(f"  condensed OSQP (ours) {stats(t_ours)}")
    print(f"  plain sparse OSQP     {stats(t_plain)}")
    print(f"  CVXPY + OSQP          {stats(t_cvx)}   (first {n_cvx} problems)")
    w_ours, w_plain, w_cvx = t_ours[0], t_plain[0], t_cvx[0]
    m_ours, m_cvx = np.median(w_ours), np.median(w_cvx)
    m_ours_sub = np.median(w_ours[:n_cvx])
    p99_ours, p99_cpu = np.percentile(w_ours, 99), np.percentile(t_ours[1], 99)
    print(f"  ratio CVXPY / ours (median, same {n_cvx} problems): {m_cvx / m_ours_sub:.1f}x")
    print(f"  ratio plain / ours: median {np.median(w_plain) / m_ours:.1f}x, "
          f"p99 {np.percentile(w_plain, 99) / p99_ours:.1f}x, "
          f"max {w_plain.max() / w_ours.max():.1f}x")
    print(f"  targets: median <= 100 us: {'met' if m_ours <= 100e-6 else 'MISSED'}; "
          f">= 15x CVXPY: {'met' if m_cvx / m_ours_sub >= 15 else 'MISSED'}; "
          f"p99 < 0.5 ms: wall {'met' if p99_ours < 0.5e-3 else 'MISSED'}, "
          f"CPU {'met' if p99_cpu < 0.5e-3 else 'MISSED'}")
    print("  do-mpc (IPOPT): not installed here (it would need do-mpc==5.1.2); not run")

    dur = 20.0 if args.quick else 60.0
    st, wall = closed_loop(design, cfg, dur)
    s = st.summary()
    print(f"\nclosed loop {dur:g} s on the nonlinear plant ({s['steps']} MPC steps, "
          f"{wall:.1f} s wall), whole controller step:")
    print(f"  wall: median {s['median_us']:.1f} us, p99 {s['p99_us']:.1f} us, "
          f"max {s['max_us']:.1f} us; CPU: median {s['cpu_median_us']:.1f} us, "
          f"p99 {s['cpu_p99_us']:.1f} us, max {s['cpu_max_us']:.1f} us")
    print(f"  iterations: mean {s['mean_iters']:.1f}, max {s['max_iters']}")
    print(f"  steps over 2 ms of CPU time alone: {s['over_2ms_cpu']} = "
          f"{100 * s['over_2ms_cpu'] / s['steps']:.3f} %")
    print(f"  steps over 2 ms: {s['over_2ms']} = {s['over_2ms_pct']:.3f} % "
          f"(target <= 0.1 %: {'met' if s['over_2ms_pct'] <= 0.1 else 'MISSED'})")
    print(f"    causes: iteration cap {s['over_2ms_max_iter']}, other solver status "
          f"{s['over_2ms_status']}, preempted by the OS (wall - CPU > 1 ms) "
          f"{s['over_2ms_preempted']}, slow solve {s['over_2ms_slow_solve']}; the late "
          f"steps took at most {s['over_2ms_max_iters']} iterations (cap "
          f"{cfg.osqp['max_iter']})")
    print(f"  fallbacks over the run: shifted plan {s['fallback_plan']}, LQR "
          f"{s['fallback_lqr']}, hover {s['fallback_hover']}; iteration cap reached "
          f"{s['cause_max_iter']}, other status {s['cause_status']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
