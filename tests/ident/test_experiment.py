"""Experiments from logs: usable samples, segments, lag states, hover points, fit %."""

from __future__ import annotations

import numpy as np
import pytest

from hw import model, params
from hw.errors import ConfigError, LogFormatError
from hw.log import Log
from ident import experiment as xp
from ident import metrics


def _log(n=3000, e0=-0.5, dt=0.002, vs=8.0):
    t = np.arange(n) * dt
    e = np.where(t < 1.5, e0, e0 + 0.5)  # rests on the table for 1.5 s, then flies
    sig = {"p": np.zeros(n), "e": e, "lambda": np.zeros(n), "Vf": np.full(n, vs / 2),
           "Vb": np.full(n, vs / 2)}
    return Log(t, sig, meta={"source": "unit"})


def test_rest_and_warmup_are_not_usable():
    ex = xp.from_log(_log())
    k_fly = int(1.5 / 0.002)
    assert not ex.usable[:k_fly].any()  # on the table
    assert ex.usable[k_fly:].all()  # flying, after the 1 s warm-up
    air = _log()
    air.signals["e"] = np.linspace(0.3, 0.1, 3000)  # starts in the air, above its minimum
    ex2 = xp.from_log(air)
    # a run that starts in the air loses only the warm-up
    assert ex2.usable.sum() == 3000 - int(xp.WARMUP_S / 0.002)


def test_segments_shapes_and_errors():
    ex = xp.from_log(_log())
    seg = xp.segments([ex], 1.0)
    assert seg.u.shape[1:] == (500, 2) and seg.y.shape[1:] == (101, 3)
    assert seg.n == 4  # 4.5 s usable (1.5..6 s) -> four whole segments of 1 s
    with pytest.raises(ConfigError, match="no usable stretch"):
        xp.segments([ex], 10.0)
    with pytest.raises(LogFormatError, match="missing required signal 'Vf'"):
        lg = _log()
        del lg.signals["Vf"]
        xp.from_log(lg)


def test_lag_states_match_model_rk4(rng):
    ex = xp.from_log(_log())
    ex = xp.Experiment("u", ex.t, rng.normal(3, 3, ex.u.shape), ex.y, ex.usable, ex.dt)
    tau = 0.15
    v = xp.lag_states(ex, tau, -5, 5)
    p = params.preset("heli_3_10").with_(tau_m=tau)
    x = np.zeros(8)
    x[6:8] = np.clip(ex.u[0], -5, 5)
    f = model.rk4_step(True)
    for k in range(1, 200):
        x = np.array(f(x, ex.u[k - 1], model.theta_of(p), np.zeros(3), ex.dt)).ravel()
        # the lag is decoupled from the mechanics: identical to rounding
        np.testing.assert_allclose(v[k], x[6:8], atol=1e-12)


def test_hover_points_find_steady_flight():
    ex = xp.from_log(_log(vs=7.9))
    pts = xp.hover_points(ex, params.preset("heli_3_10"))
    assert pts.shape[0] >= 4
    np.testing.assert_allclose(pts[:, 0], 7.9)  # mean Vs of a constant command
    np.testing.assert_allclose(pts[:, 1], 0.0, atol=1e-12)


def test_nrmse_fit_closed_forms(rng):
    y = rng.normal(size=(100, 2))
    np.testing.assert_allclose(metrics.nrmse_fit(y, y), 100.0)
    np.testing.assert_allclose(metrics.nrmse_fit(y, np.tile(y.mean(0), (100, 1))), 0.0,
                               atol=1e-12)
    np.testing.assert_allclose(metrics.nrmse_fit(y, y + (y - y.mean(0))), 0.0, atol=1e-12)


def test_fast_travel_is_not_usable_and_hover_sees_the_turning_arm():
    lg = _log(n=6000)
    t = lg.t
    # the arm turns at 1.5 rad/s from t = 6 s on
    lam = np.where(t < 6.0, 0.0, 1.5 * (t - 6.0))
    lg = Log(t, dict(lg.signals) | {"lambda": lam}, meta={"source": "unit"})
    slow = xp.from_log(lg)
    cut = xp.from_log(lg, travel_rate_max=1.0)
    fast = t > 6.3  # past the 0.25 s guard and the 50 ms smoothing
    assert slow.usable[fast].all() and not cut.usable[fast].any()
    assert (cut.usable[(t > 2.0) & (t < 5.5)]).all()  # slow flight stays
    # hover windows report the travel rate; the turning arm's windows carry 1.5 rad/s
    p = params.preset("heli_3_10").with_(k_cf=1.0)
    pts = xp.hover_points(slow, p, travel_rate_max=2.0)
    assert pts.shape[1] == 4
    np.testing.assert_allclose(pts[pts[:, 3] > 0.1, 3], 1.5, rtol=1e-6)
    assert np.all(np.abs(pts[pts[:, 3] <= 0.1, 3]) < 1e-9)
    # the model's hover voltage at a true elevation below the horizontal drops as it turns
    e_enc = -p.e_offset - 0.2
    assert p.hover_vs(e_enc, 0.0, 1.5) < p.hover_vs(e_enc, 0.0, 0.0)
