"""The FMU under stress: the parameter rules of hw.params in its setters, FMU states
into fresh instances (FMI 2 and 3), the mechanical stops, and tau_m."""

from __future__ import annotations

import math
import shutil
import tempfile

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException

from hw import model, params, sim
from hw.errors import ConfigError
from hw.fmu import export_fmu, layout
from hw.params import CROSS_RULES, rule_fields

from .conftest import Recorder, open_fmu

FMI_ERROR = 3
REPORT = params.preset("report_2019")


def _vr(name: str) -> int:
    return layout.VR_THETA + model.THETA_INDEX[name]


def _init(fmu):
    fmu.setupExperiment()
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()


def _candidates(p: params.RigParams):
    """Single-field changes around every rule of CROSS_RULES, each with the verdict of
    hw.params (None: accepted, else the ConfigError's text)."""
    out = []
    for expr, _ in CROSS_RULES:
        for name in rule_fields(expr):
            v = getattr(p, name)
            for new in (v * 0.5, v * 2.0, v + 0.5, v - 0.5, -abs(v) - 0.1, 2.0):
                try:
                    p.with_(**{name: new})
                    verdict = None
                except ConfigError as exc:
                    verdict = str(exc)
                out.append((name, float(new), verdict))
    return out


@pytest.fixture(scope="module")
def kcf_fmu(fmu_dir):
    """The report's rig with the arm's travel coupling on (k_cf = 1), the case in
    which J_e = 2 makes the travel inertia negative."""
    return export_fmu(REPORT.with_(k_cf=1.0, name="kcf"), fmu_dir / "kcf.fmu").path


def test_run_time_changes_follow_the_rules_of_hw_params(kcf_fmu):
    """Every candidate change hw.params refuses, the running FMU refuses (fmi2Error,
    a logged reason, the old value kept); every one it accepts, the FMU accepts."""
    base = REPORT.with_(k_cf=1.0)
    cases = _candidates(base)
    assert sum(v is not None for *_, v in cases) >= 6  # the corpus breaks every rule
    rec = Recorder()
    fmu, tmp = open_fmu(kcf_fmu, "cs", recorder=rec)
    try:
        _init(fmu)
        theta0 = fmu.getReal([_vr(k) for k in model.THETA_FIELDS])
        for name, new, verdict in cases:
            n_err = len(rec.errors())
            if verdict is None:
                fmu.setReal([_vr(name)], [new])
                fmu.setReal([_vr(name)], [getattr(base, name)])  # back to the base
                continue
            with pytest.raises(FMICallException) as info:
                fmu.setReal([_vr(name)], [new])
            assert info.value.status == FMI_ERROR, (name, new)
            assert len(rec.errors()) == n_err + 1 and name in rec.errors()[-1], rec.errors()[-1]
            assert fmu.getReal([_vr(k) for k in model.THETA_FIELDS]) == theta0
        fmu.doStep(0.0, 0.01)  # still usable
    finally:
        fmu.freeInstance()
        shutil.rmtree(tmp, ignore_errors=True)


def test_j_e_2_at_run_time_is_refused(kcf_fmu, recorder):
    fmu, tmp = open_fmu(kcf_fmu, "cs", recorder=recorder)
    try:
        _init(fmu)
        with pytest.raises(FMICallException):
            fmu.setReal([_vr("J_e")], [2.0])
        assert any("travel inertia" in m for m in recorder.errors())
        assert fmu.getReal([_vr("J_e")]) == [REPORT.J_e]
        # a consistent batch (both inertias at once) is one change and is accepted
        fmu.setReal([_vr("J_e"), _vr("J_lambda")], [2.0, 2.5])
        fmu.doStep(0.0, 0.01)
    finally:
        fmu.freeInstance()
        shutil.rmtree(tmp, ignore_errors=True)


def _state_into_fresh(a, b, fmi: int):
    """Run a, take its state, step on; set the state into b (only instantiated: the
    state brings its mode along) and step the same: b's outputs and states are a's."""
    v = "Float64" if fmi == 3 else "Real"
    st = "FMUState" if fmi == 3 else "FMUstate"
    get, put = getattr(a, f"get{v}"), getattr(a, f"set{v}")
    vrs = [layout.VR_Y + i for i in range(6)] + [layout.VR_X + i for i in range(6)]
    put([layout.VR_U, layout.VR_U + 1], [3.0, 4.0])
    a.doStep(0.0, 0.1)
    state = getattr(a, f"get{st}")()
    a.doStep(0.1, 0.05)
    getattr(b, f"set{st}")(state)
    b.doStep(0.1, 0.05)
    assert getattr(b, f"get{v}")(vrs) == get(vrs)
    getattr(a, f"free{st}")(state)


