"""Tuning Q from data and the filter's consistency tests (report section 5.7).

* :func:`tune_q`: diagonal Q minimizing the normalized RMSE of the filtered
  states against encoder truth (the report's metric, done by an optimizer
  rather than by eye), in log10 space with Nelder-Mead.
* NEES (normalized estimation error squared, needs the true state) and NIS
  (normalized innovation squared, needs only the data), averaged over M
  Monte-Carlo runs and compared with the two-sided chi-square band: a
  consistent filter keeps M * mean NEES ~ chi2(M n).
* :func:`simulate_linear`: data from the filter's own model with known Q
  and R, the reference case where both tests must pass.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.stats

from estimation.kalman import NX, KalmanModel
from hw.errors import ConfigError


def chi2_band(dof: int, runs: int, alpha: float = 0.05) -> tuple[float, float]:
    """Two-sided (1 - alpha) band of the mean of ``runs`` chi-square(dof) values."""
    if dof < 1 or runs < 1:
        raise ConfigError(f"chi2_band needs dof >= 1 and runs >= 1, got {dof}, {runs}")
    n = dof * runs
    return (float(scipy.stats.chi2.ppf(alpha / 2, n) / runs),
            float(scipy.stats.chi2.ppf(1 - alpha / 2, n) / runs))


def nees(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    """e^T P^-1 e per step: err (N, n), P (N, n, n) -> (N,)."""
    sol = np.linalg.solve(P, err[..., None])[..., 0]
    return np.einsum("ki,ki->k", err, sol)


@dataclass(frozen=True)
class Consistency:
    """Mean NEES over runs per step against its band, and the fraction inside."""

    mean_nees: np.ndarray  # (N,)
    band: tuple[float, float]
    inside: float  # fraction of steps with the mean inside the band
    overall: float  # mean over steps and runs (dof expected)


def nees_consistency(errors: np.ndarray, covs: np.ndarray, alpha: float = 0.05) -> Consistency:
    """errors (M, N, n), covs (M, N, n, n) of M runs -> :class:`Consistency`."""
    m, _, n = errors.shape
    vals = np.stack([nees(errors[i], covs[i]) for i in range(m)])
    mean = vals.mean(axis=0)
    lo, hi = chi2_band(n, m, alpha)
    return Consistency(mean, (lo, hi), float(np.mean((mean >= lo) & (mean <= hi))),
                       float(vals.mean()))


@dataclass(frozen=True)
class LinearData:
    """A run of the linear model: states (N, 6), inputs (N, 2), y (N, 5) NaN-padded."""

    x: np.ndarray
    u: np.ndarray
    y: np.ndarray


def simulate_linear(model: KalmanModel, n: int, arrivals: np.ndarray, rng: np.random.Generator,
                    *, x0: np.ndarray | None = None, P0: np.ndarray | None = None,
                    u: np.ndarray | None = None) -> LinearData:
    """Draw x_{k+1} = A x_k + B u_k + w_k, y_k = C x_k + v_k (eq. 28) for n steps.

    arrivals (n,) bool: steps with a measurement (others NaN). x0 ~ N(x0, P0)
    so that a filter started at (x0, P0) is exactly the Bayes filter.
    u (n, 2) inputs, default zero.
    """
    A, B, C, Q, R = model.A, model.B, model.C, model.Q, model.R
    x0 = np.zeros(NX) if x0 is None else x0
    P0 = np.eye(NX) if P0 is None else P0
    u = np.zeros((n, 2)) if u is None else u
    lq = np.linalg.cholesky(Q + 1e-300 * np.eye(NX)) if np.any(Q) else np.zeros((NX, NX))
    lr = np.linalg.cholesky(R)
    xs = np.empty((n, NX))
    ys = np.full((n, C.shape[0]), np.nan)
    x = x0 + np.linalg.cholesky(P0) @ rng.standard_normal(NX)
    for k in range(n):
        if k > 0:
            x = A @ x + B @ u[k - 1] + lq @ rng.standard_normal(NX)
        xs[k] = x
        if arrivals[k]:
            ys[k] = C @ x + lr @ rng.standard_normal(C.shape[0])
    return LinearData(xs, u, ys)


@dataclass(frozen=True)
class TuneResult:
    """Q found, its objective, the objective of the start, evaluations used."""

    Q: np.ndarray
    cost: float
    cost_start: float
    evaluations: int


def tune_q(cost: Callable[[np.ndarray], float], q0: np.ndarray, *,
           groups: tuple[tuple[int, ...], ...] = ((0, 2), (1, 3), (4,), (5,)),
           max_evals: int = 60, bounds_log10: tuple[float, float] = (-12.0, 0.0)) -> TuneResult:
    """Diagonal Q (6, 6) minimizing ``cost(Q)`` (e.g. the RMSE against encoders).

    q0 (6,): starting diagonal. groups: state indices that share one scale
    (by default: the angles p and e, their rates, lambda, lambda_dot), so the
    search stays small; each group's entries are multiplied by 10^s.
    Nelder-Mead over the scales s, clipped to ``bounds_log10`` of the entries.
    """
    q0 = np.asarray(q0, float)
    if q0.shape != (NX,) or np.any(q0 <= 0):
        raise ConfigError(f"q0 must be 6 positive numbers, got {q0}")
    lq0 = np.log10(q0)

    def q_of(s):
        lq = lq0.copy()
        for g, si in zip(groups, s, strict=True):
            lq[list(g)] += si
        return np.diag(10.0 ** np.clip(lq, *bounds_log10))

    def f(s):
        return float(cost(q_of(s)))

    c0 = f(np.zeros(len(groups)))
    res = scipy.optimize.minimize(f, np.zeros(len(groups)), method="Nelder-Mead",
                                  options={"maxfev": max_evals, "xatol": 0.05, "fatol": 1e-6,
                                           "initial_simplex": np.vstack(
                                               [np.zeros(len(groups)),
                                                np.eye(len(groups))])})
    best = res.x if res.fun <= c0 else np.zeros(len(groups))
    return TuneResult(q_of(best), float(min(res.fun, c0)), c0, int(res.nfev) + 1)
