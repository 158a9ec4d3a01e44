"""Synthetic truth: exact recovery without noise, honest intervals with noise."""

from __future__ import annotations

import numpy as np
import pytest

from ident import fitting, problem, synthetic

FULL = fitting.STRUCTURES["lag+pendulum+coulomb"]


def test_noise_free_recovers_every_parameter():
    truth = synthetic.synthetic_rig()
    logs = [synthetic.make_log(truth, duration=20.0, seed=s, noise=0.0) for s in (1, 2)]
    res = fitting.fit(logs, "heli_3_10", structure="lag+pendulum+coulomb")
    assert res.solution.converged
    for name in FULL:
        # the bar: every parameter within 0.5 % of the truth
        assert getattr(res.params, name) == pytest.approx(getattr(truth, name), rel=5e-3), name
    # geometry and masses are the anchor: untouched
    for name in ("l_c", "l_h", "l_p", "m_p", "m_c", "v_min", "v_max"):
        assert getattr(res.params, name) == getattr(truth, name)


def test_noise_free_default_structure_is_not_fooled_by_noise_level():
    # the fitted residual scale of a noise-free log is numerically zero
    truth = synthetic.synthetic_rig(friction=False).with_(tau_m=0.0, k_pitch=0.0)
    log = synthetic.make_log(truth, duration=15.0, seed=3, noise=0.0)
    res = fitting.fit([log], "heli_3_10", structure="report")
    assert np.all(res.solution.sigma < 1e-6)  # rad: rounding only
    assert res.params.Kf == pytest.approx(truth.Kf, rel=1e-4)  # exact data, exact model


@pytest.mark.slow
def test_confidence_intervals_cover_the_truth():
    """50 seeded noisy runs; the default 8 parameters free, other terms fixed at the truth."""
    truth = synthetic.synthetic_rig()
    fixed = {k: getattr(truth, k) for k in ("tau_m", "k_pitch", "c_p", "c_e", "c_lambda")}
    hits = []
    for s in range(50):
        log = synthetic.make_log(truth, duration=10.0, seed=100 + s)
        res = fitting.fit([log], "heli_3_10", problem.FitConfig(start=fixed, hover=False))
        hits.append([p.ci_low <= getattr(truth, p.name) <= p.ci_high for p in res.stats.params])
    hits = np.array(hits)
    rate = hits.mean()
    # the bar for 95 % intervals: coverage between 90 and 99 % (400 intervals)
    assert 0.90 <= rate <= 0.99, (rate, hits.mean(axis=0))
    # no single parameter badly under-covered (binomial, n = 50: 95 % +- 3 sd ~ 86 %)
    assert hits.mean(axis=0).min() >= 0.84, hits.mean(axis=0)


def test_a_quadratic_term_driven_to_zero_leaves_the_linear_thrust_fit():
    # the synthetic rig's thrust is linear (Kf2 = 0): the continuation frees Kf2 from the
    # linear-thrust fit, the data drives it to its zero bound, and the result is that
    # linear-thrust fit itself, named so (the refit with Kf2 fixed at 0 is the same problem)
    truth = synthetic.synthetic_rig()
    assert truth.Kf2 == 0.0
    logs = [synthetic.make_log(truth, duration=12.0, seed=s) for s in (3, 4)]
    cont = fitting.fit(logs, truth, problem.FitConfig(free=("Kf", "J_p", "Kf2"), max_iter=8))
    lin = fitting.fit(logs, truth, problem.FitConfig(free=("Kf", "J_p"), max_iter=8))
    assert cont.structure == "custom without Kf2"
    assert cont.params.Kf2 == 0.0
    # the same deterministic solve: equal to the last bit
    assert (cont.params.Kf, cont.params.J_p) == (lin.params.Kf, lin.params.J_p)
