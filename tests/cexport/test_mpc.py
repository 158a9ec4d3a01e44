"""The exported MPC (OSQP's generated solver inside) equals the Python MPC: the whole
controller (reference shaped to the envelope), and the law alone."""

from __future__ import annotations

import numpy as np
import pytest

from hw.sim import run
from mpc.compare import _estimators, controllers
from mpc.design import OSQP_SETTINGS, MpcConfig, config_for
from mpc.envelope import unshaped
from mpc.scenarios import SCENARIOS
from tests.cexport.conftest import scenario_setup

#: Same QP data (the generated workspace is the Python one's), same OSQP code,
#: same settings and warm start: the iterates differ only by the order of a few
#: sums, and every step takes the same iterations, so the commands agree to
#: ~3e-13 V (measured); the issue asks 1e-6 V.
TOL_V = 1e-6


def _both(name, duration, cfg=None, c_ctrl=None, law_alone=False):
    """(Python log, C log, Python MPC, C MPC) of one scenario of heli-compare (behind
    its estimator); ``law_alone``: both without the reference shaping."""
    sc, plant, design, rc = scenario_setup(name, duration)
    bare = unshaped if law_alone else (lambda ctrl: ctrl)
    py = bare(controllers(sc, design, cfg)[0])
    fresh = bare(controllers(sc, design, cfg)[0])  # exported before any solve
    c = c_ctrl(design, fresh)
    lp = run(plant, py, rc, *_estimators(sc.estimator, design, sc.seed))
    lc = run(plant, c, rc, *_estimators(sc.estimator, design, sc.seed))
    return lp, lc, py, c


def _assert_same(lp, lc, py, c):
    np.testing.assert_allclose(np.column_stack([lc["Vf"], lc["Vb"]]),
                               np.column_stack([lp["Vf"], lp["Vb"]]), rtol=0, atol=TOL_V)
    st, rec = py.stats(), c.records()
    np.testing.assert_array_equal(rec[:, 0], st.source)  # which fallback acted
    np.testing.assert_array_equal(rec[:, 1], st.cause)
    np.testing.assert_array_equal(rec[:, 2], st.iters)  # QP iterations, step by step


#: The lean design over the scenarios that drive its limits (clamp, both soft
#: limits, the travel mode); the present design over every scenario.
LEAN_SCENARIOS = ("pitch_large", "pitch_erate_large", "travel_large")


@pytest.mark.slow
@pytest.mark.parametrize("design, name", [("present", n) for n in SCENARIOS]
                         + [("lean", n) for n in LEAN_SCENARIOS])
def test_mpc_equals_python_over_60s(design, name, c_ctrl):
    """The whole controller (reference shaped) in every scenario of heli-compare:
    clamp, both soft limits, the travel mode, the mismatched plants, the Kalman
    filter in the loop; the lean design (non-uniform blocks) where its limits act."""
    lp, lc, py, c = _both(name, 60.0, config_for(design), c_ctrl=c_ctrl)
    _assert_same(lp, lc, py, c)
    v = np.column_stack([lc["Vf"], lc["Vb"]])
    assert v.max() <= 5.0 and v.min() >= -5.0  # report_2019's clamp


@pytest.mark.slow
def test_the_law_alone_equals_python_unshaped(c_ctrl):
    """Exported without shaping (mpc.envelope.unshaped: the open envelope), the C MPC
    is the Python MPC without it; the pitch governor at the soft limit stays."""
    lp, lc, py, c = _both("pitch_erate_large", 10.0, c_ctrl=c_ctrl, law_alone=True)
    _assert_same(lp, lc, py, c)


@pytest.mark.parametrize("max_iter, eps, blocks, source",
                         [(5, 1e-3, (25, 30), 1), (2, 1e-14, (2, 2), 2)])
def test_fallback_chain_equals_python(max_iter, eps, blocks, source, c_ctrl):
    """An iteration cap fails solves: 5 iterations fail a few, which the plan covers;
    2 iterations at an unreachable tolerance fail many, and an 8 ms plan soon runs
    out: the LQR fallback (integrators held). Counted alike."""
    cfg = MpcConfig(block=blocks[0], n_blocks=blocks[1], soft_dense=min(8, blocks[1]),
                    osqp={**OSQP_SETTINGS, "max_iter": max_iter, "eps_abs": eps,
                          "eps_rel": eps})
    lp, lc, py, c = _both("pitch_large", 3.0, cfg, c_ctrl)
    _assert_chain(lp, lc, py, c, source)


def _assert_chain(lp, lc, py, c, source):
    _assert_same(lp, lc, py, c)
    src = py.stats().source
    assert np.sum(src == source) >= 3, np.bincount(src)
    counts = c.counters()
    assert counts[0] == src.size
    np.testing.assert_array_equal(counts[1:5], np.bincount(src, minlength=4)[:4])
    assert counts[6 + 1] == np.sum(py.stats().cause == 1)  # MAX_ITER


def test_lean_fallback_chain_equals_python(c_ctrl):
    """The lean design's blocks differ in length (20, 80, 300 ms): the shifted plan
    covers failed steps from the block their time falls in, in C as in Python. At
    eps 1e-5 and 5 iterations one run of failed steps lasts past 100 ms (74 steps,
    measured): it reaches the third block."""
    cfg = MpcConfig.lean(osqp={**OSQP_SETTINGS, "max_iter": 5, "eps_abs": 1e-5,
                               "eps_rel": 1e-5})
    lp, lc, py, c = _both("pitch_large", 3.0, cfg, c_ctrl)
    _assert_chain(lp, lc, py, c, 1)
    solved = np.flatnonzero(py.stats().source == 0)
    assert np.diff(solved).max() > 50  # > 100 ms on the plan: its third block


