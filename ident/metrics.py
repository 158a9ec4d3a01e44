"""How well a parameter set predicts a log: free-run and 0.5 s-ahead fit %.

The fit is the NRMSE fit of system identification,
``100 (1 - ||y - yhat|| / ||y - mean y||)`` (100 = perfect, 0 = no better
than the mean, negative = worse).

* Free run: each usable stretch of the log simulated from its first state
  over the logged inputs.
* k-step-ahead prediction (default 0.5 s every 0.25 s): start from the
  measured state (angles, and rates by a centred difference of the angles,
  not the rig's delayed filtered rates), simulate the horizon with the logged
  inputs, and score both the angle at the horizon and its change over the
  window. The change fit is the sharper one: holding the start angle already
  scores high on the plain fit of a slow signal such as travel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hw import model
from hw.params import RigParams
from ident import experiment as xp
from ident.shooting import STEPS, simulate_batch

OUT_STATES = (model.State.P, model.State.E, model.State.LAMBDA)


def nrmse_fit(y: np.ndarray, yhat: np.ndarray) -> np.ndarray:
    """Fit % per column, ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``; y, yhat (N, k) -> (k,)."""
    y = np.asarray(y, float).reshape(y.shape[0], -1)
    yhat = np.asarray(yhat, float).reshape(y.shape)
    num = np.linalg.norm(y - yhat, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    return 100.0 * (1.0 - num / np.maximum(den, 1e-300))


@dataclass(frozen=True)
class LogFit:
    """Fit % of one log: each (3,) over [p, e, lambda]."""

    name: str
    free_run: np.ndarray
    ahead: np.ndarray
    ahead_change: np.ndarray
    n_windows: int

    def as_dict(self) -> dict:
        def d(a):
            return {k: float(v) for k, v in zip(xp.OUT_NAMES, a, strict=True)}
        return {"log": self.name, "free_run": d(self.free_run), "ahead": d(self.ahead),
                "ahead_change": d(self.ahead_change), "n_windows": self.n_windows}


def _start_states(params: RigParams, ex: xp.Experiment, ks: np.ndarray) -> np.ndarray:
    lag = model.has_lag(params)
    x0 = np.zeros((ks.size, model.nx_of(lag)))
    for i, k in enumerate(ks):
        r = xp.rate_guess(ex.y, int(k), ex.dt)
        y0 = ex.y[k]
        x0[i, :6] = [y0[0], r[0], y0[1] + params.e_offset, r[1], y0[2], r[2]]
    if lag:
        x0[:, 6:8] = xp.lag_states(ex, params.tau_m, params.v_min, params.v_max)[ks]
    return x0


def _outputs(params: RigParams, xs: np.ndarray) -> np.ndarray:
    y = xs[..., OUT_STATES].copy()
    y[..., xp.OUT_E] -= params.e_offset
    return y


def free_run(params: RigParams, ex: xp.Experiment) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Simulated and measured angles of every usable stretch, every STEPS samples.

    Returns (idx (M,) sample indices, y (M, 3) measured, yhat (M, 3) simulated).
    """
    theta = model.theta_of(params)
    lag = model.has_lag(params)
    idx, ys, yh = [], [], []
    for a, b in xp._runs(ex.usable):
        n = (b - 1 - a) // STEPS * STEPS
        if n < STEPS:
            continue
        x0 = _start_states(params, ex, np.array([a]))
        xs, _ = simulate_batch(theta, x0, ex.u[None, a:a + n], ex.dt, lag=lag)
        k = np.arange(a, a + n + 1, STEPS)
        idx.append(k)
        ys.append(ex.y[k])
        yh.append(_outputs(params, xs[0]))
    if not idx:
        return np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3))
    return np.concatenate(idx), np.vstack(ys), np.vstack(yh)


