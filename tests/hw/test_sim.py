"""Loop runner: compiled and Python paths agree; sensors; logs; bad input."""

import math

import numpy as np
import pytest

from hw import log as hlog
from hw import references as R
from hw import sim
from hw.errors import ConfigError, LogFormatError
from mpc.baseline import LQRI, PDPitch


def _cfg(p, duration=4.0):
    return sim.RunConfig(duration=duration, e0=-p.e_offset,
                         references=R.References(p=R.step(math.radians(17.2), 0.5),
                                                 e_dot=R.square(0.1, 2.0, 1.0)))


@pytest.mark.parametrize("ctrl_cls", [LQRI, PDPitch])
def test_compiled_loop_equals_python_loop(report, ctrl_cls):
    plant = report.with_(Kf=report.Kf * 0.9, tau_m=0.1, c_p=0.002, d_e=0.02)
    fast = sim.run(plant, ctrl_cls(report), _cfg(report), fast=True)
    slow = sim.run(plant, ctrl_cls(report), _cfg(report), fast=False)
    assert fast.meta["compiled_loop"] and not slow.meta["compiled_loop"]
    for name in ("p", "e_dot", "Vf", "Vb", "x_vf"):
        # same arithmetic in C and numpy; only summation order differs
        np.testing.assert_allclose(fast[name], slow[name], atol=1e-9, rtol=0)


def test_slower_controller_holds_its_command(report):
    ctrl = LQRI(report, dt=0.01)
    log = sim.run(report, ctrl, _cfg(report, 2.0))
    vd = log["Vd"]
    assert np.all(vd[0:5] == vd[0])  # held for 5 plant steps
    assert log.meta["controller_dt"] == 0.01


def _filter_response(theta):
    fn = sim._native_meas()
    x, zf, th, c, wc = fn.inputs
    c[0], wc[0] = sim.rate_filter_coeffs()
    th[:] = 0.0
    zf[:] = sim.filter_init([theta[0], 0.0, 0.0])
    out = []
    for v in theta:
        x[:] = [v, 0, 0, 0, 0, 0]
        fn.call()
        out.append(fn.outputs[0][1])
        zf[:] = fn.outputs[1]
    return np.array(out)


def test_rate_filter_is_50_over_s_plus_50():
    t = np.arange(2000) * sim.PLANT_DT
    # a 1 rad/s ramp reads 1 rad/s once the 20 ms lag has passed (trapezoid: exact)
    assert _filter_response(t)[-1] == pytest.approx(1.0, abs=1e-9)
    # at the corner frequency the gain is |50 j w / (j w + 50)| = 50 / sqrt(2) per rad
    y = _filter_response(np.sin(50.0 * t))
    amp = np.max(np.abs(y[1000:]))
    assert amp == pytest.approx(50 / math.sqrt(2), rel=0.01)  # 1 %: Tustin warps w dt = 0.1


def test_log_round_trip(tmp_path, report):
    log = sim.run(report, LQRI(report), _cfg(report, 1.0))
    for suffix in (".npz", ".csv"):
        f = tmp_path / f"run{suffix}"
        hlog.save(log, f)
        back = hlog.load(f)
        np.testing.assert_allclose(back.t, log.t, rtol=0, atol=0)
        np.testing.assert_allclose(back["p"], log["p"], rtol=0, atol=0)  # repr() is exact
        assert back.units["p_dot"] == "rad/s"


def test_bad_inputs(report, tmp_path):
    with pytest.raises(ConfigError, match="duration must be > 0"):
        sim.run(report, LQRI(report), sim.RunConfig(duration=0))
    with pytest.raises(ConfigError, match="controller.dt must be a positive multiple"):
        sim.run(report, LQRI(report, dt=0.003), sim.RunConfig(duration=1))
    with pytest.raises(ConfigError, match=r"u has a non-finite value at sample 3"):
        u = np.ones((5, 2))
        u[3, 1] = np.nan
        sim.simulate_inputs(report, np.zeros(6), u)
    with pytest.raises(LogFormatError, match="missing required signal 'nope'"):
        hlog.Log(np.arange(3.0), {"p": np.zeros(3)})["nope"]
    with pytest.raises(LogFormatError, match="signal 'p' has 2 samples, time has 3"):
        hlog.Log(np.arange(3.0), {"p": np.zeros(2)})
    bad = tmp_path / "bad.csv"
    bad.write_text("t,p\ns,rad\n0,1\n0.002,x\n")
    with pytest.raises(LogFormatError, match=r"signal 'p', sample 1: not a number"):
        hlog.load(bad)


def test_references_profiles():
    t = np.array([0.0, 0.9, 1.0, 1.6, 2.2])
    np.testing.assert_allclose(R.step(2.0, 1.0)(t), [0, 0, 2, 2, 2])
    np.testing.assert_allclose(R.square(1.0, 1.0, 1.0)(t), [0, 0, 1, -1, 1])
    np.testing.assert_allclose(R.ramp(1.0, 1.0, 2.0)(t), [0, 0, 0, 0.6, 1.0])
    j1, j2 = R.joystick(20, 0.3, seed=4), R.joystick(20, 0.3, seed=4)
    tt = np.linspace(0, 20, 2001)
    np.testing.assert_array_equal(j1(tt), j2(tt))  # scripted: same seed, same run
    assert np.max(np.abs(j1(tt))) <= 0.3
