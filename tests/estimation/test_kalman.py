"""The Kalman filter: model, recursion, multirate correction, fixed-gain fast paths."""

from __future__ import annotations

import numpy as np
import pytest

from estimation import kalman
from hw import linear, params
from hw.errors import ConfigError

Q = np.diag([1e-6, 1e-4, 1e-6, 1e-4, 1e-6, 1e-4])
R = np.diag([0.05, 0.05, 0.02, 0.06, 0.08]) ** 2


@pytest.fixture
def model():
    return kalman.model_for(params.preset("report_2019"), Q, R)


def test_model_is_eq23a_discretized(model, report):
    # section 5.1 prints A_d, B_d for this design: 0.002 on the integrator entries,
    # K3 T = 0.0012, K1 T = 0.0011, K2 T = 0.00018 (rounded in the report)
    assert model.A[0, 1] == pytest.approx(0.002, abs=1e-12)
    assert model.A[5, 0] == pytest.approx(report.K3 * 0.002, rel=1e-3)
    assert model.A[5, 0] == pytest.approx(0.0012, abs=5e-5)
    assert model.B[1, 1] == pytest.approx(0.0011, abs=5e-5)
    assert model.B[3, 0] == pytest.approx(0.00018, abs=5e-6)
    np.testing.assert_array_equal(model.C, linear.imu_output_matrix())


def _exact_prior(P, A, Q):
    """Covariance of A x + w through the columns of A L (L L^T = P): no transposes typed."""
    L = np.linalg.cholesky(P)
    cols = [A @ L[:, j] for j in range(6)]
    return sum(np.outer(c, c) for c in cols) + Q


def _ensemble_covariance(P0, A, Q, steps, rng, n=10_000):
    """Brute force: propagate n samples of x ~ N(0, P0) through x <- A x + w, steps times."""
    x = np.linalg.cholesky(P0) @ rng.standard_normal((6, n))
    lq = np.linalg.cholesky(Q)
    for _ in range(steps):
        x = A @ x + lq @ rng.standard_normal((6, n))
    return x @ x.T / n


P0_DIAG = np.diag([0.01, 0.04, 0.01, 0.04, 0.01, 0.04])


@pytest.fixture(scope="module")
def ensemble_1s():
    """Sample covariance after 500 prediction steps (shared: it is the slow part)."""
    m = kalman.model_for(params.preset("report_2019"), Q, R)
    return _ensemble_covariance(P0_DIAG, m.A, m.Q, 500, np.random.default_rng(500))


def test_covariance_prediction_against_brute_force(model, rng, ensemble_1s):
    # one step, a full correlated P: exact against the column propagation
    m = rng.normal(size=(6, 6))
    P = m @ m.T + 0.1 * np.eye(6)
    _, Pk = kalman.predict(np.zeros(6), P, model.A, model.B, np.zeros(2), model.Q)
    np.testing.assert_allclose(Pk, _exact_prior(P, model.A, model.Q), rtol=1e-12, atol=1e-15)
    # one second of prediction only (eq. 32, 34) through the filter class, against samples
    f = kalman.KalmanFilter(model, P0=P0_DIAG)
    for _ in range(500):
        f.step(np.zeros(2), None)
    mc = ensemble_1s
    # 10k samples: a variance's relative standard error is sqrt(2 / n) = 1.4 %, so 6 %
    np.testing.assert_allclose(np.diag(f.P), np.diag(mc), rtol=0.06)
    corr = mc[0, 1] / np.sqrt(mc[0, 0] * mc[1, 1])
    assert corr > 0.5  # the integrator couples p and p_dot: the check sees off-diagonals
    np.testing.assert_allclose(f.P[0, 1], mc[0, 1], rtol=0.1)  # covariance: larger error


def test_untransposed_a_is_caught(model, ensemble_1s):
    """The report's bug (A P A instead of A P A^T, appendix B.2) fails that check."""
    Pb = P0_DIAG.copy()
    for _ in range(500):
        Pb = model.A @ Pb @ model.A + model.Q
    mc = ensemble_1s
    # the pitch variance misses the integrated rate uncertainty: far beyond the 6 %
    assert abs(Pb[0, 0] / mc[0, 0] - 1.0) > 0.5
    assert abs(Pb[2, 2] / mc[2, 2] - 1.0) > 0.5


