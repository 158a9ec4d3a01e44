"""The exported C controller in the Python loop, through ctypes.

:class:`CController` loads a built export (``libheli_ctrl.so``) and offers
the :class:`hw.sim.Controller` protocol: ``step(t, x_hat, r)`` runs the C
controller on the loop's estimate (``heli_ctrl_control``), so ``heli-sim``
and ``heli-compare`` drive it exactly as they drive the Python one.
:meth:`CController.loop_pair` gives the C estimator as well: an estimator
for the loop's estimator slot (``heli_ctrl_estimate``: the rate filter on
the encoder angles, or the Kalman filter on the IMU) and the controller
behind it, the whole of ``heli_ctrl_step`` split at the estimate so the loop
logs it.

An MPC export has one solver workspace per loaded library: creating a
second :class:`CController` on the same library releases the first (its
later steps return the hover input with cause NOT_INIT).
"""

from __future__ import annotations

import ctypes
import json
import time
from pathlib import Path

import numpy as np

from hw.errors import ConfigError
from hw.sim import PLANT_DT
from mpc.cexport.export import LIB
from mpc.controller import StepLog

N_COUNTERS = 14
_perf, _cpu = time.perf_counter, time.thread_time
_LIBS: dict[str, ctypes.CDLL] = {}
_OWNERS: dict[str, CController] = {}


class Status(ctypes.Structure):
    """heli_status_t of heli_ctrl.h."""

    _fields_ = [("source", ctypes.c_int), ("cause", ctypes.c_int),
                ("iterations", ctypes.c_int), ("qp_status", ctypes.c_int),
                ("corrected", ctypes.c_int), ("held", ctypes.c_int),
                ("ref_shaped", ctypes.c_int)]


def load(folder: str | Path) -> ctypes.CDLL:
    """The library of a built export, loaded once per process."""
    path = Path(folder, LIB).resolve()
    if not path.exists():
        raise ConfigError(f"{path} not found: build the export first (make in {folder})")
    key = str(path)
    lib = _LIBS.get(key)
    if lib is None:
        lib = ctypes.CDLL(key)
        vp, d, i = ctypes.c_void_p, ctypes.c_double, ctypes.c_int
        lib.heli_ctrl_sizeof.restype = ctypes.c_size_t
        lib.heli_ctrl_init.argtypes = [vp, vp]
        lib.heli_ctrl_reset.argtypes = [vp]
        lib.heli_ctrl_release.argtypes = [vp]
        lib.heli_ctrl_step.argtypes = [vp, d, vp, vp, vp, vp, vp]
        lib.heli_ctrl_estimate.argtypes = [vp, vp, vp, vp, vp, vp]
        lib.heli_ctrl_control.argtypes = [vp, d, vp, vp, vp, vp]
        lib.heli_ctrl_set_param.argtypes = [vp, i, d]
        lib.heli_ctrl_get_param.argtypes = [vp, i]
        lib.heli_ctrl_get_param.restype = d
        lib.heli_ctrl_counters.argtypes = [vp, vp]
        _LIBS[key] = lib
    return lib


