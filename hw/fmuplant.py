"""An exported FMU as the plant: open-loop runs and closed loops through fmpy.

The project's controllers and estimators drive the FMU through the same
protocol as :func:`hw.sim.run` (``Controller.step(t, x_hat, r)``), with the
same encoder sensor model (the rig block's filtered derivatives), so a run
on the FMU and a run on the Python simulator can be compared sample by
sample. The FMU is driven in Co-Simulation: set Vf, Vb (and the
disturbance torques), ``doStep(2 ms)``, read the outputs.

Works with the FMI 2.0 and the FMI 3.0 artefacts of :mod:`hw.fmu`.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from hw import model
from hw import sim as _sim
from hw.errors import ConfigError, SolverError
from hw.fmu import layout
from hw.log import Log
from hw.params import RigParams, from_mapping


def _fmpy():
    import fmpy
    from fmpy import read_model_description

    return fmpy, read_model_description


class FmuPlant:
    """One Co-Simulation instance of a helilab FMU.

    ``path``: the .fmu file. ``params``: RigParams to set as the FMU's
    parameters (None keeps the exported start values). The FMU is unzipped
    once into a temporary directory, removed by :meth:`close`.

    Use :meth:`start` to (re)initialize at a state, then :meth:`step`.
    """

    def __init__(self, path: str | os.PathLike, params: RigParams | None = None,
                 instance_name: str = "heli", logger=None):
        fmpy, read_md = _fmpy()
        self.path = Path(path)
        if not self.path.is_file():
            raise ConfigError(f"{self.path}: FMU file not found")
        try:
            self.md = read_md(str(self.path))
        except Exception as exc:  # fmpy raises plain Exceptions for a bad archive
            raise ConfigError(f"{self.path}: not a readable FMU ({exc})") from None
        self.fmi_version = int(self.md.fmiVersion[0])
        names = {v.name: v for v in self.md.modelVariables}
        if "Vf" not in names or "x_p" not in names:
            raise ConfigError(f"{self.path}: not a helilab plant FMU (no Vf / x_p variables)")
        self.nx = sum(1 for n in names if n.startswith("x_"))
        self.params = params if params is not None else params_of_fmu(self.md)
        self._unzip = tempfile.mkdtemp(prefix="helifmu-")
        self._tmp_owned = True
        fmpy.extract(str(self.path), self._unzip)
        cs = self.md.coSimulation
        kw = dict(guid=self.md.guid, unzipDirectory=self._unzip,
                  modelIdentifier=cs.modelIdentifier, instanceName=instance_name)
        if self.fmi_version == 2:
            from fmpy.fmi2 import FMU2Slave

            self.fmu = FMU2Slave(**kw)
            if logger is None:
                self.fmu.instantiate()
            else:
                self.fmu.instantiate(callbacks=logger)
            self._set = self.fmu.setReal
            self._get = self.fmu.getReal
        else:
            from fmpy.fmi3 import FMU3Slave

            self.fmu = FMU3Slave(**kw)
            self.fmu.instantiate()
            self._set = self.fmu.setFloat64
            self._get = self.fmu.getFloat64
        self._vr_u = [layout.VR_U, layout.VR_U + 1]
        self._vr_d = [layout.VR_D + i for i in range(model.ND)]
        self._vr_ud = self._vr_u + self._vr_d
        self._vr_y = [layout.VR_Y + i for i in range(6)]
        self._vr_imu = [layout.VR_IMU + i for i in range(len(layout.IMU_OUTPUTS))]
        self._vr_x = [layout.VR_X + i for i in range(self.nx)]
        self._vr_dx = [layout.VR_DX + i for i in range(self.nx)]
        self._vr_yx = self._vr_y + self._vr_x
        self.time = 0.0
        self._started = False

    # -- lifecycle ---------------------------------------------------------------------
    def start(self, x0: np.ndarray | None = None, t0: float = 0.0) -> None:
        """(Re)initialize at state ``x0`` (nx,) (None: the exported start state)."""
        if self._started:
            if self.fmi_version == 2:
                self.fmu.reset()
            else:
                self.fmu.reset()
        theta = model.theta_of(self.params)
        if self.fmi_version == 2:
            self.fmu.setupExperiment(startTime=t0)
        # every parameter but a constant tau_m (an FMU without the motor-lag states)
        keep = [i for i in range(model.N_THETA)
                if model.has_lag(self.params) or model.THETA_FIELDS[i] != "tau_m"]
        vrs = [layout.VR_THETA + i for i in keep]
        vals = [float(theta[i]) for i in keep]
        if x0 is not None:
            x0 = np.asarray(x0, dtype=float)
            if x0.shape != (self.nx,):
                raise ConfigError(f"x0 must have shape ({self.nx},), got {x0.shape}")
            vrs += self._vr_x
            vals += list(x0)
        if self.fmi_version == 2:
            self._set(vrs, vals)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=t0)
            self._set(vrs, vals)
        self.fmu.exitInitializationMode()
        self.time = t0
        self._started = True

    def close(self) -> None:
        """Free the instance and the unzipped files."""
        if getattr(self, "fmu", None) is not None:
            try:
                self.fmu.terminate()
            except Exception:  # already terminated or never initialized
                pass
            self.fmu.freeInstance()
            self.fmu = None
        if getattr(self, "_tmp_owned", False):
            shutil.rmtree(self._unzip, ignore_errors=True)
            self._tmp_owned = False

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- stepping ----------------------------------------------------------------------
    def step(self, u: np.ndarray, d: np.ndarray | None = None, h: float = _sim.PLANT_DT) -> None:
        """Hold [Vf, Vb] (and torques d (3,) N m) over one step of h seconds."""
        vals = [float(u[0]), float(u[1])]
        if d is None:
            self._set(self._vr_u, vals)
        else:
            self._set(self._vr_ud, vals + [float(v) for v in d])
        self.fmu.doStep(currentCommunicationPoint=self.time, communicationStepSize=h)
        self.time += h

    def outputs(self) -> np.ndarray:
        """[p, p_dot, e_enc, e_dot, lambda, lambda_dot] (6,)."""
        return np.array(self._get(self._vr_y))

    def imu(self) -> np.ndarray:
        """The noise-free IMU outputs (6,): body rates rad/s, specific force m/s^2
        (:data:`hw.imu.IMU_NAMES`), at the current state with the inputs of the last step."""
        return np.array(self._get(self._vr_imu))

    def state(self) -> np.ndarray:
        """True state x (nx,)."""
        return np.array(self._get(self._vr_x))

    def derivatives(self, u: np.ndarray, d: np.ndarray | None = None) -> np.ndarray:
        """der(x) (nx,) at the current state with inputs u (and torques d) set now."""
        vals = [float(u[0]), float(u[1])]
        if d is None:
            self._set(self._vr_u, vals)
        else:
            self._set(self._vr_ud, vals + [float(v) for v in d])
        return np.array(self._get(self._vr_dx))

    def outputs_and_state(self) -> tuple[np.ndarray, np.ndarray]:
        v = np.array(self._get(self._vr_yx))
        return v[:6], v[6:]


def params_of_fmu(md) -> RigParams:
    """The RigParams of an FMU's parameter start values (``md``: fmpy ModelDescription)."""
    values = {}
    for v in md.modelVariables:
        # tau_m is the constant 0 in an FMU exported without the motor-lag states
        settable = v.causality == "parameter" or v.variability == "constant"
        if settable and v.name in model.THETA_INDEX:
            values[v.name] = float(v.start)
    missing = [k for k in model.THETA_FIELDS if k not in values]
    if missing:
        raise ConfigError(f"FMU lacks the parameter(s) {missing}")
    return from_mapping(values | {"name": "fmu"}, source="modelDescription.xml")


