"""The streaming Gauss-Newton assembly against the dense reference, and its memory."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from hw import model, sim
from hw.errors import ConfigError
from hw.params import preset
from ident import experiment as xp
from ident import problem, shooting, synthetic


def _problem(duration: float, seed: int = 4, **cfg) -> problem._Problem:
    truth = synthetic.synthetic_rig()
    log = synthetic.make_log(truth, duration=duration, seed=seed)
    free = problem.DEFAULT_FREE + ("tau_m", "k_pitch", "k_elev", "Kf2")
    config = problem.FitConfig(free=free, start={"Kf2": 0.002}, **cfg)
    return problem._Problem(preset("heli_3_10").with_(k_cf=1.0), [xp.from_log(log)], config)


@pytest.fixture(scope="module")
def small():
    prob = _problem(6.0, offset_ref=(-0.5, 0.02))
    rng = np.random.default_rng(3)
    # away from the start point, where every Jacobian column is exercised
    z = prob.z_of(prob.theta0) + rng.normal(0.0, 0.05, prob.nf)
    x0e = prob.seg.x0_guess + rng.normal(0.0, 1e-3, prob.seg.x0_guess.shape)
    prob.w = np.array([120.0, 80.0, 60.0])
    return prob, z, x0e


def test_streaming_blocks_equal_dense_reference(small):
    prob, z, x0e = small
    ref = problem._normal_dense(*prob.residuals(z, x0e, True))
    ev = prob.evaluate(z, x0e, True)
    got = problem._normal(ev)
    for name, a, b in zip(("A", "B", "C", "gx", "gz"), got, ref, strict=True):
        # the same products summed in another order: equal to rounding
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max(), err_msg=name)
    r_dense, rp_dense = prob.residuals(z, x0e, False)
    np.testing.assert_allclose(ev.r, r_dense, rtol=0, atol=1e-12 * np.abs(r_dense).max())
    np.testing.assert_array_equal(ev.rp, rp_dense)  # the same function of z


def test_streaming_blocks_with_an_offset_per_session(small):
    # three sessions, each with its own e_offset: every segment runs with its session's
    # offset, and the offset columns go to that session's z
    truth = synthetic.synthetic_rig()
    exps = []
    for i, seed in enumerate((5, 6, 7)):
        log = synthetic.make_log(truth.with_(e_offset=truth.e_offset + 0.02 * i),
                                 duration=4.0, seed=seed)
        log.meta["session"] = f"day{i}"
        exps.append(xp.from_log(log))
    cfg = problem.FitConfig(free=problem.DEFAULT_FREE + ("tau_m",), session_offsets=True)
    prob = problem._Problem(preset("heli_3_10").with_(k_cf=1.0), exps, cfg)
    assert prob.nf == prob.nphys + 2
    rng = np.random.default_rng(8)
    z = prob.z_of(prob.theta0) + rng.normal(0.0, 0.03, prob.nf)
    x0e = prob.seg.x0_guess + rng.normal(0.0, 1e-3, prob.seg.x0_guess.shape)
    ref = problem._normal_dense(*prob.residuals(z, x0e, True))
    got = problem._normal(prob.evaluate(z, x0e, True))
    for name, a, b in zip(("A", "B", "C", "gx", "gz"), got, ref, strict=True):
        # the same products summed in another order: equal to rounding
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max(), err_msg=name)


def test_trial_evaluation_equals_jacobian_evaluation(small):
    prob, z, x0e = small
    full, trial = prob.evaluate(z, x0e, True), prob.evaluate(z, x0e, False)
    np.testing.assert_array_equal(full.r, trial.r)  # one RK4 recursion, bit for bit
    assert full.cost == trial.cost


def test_threads_do_not_change_the_result(small, monkeypatch):
    prob, z, x0e = small
    monkeypatch.setenv("HELILAB_THREADS", "1")
    one = prob.evaluate(z, x0e, True)
    monkeypatch.setenv("HELILAB_THREADS", "3")
    three = prob.evaluate(z, x0e, True)
    # every segment's blocks are summed by one thread in a fixed order: bit for bit
    for a, b in ((one.r, three.r), (one.A, three.A), (one.B, three.B), (one.C, three.C),
                 (one.gz, three.gz)):
        np.testing.assert_array_equal(a, b)


def test_bad_thread_count_is_a_config_error(monkeypatch):
    monkeypatch.setenv("HELILAB_THREADS", "two")
    with pytest.raises(ConfigError, match="HELILAB_THREADS must be a positive integer"):
        shooting.threads()
    monkeypatch.setenv("HELILAB_THREADS", "2")
    assert shooting.threads() == 2


def test_extra_parameter_block_enters_reduced_equations(small):
    """A prior on Kf as one more (r, J) block adds J'J to C and J'r to gz, nothing else."""
    prob, z, x0e = small
    ev = prob.evaluate(z, x0e, True)
    j = np.zeros((1, prob.nf))
    j[0, prob.free.index("Kf")] = 1.0 / 0.01
    rk = np.array([0.3])
    base = problem._normal(ev)
    ev2 = problem.Evaluation(ev.r, ev.blocks + [(rk, j)], ev.A, ev.B, ev.C, ev.gx, ev.gz)
    got = problem._normal(ev2)
    np.testing.assert_array_equal(got[0], base[0])
    np.testing.assert_allclose(got[2] - base[2], j.T @ j, rtol=1e-12, atol=1e-6)
    np.testing.assert_allclose(got[4] - base[4], j.T @ rk, rtol=1e-12, atol=1e-9)
    assert ev2.cost == pytest.approx(ev.cost + 0.5 * 0.09, rel=1e-12)


def _peak_bytes(duration: float) -> tuple[int, int]:
    prob = _problem(duration, hover=False)
    z, x0e = prob.z_of(prob.theta0), prob.seg.x0_guess
    prob.evaluate(z, x0e, True)  # compile and cache outside the measurement
    tracemalloc.start()
    prob.evaluate(z, x0e, True)
    prob.evaluate(z, x0e, False)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak, prob.seg.n


@pytest.mark.slow
def test_memory_per_sample_is_bounded():
    p1, n1 = _peak_bytes(20.0)
    p2, n2 = _peak_bytes(40.0)
    assert n2 >= 2 * n1 - 1  # twice the segments (the first second is not fitted)
    # linear in the data: twice the log, at most 2.3x the peak (2x plus fixed buffers)
    assert p2 < 2.3 * p1 * (n2 / (2 * n1)), (p1, p2, n1, n2)
    # and small: the dense Jacobian rows alone would take 3 x (6 + 12) x 8 / 5 = 86 bytes
    # per 2 ms sample (the stored sensitivities 5x more); the streaming form keeps none
    per_sample = p2 / (n2 * 2.0 / 0.002)
    assert per_sample < 86.0, per_sample


def test_long_free_run_matches_plant_simulation(rng):
    """A few long stretches go through the one-lane trajectory kernel (chunks of intervals)."""
    p = preset("heli_3_10").with_(tau_m=0.12, k_pitch=0.05)
    nsteps = (3 * shooting.CHUNK + 7) * shooting.STEPS  # a partial last chunk
    x0 = np.tile(model.hover_state(p), (2, 1))
    x0[1, 0] = 0.2
    u = p.Vs0 / 2 + rng.normal(0.0, 1.5, (2, nsteps, 2))
    xs, _ = shooting.simulate_batch(model.theta_of(p), x0, u, sim.PLANT_DT, lag=True)
    for i in range(2):
        ref = sim.simulate_inputs(p, x0[i], u[i])
        # the same RK4 of the same CasADi model: equal to rounding
        np.testing.assert_allclose(xs[i], ref[::shooting.STEPS], atol=1e-12)
