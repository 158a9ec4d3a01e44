"""Plotting never switches the caller's matplotlib backend (a notebook keeps its own)."""

import re

import matplotlib
import numpy as np

from tests.conftest import REPO

PACKAGES = ("hw", "ident", "mpc", "estimation")


def test_no_module_selects_a_backend_or_uses_pyplot():
    bad = []
    for pkg in PACKAGES:
        for f in (REPO / pkg).rglob("*.py"):
            text = f.read_text()
            if re.search(r"matplotlib\.use\(|switch_backend|import matplotlib\.pyplot|"
                         r"from matplotlib import pyplot", text):
                bad.append(str(f.relative_to(REPO)))
    assert bad == []


def test_writing_plots_keeps_the_callers_backend(tmp_path):
    from hw import sim
    from hw.params import preset
    from mpc import simcli

    before = matplotlib.get_backend()
    matplotlib.use("svg")  # stands in for a notebook's inline backend
    try:
        log = sim.run(preset("report_2019"), simcli.make_controller("lqr", preset(
            "report_2019"), sim.PLANT_DT), sim.RunConfig(duration=0.2, e0=0.0))
        simcli.plot(log, tmp_path / "p.png", "t")
        assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"  # the file is a PNG
        assert matplotlib.get_backend() == "svg"
        assert np.isfinite(log["p"]).all()
    finally:
        matplotlib.use(before)