def simulate_inputs(fmu: str | os.PathLike, x0: np.ndarray, u: np.ndarray,
                    dt: float = _sim.PLANT_DT, d: np.ndarray | None = None,
                    params: RigParams | None = None) -> np.ndarray:
    """Open loop on the FMU, like :func:`hw.sim.simulate_inputs`.

    x0 (nx,), u (N, 2) V, d (N, 3) N m or None. Returns states (N + 1, nx).
    """
    u = np.asarray(u, dtype=float)
    if u.ndim != 2 or u.shape[1] != 2:
        raise ConfigError(f"u must have shape (N, 2), got {u.shape}")
    with FmuPlant(fmu, params) as plant:
        plant.start(x0)
        xs = np.empty((u.shape[0] + 1, plant.nx))
        xs[0] = plant.state()
        for k in range(u.shape[0]):
            plant.step(u[k], None if d is None else d[k], dt)
            xs[k + 1] = plant.state()
    return xs


class _FmuStepper:
    """An FmuPlant seen as a :func:`hw.sim.run_loop` stepper.

    The sensors read the FMU's outputs, not its state: y[E] is the encoder
    elevation (e_true - e_offset), so e_offset is added back to hand the
    loop's sensor model the true angle.
    """

    def __init__(self, plant: FmuPlant, fmu):
        self.plant, self.fmu, self.nx = plant, fmu, plant.nx
        self._x = np.zeros(plant.nx)
        self._y = np.zeros(6)

    def start(self, x0: np.ndarray) -> None:
        self.plant.start(x0)
        self._read()

    def _read(self) -> None:
        y, x = self.plant.outputs_and_state()
        self._y[:] = y
        self._y[layout.Out.E] += self.plant.params.e_offset
        self._x[:] = x  # the true state, for the log only

    def state(self) -> np.ndarray:
        return self._x

    def sensed(self) -> np.ndarray:
        return self._y

    def xdot(self, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The FMU's own der(x) at the current state with u, d (what a simulated IMU
        needs): the inputs are set now, as the next step sets them anyway."""
        return self.plant.derivatives(u, d)

    def step(self, u: np.ndarray, d: np.ndarray) -> None:
        try:
            self.plant.step(u, d, _sim.PLANT_DT)
        except Exception as exc:  # fmpy raises plain Exceptions on fmi2Error
            raise SolverError(f"{self.fmu}: doStep failed at t = {self.plant.time:.3f} s "
                              f"({exc})") from None
        self._read()


def run(fmu: str | os.PathLike, controller: _sim.Controller, cfg: _sim.RunConfig,
        params: RigParams | None = None, estimator: _sim.Estimator | None = None,
        imu: _sim.ImuSensor | None = None) -> Log:
    """Closed loop of ``controller`` (and ``estimator``, ``imu``) on the FMU as the plant.

    The loop of :func:`hw.sim.run_loop`: same protocol, sensor model, rates,
    initial state and Log layout as :func:`hw.sim.run`, with the command held
    over each ``doStep``. A simulated ``imu`` (e.g. :class:`hw.imu.Imu`) reads
    the FMU's state and its der(x).
    """
    with FmuPlant(fmu, params) as plant:
        if model.nx_of(model.has_lag(plant.params)) != plant.nx:
            raise ConfigError(f"{fmu}: FMU has {plant.nx} states but the parameters ask for "
                              f"{model.nx_of(model.has_lag(plant.params))} (the motor-lag "
                              "structure is fixed at export)")
        log = _sim.run_loop(_FmuStepper(plant, fmu), plant.params, controller, cfg, estimator,
                            imu)
    log.meta["source"] = f"fmu:{fmu}:{cfg.name}"
    log.meta["plant"] = "fmu"
    return log
