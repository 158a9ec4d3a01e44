"""Writing a fit: the parameter TOML and the report folder (plots, parameter table,
statistics JSON).

Every file is written atomically and the report folder is assembled in a
temporary sibling and renamed into place, so a failed run leaves nothing
half-written.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from hw import params as hwp
from ident import experiment as xp
from ident import figures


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


def write_params(result, path: str | os.PathLike) -> None:
    """The fitted parameters in RigParams TOML keys plus provenance/statistics tables."""
    tables = {k: {kk: (vv if not isinstance(vv, float) or math.isfinite(vv) else float("nan"))
                  for kk, vv in v.items()} for k, v in result.toml_tables().items()}
    hwp.save(result.params, path, comment=f"helilab identification, structure "
             f"{result.structure}, from {len(result.sources)} log(s)", extra=tables)


def write_report(result, exps: list[xp.Experiment], out_dir: str | os.PathLike,
                 extra: dict | None = None) -> Path:
    """The report folder; returns it.

    Per log ``NN_<stem>.png`` (measured against model, :func:`ident.figures.compare`);
    ``residuals.png`` (:func:`ident.figures.residuals`); ``parameters.png`` and
    ``parameters.md`` (estimates with 95 % intervals); ``stats.json``.
    """
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    try:
        for i, ex in enumerate(exps):
            stem = "".join(ch if ch.isalnum() or ch in "-_." else "_"
                           for ch in Path(ex.name).stem)
            figures.compare(ex, result.params).savefig(tmp / f"{i:02d}_{stem}.png", dpi=90)
        figures.residuals(result).savefig(tmp / "residuals.png", dpi=90)
        figures.parameters(result).savefig(tmp / "parameters.png", dpi=90)
        (tmp / "parameters.md").write_text(
            f"# Parameters: structure {result.structure}\n\n"
            + figures.parameter_markdown(result))
        data = result.summary() | (extra or {})
        (tmp / "stats.json").write_text(to_json(data))
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
