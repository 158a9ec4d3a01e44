"""examples/first_afternoon.ipynb runs from top to bottom (nbclient, a real kernel)."""

import os
import time

import nbformat
import pytest

from tests.conftest import REPO, real_data_root

pytestmark = pytest.mark.slow
NOTEBOOK = REPO / "examples" / "first_afternoon.ipynb"


def test_first_afternoon_runs(tmp_path, monkeypatch):
    from nbclient import NotebookClient

    monkeypatch.setenv("HELILAB_NOTEBOOK_OUT", str(tmp_path / "out"))
    monkeypatch.setenv("HELILAB_REAL_DATA", str(real_data_root()))
    nb = nbformat.read(NOTEBOOK, as_version=4)
    t0 = time.perf_counter()
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    elapsed = time.perf_counter() - t0
    print(f"notebook: {elapsed:.1f} s")
    out = tmp_path / "out"
    assert (out / "fit.toml").exists() and (out / "heli.fmu").stat().st_size > 10_000
    assert {"parameters.md", "residuals.png", "stats.json"} <= {
        p.name for p in (out / "fit_report").iterdir()}
    texts = "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                      for o in c.get("outputs", []))
    images = sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code"
                 for o in c.get("outputs", []))
    # compare, residuals, the comparison, and with the real logs the inspection plot
    real = (real_data_root() / "manifest.json").exists()
    assert images >= (4 if real else 3), (images, real)
    assert "converged: True" in texts
    drift = float(texts.split("elevation moved ")[1].split(" rad")[0])
    # at the hover voltage the FMU's arm holds its level within a tenth of a millirad
    assert drift < 1e-4
    assert os.environ["HELILAB_NOTEBOOK_OUT"] == str(out)