def test_joseph_correction_equals_textbook_forms(model, rng):
    m = rng.normal(size=(6, 6))
    P = m @ m.T + 0.1 * np.eye(6)
    x = rng.normal(size=6)
    y = rng.normal(size=5)
    xh, Ph, nu, S = kalman.correct(x, P, y, model.C, model.R)
    K = P @ model.C.T @ np.linalg.inv(model.C @ P @ model.C.T + model.R)
    # with the optimal gain (eq. 36), Joseph (eq. 33) = (I - K C) P
    np.testing.assert_allclose(Ph, (np.eye(6) - K @ model.C) @ P, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(xh, x + K @ (y - model.C @ x), rtol=1e-12)
    f = kalman.KalmanFilter(model, x0=x, P0=P)
    f.correct(y)
    np.testing.assert_allclose(f.x, xh, rtol=1e-12)
    np.testing.assert_allclose(f.P, Ph, rtol=1e-10, atol=1e-14)


def test_partial_measurement_uses_its_own_r_block(model, rng):
    m = rng.normal(size=(6, 6))
    P = m @ m.T + 0.1 * np.eye(6)
    x = rng.normal(size=6)
    y = rng.normal(size=5)
    y_part = y.copy()
    y_part[3:] = np.nan  # only the gyro arrived
    f = kalman.KalmanFilter(model, x0=x, P0=P)
    f.correct(y_part)
    xh, Ph, _, _ = kalman.correct(x, P, y[:3], model.C[:3], model.R[:3, :3])
    np.testing.assert_allclose(f.x, xh, rtol=1e-12)
    np.testing.assert_allclose(f.P, Ph, rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(f.rows, [0, 1, 2])


def test_no_measurement_is_prediction_only(model, rng):
    f = kalman.KalmanFilter(model, x0=rng.normal(size=6))
    x0, P0 = f.x.copy(), f.P.copy()
    u = np.array([0.3, -0.2])
    f.step(u, None)
    xp, Pp = kalman.predict(x0, P0, model.A, model.B, u, model.Q)  # eq. (32), (34)
    np.testing.assert_allclose(f.x, xp, rtol=1e-12)
    np.testing.assert_allclose(f.P, Pp, rtol=1e-12)
    f.step(u, np.full(5, np.nan))
    assert not f.corrected


def _run_tv(model, P0, ys, us):
    f = kalman.KalmanFilter(model, P0=P0)
    out = np.empty((len(ys), 6))
    for k, (u, y) in enumerate(zip(us, ys, strict=True)):
        out[k] = f.step(u, y)
    return out


def _run_fixed(filt, ys, us):
    out = np.empty((len(ys), 6))
    for k, (u, y) in enumerate(zip(us, ys, strict=True)):
        out[k] = filt.step(u, y)
    return out


def _signals(rng, n, pattern):
    us = np.column_stack([np.sin(np.arange(n) * 0.01), np.cos(np.arange(n) * 0.007)])
    ys = [rng.normal(scale=0.1, size=5) if pattern[k] else None for k in range(n)]
    return us, ys


def test_steady_state_gain_agrees_with_time_varying(model, rng):
    gains, priors = kalman.riccati_gains(model, np.ones(1, bool))
    K = gains[0]
    # started at the converged covariance, the time-varying filter keeps the fixed gain
    P_post = (np.eye(6) - K @ model.C) @ priors[0]
    n = 3000
    us, ys = _signals(rng, n, np.ones(n, bool))
    fast = kalman.FixedGainFilter(model, np.stack([np.zeros_like(K), K]))
    a = _run_tv(model, P_post, ys, us)
    b = _run_fixed(fast, ys, us)
    # same gains up to the convergence tolerance 1e-10 of riccati_gains (lambda's
    # variance keeps growing, which the gains do not see); estimates of order 1
    np.testing.assert_allclose(a, b, atol=1e-7)


def test_periodic_gains_agree_with_time_varying(model, rng):
    pattern = kalman.nominal_pattern(390.0, ticks=50)  # the 39-in-50 pattern of a 390 Hz clock
    assert pattern.sum() == 39
    gains, priors = kalman.riccati_gains(model, pattern)
    P_start = priors[-1]  # prior before phase 0's predecessor: rebuild the posterior
    if pattern[-1]:
        K = gains[-1]
        P_start = (np.eye(6) - K @ model.C) @ priors[-1] @ (np.eye(6) - K @ model.C).T \
            + K @ model.R @ K.T
    n = 2500
    pat = np.tile(pattern, n // 50)
    us, ys = _signals(rng, n, pat)
    fast = kalman.FixedGainFilter(model, gains, phase=True)
    a = _run_tv(model, P_start, ys, us)
    b = _run_fixed(fast, ys, us)
    np.testing.assert_allclose(a, b, atol=1e-7)  # as above: converged to 1e-10


def test_gap_gains_close_to_time_varying_on_irregular_arrivals(model, rng):
    n = 20000
    t = np.cumsum(rng.uniform(0.8, 1.2, n) / 390.0)
    pat = np.zeros(n, bool)
    idx = np.ceil(t / 0.002).astype(int)
    pat[idx[idx < n]] = True
    x = np.zeros(6)
    truth, ys = np.empty((n, 6)), []
    lq, lr = np.linalg.cholesky(model.Q), np.linalg.cholesky(model.R)
    us = np.zeros((n, 2))
    for k in range(n):
        x = model.A @ x + lq @ rng.standard_normal(6)
        truth[k] = x
        ys.append(model.C @ x + lr @ rng.standard_normal(5) if pat[k] else None)
    a = _run_tv(model, np.eye(6) * 1e-4, ys, us)
    fast = kalman.FixedGainFilter(model, kalman.gap_gains(model, kalman.nominal_pattern(390.0)))
    b = _run_fixed(fast, ys, us)
    sel = slice(5000, None)  # after the time-varying filter's start-up
    rmse_tv = np.sqrt(np.mean((a[sel] - truth[sel]) ** 2, axis=0))
    rmse_fg = np.sqrt(np.mean((b[sel] - truth[sel]) ** 2, axis=0))
    gap = np.sqrt(np.mean((a[sel] - b[sel]) ** 2, axis=0))
    obs = [0, 1, 2, 3, 5]  # lambda is unobservable: both drift alike
    # the fixed gains lose at most 5 % of accuracy on the jittered schedule...
    assert np.all(rmse_fg[obs] <= 1.05 * rmse_tv[obs])
    # ...and the two estimates differ by well under the estimation error itself
    assert np.all(gap[obs] < 0.25 * rmse_tv[obs])


def test_fixed_gain_partial_measurement_falls_back(model):
    K = kalman.steady_state_gain(model)
    f = kalman.FixedGainFilter(model, np.stack([np.zeros_like(K), K]))
    y = np.array([0.1, 0.2, 0.3, np.nan, np.nan])
    f.step(np.zeros(2), y)
    xp = np.zeros(6)
    ref = xp + K[:, :3] @ (y[:3] - model.C[:3] @ xp)
    np.testing.assert_allclose(f.x, ref, rtol=1e-12)


@pytest.mark.parametrize("field, value, match", [
    ("Q", np.eye(5), r"Q must have shape \(6, 6\)"),
    ("R", -np.eye(5), "R must be positive definite"),
    ("Q", np.triu(np.ones((6, 6))), "Q must be symmetric"),
])
def test_model_validation(model, field, value, match):
    kw = dict(A=model.A, B=model.B, C=model.C, Q=model.Q, R=model.R)
    kw[field] = value
    with pytest.raises(ConfigError, match=match):
        kalman.KalmanModel(**kw)


def test_gains_need_a_measurement(model):
    with pytest.raises(ConfigError, match="at least one step"):
        kalman.periodic_gains(model, np.zeros(5, bool))
