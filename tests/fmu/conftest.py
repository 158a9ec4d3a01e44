"""FMUs built once per test session, and an fmpy instance with a recording logger."""

from __future__ import annotations

import shutil
import tempfile
from ctypes import byref

import pytest

from hw import params
from hw.fmu import export_fmu

LAG_PARAMS = dict(tau_m=0.05, d_p=0.01, d_e=0.05, d_lambda=0.03, c_p=0.005, c_e=0.01,
                  c_lambda=0.01, k_pitch=0.02)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fmu")


@pytest.fixture(scope="session")
def heli_fmu(fmu_dir):
    """FMI 2.0 FMU of the report's parameters (no motor lag, 6 states)."""
    return export_fmu("report_2019", fmu_dir / "heli.fmu").path


@pytest.fixture(scope="session")
def lag_params():
    """A parameter set with every extended term on, motor lag included (8 states)."""
    return params.preset("heli_3_10").with_(**LAG_PARAMS, name="lagged")


@pytest.fixture(scope="session")
def lag_fmu(fmu_dir, lag_params):
    return export_fmu(lag_params, fmu_dir / "lag.fmu").path


#: Every Recorder made in this process (see Recorder.__init__).
_RECORDERS: list = []


class Recorder:
    """fmi2 callbacks whose logger keeps (status, category, message)."""

    def __init__(self):
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )
        from fmpy.logging import addLoggerProxy

        self.messages: list[tuple[int, str, str]] = []

        def log(env, name, status, category, message):
            # never raise inside a ctypes callback (an exception there only reaches
            # sys.unraisablehook, mid-call in the FMU)
            self.messages.append((status, (category or b"").decode(errors="replace"),
                                  (message or b"").decode(errors="replace")))

        self.cb = fmi2CallbackFunctions()
        self._log = fmi2CallbackLoggerTYPE(log)
        self.cb.logger = self._log
        self.cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(self.cb))
        # fmpy's logger proxy keeps the last logger it wrapped in one global, and every
        # proxied callback set (fmpy's default one too) calls that logger: a recorder
        # freed after its test would leave a dangling callback there, so none is freed
        _RECORDERS.append(self)

    def errors(self) -> list[str]:
        return [m for s, _, m in self.messages if s >= 3]


@pytest.fixture
def recorder():
    return Recorder()


def open_fmu(path, kind: str = "cs", name: str = "heli", recorder: Recorder | None = None):
    """An instantiated fmpy FMU2Slave/FMU2Model (not yet initialized) and its unzip dir."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Model, FMU2Slave

    md = read_model_description(str(path))
    tmp = tempfile.mkdtemp(prefix="helifmu-test-")
    extract(str(path), tmp)
    cls = FMU2Slave if kind == "cs" else FMU2Model
    fmu = cls(guid=md.guid, unzipDirectory=tmp, modelIdentifier="heli", instanceName=name)
    if recorder is None:
        fmu.instantiate()
    else:
        fmu.instantiate(callbacks=recorder.cb)
    return fmu, tmp


@pytest.fixture
def cs_instance(heli_fmu, recorder):
    """A Co-Simulation instance of heli_fmu (Instantiated state) with a recorder."""
    fmu, tmp = open_fmu(heli_fmu, "cs", recorder=recorder)
    yield fmu
    fmu.freeInstance()
    shutil.rmtree(tmp, ignore_errors=True)
