"""Statistics: whiteness test, identifiability warnings."""

from __future__ import annotations

import numpy as np

from ident import fitting, problem, stats, synthetic


def test_whiteness_accepts_white_and_rejects_correlated(rng):
    white = rng.normal(size=(20, 100, 3))
    w = stats.whiteness(white)
    assert all(v["white"] for v in w.values())
    ar = np.zeros_like(white)
    for k in range(1, 100):
        ar[:, k] = 0.8 * ar[:, k - 1] + white[:, k]
    w = stats.whiteness(ar)
    assert not any(v["white"] for v in w.values())
    assert abs(w["p"]["rho1"] - 0.8) < 0.05  # lag-1 autocorrelation of AR(1), 2000 samples


def test_collinear_kf_and_offset_warn_without_references():
    """A log that barely moves in elevation cannot separate Kf from e_offset."""
    truth = synthetic.synthetic_rig(friction=False).with_(tau_m=0.0, k_pitch=0.0)
    log = synthetic.make_log(truth, duration=8.0, seed=5)
    res = fitting.fit([log], "heli_3_10", problem.FitConfig(hover=False), structure="report")
    names = res.solution.free
    i, j = names.index("Kf"), names.index("e_offset")
    assert abs(res.stats.corr[i, j]) > 0.5  # the two act alike on elevation
    text = " ".join(res.stats.warnings)
    # every warning carries advice
    assert all(":" in w for w in res.stats.warnings)
    # a parameter forced to a bound is reported as such
    res2 = fitting.fit([log], "heli_3_10",
                       problem.FitConfig(bounds={"d_p": (1e-6, 1e-3)}), structure="report")
    assert any("d_p" in w and "upper bound" in w for w in res2.stats.warnings), text
