"""A small fit of the current identification on KSteinsland part 1, shared by the replay tests."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import real_data_root

#: Part 1 logs fitted, and the seconds kept of each: enough for the replay to tell a
#: fitted plant from Table 1, small enough for CI (the README's structure).
PART1_LOGS = 8
PART1_SECONDS = 12.0
PART1_STRUCTURE = "envelope"


def fit_part1(root, n_logs: int = PART1_LOGS, seconds: float = PART1_SECONDS):
    """The README's fit (the MAP fit of the envelope structure) on the first ``n_logs``
    part-1 logs cut to ``seconds``, with the group's IMU logs pinning the elevation offset.
    Returns the FitResult."""
    from hw import logio, params
    from ident import experiment as xp
    from ident import fitting, prior, problem

    manifest = json.loads((root / "manifest.json").read_text())
    files = sorted(m["file"] for m in manifest if "1_monovariable" in m["file"])[:n_logs]
    logs = []
    for f in files:
        lg = logio.read_log(root / f, "ksteinsland_part1")
        logs.append(lg.slice(lg.t[0], lg.t[0] + seconds))
    imu = [logio.read_log(root / m["file"], "ksteinsland_task3_kalman")
           for m in manifest if "kalman_filter/task_3" in m["file"]]
    offs = [xp.imu_offset(lg) for lg in imu]
    cfg = problem.FitConfig(offset_ref=(float(np.mean([o[0] for o in offs])), 0.02),
                            prior=prior.default_prior(params.preset("heli_3_10")),
                            max_iter=30)
    return fitting.fit(logs, "heli_3_10", cfg, structure=PART1_STRUCTURE)


@pytest.fixture(scope="session")
def part1_fit():
    root = real_data_root()
    if not (root / "manifest.json").exists():
        pytest.skip(f"real rig logs not present at {root}")
    return fit_part1(root)
