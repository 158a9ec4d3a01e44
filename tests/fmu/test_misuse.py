"""Bad use gets fmi2Error and a logged reason, never a crash; memory stays flat."""

from __future__ import annotations

import ctypes
import math
import shutil

import pytest
from fmpy.fmi1 import FMICallException

from hw import model
from hw.fmu import layout

from .conftest import open_fmu

VR_JP = layout.VR_THETA + model.THETA_INDEX["J_p"]
VR_TAU = layout.VR_THETA + model.THETA_INDEX["tau_m"]
VR_VMIN = layout.VR_THETA + model.THETA_INDEX["v_min"]
FMI2_ERROR = 3


def _init(fmu):
    fmu.setupExperiment()
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()


def _raises_error(recorder, fn, *args, match: str):
    with pytest.raises(FMICallException) as info:
        fn(*args)
    assert info.value.status == FMI2_ERROR
    assert any(match in m for m in recorder.errors()), recorder.messages


def test_negative_inertia_is_rejected(cs_instance, recorder):
    _raises_error(recorder, cs_instance.setReal, [VR_JP], [-0.01],
                  match="parameter J_p must be > 0, got -0.01")
    _init(cs_instance)
    assert cs_instance.getReal([VR_JP]) == [0.0441]  # the bad value was not applied
    _raises_error(recorder, cs_instance.setReal, [VR_JP], [0.0], match="J_p must be > 0")


def test_nan_input_is_rejected(cs_instance, recorder):
    _init(cs_instance)
    _raises_error(recorder, cs_instance.setReal, [layout.VR_U], [math.nan],
                  match="value must be finite")
    _raises_error(recorder, cs_instance.setReal, [layout.VR_D + 1], [math.inf],
                  match="value must be finite")
    cs_instance.doStep(0.0, 0.002)  # still usable with the previous inputs


def test_negative_step_is_rejected(cs_instance, recorder):
    _init(cs_instance)
    _raises_error(recorder, cs_instance.doStep, 0.0, -0.002,
                  match="communicationStepSize must be >= 0 s, got -0.002")
    _raises_error(recorder, cs_instance.doStep, 0.0, math.nan,
                  match="communicationStepSize must be >= 0 s")
    _raises_error(recorder, cs_instance.doStep, 0.0, 1e9,  # would take hours: refused
                  match="needs more than 1e+07 RK4 sub-steps")
    cs_instance.doStep(0.0, 0.0)  # a zero step is legal and does nothing


def test_calls_in_the_wrong_state(cs_instance, recorder):
    _raises_error(recorder, cs_instance.doStep, 0.0, 0.002,
                  match="fmi2DoStep: not allowed in state Instantiated")
    _raises_error(recorder, cs_instance.getReal, [layout.VR_Y],
                  match="fmi2GetReal: not allowed in state Instantiated")
    cs_instance.setupExperiment()
    _raises_error(recorder, cs_instance.exitInitializationMode,
                  match="fmi2ExitInitializationMode: not allowed in state Instantiated")
    cs_instance.enterInitializationMode()
    cs_instance.exitInitializationMode()
    _raises_error(recorder, cs_instance.setReal, [layout.VR_X], [0.1],
                  match="can only be set before fmi2ExitInitializationMode")
    _raises_error(recorder, cs_instance.enterInitializationMode,
                  match="not allowed in state StepComplete")
    cs_instance.terminate()
    _raises_error(recorder, cs_instance.doStep, 0.0, 0.002,
                  match="fmi2DoStep: not allowed in state Terminated")
    cs_instance.reset()  # back to Instantiated: usable again
    _init(cs_instance)
    cs_instance.doStep(0.0, 0.002)


def test_model_exchange_call_on_a_cosimulation_instance(cs_instance, recorder):
    _init(cs_instance)
    fn = cs_instance.dll.fmi2SetTime
    fn.argtypes = [ctypes.c_void_p, ctypes.c_double]
    assert fn(cs_instance.component, ctypes.c_double(0.1)) == FMI2_ERROR
    assert any("not allowed in state StepComplete" in m or "only for Model Exchange" in m
               for m in recorder.errors())


