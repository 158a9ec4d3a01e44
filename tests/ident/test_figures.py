"""The fit report's figures: compare, residual analysis, parameter intervals and table."""

import re

import matplotlib
import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from hw import params
from ident import experiment as xp
from ident import figures, fitting, metrics, report, synthetic


@pytest.fixture(scope="module")
def flight():
    truth = synthetic.synthetic_rig()
    return truth, xp.from_log(synthetic.make_log(truth, duration=8.0, seed=3))


def _labels(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def _check_axes(fig, x_unit: str = "[s]") -> None:
    assert isinstance(fig, Figure)
    for ax in fig.axes:
        assert re.search(r"\[.+\]", ax.get_ylabel()), ax.get_ylabel()
        assert ax.get_legend() is not None
    assert any(x_unit in ax.get_xlabel() for ax in fig.axes)


def test_pooled_xcorr_closed_forms(rng):
    white = rng.standard_normal((20, 500))
    lags, r = figures.pooled_xcorr(white, white, 40)
    assert r[lags == 0][0] == pytest.approx(1.0)  # normalized at lag 0, rounding only
    band = figures.Z99 / np.sqrt(white.size)
    # 1 % of the lags expected outside the 99 % band; 5 % allows the sampling spread
    assert np.mean(np.abs(r[lags != 0]) > band) <= 0.05
    ar = np.zeros((20, 500))
    e = rng.standard_normal((20, 500))
    for t in range(1, 500):
        ar[:, t] = 0.8 * ar[:, t - 1] + e[:, t]
    lags, r = figures.pooled_xcorr(ar, ar, 3)
    # AR(1): rho_k = 0.8^k; sd of the estimate ~ 1/sqrt(10000) = 0.01, plus the per-segment
    # centring bias ~ 1/M
    np.testing.assert_allclose(r[lags > 0], 0.8 ** np.arange(1, 4), atol=0.04)
    b = rng.standard_normal((5, 400))
    a = np.roll(b, 3, axis=1)  # a[t] = b[t - 3]: the residual follows the input by 3 steps
    lags, r = figures.pooled_xcorr(a, b, 6)
    assert lags[np.argmax(r)] == 3


def test_compare_legend_fits_and_clipping(flight):
    truth, ex = flight
    backend = matplotlib.get_backend()
    fig = figures.compare(ex, truth)
    assert matplotlib.get_backend() == backend  # never switches the caller's backend
    _check_axes(fig)
    official = metrics.log_fit(truth, ex)
    for c, ax in enumerate(fig.axes[:3]):
        labs = _labels(ax)
        free = next(s for s in labs if s.startswith("free run"))
        assert float(re.search(r"fit (-?[\d.]+) %", free).group(1)) == pytest.approx(
            official.free_run[c], abs=0.05)  # the legend prints one decimal
        ahead = next(s for s in labs if s.startswith("0.5 s ahead"))
        # the true parameters predict 0.5 s ahead of the measured state within the noise
        assert float(re.search(r"fit (-?[\d.]+) %", ahead).group(1)) > 90
        assert "(clipped)" not in free
    assert "not fitted" in _labels(fig.axes[0])  # the warm-up second is shaded
    assert [t.get_text() for t in fig.axes[3].get_legend().get_texts()][:2] == [
        "Vf (commanded)", "Vb (commanded)"]


def test_a_diverging_free_run_is_clipped_to_the_signal(flight):
    truth, ex = flight
    wrong = params.preset("report_2019").with_(e_offset=truth.e_offset)
    fig = figures.compare(ex, wrong)
    for c, ax in enumerate(fig.axes[:3]):
        assert any("(clipped)" in s for s in _labels(ax))
        lo, hi = ax.get_ylim()
        span = np.ptp(ex.y[:, c])
        # the measured trace keeps the plot: its range plus the margin, not the free run's
        assert lo == pytest.approx(ex.y[:, c].min() - figures.CLIP_MARGIN * span)
        assert hi == pytest.approx(ex.y[:, c].max() + figures.CLIP_MARGIN * span)


@pytest.fixture(scope="module")
def fit():
    logs = fitting.demo_logs(1, duration=8.0, seed=0)
    return fitting.fit(logs, "heli_3_10", structure="lag"), fitting.experiments(logs)


@pytest.mark.slow
def test_report_folder_table_and_residuals(fit, tmp_path):
    res, exps = fit
    out = report.write_report(res, exps, tmp_path / "rep")
    names = sorted(p.name for p in out.iterdir())
    # the marker of a helilab output folder, one plot per log, the hover map (the log
    # has quasi-static windows), the parameters, the residuals and the statistics
    assert names == [".helilab-output", "00_synthetic_0.png", "hover_map.png", "parameters.md",
                     "parameters.png", "residuals.png", "stats.json"]
    rows = res.table()
    assert [r["name"] for r in rows] == list(res.solution.free)
    for r, p in zip(rows, res.stats.params, strict=True):
        assert (r["value"], r["ci95_low"], r["ci95_high"]) == (p.value, p.ci_low, p.ci_high)
        assert r["ci95_low"] <= r["value"] <= r["ci95_high"]
    df = pd.DataFrame(rows).set_index("name")
    assert df.loc["Kf", "unit"] == "N/V" and df["std_err"].gt(0).all()
    md = (out / "parameters.md").read_text()
    for r in rows:
        assert f"| `{r['name']}` | {r['value']:.5g} | {r['unit']} |" in md
    fig = figures.residuals(res)
    _check_axes(fig)
    # the autocorrelation bars are the pooled estimate of the fit's own residuals
    lags, r = figures.pooled_xcorr(res.solution.residuals[..., 0],
                                   res.solution.residuals[..., 0], 50)
    bars = fig.axes[0].containers[0]
    np.testing.assert_allclose([b.get_height() for b in bars], r[lags > 0])
    _check_axes(figures.parameters(res), "[%]")