@pytest.mark.parametrize("law_alone", (False, True))
def test_lean_plan_blocks_and_expiry_equal_python(law_alone, c_ctrl):
    """Bad samples after one solve: each step takes the plan's block its time falls
    in, on both sides of every block start (20, 100 ms) and of the horizon's end
    (400 ms, then hover), in C as in Python; the whole controller (its first
    reference shaped) and the law alone (mpc.envelope.unshaped on both sides)."""
    from hw import params
    from mpc.controller import MpcController

    design = params.preset("report_2019")
    cfg = MpcConfig.lean()
    bare = unshaped if law_alone else (lambda ctrl: ctrl)
    py = bare(MpcController(design, cfg))
    c = c_ctrl(design, bare(MpcController(design, cfg)))
    x = np.array([0.0, 0.0, -design.e_offset, 0.0, 0.0, 0.0])  # hover, true elevation 0
    r = np.array([0.3, 0.0, 0.0, 0.0])
    times = [0.0, 0.002, 0.018, 0.02, 0.022, 0.098, 0.1, 0.102, 0.398, 0.4, 0.402]
    bad = np.full(6, np.nan)
    u_py = np.array([py.step(t, x if t == 0 else bad, r) for t in times])
    u_c = np.array([c.step(t, x if t == 0 else bad, r) for t in times])
    np.testing.assert_allclose(u_c, u_py, rtol=0, atol=TOL_V)
    np.testing.assert_array_equal(c.records()[:, 0], py.stats().source)
    np.testing.assert_array_equal(py.stats().source, [0] + [1] * 8 + [3] * 2)  # QP, plan, hover
    # the plan's three inputs, one per block, differ (Vf 1.93, 2.03, 2.42 V, measured)
    assert len({tuple(np.round(u, 9)) for u in u_py[1:9]}) == 3


def test_infeasible_qp_stays_inside_the_limits(c_ctrl):
    """A rate-limited MPC at its clamp, the clamp lowered 1 V under its command: no input
    within the rate limit meets the new clamp, the QP is infeasible. OSQP runs to its
    cap and, as in Python, the step takes its "solved inaccurate" iterate; the command
    is clamped to the new limit, and the QP is solved again once feasible."""
    from hw import params
    from mpc.controller import MpcController

    design = params.preset("report_2019")
    c = c_ctrl(design, MpcController(design, MpcConfig(du_max=20.0)))
    x, r = np.zeros(6), np.array([0.2, 0.0, 0.0, 0.0])
    for k in range(200):
        u = c.step(k * 0.002, x, r)
    assert c.status.cause == 0 and u.max() > 4.9  # held at the clamp by the reference
    top = float(u.max()) - 1.0
    c.set_param(4, top)  # HELI_PARAM_V_MAX
    for k in range(200, 400):
        v = c.step(k * 0.002, x, r)
        assert np.all(np.isfinite(v)) and v.max() <= top
    rec = c.records()[200:]
    assert rec[0, 2] == 80 and c.counters()[0] == 400  # the cap, counted
    assert np.all(rec[-50:, 1] == 0)  # solved again


@pytest.mark.slow
def test_a_plan_beyond_the_stops_falls_back_as_in_python(c_ctrl):
    """Unshaped, the travel MPC's plan for a 20 rad travel step predicts the pitch past
    its stop (mpc.controller.Cause.DIVERGED): the C rejects those plans as Python does,
    with the same cause, the same fallback and the same command; counted."""
    from hw import params
    from hw.sim import RunConfig
    from mpc.travel import travel_mpc
    from tests.mpc.test_envelope import REQUESTS

    design = params.preset("report_2019")
    rc = RunConfig(duration=2.0, references=REQUESTS["travel_20"], e0=-design.e_offset)
    py = unshaped(travel_mpc(design))
    c = c_ctrl(design, unshaped(travel_mpc(design)))
    lp, lc = run(design, py, rc), run(design, c, rc)
    _assert_same(lp, lc, py, c)
    cause = py.stats().cause
    diverged = int(np.sum(cause == 6))  # Cause.DIVERGED = HELI_CAUSE_DIVERGED
    assert diverged > 0 and np.all(py.stats().source[cause == 6] != 0)  # never its own move
    assert c.counters()[6 + 6] == diverged


def test_a_bounded_record_keeps_the_newest_steps(c_build):
    """keep_steps (a rig session of hours) bounds the binding's record, not the steps:
    the same commands and, for the kept steps, the same record as an unbounded one."""
    from mpc.cexport.binding import CController
    from mpc.controller import MpcController

    _sc, _plant, design, _rc = scenario_setup("pitch_large", 1.0)
    folder = c_build(design, MpcController(design, MpcConfig.lean()))
    full = CController(folder)
    u_full, rec_full = [], None
    r = np.array([0.3, 0.0, 0.0, 0.0])
    xs = [np.array([0.004 * k, 0.0, -design.e_offset, 0.0, 0.0, 0.0]) for k in range(40)]
    full.reset()
    u_full = [full.step(k * 0.002, x, r) for k, x in enumerate(xs)]
    rec_full = full.records()
    kept = CController(folder, keep_steps=9)  # the same library: takes the context over
    kept.reset()
    u_kept = [kept.step(k * 0.002, x, r) for k, x in enumerate(xs)]
    np.testing.assert_array_equal(u_kept, u_full)
    np.testing.assert_array_equal(kept.records(), rec_full[-9:])
    assert kept.stats().earlier == 31
