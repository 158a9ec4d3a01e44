"""Statistics of a fit: covariance, confidence intervals, identifiability, whiteness.

The covariance is the Gauss-Newton one, ``s^2 (J'J)^-1`` with the residual
variance ``s^2 = SSR / (n - p)`` of the weighted residuals, reduced over the
segment initial states (their Schur complement). Intervals are built in the
parameter's fitting scale (log for positive parameters) and mapped back, so
they stay positive and are asymmetric where the uncertainty is large.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

from ident import prior as pri
from ident.problem import LINEAR, Solution

Z95 = float(sps.norm.ppf(0.975))
LINEAR_SCALE = pri.LINEAR_SCALE
CORR_WARN = 0.95
WEAK_REL_SD = 0.1  # a direction known to worse than 10 % (relative) is weak


@dataclass(frozen=True)
class ParamStats:
    """Estimate, standard error and 95 % interval of one parameter (natural units)."""

    name: str
    value: float
    std_err: float
    ci_low: float
    ci_high: float
    at_bound: str  # "", "lower" or "upper"
    share: dict[str, float] | None = None  # source -> fraction of the posterior variance

    def as_dict(self) -> dict:
        return {"value": self.value, "std_err": self.std_err, "ci95": [self.ci_low, self.ci_high],
                "at_bound": self.at_bound, "information_share": self.share}


@dataclass(frozen=True)
class FitStats:
    """All statistics of one fit."""

    params: tuple[ParamStats, ...]
    corr: np.ndarray
    s2: float
    dof: int
    warnings: tuple[str, ...]
    weak_directions: tuple[dict, ...]
    whiteness: dict

    def by_name(self) -> dict[str, ParamStats]:
        return {p.name: p for p in self.params}


def _cov_z(sol: Solution) -> tuple[np.ndarray, float, int]:
    dof = max(sol.n_res - sol.n_par, 1)
    s2 = sol.ssr / dof
    # calibrated weights (residual scale and its correlation) are the noise model itself
    scale = 1.0 if sol.noise_calibrated else s2
    try:
        cov = scale * np.linalg.inv(sol.info_z)
    except np.linalg.LinAlgError:
        cov = scale * np.linalg.pinv(sol.info_z)
    return cov, s2, dof


def information_share(sol: Solution) -> list[dict[str, float]]:
    """Per parameter, the fraction of its posterior variance each source of rows explains.

    With C = I^-1 and I = sum of the sources' information I_s, C = sum C I_s C,
    so diag(C I_s C) / diag(C) splits each variance exactly into non-negative
    shares that sum to 1: "data" (the encoder angles), "hover", "imu",
    "prior", "consistency". A parameter with a prior share near 1 is known
    from the prior alone.
    """
    if not sol.info_sources:
        return [{"data": 1.0} for _ in sol.free]
    try:
        c = np.linalg.inv(sol.info_z)
    except np.linalg.LinAlgError:
        c = np.linalg.pinv(sol.info_z)
    d = np.maximum(np.diag(c), 1e-300)
    parts = {k: np.diag(c @ v @ c) / d for k, v in sol.info_sources.items()}
    return [{k: float(max(v[i], 0.0)) for k, v in parts.items()} for i in range(len(sol.free))]


def whiteness(res: np.ndarray, max_lag: int = 20) -> dict:
    """Ljung-Box test of the residuals of each channel over the segments.

    res (nseg, M, 3). Autocorrelation is pooled over the segments (never across
    a segment boundary). Returns per channel the Q statistic, its p-value and
    whether the residuals pass as white at the 5 % level.
    """
    out = {}
    names = ("p", "e", "lambda")
    m = res.shape[1]
    lags = min(max_lag, m - 2)
    for c in range(res.shape[2]):
        r = res[:, :, c] - res[:, :, c].mean(axis=1, keepdims=True)
        den = float(np.sum(r * r))
        n = r.size
        if den <= 0 or lags < 1:
            out[names[c]] = {"Q": float("nan"), "p_value": float("nan"), "white": False}
            continue
        rho = np.array([np.sum(r[:, k:] * r[:, :-k]) / den for k in range(1, lags + 1)])
        q = float(n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, lags + 1))))
        pv = float(sps.chi2.sf(q, lags))
        out[names[c]] = {"Q": q, "p_value": pv, "white": bool(pv > 0.05), "lags": int(lags),
                         "rho1": float(rho[0])}
    return out


_ADVICE_BOUND = {
    "lower": "the data pulls it below its lower bound: the term is not supported; fix it "
             "(e.g. to 0 for a friction or damping term) or check the data",
    "upper": "the data pulls it beyond its upper bound: the model misses something this "
             "parameter is absorbing; widen the bound only if the value is physical",
}


def compute(sol: Solution) -> FitStats:
    """Standard errors, 95 % CIs, correlation, identifiability warnings, whiteness."""
    cov, s2, dof = _cov_z(sol)
    sd_z = np.sqrt(np.maximum(np.diag(cov), 0.0))
    d = sol.dtheta_dz
    values = np.array([sol.session_offsets[k.split("@", 1)[1]] if "@" in k
                       else getattr(sol.params, k) for k in sol.free])
    ps = []
    warns = []
    lo_b, hi_b = sol.z_bounds.T
    shares = information_share(sol)
    for i, k in enumerate(sol.free):
        if k.split("@")[0] in LINEAR:
            lo, hi = sol.z[i] - Z95 * sd_z[i], sol.z[i] + Z95 * sd_z[i]
        else:
            lo = math.exp(min(sol.z[i] - Z95 * sd_z[i], 700.0))
            hi = math.exp(min(sol.z[i] + Z95 * sd_z[i], 700.0))
        span = hi_b[i] - lo_b[i]
        at = ""
        if sol.z[i] - lo_b[i] < 1e-4 * span:
            at = "lower"
        elif hi_b[i] - sol.z[i] < 1e-4 * span:
            at = "upper"
        if at:
            warns.append(f"{k} = {values[i]:.4g} is at its {at} bound: {_ADVICE_BOUND[at]}.")
        ps.append(ParamStats(k, float(values[i]), float(abs(d[i]) * sd_z[i]), float(lo), float(hi),
                             at, shares[i]))
    corr = cov / np.outer(np.maximum(sd_z, 1e-300), np.maximum(sd_z, 1e-300))
    nf = len(sol.free)
    for i in range(nf):
        for j in range(i + 1, nf):
            if abs(corr[i, j]) > CORR_WARN:
                a, b = sol.free[i], sol.free[j]
                pair = {a.split("@")[0], b.split("@")[0]}
                advice = ("pin the scale and the offset with an absolute reference (the "
                          "quasi-static hover voltage, or an IMU log's gravity reading: "
                          "--offset-ref)" if pair == {"Kf", "e_offset"} else
                          "excite the rig so that the two act differently (other amplitudes "
                          "or frequencies), or fix one of them")
                warns.append(f"{a} and {b} are strongly correlated ({corr[i, j]:+.2f}): the data "
                             f"cannot separate them; {advice}.")
    # weak directions of the scaled information (relative changes for log-scale parameters)
    scale = pri.z_scale(sol.free, LINEAR)
    cov_s = cov / np.outer(scale, scale)
    ev, evec = np.linalg.eigh(cov_s)
    weak = []
    for lam, vec in zip(ev[::-1], evec.T[::-1], strict=True):
        rel_sd = math.sqrt(max(lam, 0.0))
        if rel_sd < WEAK_REL_SD:
            break
        top = np.argsort(-np.abs(vec))[:3]
        combo = " ".join(f"{vec[t]:+.2f} {sol.free[t]}" for t in top if abs(vec[t]) > 0.1)
        weak.append({"relative_sd": rel_sd, "direction": {sol.free[t]: float(vec[t])
                                                          for t in range(nf)}})
        names = [sol.free[t] for t in top if abs(vec[t]) > 0.1]
        weak[-1]["manoeuvre"] = pri.manoeuvres(names)
        warns.append(f"weak direction ({combo}) is known only to {100 * rel_sd:.0f} % "
                     f"(1 sd): the logs hardly excite it; add logs with "
                     f"{pri.manoeuvres(names)}, or give a prior, or fix one of them.")
    return FitStats(tuple(ps), corr, float(s2), int(dof), tuple(warns), tuple(weak),
                    whiteness(sol.residuals))
