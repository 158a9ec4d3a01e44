"""Bad input never crashes the exported controller nor leaves the voltage limits:
the C fuzz driver (heli_ctrl_fuzz.c), natively and under valgrind."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from hw import params
from mpc import baseline
from mpc.cexport.export import build, kalman_estimator
from mpc.controller import MpcController
from mpc.design import MpcConfig

pytestmark = pytest.mark.slow


def _fuzz(folder, steps, seed, valgrind=False):
    build(folder, "heli_ctrl_fuzz")
    cmd = [str(folder / "heli_ctrl_fuzz"), str(steps), str(seed)]
    if valgrind:
        cmd = ["valgrind", "-q", "--error-exitcode=3", "--leak-check=full",
               "--errors-for-leak-kinds=definite"] + cmd
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stderr.strip() == "", res.stderr[-3000:]  # valgrind -q prints only errors
    counts = dict((k, int(v)) for k, v in re.findall(r"(\w+) (\d+)", res.stdout))
    assert counts["steps"] == steps
    return counts


@pytest.fixture(scope="module")
def design():
    return params.preset("report_2019")


@pytest.fixture(scope="module")
def lqri_tv(design, c_build):
    """LQR+I behind the time-varying Kalman filter (Cholesky, Joseph form, partial rows)."""
    est, _ = kalman_estimator(design, "time-varying", 0)
    return c_build(design, baseline.LQRI(design), est)


@pytest.fixture(scope="module")
def mpc_rate(design, c_build):
    """The MPC with an input-rate limit behind the gap-gain filter: lowering v_max
    under its last input makes the QP infeasible (rate rows against clamp rows)."""
    est, _ = kalman_estimator(design, "gap", 0)
    return c_build(design, MpcController(design, MpcConfig(du_max=20.0)), est)


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_valgrind_million_steps_lqri_kalman(lqri_tv):
    c = _fuzz(lqri_tv, 1_000_000, 1, valgrind=True)
    assert c["bad_input"] > 1000  # the fuzz did reach the bad-measurement paths


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_valgrind_mpc(mpc_rate):
    """Under valgrind each QP step costs ~50x: a thousand steps cover every path. A huge
    but finite IMU reading sends the Kalman estimate to ~1e300, which the controller
    rejects as a bad sample (its square overflows, as mpc.guard.sample_ok) until a
    random reset; seed 4 meets one late (seed 2 in its first steps: no QP at all)."""
    c = _fuzz(mpc_rate, 1000, 4, valgrind=True)
    assert c["qp"] > 0 and c["max_iter"] > 0 and c["bad_input"] > 0


def test_mpc_native_fuzz_reaches_every_fallback(mpc_rate):
    c = _fuzz(mpc_rate, 10000, 3)
    # every link of the chain acted (the infeasible QPs of the lowered clamp run into the
    # iteration cap before OSQP certifies them: test_mpc.py has the deterministic case)
    assert min(c["qp"], c["plan"], c["lqr"], c["hover"], c["max_iter"]) > 0, c


@pytest.fixture(scope="module")
def mpc_lean(design, c_build):
    """The lean MPC (blocks of 10, 40, 150 steps) with the rate limit behind the filter."""
    est, _ = kalman_estimator(design, "gap", 0)
    return c_build(design, MpcController(design, MpcConfig.lean(du_max=20.0)), est)


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_valgrind_lean_mpc(mpc_lean):
    """The plan's block table of non-uniform blocks read on every fallback: no invalid
    read, no leak; the lean QP is ~20x cheaper than the present, so 10x the steps."""
    c = _fuzz(mpc_lean, 10000, 4, valgrind=True)
    assert min(c["qp"], c["plan"], c["bad_input"]) > 0, c
