"""Writing a fit: the parameter TOML and the report folder (plots, parameter table,
statistics JSON).

Every file is written atomically and the report folder is assembled in a
temporary sibling and renamed into place (:mod:`hw.files`), so a failed or
interrupted run leaves the old report or the new one, never a mix.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from hw import params as hwp
from hw.files import atomic_write_text, output_dir
from ident import experiment as xp
from ident import figures, metrics


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def to_json(data: dict) -> str:
    """JSON text with NaN/inf as null."""
    return json.dumps(_jsonable(data), indent=2)


def params_toml(result) -> str:
    """The fitted parameters as TOML: RigParams keys plus provenance/statistics tables."""
    tables = {k: {kk: (vv if not isinstance(vv, float) or math.isfinite(vv) else float("nan"))
                  for kk, vv in v.items()} for k, v in result.toml_tables().items()}
    return hwp.to_toml(result.params, comment=f"helilab identification, structure "
                       f"{result.structure}, from {len(result.sources)} log(s)", extra=tables)


def write_params(result, path: str | os.PathLike) -> None:
    """Write :func:`params_toml` to ``path`` atomically."""
    atomic_write_text(path, params_toml(result))


def plot_hover_map(result, exps: list[xp.Experiment], path: Path) -> bool:
    """The static map: every quasi-static window's Vs against elevation and travel rate.

    Left: measured hover Vs of each window (one colour per session) over the
    encoder elevation, with the fitted model's curve (eq. 2b at p = 0, no
    travel rate; each session with its own e_offset). Right: measured minus
    model Vs of each window against its travel rate (the centrifugal term).
    When no window qualifies (the arm never held still for half a second),
    the model's curve is drawn over the logs' elevation range with a note
    saying so. Returns whether any window qualified.
    """
    from matplotlib.figure import Figure

    offs = result.solution.session_offsets
    hm = metrics.hover_map(result.params, exps, offs)
    fig = Figure(figsize=(11, 4.5))
    ax, ax2 = fig.subplots(1, 2)
    if hm["vs"].size == 0:
        e = np.concatenate([ex.y[ex.usable, xp.OUT_E] for ex in exps] + [np.zeros(1)])
        eg = np.linspace(e.min() - 0.05, e.max() + 0.05, 100)
        ax.plot(eg, result.params.hover_vs(eg), "-", color="C0", lw=1.5, label="model")
        for a in (ax, ax2):
            a.text(0.5, 0.5, "no quasi-static window in these logs\n(the arm never held "
                   "still for 0.5 s)", transform=a.transAxes, ha="center", va="center")
    for i, name in enumerate(dict.fromkeys(hm["session"].tolist())):
        m = hm["session"] == name
        col = f"C{i % 10}"
        label = name or "logs"
        ax.plot(hm["e"][m], hm["vs"][m], ".", ms=3, color=col, alpha=0.5,
                label=f"{label}: windows ({m.sum()})")
        par = result.params.with_(e_offset=offs[name]) if name in offs else result.params
        eg = np.linspace(hm["e"][m].min() - 0.05, hm["e"][m].max() + 0.05, 100)
        ax.plot(eg, par.hover_vs(eg), "-", color=col, lw=1.5, label=f"{label}: model")
        ax2.plot(hm["rate"][m], hm["vs"][m] - hm["model"][m], ".", ms=3, color=col, alpha=0.5)
    ax.set_xlabel("encoder elevation e [rad]")
    ax.set_ylabel("hover sum voltage Vs [V]")
    ax.set_title("static map: quasi-static windows and the model (eq. 2b)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.set_xlabel("travel rate [rad/s]")
    ax2.set_ylabel("measured - model Vs [V]")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return bool(hm["vs"].size)


def fill_report(result, exps: list[xp.Experiment], folder: Path,
                extra: dict | None = None) -> None:
    """Write the report's files into ``folder``.

    Per log ``NN_<stem>.png`` (measured against model, :func:`ident.figures.compare`);
    ``residuals.png`` (:func:`ident.figures.residuals`); ``hover_map.png`` (the static
    map, :func:`plot_hover_map`); ``parameters.png`` and ``parameters.md`` (estimates
    with 95 % intervals); ``stats.json``.
    """
    for i, ex in enumerate(exps):
        stem = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in Path(ex.name).stem)
        figures.compare(ex, result.params).savefig(folder / f"{i:02d}_{stem}.png", dpi=90)
    figures.residuals(result).savefig(folder / "residuals.png", dpi=90)
    plot_hover_map(result, exps, folder / "hover_map.png")
    figures.parameters(result).savefig(folder / "parameters.png", dpi=90)
    (folder / "parameters.md").write_text(
        f"# Parameters: structure {result.structure}\n\n" + figures.parameter_markdown(result),
        encoding="utf-8")
    data = result.summary() | (extra or {})
    (folder / "stats.json").write_text(to_json(data), encoding="utf-8")


#: Marker kind of a fit report folder (see :func:`hw.files.check_output_dir`).
REPORT_KIND = "heli-ident report"


def write_report(result, exps: list[xp.Experiment], out_dir: str | os.PathLike,
                 extra: dict | None = None, *, force: bool = False) -> Path:
    """The report folder (see :func:`fill_report`); returns it.

    The folder is built in a temporary sibling and replaces ``out_dir`` whole
    (:func:`hw.files.output_dir`); a non-empty folder that is not a helilab
    fit report is refused (ConfigError) unless ``force``.
    """
    with output_dir(out_dir, REPORT_KIND, force=force, what="report") as tmp:
        fill_report(result, exps, tmp, extra)
    return Path(out_dir)
