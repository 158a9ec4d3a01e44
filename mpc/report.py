"""The comparison's outputs: metrics table (Markdown, JSON), plots (PNG), one HTML page
(Jinja2, ``templates/compare.html``).

Every file is written atomically (temp file + rename), so a failed run
never leaves a half-written output.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from hw.files import atomic_write_text, save_figure
from mpc.compare import LQR, MPC, ScenarioResult
from mpc.metrics import AGREE_REL, SOFT_MARGIN

TIMING_KEYS = ("median_us", "p99_us", "max_us", "cpu_p99_us", "over_2ms", "over_2ms_preempted",
               "over_2ms_max_iters", "mean_iters", "max_iters", "cause_max_iter",
               "fallback_plan", "fallback_lqr")


def _num(v) -> float | None:
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def check(r: ScenarioResult) -> dict:
    """What the comparison claims, for one scenario, and whether it holds.

    Scenarios meant to drive a limit ("active"): the MPC's primary IAE is
    below the LQR's and the MPC's pitch stays within SOFT_MARGIN of its soft
    limit. The others ("inactive"): the MPC does no worse than the LQR, its
    primary IAE at most AGREE_REL above the LQR's (within AGREE_REL they
    agree; further below, the MPC is better, which is not a failure).
    ``verdict`` says it in words with the numbers it rests on.
    """
    if r.skipped:
        return {}
    ratio = r.primary_iae(MPC) / r.primary_iae(LQR)
    pct = abs(ratio - 1.0) * 100
    if r.scenario.expect_active:
        beats = ratio < 1.0
        excess = r.metrics[MPC].p_violation
        within = excess <= SOFT_MARGIN
        verdict = (f"MPC IAE {pct:.1f} % {'below' if beats else 'ABOVE'} the LQR's; MPC pitch "
                   + (f"within {SOFT_MARGIN} rad of its limit" if within else
                      f"BEYOND its limit by {excess:.3f} rad (> {SOFT_MARGIN})"))
        return {"kind": "active", "mpc_beats_lqr": beats, "pitch_within_margin": within,
                "ok": bool(beats and within), "iae_ratio": ratio, "verdict": verdict}
    agree = abs(ratio - 1.0) <= AGREE_REL
    ok = ratio <= 1.0 + AGREE_REL
    if agree:
        verdict = f"agree: MPC IAE within {AGREE_REL:.0%} of the LQR's ({ratio - 1:+.1%})"
    elif ok:
        verdict = f"MPC better: IAE {pct:.1f} % below the LQR's"
    else:
        verdict = f"MPC WORSE: IAE {pct:.1f} % above the LQR's (> {AGREE_REL:.0%})"
    return {"kind": "inactive", "agree": agree, "ok": bool(ok), "iae_ratio": ratio,
            "verdict": verdict}


def checks_table(results: list[ScenarioResult]) -> list[str]:
    """The checks of :func:`check` as Markdown table lines (heading included)."""
    lines = [f"## Checks (soft margin {SOFT_MARGIN} rad, agreement {AGREE_REL:.0%})", "",
             "| scenario | kind | IAE MPC / LQR | result |", "|---|---|---|---|"]
    for r in results:
        c = check(r)
        if c:
            lines.append(f"| {r.scenario.name} | {c['kind']} | {c['iae_ratio']:.3f} | "
                         f"{verdict(c)} |")
    return lines


def verdict(c: dict) -> str:
    """The words of one :func:`check` result, as the checks tables print them."""
    return f"{'ok' if c['ok'] else 'NOT MET'}: {c['verdict']}"


def to_json(results: list[ScenarioResult], meta: dict) -> dict:
    """Everything measured, JSON-ready (nan -> null)."""
    rows = []
    for r in results:
        row = {"scenario": r.scenario.name, "title": r.scenario.title, "plant": r.plant,
               "baseline": r.lqr_name, "expect_active": r.scenario.expect_active,
               "note": r.note}
        if not r.skipped:
            row["metrics"] = {}
            for ctrl, m in r.metrics.items():
                d = m.as_dict()
                row["metrics"][ctrl] = {k: ({kk: _num(vv) for kk, vv in v.items()}
                                            if isinstance(v, dict) else _num(v))
                                        for k, v in d.items()}
            row["mpc_timing"] = {k: _num(v) for k, v in r.mpc_timing.items()}
            row["iae_ratio_mpc_over_lqr"] = _num(r.primary_iae(MPC) / r.primary_iae(LQR))
            row["check"] = check(r)
        rows.append(row)
    return {"meta": meta, "scenarios": rows}


def _f(v, fmt="{:.4g}") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return fmt.format(v)


def to_markdown(results: list[ScenarioResult], meta: dict) -> str:
    """Two tables: control metrics per scenario and controller, MPC timing per scenario."""
    lines = [f"# MPC vs LQR: {meta.get('design', '')} design", ""]
    for k, v in meta.items():
        lines.append(f"- {k}: {v}")
    lines += ["", "## Control", "",
              "| scenario | ctrl | IAE (primary) | IAE (2nd) | overshoot | settling s | "
              "ss error | sat s | max abs p rad | p viol rad | e viol rad | effort V^2 s |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        if r.skipped:
            lines.append(f"| {r.scenario.name} | - | {r.note} | | | | | | | | | |")
            continue
        ch = [c[0] for c in r.scenario.channels]
        for ctrl in (MPC, LQR):
            m = r.metrics[ctrl]
            name = ctrl if ctrl == MPC else r.lqr_name
            lines.append(
                f"| {r.scenario.name} | {name} | {_f(m.iae[ch[0]])} | {_f(m.iae[ch[1]])} | "
                f"{_f(m.overshoot, '{:.1%}')} | {_f(m.settling, '{:.2f}')} | "
                f"{_f(m.ss_error)} | {_f(m.sat_time, '{:.3f}')} | {_f(m.max_abs_p, '{:.3f}')} | "
                f"{_f(m.p_violation, '{:.3f}')} | {_f(m.e_violation, '{:.3f}')} | "
                f"{_f(m.effort, '{:.2f}')} |")
    lines += ["", *checks_table(results)]
    lines += ["", "## MPC step time (update + solve + read, wall clock)", "",
              "| scenario | " + " | ".join(TIMING_KEYS) + " |",
              "|---|" + "---|" * len(TIMING_KEYS)]
    for r in results:
        if r.skipped:
            continue
        lines.append(f"| {r.scenario.name} | "
                     + " | ".join(_f(r.mpc_timing.get(k), "{:.4g}") for k in TIMING_KEYS) + " |")
    lines.append("")
    return "\n".join(lines)


def _unit(signal: str) -> str:
    from hw.log import DEFAULT_UNITS

    return DEFAULT_UNITS.get(signal.removeprefix("x_"), "")


def figure(result: ScenarioResult, p_max: float):
    """One scenario: tracked outputs with their references, pitch with its limit, motor
    commands with the clamp; a :class:`matplotlib.figure.Figure` (no pyplot)."""
    from matplotlib.figure import Figure

    sc = result.scenario
    fig = Figure(figsize=(9, 10))
    axes = fig.subplots(4, 1, sharex=True)
    colors = {MPC: "tab:blue", LQR: "tab:orange"}
    for k, (ctrl, log) in enumerate(result.logs.items()):
        s, t = log.signals, log.t
        lab = ctrl if ctrl == MPC else result.lqr_name
        for ax, (y, r) in zip(axes[:2], sc.channels, strict=True):
            ax.plot(t, s[y], color=colors[ctrl], label=lab)
            if k == 0:
                ax.plot(t, s[r], color="k", lw=0.8, ls="--", label=f"reference {r}")
            ax.set_ylabel(f"{y.removeprefix('x_')} [{_unit(y)}]")
        axes[2].plot(t, s["x_p"], color=colors[ctrl], label=lab)
        axes[3].plot(t, s["Vf"], color=colors[ctrl], lw=0.8, label=f"{lab} Vf")
        axes[3].plot(t, s["Vb"], color=colors[ctrl], lw=0.8, ls=":", label=f"{lab} Vb")
    for v, lab in ((-p_max, f"soft limit +-{p_max:g} rad"), (p_max, None)):
        axes[2].axhline(v, color="r", lw=0.8, ls="--", label=lab)
    axes[2].set_ylabel("pitch p [rad]")
    for v, lab in ((5.0, "motor clamp +-5 V"), (-5.0, None)):
        axes[3].axhline(v, color="r", lw=0.8, ls="--", label=lab)
    axes[3].set_ylabel("motor command [V]")
    axes[3].set_xlabel("t [s]")
    axes[0].set_title(f"{sc.title} (plant {result.plant})")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def plot(result: ScenarioResult, path: Path, p_max: float) -> None:
    """PNG of :func:`figure`, written atomically."""
    save_figure(figure(result, p_max), path, dpi=80)


METRIC_HEADERS = ("controller", "IAE (primary)", "IAE (2nd)", "overshoot", "settling [s]",
                  "ss error", "saturated [s]", "max |p| [rad]", "p violation [rad]",
                  "e violation [rad]", "effort [V^2 s]")


def _metric_rows(r: ScenarioResult) -> list[list[str]]:
    ch = [c[0] for c in r.scenario.channels]
    rows = []
    for ctrl in (MPC, LQR):
        m = r.metrics[ctrl]
        rows.append([ctrl if ctrl == MPC else r.lqr_name, _f(m.iae[ch[0]]), _f(m.iae[ch[1]]),
                     _f(m.overshoot, "{:.1%}"), _f(m.settling, "{:.2f}"), _f(m.ss_error),
                     _f(m.sat_time, "{:.3f}"), _f(m.max_abs_p, "{:.3f}"),
                     _f(m.p_violation, "{:.3f}"), _f(m.e_violation, "{:.3f}"),
                     _f(m.effort, "{:.2f}")])
    return rows


def _check_rows(results: list[ScenarioResult]) -> list[dict]:
    out = []
    for r in results:
        c = check(r)
        if c:
            out.append({"name": r.scenario.name, "kind": c["kind"],
                        "ratio": f"{c['iae_ratio']:.3f}", "result": verdict(c),
                        "ok": bool(c["ok"])})
    return out


def to_html(results: list[ScenarioResult], meta: dict, pngs: dict[str, str]) -> str:
    """One HTML page (Jinja2, ``mpc/templates/compare.html``): the run's settings, the checks,
    each scenario's metrics table and plot, the MPC timing."""
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader("mpc", "templates"),
                             autoescape=jinja2.select_autoescape(["html"]),
                             undefined=jinja2.StrictUndefined)
    scen = []
    for r in results:
        scen.append({"name": r.scenario.name, "title": r.scenario.title, "plant": r.plant,
                     "skipped": r.skipped, "note": r.note,
                     "png": pngs.get(r.scenario.name, ""),
                     "rows": [] if r.skipped else _metric_rows(r)})
    timing = [(r.scenario.name, [_f(r.mpc_timing.get(k), "{:.4g}") for k in TIMING_KEYS])
              for r in results if not r.skipped]
    return env.get_template("compare.html").render(
        meta=meta, soft_margin=SOFT_MARGIN, agree=f"{AGREE_REL:.0%}",
        checks=_check_rows(results), scenarios=scen, metric_headers=METRIC_HEADERS,
        timing_keys=TIMING_KEYS, timing=timing)


def write_all(results: list[ScenarioResult], out: Path, meta: dict, p_max: float) -> dict:
    """Write metrics.md, metrics.json, <scenario>.png and index.html into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    pngs = {}
    for r in results:
        if not r.skipped:
            name = f"{r.scenario.name}.png"
            plot(r, out / name, p_max)
            pngs[r.scenario.name] = name
    md = to_markdown(results, meta)
    data = to_json(results, meta)
    atomic_write_text(out / "metrics.md", md)
    atomic_write_text(out / "metrics.json", json.dumps(data, indent=2, default=_default))
    atomic_write_text(out / "index.html", to_html(results, meta, pngs))
    return data


def _default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
