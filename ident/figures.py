"""The fit report's figures: measured against model, residual analysis, parameter intervals.

Each function returns a :class:`matplotlib.figure.Figure` built without pyplot,
so it never opens a window nor switches the caller's backend (a notebook keeps
its inline backend); save it with :func:`hw.files.save_figure` or
``fig.savefig``, show it in a notebook by leaving it as a cell's value.

* :func:`compare` works like MATLAB's ``compare``: the measured angles, the
  model's 0.5 s-ahead prediction from the measured state (the axes are open-loop
  unstable, so this is what the fit is judged on) and the free run over each
  usable stretch, clipped to the measured signal's range so that a diverging
  free run does not flatten the measured trace; fit % in the legend; the
  commanded voltages in their own panel; samples left out of the fit shaded.
* :func:`residuals`: the autocorrelation of the fit's residuals and their
  cross-correlation with the inputs Vs and Vd, with the 99 % band of a white
  sequence (MATLAB's ``resid``).
* :func:`parameters`: each estimate's 95 % interval relative to its value.
"""

from __future__ import annotations

import numpy as np

from hw.params import FIELD_INFO, RigParams
from ident import experiment as xp
from ident import metrics

#: Margin of the plotted range beyond the measured signal's, as a fraction of its span.
CLIP_MARGIN = 0.25
#: Spacing of the plotted 0.5 s-ahead predictions, s.
AHEAD_EVERY_S = 0.05
Z99 = 2.576


def _figure(w: float, h: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h))


def _shade_excluded(ax, ex: xp.Experiment, label: bool) -> None:
    for i, (a, b) in enumerate(xp._runs(~ex.usable)):
        ax.axvspan(ex.t[a], ex.t[min(b, ex.n - 1)], color="0.85", lw=0,
                   label="not fitted" if label and i == 0 else None)


def _windows(ex: xp.Experiment, h: int, every: int) -> np.ndarray:
    """Window starts inside the usable stretches (as :func:`ident.metrics.ahead` takes them)."""
    ks: list[int] = []
    for a, b in xp._runs(ex.usable):
        ks += list(range(a, b - h, every))
    return np.array(ks, dtype=int)


def compare(ex: xp.Experiment, params: RigParams, horizon_s: float = 0.5):
    """Measured against model for one experiment (module doc); returns a Figure.

    Four panels: p, e (encoder), lambda in rad with measured, ``horizon_s``-ahead
    prediction and free run (fit % of each in the legend), and the commanded Vf, Vb
    in V with the motor clamp.
    """
    fig = _figure(10, 9)
    axes = fig.subplots(4, 1, sharex=True)
    idx, _, yfree = metrics.free_run(params, ex)
    h = int(round(horizon_s / ex.dt)) // xp_steps() * xp_steps()
    y0, y1, yh1 = metrics.ahead(params, ex, horizon_s, AHEAD_EVERY_S)
    ks = _windows(ex, h, max(int(round(AHEAD_EVERY_S / ex.dt)), 1))
    fit_ahead = metrics.nrmse_fit(y1, yh1) if y1.shape[0] >= 2 else np.full(3, np.nan)
    fit_free = (metrics.nrmse_fit(ex.y[idx], yfree) if idx.size else np.full(3, np.nan))
    for c, ax in enumerate(axes[:3]):
        _shade_excluded(ax, ex, c == 0)
        y = ex.y[:, c]
        ax.plot(ex.t, y, color="k", lw=0.9, label="measured")
        if ks.size == y1.shape[0] and ks.size:
            ax.plot(ex.t[ks + h], yh1[:, c], ".", color="tab:red", ms=2.5,
                    label=f"{horizon_s:g} s ahead, fit {fit_ahead[c]:.1f} %")
        lo, hi = float(y.min()), float(y.max())
        span = max(hi - lo, 1e-3)
        lo, hi = lo - CLIP_MARGIN * span, hi + CLIP_MARGIN * span
        if idx.size:
            yf = yfree[:, c]
            clipped = bool(np.any((yf < lo) | (yf > hi)))
            # one line per usable stretch (free_run concatenates them)
            breaks = np.flatnonzero(np.diff(idx) > xp_steps()) + 1
            for j, (a, b) in enumerate(zip(np.r_[0, breaks], np.r_[breaks, idx.size],
                                           strict=True)):
                ax.plot(ex.t[idx[a:b]], np.clip(yf[a:b], lo, hi), color="tab:blue", lw=0.8,
                        alpha=0.7, label=(f"free run, fit {fit_free[c]:.1f} %"
                                          + (" (clipped)" if clipped else ""))
                        if j == 0 else None)
        ax.set_ylim(lo, hi)
        ax.set_ylabel(f"{xp.OUT_NAMES[c]} [rad]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    ax = axes[3]
    _shade_excluded(ax, ex, False)
    ax.plot(ex.t, ex.u[:, 0], lw=0.7, label="Vf (commanded)")
    ax.plot(ex.t, ex.u[:, 1], lw=0.7, label="Vb (commanded)")
    for v, lab in ((params.v_min, "motor clamp"), (params.v_max, None)):
        ax.axhline(v, color="tab:red", ls="--", lw=0.7, label=lab)
    ax.set_ylabel("voltage [V]")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)
    axes[0].set_title(f"{ex.name}: measured and model ({params.name})", fontsize=9)
    fig.tight_layout()
    return fig


