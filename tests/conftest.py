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
