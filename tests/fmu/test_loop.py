"""The project's controllers closing the loop on the exported FMU (hw.fmuplant)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hw import fmuplant, params, sim
from hw.errors import ConfigError
from hw.references import References, step
from mpc.baseline import LQRI


def test_lqri_pitch_step_on_fmu_equals_python_simulator(heli_fmu):
    p = params.preset("report_2019")
    cfg = sim.RunConfig(duration=6.0, references=References(p=step(math.radians(17.2), 1.0)),
                        e0=-p.e_offset, name="pitch-step")
    on_fmu = fmuplant.run(heli_fmu, LQRI(p), cfg)
    on_sim = sim.run(p, LQRI(p), cfg)
    # same RK4 code, same sensor model, same controller: rounding-level agreement
    for key in ("p", "p_dot", "e", "e_dot", "lambda", "x_p", "x_e"):
        np.testing.assert_allclose(on_fmu[key], on_sim[key], rtol=0, atol=1e-9, err_msg=key)
    np.testing.assert_allclose(on_fmu["Vf"], on_sim["Vf"], rtol=0, atol=1e-8)  # V, gains ~10
    # and the response is a real step response: pitch reaches the reference
    tail = on_fmu.t > 5.0
    assert abs(np.mean(on_fmu["p"][tail]) - math.radians(17.2)) < math.radians(1.0)
    assert on_fmu.meta["source"].startswith("fmu:")


def test_lqri_on_lagged_fmu_with_disturbance(lag_fmu, lag_params):
    cfg = sim.RunConfig(duration=3.0, references=References(p=step(0.2, 0.5)),
                        e0=-lag_params.e_offset,
                        disturbance=sim.Disturbance(elevation=lambda t: 0.05 * (t > 1.5)))
    on_fmu = fmuplant.run(lag_fmu, LQRI(lag_params), cfg)
    on_sim = sim.run(lag_params, LQRI(lag_params), cfg)
    np.testing.assert_allclose(on_fmu["x_e"], on_sim["x_e"], rtol=0, atol=1e-9)  # rounding


def test_kalman_with_imu_on_fmu_equals_python_simulator(heli_fmu):
    """The in-loop filter fed by the simulated IMU: the FMU's der(x) drives the sensor."""
    from estimation.factory import make_estimator

    p = params.preset("report_2019")
    cfg = sim.RunConfig(duration=3.0, references=References(p=step(0.2, 0.5)),
                        e0=-p.e_offset, seed=4)
    logs = []
    for runner in (lambda e, i: fmuplant.run(heli_fmu, LQRI(p), cfg, estimator=e, imu=i),
                   lambda e, i: sim.run(p, LQRI(p), cfg, estimator=e, imu=i)):
        est, imu = make_estimator("kalman", p, seed=1)
        logs.append(runner(est, imu))
    on_fmu, on_sim = logs
    # same plant code, same noise draws: rounding-level agreement through filter and loop
    for key in ("x_p", "x_e", "p_hat", "imu_gx", "imu_ax", "imu_az"):
        ok = np.isfinite(on_sim[key])
        assert ok.sum() > 1000, key  # the IMU did deliver (78 % of the ticks)
        np.testing.assert_array_equal(np.isfinite(on_fmu[key]), ok)
        np.testing.assert_allclose(on_fmu[key][ok], on_sim[key][ok], rtol=0, atol=1e-9,
                                   err_msg=key)


def test_state_count_mismatch_is_a_clear_error(heli_fmu, lag_params):
    cfg = sim.RunConfig(duration=0.1)
    with pytest.raises(ConfigError, match="motor-lag structure is fixed at export"):
        fmuplant.run(heli_fmu, LQRI(lag_params), cfg, params=lag_params)


def test_missing_or_foreign_file(tmp_path):
    with pytest.raises(ConfigError, match="FMU file not found"):
        fmuplant.FmuPlant(tmp_path / "none.fmu")
    junk = tmp_path / "junk.fmu"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="not a readable FMU"):
        fmuplant.FmuPlant(junk)