def test_lag_structure_and_cross_checks(cs_instance, recorder):
    _raises_error(recorder, cs_instance.setReal, [VR_TAU], [0.05],
                  match="tau_m must stay 0 in this FMU")
    cs_instance.setupExperiment()
    cs_instance.setReal([VR_VMIN], [20.0])  # each value alone is fine; together not
    cs_instance.enterInitializationMode()
    _raises_error(recorder, cs_instance.exitInitializationMode, match="v_min < v_max")


def test_unknown_value_reference_and_wrong_guid(cs_instance, recorder, heli_fmu):
    _init(cs_instance)
    _raises_error(recorder, cs_instance.getReal, [9999], match="unknown value reference 9999")
    _raises_error(recorder, cs_instance.setReal, [layout.VR_Y], [1.0],
                  match="computed by the model and cannot be set")
    fn = cs_instance.dll.fmi2Instantiate
    fn.restype = ctypes.c_void_p
    fn.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                   ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
    comp = fn(b"x", 1, b"{not-the-guid}", b"", ctypes.addressof(recorder.cb), 0, 0)
    assert comp is None
    assert any("GUID does not match" in m for m in recorder.errors())


def test_debug_logging_goes_through_the_host_callback(heli_fmu, recorder):
    fmu, tmp = open_fmu(heli_fmu, "cs", recorder=recorder)
    try:
        fmu.setDebugLogging(True, [])
        _init(fmu)
        fmu.doStep(0.0, 0.002)
        calls = [m for _, cat, m in recorder.messages if cat == "logCalls"]
        assert "fmi2DoStep" in calls and "fmi2ExitInitializationMode" in calls
    finally:
        fmu.freeInstance()
        shutil.rmtree(tmp, ignore_errors=True)


class _MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                                              "usmblks", "fsmblks", "uordblks", "fordblks",
                                              "keepcost")]


def _heap_in_use() -> int:
    libc = ctypes.CDLL("libc.so.6")
    libc.mallinfo2.restype = _MallInfo2
    return int(libc.mallinfo2().uordblks)


def cycle(fmu, n: int) -> None:
    """n instantiate / initialize / step / get-set state / free cycles (low-level calls)."""
    inst = fmu.dll.fmi2Instantiate
    free = fmu.dll.fmi2FreeInstance
    inst.restype = ctypes.c_void_p
    inst.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                     ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
    free.argtypes = [ctypes.c_void_p]
    guid = fmu.guid.encode()
    for _ in range(n):
        c = inst(b"cycle", 1, guid, b"", ctypes.addressof(fmu.callbacks), 0, 0)
        fmu.component = c
        _init(fmu)
        fmu.doStep(0.0, 0.002)
        st = fmu.getFMUstate()
        fmu.freeFMUstate(st)
        free(c)


@pytest.mark.skipif(not hasattr(ctypes.CDLL("libc.so.6"), "mallinfo2"), reason="needs glibc")
def test_1000_instantiate_free_cycles_do_not_grow_memory(heli_fmu):
    fmu, tmp = open_fmu(heli_fmu, "cs")
    try:
        fmu.fmi2FreeInstance(fmu.component)
        cycle(fmu, 50)  # warm-up: ctypes and fmpy caches
        before = _heap_in_use()
        cycle(fmu, 1000)
        grown = _heap_in_use() - before
        # an instance is > 1 kB: a leak of one per cycle would grow the heap by > 1 MB
        assert grown < 64 * 1024, grown
        fmu.component = None
    finally:
        fmu.freeLibrary()
        shutil.rmtree(tmp, ignore_errors=True)


def test_diverging_state_fails_the_step_without_taking_it(cs_instance, recorder):
    """A (valid) absurdly small inertia makes RK4 overflow: fmi2Error, state kept."""
    cs_instance.setupExperiment()
    cs_instance.setReal([VR_JP], [5e-324])  # > 0, so valid: torque / J_p = inf
    cs_instance.enterInitializationMode()
    cs_instance.exitInitializationMode()
    cs_instance.setReal([layout.VR_U, layout.VR_U + 1], [-5.0, 5.0])
    x_before = cs_instance.getReal([layout.VR_X + i for i in range(6)])
    _raises_error(recorder, cs_instance.doStep, 0.0, 0.002, match="became non-finite")
    assert cs_instance.getReal([layout.VR_X + i for i in range(6)]) == x_before
    _raises_error(recorder, cs_instance.doStep, 0.0, 0.002, match="not allowed in state StepFailed")
