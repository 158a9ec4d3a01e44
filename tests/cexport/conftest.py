"""Exports compiled once per test session, into a session folder (not the user cache)."""

from __future__ import annotations

import pytest

from hw import params
from mpc import scenarios as S
from mpc.cexport.binding import CController
from mpc.cexport.export import cached_build

LOOP_S = 60.0  # the equality runs: every scenario held for 60 s


@pytest.fixture(scope="session")
def c_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cexport")


@pytest.fixture(scope="session")
def c_build(c_cache):
    """build(design, py_controller, py_estimator=None) -> built export folder (memoized)."""

    def build(design, ctrl, est=None):
        return cached_build(design, ctrl, est, cache=c_cache)

    return build


@pytest.fixture(scope="session")
def c_ctrl(c_build):
    """c_ctrl(design, py_controller, est=None) -> a fresh CController of that export."""

    def make(design, ctrl, est=None):
        return CController(c_build(design, ctrl, est))

    return make


def scenario_setup(name: str, duration: float = LOOP_S):
    """(scenario, plant, design with the plant's encoder offset, run config) of heli-compare."""
    design = params.preset("report_2019")
    sc = S.SCENARIOS[name]
    plant = S.plant_for(sc, design, S.perturbed(design))
    rc = sc.run_config(plant)
    rc.duration = duration
    return sc, plant, design.with_(e_offset=plant.e_offset), rc