def xp_steps() -> int:
    """The shooting step in samples (the decimation of the model's outputs)."""
    from ident.shooting import STEPS

    return STEPS


def pooled_xcorr(a: np.ndarray, b: np.ndarray, max_lag: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalized cross-correlation of segment-wise series, pooled over the segments.

    a, b (nseg, M): r_ab(k) = sum_s sum_t a[s, t+k] b[s, t] / sqrt(sum a^2 sum b^2) for k in
    [-max_lag, max_lag], never across a segment boundary (the biased estimate of MATLAB's
    ``resid``, whose band for a white sequence is +-z / sqrt(n), n = a.size); each series
    is centred per segment, as :func:`ident.stats.whiteness` does.
    """
    a = np.atleast_2d(a) - np.atleast_2d(a).mean(axis=1, keepdims=True)
    b = np.atleast_2d(b) - np.atleast_2d(b).mean(axis=1, keepdims=True)
    lags = np.arange(-max_lag, max_lag + 1)
    den = np.sqrt(np.sum(a * a) * np.sum(b * b))
    if den <= 0:
        return lags, np.full(lags.size, np.nan)
    m = a.shape[1]
    r = [np.sum(a[:, k:] * b[:, :m - k]) if k >= 0 else np.sum(a[:, :m + k] * b[:, -k:])
         for k in lags]
    return lags, np.array(r) / den


def residual_inputs(result) -> np.ndarray:
    """The commanded [Vs, Vd] at each residual sample of the fit, (nseg, M, 2) V."""
    seg = result.solution.segments
    u = seg.u[:, ::xp_steps()]  # the input at the start of each shooting step
    u = np.concatenate([u, seg.u[:, -1:]], axis=1)[:, :seg.y.shape[1]]
    return np.stack([u[..., 0] + u[..., 1], u[..., 1] - u[..., 0]], axis=-1)


def residuals(result, max_lag: int = 50):
    """Residual analysis of a fit (module doc); returns a Figure.

    The residuals are the fit's own (measured minus model over every shooting segment,
    every shooting step of ``STEPS`` samples), pooled over the segments. Rows p, e, lambda;
    left: autocorrelation at lags 1..max_lag steps; right: cross-correlation with the
    commanded Vs and Vd at lags +-max_lag (positive: the residual after the input). The band
    is +-2.576 / sqrt(n): a white sequence stays inside it 99 % of the time.
    """
    sol = result.solution
    res = np.asarray(sol.residuals)  # (nseg, M, 3)
    u = residual_inputs(result)
    step = xp_steps() * sol.segments.dt
    lag_max = max(min(max_lag, res.shape[1] - 2), 1)
    band = Z99 / np.sqrt(res[..., 0].size)
    fig = _figure(10, 7.5)
    axes = fig.subplots(3, 2, sharex="col")
    for c in range(3):
        ax = axes[c, 0]
        lags, r = pooled_xcorr(res[..., c], res[..., c], lag_max)
        keep = lags > 0
        ax.bar(lags[keep] * step, r[keep], width=0.7 * step, color="tab:blue",
               label=f"{xp.OUT_NAMES[c]} residual")
        ax.axhspan(-band, band, color="tab:orange", alpha=0.25, label="99 % band (white)")
        ax.set_ylabel(f"autocorr. {xp.OUT_NAMES[c]} [-]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
        ax = axes[c, 1]
        for j, (name, col) in enumerate((("Vs", "tab:green"), ("Vd", "tab:purple"))):
            lags, r = pooled_xcorr(res[..., c], u[..., j], lag_max)
            ax.plot(lags * step, r, "-", color=col, lw=0.9,
                    label=f"{xp.OUT_NAMES[c]} residual x {name}")
        ax.axhspan(-band, band, color="tab:orange", alpha=0.25, label="99 % band")
        ax.set_ylabel(f"cross-corr. {xp.OUT_NAMES[c]} [-]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("lag [s]")
    axes[-1, 1].set_xlabel("lag (residual after input) [s]")
    axes[0, 0].set_title(f"fit residuals: {res.shape[0]} segments x {res.shape[1]} samples "
                         f"every {step * 1e3:g} ms", fontsize=9)
    fig.tight_layout()
    return fig


def parameter_rows(result) -> list[dict]:
    """The fitted parameters as rows: name, value, unit, std_err, ci95_low, ci95_high,
    rel_std_pct (100 std_err / |value|), at_bound, meaning."""
    rows = []
    for p in result.stats.params:
        unit, meaning, _ = FIELD_INFO.get(p.name, ("", "", ""))
        rel = 100.0 * p.std_err / abs(p.value) if p.value else float("nan")
        rows.append({"name": p.name, "value": p.value, "unit": unit, "std_err": p.std_err,
                     "ci95_low": p.ci_low, "ci95_high": p.ci_high, "rel_std_pct": rel,
                     "at_bound": p.at_bound, "meaning": meaning})
    return rows


def parameters(result):
    """The 95 % interval of each estimate in % of its value (error bars); returns a Figure."""
    rows = parameter_rows(result)
    fig = _figure(8, 0.45 * len(rows) + 1.5)
    ax = fig.subplots()
    y = np.arange(len(rows))[::-1]
    for yi, r in zip(y, rows, strict=True):
        v = r["value"]
        if v == 0 or not np.isfinite(v):
            continue
        lo, hi = (100 * (r["ci95_low"] - v) / abs(v), 100 * (r["ci95_high"] - v) / abs(v))
        ax.errorbar([0.0], [yi], xerr=[[max(-lo, 0)], [max(hi, 0)]], fmt="o",
                    color="tab:red" if r["at_bound"] else "tab:blue", capsize=3,
                    label=None)
    ax.errorbar([], [], xerr=[], fmt="o", color="tab:blue", capsize=3, label="95 % interval")
    ax.errorbar([], [], xerr=[], fmt="o", color="tab:red", capsize=3, label="at a bound")
    ax.axvline(0, color="k", lw=0.6)
    ax.set_yticks(y, [f"{r['name']} = {r['value']:.4g} [{r['unit'] or '-'}]" for r in rows],
                  fontsize=8)
    ax.set_xlabel("interval relative to the estimate [%]")
    ax.set_ylabel("parameter = estimate [unit]")
    ax.grid(alpha=0.3, axis="x")
    ax.legend(loc="lower right", fontsize=7)
    ax.set_title(f"structure {result.structure}: estimates with 95 % intervals", fontsize=9)
    fig.tight_layout()
    return fig


def parameter_markdown(result) -> str:
    """The parameter table as Markdown (value, unit, std. error, 95 % interval)."""
    lines = ["| parameter | value | unit | std. error | 95 % interval | rel. std. | note |",
             "|---|---|---|---|---|---|---|"]
    for r in parameter_rows(result):
        lines.append(f"| `{r['name']}` | {r['value']:.5g} | {r['unit']} | {r['std_err']:.3g} "
                     f"| [{r['ci95_low']:.5g}, {r['ci95_high']:.5g}] | "
                     f"{r['rel_std_pct']:.1f} % | "
                     f"{('at the ' + r['at_bound'] + ' bound') if r['at_bound'] else ''} |")
    return "\n".join(lines) + "\n"
