"""Shared fixtures: a seeded rng, the real-log folder (skip when absent), presets."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from hw import params

REPO = Path(__file__).resolve().parents[1]


def real_data_root() -> Path:
    """``$HELILAB_REAL_DATA`` or ``../shared/data/real`` beside the checkout."""
    return Path(os.environ.get("HELILAB_REAL_DATA", REPO.parent / "shared" / "data" / "real"))


#: The shipped layout of each real-log family, by the path prefix of its manifest entry.
LAYOUT_BY_PREFIX: tuple[tuple[str, str], ...] = (
    ("Pederhly/Lab_work/Lab_1/", "pederhly_lab1"),
    ("KSteinsland/1_monovariable_control/", "ksteinsland_part1"),
    ("KSteinsland/2_multivariable_control/task_3_lqr/", "ksteinsland_lqr"),
    ("KSteinsland/2_multivariable_control/task_3_lqr_with_integral_action/", "ksteinsland_lqri"),
    ("KSteinsland/4_kalman_filter/task_1/R_d_ground", "ksteinsland_task1_ground"),
    ("KSteinsland/4_kalman_filter/task_1/", "ksteinsland_task1_imu"),
    ("KSteinsland/4_kalman_filter/task_3/", "ksteinsland_task3_kalman"),
)


def layout_for(file: str) -> str:
    """The shipped layout name for a manifest entry's ``file`` (first matching prefix)."""
    for prefix, name in LAYOUT_BY_PREFIX:
        if file.startswith(prefix):
            return name
    raise KeyError(f"no shipped layout for real log {file}")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20191118)


@pytest.fixture
def real_data() -> Path:
    root = real_data_root()
    if not (root / "manifest.json").exists():
        pytest.skip(f"real rig logs not present at {root}")
    return root


@pytest.fixture
def report() -> params.RigParams:
    return params.preset("report_2019")
