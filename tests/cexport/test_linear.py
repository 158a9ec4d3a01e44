"""The exported LQR and LQR+I equal the Python ones in heli-compare's closed loops: the
whole controller (reference shaped to the envelope, command clamped), and the law alone."""

from __future__ import annotations

import numpy as np
import pytest

from hw.sim import NativePlant, run, run_loop
from mpc import baseline
from mpc.compare import _estimators
from mpc.envelope import unshaped
from mpc.travel import TravelLQR
from tests.cexport.conftest import scenario_setup

PITCH_LOOPS = ("pitch_step", "erate_steps", "pitch_large", "pitch_erate_large", "mismatch",
               "mismatch_large", "thrust_bias", "disturbance", "kalman")
#: Same doubles in, same operations: only the order of the sums differs between
#: the C loops and numpy/CasADi, a few ulp of the 10 V commands per step; the
#: closed loop is stable, so after 30000 steps they are still far below 1e-12 V.
TOL_V = 1e-12


def _commands(log, plant):
    """The commands the motors see (the law alone leaves the clamp to the rig)."""
    return np.clip(np.column_stack([log["Vf"], log["Vb"]]), plant.v_min, plant.v_max)


def _estimator(sc, design):
    """The scenario's estimator as heli-compare builds it: (estimator, imu) or (None, None)."""
    return _estimators(sc.estimator, design, sc.seed)


@pytest.mark.slow
@pytest.mark.parametrize("name", PITCH_LOOPS)
def test_lqri_equals_python_over_60s(name, c_ctrl):
    """heli-compare's loop (compiled; the Python loop behind the Kalman filter)."""
    sc, plant, design, rc = scenario_setup(name)
    py = run(plant, baseline.LQRI(design), rc, *_estimator(sc, design))
    c = c_ctrl(design, baseline.LQRI(design))
    lc = run(plant, c, rc, *_estimator(sc, design))
    np.testing.assert_array_equal(_commands(py, plant), np.column_stack([py["Vf"], py["Vb"]]))
    np.testing.assert_allclose(_commands(lc, plant), _commands(py, plant), rtol=0, atol=TOL_V)
    np.testing.assert_allclose(lc["x_p"], py["x_p"], rtol=0, atol=TOL_V)
    assert np.all(c.records()[:, 0] == 4)  # every step from the law itself


@pytest.mark.slow
def test_the_law_alone_equals_python_unshaped(c_ctrl):
    """Exported without shaping (mpc.envelope.unshaped: the open envelope), the C is
    the law alone, as a lab group's Simulink model ran it; where the shaping binds
    (pitch_erate_large: the elevation-rate bound near the upper elevation bound) the
    two controllers differ, by 1.06 V measured."""
    sc, plant, design, rc = scenario_setup("pitch_erate_large")
    py = run(plant, unshaped(baseline.LQRI(design)), rc)
    c = c_ctrl(design, unshaped(baseline.LQRI(design)))
    lc = run_loop(NativePlant(plant), plant, c, rc)
    np.testing.assert_allclose(_commands(lc, plant), _commands(py, plant), rtol=0, atol=TOL_V)
    shaped = run(plant, baseline.LQRI(design), rc)
    assert np.max(np.abs(_commands(shaped, plant) - _commands(py, plant))) > 0.5


@pytest.mark.slow
@pytest.mark.parametrize("name", ("travel_step", "travel_large"))
def test_travel_loop_with_c_lqri_equals_python(name, c_ctrl):
    sc, plant, design, rc = scenario_setup(name)
    py = run(plant, TravelLQR(design), rc)
    outer = TravelLQR(design)
    outer.inner = c_ctrl(design, baseline.LQRI(design))
    lc = run(plant, outer, rc)
    # here the reference is numpy's own matrix-vector order (TravelLQR runs in the
    # Python loop, not the compiled one), and the slow travel loop integrates the
    # ulp-level differences for 60 s: 1.1e-12 V (travel_step) and 3.1e-12 V
    # (travel_large, 6e-13 of the command) measured
    dev = np.max(np.abs(_commands(lc, plant) - _commands(py, plant)))
    assert dev <= 5 * TOL_V, dev


@pytest.mark.slow
def test_lqr_and_the_c_rate_filter_equal_python(c_ctrl):
    """The LQR without integrator, fed by the C estimator half (its own rate filter on
    the encoder angles) instead of the loop's filtered rates."""
    sc, plant, design, rc = scenario_setup("pitch_erate_large")
    py = run(plant, baseline.LQR(design), rc)
    est, c = c_ctrl(design, baseline.LQR(design)).loop_pair()
    lc = run_loop(NativePlant(plant), plant, c, rc, estimator=est)
    np.testing.assert_allclose(_commands(lc, plant), _commands(py, plant), rtol=0, atol=TOL_V)
    # the rates of the C filter equal the loop's (same Tustin recursion, eq. of hw.sim)
    np.testing.assert_allclose(lc["p_dot_hat"], lc["p_dot"], rtol=0, atol=1e-12)


def test_lqri_short_loop_and_reset(c_ctrl):
    sc, plant, design, rc = scenario_setup("pitch_large", duration=2.0)
    py = run(plant, baseline.LQRI(design), rc)
    c = c_ctrl(design, baseline.LQRI(design))
    first = run_loop(NativePlant(plant), plant, c, rc)
    again = run_loop(NativePlant(plant), plant, c, rc)  # reset() between runs
    np.testing.assert_allclose(_commands(first, plant), _commands(py, plant), rtol=0, atol=TOL_V)
    np.testing.assert_array_equal(first["Vf"], again["Vf"])
    # the clamp binds in this scenario: the C command never leaves the limits
    assert first["Vf"].max() <= plant.v_max and first["Vb"].min() >= plant.v_min
    assert np.any(np.isclose(first["Vb"], plant.v_max))
