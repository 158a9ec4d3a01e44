"""The mechanical stops of hw.model: zero inside, off reproduces the report's model,
and they hold the arm where the free model runs away."""

import math

import casadi as ca
import numpy as np
import pytest

from hw import model, sim
from hw.errors import ConfigError
from hw.model import State


def _accel(angle, rate, lo=-0.5, hi=0.5, k=2e4):
    return float(ca.DM(model.stop_accel(angle, rate, lo, hi, k)))


def test_stop_accel_zero_inside_and_off():
    for a in np.linspace(-0.5, 0.5, 11):
        assert _accel(a, 3.0) == 0.0  # exactly zero between the stops
    assert _accel(0.9, 3.0, k=0.0) == 0.0
    assert _accel(-0.6, 0.0) > 0.0 and _accel(0.6, 0.0) < 0.0  # pushes back inside
    # k pen^2 at rest: 2e4 * 0.1^2 = 200 rad/s^2; moving in adds damping
    assert _accel(0.6, 0.0) == pytest.approx(-200.0, rel=1e-12)
    assert _accel(0.6, 1.0) < _accel(0.6, 0.0)


def test_stops_off_or_not_reached_reproduce_the_free_model(report, rng):
    """A run that stays inside the stops is the same, bit for bit, with and without."""
    n = 1500
    vd = 0.3 * np.sin(np.arange(n) * 0.004)
    vs = report.Vs0 + 0.3 * np.cos(np.arange(n) * 0.003)
    u = np.column_stack(model.vs_vd_to_vf_vb(vs, vd))
    x0 = model.hover_state(report)
    on = sim.simulate_inputs(report, x0, u)
    off = sim.simulate_inputs(report.with_(k_stop=0.0), x0, u)
    assert np.all(on[:, State.E] < report.e_stop_high)
    assert np.all(on[:, State.E] > report.e_stop_low)
    np.testing.assert_array_equal(on, off)


def test_arm_rests_on_the_table(report):
    """Motors off from hover: the arm falls onto the lower stop and stays there."""
    u = np.zeros((2500, 2))  # 5 s
    x0 = model.hover_state(report)
    xs = sim.simulate_inputs(report, x0, u)
    free = sim.simulate_inputs(report.with_(k_stop=0.0), x0, u)
    assert free[-1, State.E] < report.e_stop_low - 0.5  # the free model falls through
    e = xs[:, State.E]
    # the head sinks sqrt(a_g / k_stop) ~ 0.006 rad into the table under gravity
    # and at most ~0.03 rad at the impact (rate ~1.5 rad/s): 0.05 bounds both
    assert e.min() > report.e_stop_low - 0.05
    assert abs(e[-1] - report.e_stop_low) < 0.01
    assert abs(xs[-1, State.E_DOT]) < 1e-3  # at rest


def test_pitch_and_elevation_stops_hold_full_thrust(report):
    """Full differential and then full sum voltage for 5 s: the pitch stays at its
    stop and the elevation at the upper stop; the free model spins away."""
    n = 2500
    u = np.tile([-5.0, 5.0], (n, 1))  # full Vd: pitch runs into its stop
    up = np.tile([5.0, 5.0], (n, 1))  # full Vs: the arm climbs to the upper stop
    x0 = model.hover_state(report)
    xs = sim.simulate_inputs(report, x0, u)
    assert np.max(np.abs(xs[:, State.P])) < report.p_stop + 0.15  # impact at ~6 rad/s
    free = sim.simulate_inputs(report.with_(k_stop=0.0), x0, u)
    assert np.max(np.abs(free[:, State.P])) > math.pi
    xs = sim.simulate_inputs(report, x0, up)
    assert np.max(xs[:, State.E]) < report.e_stop_high + 0.1
    assert np.all(np.isfinite(xs))


def test_stops_keep_a_singular_travel_inertia_away(report):
    """k_cf J_e sin^2 e reaches J_lambda at |e| = 1.2 rad here: the free model
    goes singular at full thrust, the stops keep the arm far from it."""
    p = report.with_(k_cf=1.0, J_e=1.2, J_lambda=1.2 * math.sin(1.2) ** 2 + 1e-3)
    up = np.tile([5.0, 5.0], (3000, 1))
    xs = sim.simulate_inputs(p, model.hover_state(p), up)
    assert np.all(np.isfinite(xs))
    assert np.max(xs[:, State.E]) < p.e_stop_high + 0.1


def test_stop_rules():
    from hw.params import preset
    base = preset("report_2019")
    with pytest.raises(ConfigError, match="e_stop_low must be < e_stop_high"):
        base.with_(e_stop_low=0.7)
    with pytest.raises(ConfigError, match="p_stop"):
        base.with_(p_stop=-1.0)
    with pytest.raises(ConfigError, match="within"):
        base.with_(e_stop_high=1.2)
    base.with_(e_stop_high=1.2, k_stop=0.0)  # stops off: no range rule
