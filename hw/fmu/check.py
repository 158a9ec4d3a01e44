"""Check an exported FMU: fmpy's validation, its symbols, and its numbers.

``check_fmu`` collects every problem (as fmpy's ``validate_fmu`` does) and
measures how far the FMU's trajectories lie from :func:`hw.sim.simulate_inputs`
on the same inputs and parameters:

* Co-Simulation through :func:`fmpy.simulate_fmu` (inputs on the 2 ms grid,
  held over each step by the FMU);
* Model Exchange through fmpy's low-level calls with a fixed-step RK4
  (four ``getDerivatives`` per step, inputs held), the integrator the
  Python simulator uses, so the two agree to rounding;
* the noise-free IMU outputs after each Co-Simulation step against
  :func:`hw.imu.noise_free` on the Python simulator's trajectory.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hw import model, sim
from hw.errors import ConfigError
from hw.fmu import layout
from hw.imu import IMU_NAMES, noise_free

#: The deviation a check accepts between FMU and Python simulator (rad, rad/s, V, m/s^2).
TOLERANCE = 1e-8


@dataclass(frozen=True)
class CheckReport:
    """What :func:`check_fmu` found. ``max_dev_*``: max |x_fmu - x_sim| over all states."""

    path: Path
    fmi_version: int
    nx: int
    problems: tuple[str, ...]
    exported_symbols: tuple[str, ...]
    max_dev_cs: float
    max_dev_me: float
    n_steps: int
    max_dev_imu: float = float("nan")  # max |y_imu_fmu - hw.imu.noise_free| (rad/s, m/s^2)

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict:
        return {"path": str(self.path), "fmi_version": self.fmi_version, "nx": self.nx,
                "ok": self.ok, "problems": list(self.problems),
                "n_exported_symbols": len(self.exported_symbols),
                "max_dev_cs": self.max_dev_cs, "max_dev_me": self.max_dev_me,
                "max_dev_imu": self.max_dev_imu,
                "n_steps": self.n_steps, "tolerance": TOLERANCE}


def check_inputs(params, n: int, seed: int = 0) -> np.ndarray:
    """Inputs (n, 2) V around hover: random holds of 0.1 s, plus 0.2 s past v_max
    (so the clamp is exercised) and 0.2 s at v_min."""
    rng = np.random.default_rng(seed)
    hold = 50
    u = model.hover_input(params) + rng.normal(0.0, 1.0, (n // hold + 1, 2)).repeat(hold, axis=0)
    u = u[:n]
    k = min(100, n // 4)
    u[:k] = params.v_max + 1.0
    u[k:2 * k, 0] = params.v_min
    return u


def exported_symbols(lib: Path) -> list[str] | None:
    """Dynamic symbols a shared library defines (``nm -D``), or None without nm."""
    nm = shutil.which("nm")
    if nm is None:
        return None
    proc = subprocess.run([nm, "-D", "--defined-only", str(lib)], capture_output=True, text=True)
    if proc.returncode != 0:
        return None
    return [ln.split()[-1] for ln in proc.stdout.splitlines() if ln.strip()]


def simulate_cs_fmpy(path: Path, x0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """States (N + 1, nx) from fmpy.simulate_fmu in Co-Simulation."""
    from fmpy import simulate_fmu

    n = u.shape[0]
    nx = x0.size
    names = layout.state_names(nx)
    cols = ["Vf", "Vb"] + [nm for nm, _, _ in layout.DISTURBANCES]
    sig = np.zeros(n + 1, dtype=[("time", float)] + [(c, float) for c in cols])
    sig["time"] = np.arange(n + 1) * dt
    sig["Vf"][:n], sig["Vb"][:n] = u[:, 0], u[:, 1]
    sig["Vf"][n], sig["Vb"][n] = u[-1]
    res = simulate_fmu(str(path), fmi_type="CoSimulation", start_time=0.0, stop_time=n * dt,
                       step_size=dt, output_interval=dt, input=sig, output=names,
                       start_values=dict(zip(names, map(float, x0), strict=True)))
    return np.column_stack([res[nm] for nm in names])


def simulate_me_rk4(path: Path, x0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """States (N + 1, nx): Model Exchange, classical RK4 at step dt, inputs held."""
    from fmpy import extract, read_model_description

    md = read_model_description(str(path))
    fmi3 = md.fmiVersion.startswith("3")
    nx = x0.size
    tmp = tempfile.mkdtemp(prefix="helifmu-")
    try:
        extract(str(path), tmp)
        kw = dict(guid=md.guid, unzipDirectory=tmp,
                  modelIdentifier=md.modelExchange.modelIdentifier, instanceName="me")
        if fmi3:
            from fmpy.fmi3 import FMU3Model

            fmu = FMU3Model(**kw)
            fmu.instantiate()
            fmu.enterInitializationMode(startTime=0.0)
            fmu.setFloat64([layout.VR_X + i for i in range(nx)], list(x0))
            set_u = fmu.setFloat64
        else:
            from fmpy.fmi2 import FMU2Model

            fmu = FMU2Model(**kw)
            fmu.instantiate()
            fmu.setupExperiment(startTime=0.0)
            fmu.setReal([layout.VR_X + i for i in range(nx)], list(x0))
            fmu.enterInitializationMode()
            set_u = fmu.setReal
        fmu.exitInitializationMode()
        if fmi3:
            fmu.updateDiscreteStates()
        else:
            fmu.newDiscreteStates()
        fmu.enterContinuousTimeMode()
        from ctypes import c_double

        xb = (c_double * nx)()
        db = (c_double * nx)()

        def f(t, x):
            xb[:] = x
            fmu.setTime(t)
            fmu.setContinuousStates(xb, nx)
            if fmi3:
                fmu.getContinuousStateDerivatives(db, nx)
            else:
                fmu.getDerivatives(db, nx)
            return np.array(db[:])

        xs = np.empty((u.shape[0] + 1, nx))
        xs[0] = x = np.asarray(x0, dtype=float)
        for k in range(u.shape[0]):
            set_u([layout.VR_U, layout.VR_U + 1], [float(u[k, 0]), float(u[k, 1])])
            t = k * dt
            k1 = f(t, x)
            k2 = f(t + dt / 2, x + dt / 2 * k1)
            k3 = f(t + dt / 2, x + dt / 2 * k2)
            k4 = f(t + dt, x + dt * k3)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            xs[k + 1] = x
            fmu.completedIntegratorStep()
        fmu.terminate()
        fmu.freeInstance()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return xs


def simulate_imu_cs(path: Path, x0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """IMU outputs (N, 6) after each Co-Simulation step (inputs u[k] held over step k)."""
    from hw.fmuplant import FmuPlant

    out = np.empty((u.shape[0], 6))
    with FmuPlant(path) as plant:
        plant.start(x0)
        for k in range(u.shape[0]):
            plant.step(u[k], h=dt)
            out[k] = plant.imu()
    return out


def check_fmu(path: str | os.PathLike, duration: float = 2.0, seed: int = 0) -> CheckReport:
    """Validate ``path`` and compare it with the Python simulator.

    Raises ConfigError when the file is missing or not an FMU of this
    project; every other finding is listed in ``problems``.
    """
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    from hw.fmuplant import params_of_fmu

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: FMU file not found" if not path.exists() else
                          f"{path}: is a folder, not an FMU file")
    if not (math.isfinite(duration) and duration >= sim.PLANT_DT):
        raise ConfigError(f"check duration must be at least one {sim.PLANT_DT * 1e3:g} ms "
                          f"step, got {duration} s")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions for a bad archive
        raise ConfigError(f"{path}: not a readable FMU ({exc})") from None
    problems = [f"fmpy validation: {p}" for p in validate_fmu(str(path))]
    fmi = int(md.fmiVersion[0])
    names = {v.name for v in md.modelVariables}
    if "x_p" not in names:
        raise ConfigError(f"{path}: not a helilab plant FMU (no x_p variable)")
    nx = sum(1 for nm in names if nm.startswith("x_"))
    params = params_of_fmu(md)
    if model.nx_of(model.has_lag(params)) != nx:
        problems.append(f"{nx} states but tau_m = {params.tau_m} asks for "
                        f"{model.nx_of(model.has_lag(params))}")
    syms: list[str] = []
    tmp = tempfile.mkdtemp(prefix="helifmu-")
    try:
        from fmpy import extract

        extract(str(path), tmp)
        plat = "linux64" if fmi == 2 else "x86_64-linux"
        lib = Path(tmp, "binaries", plat, f"{md.coSimulation.modelIdentifier}.so")
        if not lib.is_file():
            problems.append(f"no binary binaries/{plat}/{lib.name}")
        else:
            found = exported_symbols(lib)
            if found is not None:
                syms = found
                extra = [s for s in found if not s.startswith(f"fmi{fmi}")]
                if extra:
                    problems.append(f"binary exports non-FMI symbols: {extra[:5]}")
        for src in ("heli_model.c", "heli_core.c", f"fmi{fmi}_wrapper.c"):
            if not Path(tmp, "sources", src).is_file():
                problems.append(f"sources/{src} missing")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    dt = sim.PLANT_DT
    n = int(round(duration / dt))
    u = check_inputs(params, n, seed)
    x0 = model.rest_state(params, e_encoder=0.05, p=0.1)
    ref = sim.simulate_inputs(params, x0, u, dt)
    dev_cs = dev_me = float("nan")
    try:
        dev_cs = float(np.max(np.abs(simulate_cs_fmpy(path, x0, u, dt) - ref)))
    except Exception as exc:  # report, do not crash: the check lists every problem
        problems.append(f"Co-Simulation run failed: {exc}")
    try:
        dev_me = float(np.max(np.abs(simulate_me_rk4(path, x0, u, dt) - ref)))
    except Exception as exc:
        problems.append(f"Model Exchange run failed: {exc}")
    dev_imu = float("nan")
    if not set(IMU_NAMES) <= names:
        problems.append(f"no IMU outputs {IMU_NAMES} (exported before they existed?)")
    else:
        try:
            got = simulate_imu_cs(path, x0, u, dt)
            dev_imu = float(np.max(np.abs(got - noise_free(params, ref[1:], u))))
        except Exception as exc:
            problems.append(f"IMU outputs run failed: {exc}")
    for kind, dev in (("Co-Simulation", dev_cs), ("Model Exchange", dev_me),
                      ("IMU output", dev_imu)):
        if np.isfinite(dev) and dev > TOLERANCE:
            problems.append(f"{kind} deviates from hw.sim by {dev:.3g} > {TOLERANCE}")
    return CheckReport(path, fmi, nx, tuple(problems), tuple(syms), dev_cs, dev_me, n,
                       dev_imu)