class CController:
    """An exported controller (and its estimator) as a :class:`hw.sim.Controller`.

    Parameters
    ----------
    folder : path
        A built export (``heli-ctrl export --out``, or :func:`mpc.cexport.export.cached_build`).
    keep_steps : int or None
        Steps whose record :meth:`stats` keeps (the newest; :class:`mpc.controller.StepLog`);
        None: all since the reset.
    """

    def __init__(self, folder: str | Path, keep_steps: int | None = None):
        self.folder = Path(folder)
        self.lib = load(self.folder)
        self.info = json.loads((self.folder / "export.json").read_text())
        self._key = str(Path(self.folder, LIB).resolve())
        self._ctx = ctypes.create_string_buffer(self.lib.heli_ctrl_sizeof())
        self._data = ctypes.c_void_p.in_dll(self.lib, "heli_ctrl_data")
        prior = _OWNERS.get(self._key)
        if prior is not None:
            prior.release()
        if self.lib.heli_ctrl_init(self._ctx, ctypes.addressof(self._data)) != 0:
            raise ConfigError(f"heli_ctrl_init failed for {self.folder}")
        _OWNERS[self._key] = self
        self.dt = self.lib_param_dt()
        # preallocated argument buffers: a step converts nothing
        self._x = np.zeros(6)
        self._r = np.zeros(4)
        self._u = np.zeros(2)
        self._enc = np.zeros(3)
        self._imu = np.zeros(6)
        self._ucmd = np.zeros(2)
        self._xo = np.zeros(6)
        self.status = Status()
        self._st = ctypes.addressof(self.status)
        self._p = {k: v.ctypes.data for k, v in (("x", self._x), ("r", self._r), ("u", self._u),
                                                  ("enc", self._enc), ("imu", self._imu),
                                                  ("ucmd", self._ucmd), ("xo", self._xo))}
        self._log = StepLog(keep_steps)
        self._control = self.lib.heli_ctrl_control
        self._ctxp = ctypes.addressof(self._ctx)
        self._px, self._pr, self._pu = self._p["x"], self._p["r"], self._p["u"]
        # a dry run puts the context's bytes back; an MPC's solver workspace is the
        # generated code's own, outside the context: it is not rehearsed
        self._ctx_saved = ctypes.create_string_buffer(len(self._ctx))
        self._st_saved = Status()
        if self.info.get("dims", {}).get("HELI_MPC_N", 0):
            self.rehearse = None

    def lib_param_dt(self) -> float:
        # the data's dt is the first double after two ints (heli_ctrl_data_t layout)
        return float(ctypes.c_double.from_address(ctypes.addressof(self._data) + 8).value)

    # -- protocol --------------------------------------------------------------------
    def reset(self) -> None:
        self.lib.heli_ctrl_reset(self._ctx)
        self._log.reset()

    def step(self, t: float, x_hat: np.ndarray, r: np.ndarray) -> np.ndarray:
        """[Vf, Vb] (2,) V from the estimate x_hat (6,) and the references r (4,)."""
        # the loop's hot path: names bound once (__init__), integer addresses, no lookups
        t0, c0 = _perf(), _cpu()
        self._x[:] = x_hat
        self._r[:] = r
        self._control(self._ctxp, t, self._px, self._pr, self._pu, self._st)
        st = self.status
        self._log.add((st.source, st.cause, st.iterations, _perf() - t0, _cpu() - c0))
        return self._u.copy()

    def rehearse(self, t: float, x_hat: np.ndarray, r: np.ndarray) -> None:
        """A dry run of :meth:`step` with no lasting effect (None for an MPC export).

        For a real-time loop, just before its next sample (hw.rig.net.PolledReceiver):
        the call's binding and C code come back into the cache. The context (the
        integrators, the output hold, the counters) and the status are copied aside
        and put back; the step record is not written.
        """
        n = len(self._ctx)
        ctypes.memmove(self._ctx_saved, self._ctx, n)
        ctypes.memmove(ctypes.addressof(self._st_saved), self._st, ctypes.sizeof(Status))
        try:
            self._x[:] = x_hat
            self._r[:] = r
            self._control(self._ctxp, t, self._px, self._pr, self._pu, self._st)
        finally:
            ctypes.memmove(self._ctx, self._ctx_saved, n)
            ctypes.memmove(self._st, ctypes.addressof(self._st_saved), ctypes.sizeof(Status))

    def step_sensors(self, t: float, encoders: np.ndarray, imu: np.ndarray | None,
                     r: np.ndarray) -> np.ndarray:
        """The whole ``heli_ctrl_step``: encoder angles (3,), raw IMU (6,) or None."""
        self._enc[:] = encoders
        self._r[:] = r
        p = self._p
        imu_p = None
        if imu is not None:
            self._imu[:] = imu
            imu_p = p["imu"]
        self.lib.heli_ctrl_step(self._ctx, t, p["enc"], imu_p, p["r"], p["u"], self._st)
        st = self.status
        self._log.add((st.source, st.cause, st.iterations, 0.0, 0.0))
        return self._u.copy()

    def estimate(self, u: np.ndarray, encoders: np.ndarray, imu: np.ndarray | None) -> np.ndarray:
        """``heli_ctrl_estimate``: x_hat (6,) from the last command and the sensors."""
        self._ucmd[:] = u
        self._enc[:] = encoders
        p = self._p
        imu_p = None
        if imu is not None:
            self._imu[:] = imu
            imu_p = p["imu"]
        self.lib.heli_ctrl_estimate(self._ctx, p["ucmd"], p["enc"], imu_p, p["xo"], self._st)
        return self._xo.copy()

    def release(self) -> None:
        """Give the library's solver workspace back; later steps return the hover input."""
        self.lib.heli_ctrl_release(self._ctx)
        if _OWNERS.get(self._key) is self:
            del _OWNERS[self._key]

    # -- tuning and records ----------------------------------------------------------
    def set_param(self, pid: int, value: float) -> None:
        if self.lib.heli_ctrl_set_param(self._ctx, int(pid), float(value)) != 0:
            raise ConfigError(f"parameter {pid} = {value} rejected by the C controller")

    def get_param(self, pid: int) -> float:
        return float(self.lib.heli_ctrl_get_param(self._ctx, int(pid)))

    def counters(self) -> np.ndarray:
        """(14,) steps; steps by source (5); steps by cause (8, HELI_CAUSE_*) since the last
        reset."""
        out = (ctypes.c_long * N_COUNTERS)()
        self.lib.heli_ctrl_counters(self._ctx, out)
        return np.array(out[:], dtype=int)

    def records(self) -> np.ndarray:
        """(n, 3) source, cause, iterations of each (kept) step since the last reset."""
        return self._log.rows()[:, :3].astype(int)

    def stats(self):
        """:class:`mpc.controller.MpcStats` of the steps since the last reset; the times
        are those of the whole call through the binding (wall and thread CPU)."""
        return self._log.stats()

    def loop_pair(self):
        """(estimator, controller) for :func:`hw.sim.run_loop`: the C estimator in the
        estimator slot, the C controller behind it."""
        return _CEstimator(self), self


class _CEstimator:
    """The C estimator behind the :class:`hw.sim.Estimator` protocol (encoder angles
    from the loop's measurement, the raw IMU sample, the loop's last command)."""

    dt = PLANT_DT

    def __init__(self, ctrl: CController):
        self.ctrl = ctrl

    def reset(self) -> None:
        pass  # the controller's reset (run by the loop) resets the whole context

    def step(self, t: float, u: np.ndarray, meas: np.ndarray, imu) -> np.ndarray:
        return self.ctrl.estimate(u, np.asarray(meas)[[0, 2, 4]], imu)
