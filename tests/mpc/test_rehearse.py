"""A controller's dry run (``rehearse``, for the rig bridge) leaves its answers unchanged.

The rig server rehearses the answering stage just before each sample is due
(hw.rig.server.ServerConfig.rehearse_s). The same input sequence, fed once plainly
and once with a rehearsal on other data before every step, must give the same
commands bit for bit: a rehearsal that moved an integrator, the output hold, the
MPC's plan, its anti-windup, its solver's warm start or the C context would change
them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hw.params import preset
from hw.sim import PLANT_DT
from mpc.baseline import LQR, LQRI, PDPitch
from mpc.controller import MpcController

PLANT = preset("report_2019")
N = 600  # 1.2 s at 500 Hz: past the MPC's cold start and through a bad sample


def _inputs(seed: int = 0):
    """(t, x_hat (6,), r (4,)) of N steps: a swinging rig, a pitch reference beyond the
    envelope from step 200, NaN samples at 300-302, noise."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(N):
        t = k * PLANT_DT
        x = np.array([0.3 * math.sin(3 * t), -0.05 + 0.05 * math.sin(t), 0.4 * t,
                      0.9 * math.cos(3 * t), 0.05 * math.cos(t), 0.4]) + rng.normal(0, 1e-3, 6)
        r = np.array([0.2 if k < 200 else 2.0, 0.05, 0.0, 0.0])
        if 300 <= k < 303:
            x[1] = math.nan
        out.append((t, x, r))
    return out


def _commands(ctrl, rehearse: bool) -> np.ndarray:
    other = _inputs(seed=1)
    u = []
    for k, (t, x, r) in enumerate(_inputs()):
        if rehearse:
            # the server rehearses on the last sample; other data is the stronger test
            to, xo, ro = other[(k * 7) % N]
            ctrl.rehearse(to, xo, ro)
            ctrl.rehearse(t, x.copy(), r.copy())
        u.append(np.array(ctrl.step(t, x.copy(), r.copy()), dtype=float))
    return np.array(u)


def _c(name):
    from mpc.cexport.factory import c_controller

    return c_controller(name, PLANT)


@pytest.mark.parametrize("make", [lambda: PDPitch(PLANT), lambda: LQR(PLANT),
                                  lambda: LQRI(PLANT), lambda: MpcController(PLANT),
                                  lambda: _c("lqri-c")],
                         ids=["pd", "lqr", "lqri", "mpc", "lqri-c"])
def test_rehearsals_leave_the_commands_bit_for_bit(make):
    plain = _commands(make(), rehearse=False)
    rehearsed = _commands(make(), rehearse=True)  # (a C export: the same library, reset)
    assert np.isfinite(plain).all()
    assert np.ptp(plain[:, 0]) > 0.1  # the commands move: the comparison means something
    np.testing.assert_array_equal(rehearsed, plain)


def test_a_c_rehearsal_restores_the_context_and_an_mpc_export_has_none():
    c = _c("lqri-c")
    seq = _inputs()
    for t, x, r in seq[:50]:
        c.step(t, x, r)
    ctx, status, steps = bytes(c._ctx), bytes(c.status), c.counters().copy()
    c.rehearse(*seq[400])
    assert bytes(c._ctx) == ctx and bytes(c.status) == status
    np.testing.assert_array_equal(c.counters(), steps)
    assert _c("mpc-c").rehearse is None  # its solver's workspace is not in the context



def test_an_mpc_rehearsal_does_not_touch_the_solver_or_its_record():
    c = MpcController(PLANT)
    seq = _inputs()
    for t, x, r in seq[:50]:
        c.step(t, x, r)
    x_before, y_before = c.qp.x.copy(), c.qp.y.copy()
    steps, iters = c._log.n, c.qp.iters
    gamma, plan, u_prev = c.gamma.copy(), c._plan.copy(), c._u_prev.copy()
    c.rehearse(*seq[400])
    np.testing.assert_array_equal(c.qp.x, x_before)
    np.testing.assert_array_equal(c.qp.y, y_before)
    assert (c._log.n, c.qp.iters) == (steps, iters)
    np.testing.assert_array_equal(c.gamma, gamma)
    np.testing.assert_array_equal(c._plan, plan)
    np.testing.assert_array_equal(c._u_prev, u_prev)
