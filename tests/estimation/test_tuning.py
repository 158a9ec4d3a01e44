"""Tuning Q from data: RMSE against the true states of a simulated LQR+I run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation import factory, offline, tuning
from estimation.estimators import KalmanEstimator
from hw import model as hw_model
from hw import params, sim
from hw import references as refs
from hw.errors import ConfigError
from mpc.baseline import LQRI

STATES = ("p", "p_dot", "e", "e_dot", "lambda", "lambda_dot")


@pytest.fixture(scope="module")
def recorded():
    """An encoder-fed LQR+I run with the IMU recorded: pitch square wave, e_dot sine."""
    plant = params.preset("heli_3_10")
    est, imu = factory.make_estimator("kalman", plant, seed=1)
    r = refs.References(p=refs.square(math.radians(15), 6.0, 1.0),
                        e_dot=refs.sine(0.15, 0.1, 2.0))
    cfg = sim.RunConfig(duration=12.0, references=r, e0=-plant.e_offset, seed=5)
    log = sim.run(plant, LQRI(plant), cfg, estimator=None, imu=imu)
    truth = np.column_stack([log.signals[f"x_{n}"] for n in STATES])
    truth[:, 2] -= plant.e_offset
    return plant, est, imu, log, truth


def _cost(recorded):
    plant, est, imu, log, truth = recorded
    sel = log.t > 1.0
    scale = truth[sel].std(axis=0)

    def cost(Q):
        e = KalmanEstimator(est.model.with_noise(Q=Q), plant, est.bias)
        xh = offline.replay(e, log, imu.names, hw_model.hover_input(plant))
        return float(np.sum(offline.rmse(xh, truth, sel)[:4] / scale[:4]))
    return cost


@pytest.mark.slow
def test_tuning_from_a_poor_start_reaches_the_default(recorded):
    cost = _cost(recorded)
    start = np.diag(factory.Q_DEFAULT) * 1e3
    res = tuning.tune_q(cost, start, max_evals=30)
    # a 1000x too large Q costs much more; the tuned one recovers most of it
    assert res.cost < 0.7 * res.cost_start
    assert res.cost < 1.25 * cost(factory.Q_DEFAULT)


@pytest.mark.slow
def test_default_q_is_a_local_optimum(recorded):
    cost = _cost(recorded)
    c0 = cost(factory.Q_DEFAULT)
    for scale in (0.1, 10.0):
        assert cost(factory.Q_DEFAULT * scale) > c0


def test_replay_reproduces_the_loop():
    """offline.replay feeds an estimator exactly as hw.sim.run does."""
    plant = params.preset("heli_3_10")
    est, imu = factory.make_estimator("kalman", plant, seed=0)
    cfg = sim.RunConfig(duration=1.0, references=refs.References(p=refs.step(0.2, 0.2)),
                        e0=-plant.e_offset, seed=2)
    log = sim.run(plant, LQRI(plant), cfg, estimator=est, imu=imu)
    xh = offline.replay(est, log, imu.names, hw_model.hover_input(plant))
    np.testing.assert_allclose(xh, np.column_stack([log.signals[f"{n}_hat"] for n in STATES]),
                               rtol=0, atol=1e-12)


def test_chi2_band_and_errors():
    lo, hi = tuning.chi2_band(6, 1)
    assert lo == pytest.approx(1.2373, abs=1e-3) and hi == pytest.approx(14.449, abs=1e-2)
    with pytest.raises(ConfigError, match="dof"):
        tuning.chi2_band(0, 5)
    with pytest.raises(ConfigError, match="6 positive"):
        tuning.tune_q(lambda q: 0.0, np.zeros(6))
