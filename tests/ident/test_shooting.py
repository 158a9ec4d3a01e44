"""The batched native segment simulator against the foundation's simulator and FD."""

from __future__ import annotations

import numpy as np

from hw import model, params, sim
from ident import shooting


def _case(rng, lag: bool):
    p = params.preset("heli_3_10").with_(tau_m=0.12 if lag else 0.0, k_pitch=0.05, c_e=0.01,
                                         d_p=0.01)
    nseg, nst = 19, 100  # 19 segments: one full batch of 16 plus a padded one
    x0 = np.tile(model.hover_state(p), (nseg, 1))
    x0[:, 0] = rng.normal(0, 0.1, nseg)
    x0[:, 2] = rng.normal(0, 0.1, nseg)
    u = p.Vs0 / 2 + rng.normal(0, 2.0, (nseg, nst, 2))  # reaches the clamp
    return p, x0, u


def test_batch_matches_simulate_inputs(rng):
    for lag in (False, True):
        p, x0, u = _case(rng, lag)
        xs, _ = shooting.simulate_batch(model.theta_of(p), x0, u, sim.PLANT_DT, lag=lag)
        for i in (0, 15, 18):
            ref = sim.simulate_inputs(p, x0[i], u[i])
            # same RK4 of the same CasADi model: equal to rounding
            np.testing.assert_allclose(xs[i], ref[::shooting.STEPS], atol=1e-12)


def test_sensitivities_match_finite_differences(rng):
    p, x0, u = _case(rng, True)
    th = model.theta_of(p)
    xs, ss = shooting.simulate_batch(th, x0, u, sim.PLANT_DT, lag=True, sens=True)
    nx = 8
    for name in ("Kf", "J_p", "tau_m", "k_pitch", "e_offset"):
        j = model.THETA_INDEX[name]
        eps = 1e-6 * max(abs(th[j]), 1e-2)
        tp, tm = th.copy(), th.copy()
        tp[j] += eps
        tm[j] -= eps
        fd = (shooting.simulate_batch(tp, x0, u, sim.PLANT_DT, lag=True)[0]
              - shooting.simulate_batch(tm, x0, u, sim.PLANT_DT, lag=True)[0]) / (2 * eps)
        scale = max(np.abs(fd).max(), 1e-3)
        # central differences are good to ~1e-7 relative here
        np.testing.assert_allclose(ss[..., nx + j], fd, atol=1e-5 * scale)
    x0p = x0.copy()
    x0p[:, 1] += 1e-6
    fd = (shooting.simulate_batch(th, x0p, u, sim.PLANT_DT, lag=True)[0] - xs) / 1e-6
    np.testing.assert_allclose(ss[..., 1], fd, atol=1e-5)  # forward difference, O(eps)