def test_fmu_state_into_a_fresh_instance_fmi2(heli_fmu):
    a, tmp_a = open_fmu(heli_fmu, "cs", name="a")
    b, tmp_b = open_fmu(heli_fmu, "cs", name="b")
    try:
        _init(a)
        _state_into_fresh(a, b, 2)
    finally:
        for f, t in ((a, tmp_a), (b, tmp_b)):
            f.freeInstance()
            shutil.rmtree(t, ignore_errors=True)


def test_fmu_state_into_a_fresh_instance_fmi3(fmu_dir):
    from fmpy.fmi3 import FMU3Slave

    path = export_fmu("report_2019", fmu_dir / "state3.fmu", fmi=3).path
    md = read_model_description(str(path))
    tmp = tempfile.mkdtemp(prefix="helifmu3-")
    extract(str(path), tmp)
    a = FMU3Slave(guid=md.guid, unzipDirectory=tmp, modelIdentifier="heli", instanceName="a")
    b = FMU3Slave(guid=md.guid, unzipDirectory=tmp, modelIdentifier="heli", instanceName="b")
    try:
        a.instantiate()
        b.instantiate()
        a.enterInitializationMode()
        a.exitInitializationMode()
        _state_into_fresh(a, b, 3)
    finally:
        a.freeInstance()
        b.freeInstance()
        shutil.rmtree(tmp, ignore_errors=True)


def test_model_exchange_state_refused_by_a_co_simulation_instance(heli_fmu, recorder):
    me, tmp_me = open_fmu(heli_fmu, "me", name="me")
    cs, tmp_cs = open_fmu(heli_fmu, "cs", name="cs", recorder=recorder)
    try:
        state = me.getFMUstate()
        with pytest.raises(FMICallException):
            cs.setFMUstate(state)
        assert any("Model Exchange instance cannot be set" in m for m in recorder.errors())
        me.freeFMUstate(state)
    finally:
        for f, t in ((me, tmp_me), (cs, tmp_cs)):
            f.freeInstance()
            shutil.rmtree(t, ignore_errors=True)


def test_stops_hold_the_fmu_at_full_thrust(heli_fmu):
    """5 s at full sum voltage: the arm rests on its upper stop, the state bounded
    (the stop-free model of a bad fit stepped on to 1e16 before failing)."""
    fmu, tmp = open_fmu(heli_fmu, "cs")
    try:
        _init(fmu)
        fmu.setReal([layout.VR_U, layout.VR_U + 1], [5.0, 5.0])
        e = []
        for k in range(50):
            fmu.doStep(k * 0.1, 0.1)
            e.append(fmu.getReal([layout.VR_X + model.State.E])[0])
        assert max(e) < REPORT.e_stop_high + 0.1  # penetration of a ~1 rad/s impact
        assert abs(e[-1] - REPORT.e_stop_high) < 0.05
    finally:
        fmu.freeInstance()
        shutil.rmtree(tmp, ignore_errors=True)


def test_tau_m_constant_without_lag_and_tunable_with_it(heli_fmu, lag_fmu, lag_params):
    md = read_model_description(str(heli_fmu))
    tau = next(v for v in md.modelVariables if v.name == "tau_m")
    assert (tau.causality, tau.variability, float(tau.start)) == ("local", "constant", 0.0)
    md = read_model_description(str(lag_fmu))
    tau = next(v for v in md.modelVariables if v.name == "tau_m")
    assert (tau.causality, tau.variability) == ("parameter", "tunable")
    # a lagged FMU takes a new lag at run time and integrates it like hw.model
    fmu, tmp = open_fmu(lag_fmu, "cs")
    try:
        _init(fmu)
        fmu.setReal([_vr("tau_m")], [0.2])
        u = [3.0, 4.5]
        fmu.setReal([layout.VR_U, layout.VR_U + 1], u)
        vr_x = [layout.VR_X + i for i in range(8)]
        x0 = np.array(fmu.getReal(vr_x))
        fmu.doStep(0.0, 0.1)
        x1 = np.array(fmu.getReal(vr_x))
        ref = sim.simulate_inputs(lag_params.with_(tau_m=0.2), x0, np.tile(u, (50, 1)))[-1]
        # same RK4 code: rounding only
        np.testing.assert_allclose(x1, ref, rtol=0, atol=1e-12)
        with pytest.raises(FMICallException):
            fmu.setReal([_vr("tau_m")], [0.0])  # the lag states cannot go away
    finally:
        fmu.freeInstance()
        shutil.rmtree(tmp, ignore_errors=True)


def test_e_stop_rule_in_c_matches_python():
    """The C text of a rule is the Python text with fields indexed and sin folded."""
    from hw.fmu.export import _c_rule

    c = _c_rule("k_cf * J_e * sin(E_STOP) * sin(E_STOP) < J_lambda")
    i = model.THETA_INDEX
    assert c == (f"t[{i['k_cf']}] * t[{i['J_e']}] * {math.sin(1.0)!r} * {math.sin(1.0)!r}"
                 f" < t[{i['J_lambda']}]")
