"""The filter on the rig's task_3 logs (LQR+I with IMU and encoders): beats the raw IMU."""

from __future__ import annotations

import numpy as np
import pytest

from estimation import kalman, offline
from estimation.cli import Q_RIG, R_RIG
from hw import params

TASK3 = "KSteinsland/4_kalman_filter/task_3/data_encoder_mse"


def _logs(root):
    from hw.logio import read_log

    files = sorted((root / TASK3).glob("*.mat"))
    assert len(files) == 3
    return [read_log(f, "ksteinsland_task3_kalman") for f in files]


@pytest.fixture(scope="module")
def scores():
    from tests.conftest import real_data_root

    root = real_data_root()
    if not (root / "manifest.json").exists():
        pytest.skip(f"real rig logs not present at {root}")
    design = params.preset("heli_3_10")
    model = kalman.model_for(design, Q_RIG, R_RIG)
    return [offline.filter_log(log, model, design) for log in _logs(root)]


@pytest.mark.realdata
def test_filtered_states_beat_raw_imu(scores):
    for s in scores:
        # p, p_dot, e, e_dot: the filter's RMSE against the encoders is below the raw IMU's
        for i in (0, 1, 2, 3):
            assert s.rmse_kalman[i] < s.rmse_raw[i], (offline.STATE_NAMES[i], s.rmse_kalman,
                                                      s.rmse_raw)
        # angles by a wide margin (measured: about 5x); rates at least 25 % better
        assert np.all(s.rmse_kalman[[0, 2]] < 0.35 * s.rmse_raw[[0, 2]])
        assert np.all(s.rmse_kalman[[1, 3]] < 0.75 * s.rmse_raw[[1, 3]])


@pytest.mark.realdata
def test_absolute_accuracy_on_rig(scores):
    for s in scores:
        # pitch and elevation within about a degree of the encoders (0.02 rad)
        assert s.rmse_kalman[0] < 0.02 and s.rmse_kalman[2] < 0.02


@pytest.mark.realdata
def test_motion_compensation_helps_elevation(real_data):
    design = params.preset("heli_3_10")
    model = kalman.model_for(design, Q_RIG, R_RIG)
    log = _logs(real_data)[0]
    on = offline.filter_log(log, model, design)
    off = offline.filter_log(log, model, design, compensate=False)
    # the rig spins at ~0.45 rad/s: centripetal acceleration tilts e_acc; removing it helps
    assert on.rmse_kalman[2] < off.rmse_kalman[2]


@pytest.mark.realdata
def test_tuned_q_transfers_to_other_logs(scores, real_data):
    """Q_RIG was tuned on the first log; on the other two it beats a 10x larger/smaller Q."""
    design = params.preset("heli_3_10")
    logs = _logs(real_data)[1:]
    for scale in (0.1, 10.0):
        m = kalman.model_for(design, Q_RIG * scale, R_RIG)
        for log, s in zip(logs, scores[1:], strict=True):
            other = offline.filter_log(log, m, design)
            assert np.sum(s.rmse_kalman[:4]) < np.sum(other.rmse_kalman[:4])
