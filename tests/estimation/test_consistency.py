"""NEES / NIS consistency over 50 seeded runs, and white innovations (simulated data)."""

from __future__ import annotations

import numpy as np
import pytest

from estimation import kalman, noise, tuning
from estimation.factory import Q_DEFAULT
from hw import params

N_RUNS = 50
N_STEPS = 1500
R_SIM = np.diag([0.05, 0.05, 0.05, 0.05, 0.05]) ** 2
P0 = np.diag([0.1, 0.1, 0.1, 0.1, 0.01, 0.1]) ** 2


def _arrivals(rng, n):
    """The rig's IMU timing: a 390 Hz clock with 10 % jitter polled every 2 ms."""
    t = np.cumsum(rng.uniform(0.85, 1.15, n) / 390.0)
    idx = np.ceil(t / 0.002).astype(int)
    pat = np.zeros(n, bool)
    pat[idx[idx < n]] = True
    return pat


def _monte_carlo(filter_model, truth_model, seed=0):
    rng = np.random.default_rng(seed)
    errs, covs, nis, innov = [], [], [], []
    k = np.arange(N_STEPS)
    u = np.column_stack([0.5 * np.sin(k * 0.01), 0.3 * np.cos(k * 0.013)])
    for _ in range(N_RUNS):
        arr = _arrivals(rng, N_STEPS)
        data = tuning.simulate_linear(truth_model, N_STEPS, arr, rng, P0=P0, u=u)
        f = kalman.KalmanFilter(filter_model, P0=P0)
        xs, Ps, ni, nu_run = np.empty((N_STEPS, 6)), np.empty((N_STEPS, 6, 6)), [], []
        for j in range(N_STEPS):
            if j > 0:
                f.predict(u[j - 1])
            if arr[j]:
                f.correct(data.y[j])
                ni.append(f.nu @ np.linalg.solve(f.S, f.nu))
                nu_run.append(np.linalg.solve(np.linalg.cholesky(f.S), f.nu))
            xs[j], Ps[j] = f.x, f.P
        errs.append(xs - data.x)
        covs.append(Ps)
        nis.append(ni[:1100])
        innov.append(np.array(nu_run))
    return np.array(errs), np.array(covs), np.array(nis), innov


@pytest.fixture(scope="module")
def consistent():
    m = kalman.model_for(params.preset("heli_3_10"), Q_DEFAULT * 100, R_SIM)
    return _monte_carlo(m, m)


@pytest.mark.slow
def test_nees_inside_chi_square_band(consistent):
    errs, covs, _, _ = consistent
    c = tuning.nees_consistency(errs, covs)
    lo, hi = c.band
    # chi2(300) / 50: the 95 % band of the mean NEES of 50 runs, 6 states
    assert lo == pytest.approx(5.08, abs=0.01) and hi == pytest.approx(7.00, abs=0.01)
    # 95 % of the steps expected inside; the steps are correlated in time, so the
    # observed share scatters: 85 % leaves room for that and fails any real bias
    assert c.inside >= 0.85
    # mean over all runs and steps within 10 % of the 6 degrees of freedom
    assert abs(c.overall - 6.0) < 0.6


@pytest.mark.slow
def test_nis_inside_chi_square_band(consistent):
    _, _, nis, _ = consistent
    lo, hi = tuning.chi2_band(5, N_RUNS)
    mean = nis.mean(axis=0)
    assert np.mean((mean >= lo) & (mean <= hi)) >= 0.9  # 95 % expected, as above
    assert abs(nis.mean() - 5.0) < 0.25  # 5 rows per full sample; 55k draws: s.e. 0.014


@pytest.mark.slow
def test_innovations_are_white(consistent):
    _, _, _, innov = consistent
    # whitened innovations of each run: the Ljung-Box test passes at 5 % in most runs
    passes = [noise.whiteness(run[:, i], lags=15).white for run in innov[:20] for i in range(5)]
    assert np.mean(passes) >= 0.85  # 95 % expected of a white sequence (100 tests)


@pytest.mark.slow
def test_mistuned_filter_fails_nees():
    """The test can fail: a filter that trusts its sensors 10x too much is caught."""
    m = kalman.model_for(params.preset("heli_3_10"), Q_DEFAULT * 100, R_SIM)
    wrong = m.with_noise(R=R_SIM / 10.0)
    errs, covs, nis, _ = _monte_carlo(wrong, m, seed=1)
    c = tuning.nees_consistency(errs, covs)
    assert c.overall > c.band[1]
    assert nis.mean() > tuning.chi2_band(5, N_RUNS)[1]


@pytest.mark.slow
def test_nees_on_the_nonlinear_plant():
    """50 seeded closed-loop runs on the nonlinear plant, each with its own IMU unit.

    The filter's model is linear, its IMU bias is a 2 s calibration and the
    truth includes the head's own accelerations, so this is the honest case:
    the mean NEES of the five observable states (lambda is not) stays inside
    its 95 % band. Measured: 4.74 in [4.16, 5.91]; 84 % of the steps inside.
    """
    import math

    from estimation import factory, offline
    from estimation.estimators import KalmanEstimator
    from hw import model as hw_model
    from hw import references as refs
    from hw import sim
    from mpc.baseline import LQRI

    plant = params.preset("heli_3_10")
    names = ("p", "p_dot", "e", "e_dot", "lambda", "lambda_dot")
    obs = [0, 1, 2, 3, 5]
    errs, covs = [], []
    for run in range(N_RUNS):
        est, imu = factory.make_estimator("kalman", plant, seed=run)
        cfg = sim.RunConfig(duration=4.0,
                            references=refs.References(p=refs.step(math.radians(17.2), 1.0)),
                            e0=-plant.e_offset, seed=100 + run)
        log = sim.run(plant, LQRI(plant), cfg, imu=imu)
        truth = np.column_stack([log.signals[f"x_{n}"] for n in names])
        truth[:, 2] -= plant.e_offset
        kf = KalmanEstimator(est.model, plant, est.bias, P0=np.eye(6) * 1e-4)
        kf.reset()
        raw = np.column_stack([log.signals[n] for n in imu.names])
        u = offline.log_commands(log)
        prev = hw_model.hover_input(plant)
        xs, Ps = np.empty((log.t.size, 6)), np.empty((log.t.size, 6, 6))
        for k in range(log.t.size):
            sample = None if np.all(np.isnan(raw[k])) else raw[k]
            xs[k] = kf.step(0.0, prev, None, sample)
            Ps[k] = kf.filter.P
            prev = u[k]
        errs.append((xs - truth)[250:, obs])  # after 0.5 s of start-up
        covs.append(Ps[250:][:, obs][:, :, obs])
    c = tuning.nees_consistency(np.array(errs), np.array(covs))
    assert c.band[0] <= c.overall <= c.band[1]
    assert c.inside >= 0.75  # measured 0.84: steps correlated over ~1 s, bias per unit
