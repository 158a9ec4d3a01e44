"""Estimation in the loop: LQR+I on the nonlinear plant fed by each observer (section 5.8)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.factory import ESTIMATORS, make_estimator
from hw import params, sim
from hw import references as refs
from hw.errors import ConfigError
from mpc.baseline import LQRI

PITCH_STEP = math.radians(17.2)


def _iae(plant, design, name, seed=3, **kw):
    est, imu = make_estimator(name, design, seed=1, **kw)
    cfg = sim.RunConfig(duration=8.0, references=refs.References(p=refs.step(PITCH_STEP, 1.0)),
                        e0=-plant.e_offset, seed=seed)
    log = sim.run(plant, LQRI(design), cfg, estimator=est, imu=imu)
    s = log.signals
    return float(np.sum(np.abs(s["x_p"] - s["p_ref"])) * sim.PLANT_DT), log


@pytest.fixture(scope="module")
def iae():
    plant = params.preset("heli_3_10")
    return {name: _iae(plant, plant, name)[0] for name in ESTIMATORS}


@pytest.mark.slow
def test_kalman_in_loop_within_20_percent_of_encoders(iae):
    assert iae["kalman"] <= 1.2 * iae["encoders"]


@pytest.mark.slow
def test_raw_imu_clearly_worse(iae):
    # measured 1.8x; 1.5x is "clearly worse" with margin for the seed
    assert iae["imu-raw"] >= 1.5 * iae["encoders"]
    assert iae["imu-raw"] >= 1.3 * iae["kalman"]


@pytest.mark.slow
def test_fast_path_in_loop_matches():
    plant = params.preset("heli_3_10")
    enc = _iae(plant, plant, "encoders")[0]
    fast = _iae(plant, plant, "kalman", fast=True)[0]
    assert fast <= 1.2 * enc


@pytest.mark.slow
def test_estimates_track_the_true_state():
    plant = params.preset("heli_3_10")
    _, log = _iae(plant, plant, "kalman")
    s = log.signals
    sel = log.t > 0.5
    for nm in ("p", "p_dot", "e_dot"):
        err = s[f"{nm}_hat"][sel] - s[f"x_{nm}"][sel]
        # the IMU's in-flight noise is 0.05 rad(/s); filtered, well below a tenth of that
        assert np.sqrt(np.mean(err**2)) < 0.01, nm
    # the filter speaks encoder coordinates: e_hat against the encoder, not the true angle
    assert np.sqrt(np.mean((s["e_hat"][sel] - s["e"][sel]) ** 2)) < 0.01


def test_factory_contract():
    d = params.preset("report_2019")
    assert make_estimator("encoders", d) == (None, None)
    est, imu = make_estimator("kalman", d, seed=2)
    assert est.dt == sim.PLANT_DT and imu is not None
    assert isinstance(est, sim.Estimator)
    est2, _ = make_estimator("kalman", d, seed=2)
    np.testing.assert_array_equal(est.bias.vector, est2.bias.vector)  # seeded: repeatable
    assert make_estimator("predict", d)[1] is None  # prediction reads no sensor
    with pytest.raises(ConfigError, match="unknown estimator"):
        make_estimator("magic", d)


def test_estimator_ignores_encoder_measurement():
    d = params.preset("heli_3_10")
    est, imu = make_estimator("kalman", d, seed=0)
    rng = np.random.default_rng(0)
    imu.reset(rng)
    x = np.zeros(6)
    samples = [imu.sample(k * sim.PLANT_DT, x, np.zeros(6), rng) for k in range(50)]
    u = np.full(2, d.Vs0 / 2)
    outs = []
    for meas in (np.zeros(6), np.full(6, 7.0)):
        est.reset()
        outs.append([est.step(k * sim.PLANT_DT, u, meas, s) for k, s in enumerate(samples)])
    np.testing.assert_array_equal(outs[0], outs[1])


@pytest.mark.slow
def test_model_mismatch_breaks_prediction_not_the_filter():
    """Plant 5 % stronger motors, damping and friction the design lacks (section 5.2)."""
    design = params.preset("heli_3_10")
    plant = design.with_(Kf=design.Kf * 1.05, d_p=0.02, d_e=0.05, c_p=0.005, c_e=0.02)
    enc = _iae(plant, design, "encoders")[0]
    # measured: Kalman 1.05x, prediction only 5.0x the encoder-fed IAE
    assert _iae(plant, design, "kalman")[0] <= 1.2 * enc
    assert _iae(plant, design, "predict")[0] >= 2.0 * enc


@pytest.mark.slow
def test_accelerometer_at_its_own_rate():
    """Gyro at 390 Hz, accelerometer at 100 Hz: each correction uses the rows that came."""
    from hw.imu import ImuConfig

    plant = params.preset("heli_3_10")
    enc = _iae(plant, plant, "encoders")[0]
    multi = _iae(plant, plant, "kalman", imu_config=ImuConfig(acc_rate_hz=100.0))[0]
    assert multi <= 1.2 * enc  # measured 0.99x