def ahead(params: RigParams, ex: xp.Experiment, horizon_s: float = 0.5,
          every_s: float = 0.25) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizon predictions from the measured state.

    Returns (y0 (W, 3) measured at the window starts, y1 (W, 3) measured at
    the horizon, yhat1 (W, 3) predicted at the horizon).
    """
    h = int(round(horizon_s / ex.dt)) // STEPS * STEPS
    every = max(int(round(every_s / ex.dt)), 1)
    ks = []
    for a, b in xp._runs(ex.usable):
        ks += list(range(a, b - h, every))
    ks = np.array(ks, dtype=int)
    if ks.size == 0:
        z = np.zeros((0, 3))
        return z, z, z
    x0 = _start_states(params, ex, ks)
    u = np.stack([ex.u[k:k + h] for k in ks])
    xs, _ = simulate_batch(model.theta_of(params), x0, u, ex.dt, lag=model.has_lag(params))
    return ex.y[ks], ex.y[ks + h], _outputs(params, xs[:, -1])


def log_fit(params: RigParams, ex: xp.Experiment, horizon_s: float = 0.5,
            every_s: float = 0.25) -> LogFit:
    """Free-run, horizon and change fit % of one experiment."""
    _, y, yh = free_run(params, ex)
    fr = nrmse_fit(y, yh) if y.size else np.full(3, np.nan)
    y0, y1, yh1 = ahead(params, ex, horizon_s, every_s)
    if y0.shape[0] >= 2:
        ah, ch = nrmse_fit(y1, yh1), nrmse_fit(y1 - y0, yh1 - y0)
    else:
        ah = ch = np.full(3, np.nan)
    return LogFit(ex.name, fr, ah, ch, int(y0.shape[0]))


def pooled_fit(params: RigParams, exps: list[xp.Experiment], horizon_s: float = 0.5,
               every_s: float = 0.25) -> LogFit:
    """The horizon and change fit % over the windows of all experiments together.

    Free run is the mean of the per-log values (stretches do not pool).
    """
    parts = [ahead(params, ex, horizon_s, every_s) for ex in exps]
    y0 = np.vstack([p[0] for p in parts])
    y1 = np.vstack([p[1] for p in parts])
    yh = np.vstack([p[2] for p in parts])
    fr = np.array([log_fit(params, ex, horizon_s, every_s).free_run for ex in exps])
    fr = np.nanmean(fr, axis=0) if np.isfinite(fr).any(axis=0).all() else np.full(3, np.nan)
    if y0.shape[0] < 2:  # no windows to score (logs too short, or never in flight)
        return LogFit("pooled", fr, np.full(3, np.nan), np.full(3, np.nan), int(y0.shape[0]))
    return LogFit("pooled", fr, nrmse_fit(y1, yh), nrmse_fit(y1 - y0, yh - y0), int(y0.shape[0]))


#: Width of the elevation bands of the hover check, rad.
HOVER_BAND = 0.1
#: A band needs this many quasi-static windows to be scored.
HOVER_BAND_MIN = 5


def hover_map(params: RigParams, exps: list[xp.Experiment],
              offsets: dict[str, float] | None = None) -> dict:
    """Every quasi-static window of every log with the model's hover Vs for it (eq. 2b).

    offsets: e_offset per session name (``meta["session"]``); others use
    params.e_offset. Returns arrays vs (k,) V, e (k,) encoder rad, p (k,) rad,
    rate (k,) rad/s, model (k,) V and session (k,) names.
    """
    rows, sess, mod = [], [], []
    for ex in exps:
        name = str(ex.meta.get("session", ""))
        par = params.with_(e_offset=offsets[name]) if offsets and name in offsets else params
        pts = xp.hover_points(ex, par)
        rows.append(pts)
        sess += [name] * pts.shape[0]
        mod.append(par.hover_vs(pts[:, 1], pts[:, 2], pts[:, 3]))
    pts = np.vstack(rows + [np.zeros((0, 4))])
    return {"vs": pts[:, 0], "e": pts[:, 1], "p": pts[:, 2], "rate": pts[:, 3],
            "model": np.concatenate(mod + [np.zeros(0)]), "session": np.array(sess, dtype=str)}


def _rel(model: float, measured: float) -> float:
    """(model - measured) / measured; NaN for a zero measured Vs (no thrust: nothing to compare)."""
    return (model - measured) / measured if measured != 0 else float("nan")


def hover_check(params: RigParams, exps: list[xp.Experiment],
                offsets: dict[str, float] | None = None) -> dict:
    """The logs' quasi-static hover Vs against the one the parameters imply (eq. 2b).

    Returns measured mean Vs, model mean Vs over the same windows, the
    relative error and the number of windows (NaN when none qualify), and
    ``bands``: the same per elevation band of HOVER_BAND rad (encoder angle)
    with at least HOVER_BAND_MIN windows.
    """
    hm = hover_map(params, exps, offsets)
    vs, mod, e = hm["vs"], hm["model"], hm["e"]
    if vs.size == 0:
        return {"measured_V": float("nan"), "model_V": float("nan"),
                "rel_error": float("nan"), "n_windows": 0, "bands": []}
    bands = []
    k = np.floor(e / HOVER_BAND).astype(int)
    for b in np.unique(k):
        m = k == b
        if m.sum() >= HOVER_BAND_MIN:
            me, mo = float(vs[m].mean()), float(np.nanmean(mod[m]))
            bands.append({"e_low": float(b * HOVER_BAND), "e_high": float((b + 1) * HOVER_BAND),
                          "measured_V": me, "model_V": mo, "rel_error": _rel(mo, me),
                          "n_windows": int(m.sum())})
    meas, m = float(vs.mean()), float(np.nanmean(mod))
    return {"measured_V": meas, "model_V": m, "rel_error": _rel(m, meas),
            "n_windows": int(vs.size), "bands": bands}
