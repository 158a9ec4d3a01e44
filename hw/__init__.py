"""The rig itself: parameters, the one nonlinear model, sensors, simulator, logs, FMU.

Modules: ``params`` (:class:`RigParams`, presets, TOML), ``model`` (the
CasADi equations of motion), ``linear`` (linearization, ZOH, ranks),
``sim`` (RK4 plant and the closed-loop runner), ``references``, ``imu``,
``log`` / ``logio`` (logs and real-log layouts), ``fmu`` / ``fmuplant``,
``rig`` (the real-time link to the rig's Simulink/QUARC model, the stand-in rig).
Names below are imported on first use, so importing the package is free.
"""

from __future__ import annotations

__all__ = ["Log", "RigParams", "RunConfig", "linearize", "load_params", "preset", "read_log",
           "run", "simulate_inputs"]

_WHERE = {"RigParams": ("params", "RigParams"), "preset": ("params", "preset"),
          "load_params": ("params", "load"), "linearize": ("linear", "linearize"),
          "RunConfig": ("sim", "RunConfig"), "run": ("sim", "run"),
          "simulate_inputs": ("sim", "simulate_inputs"), "Log": ("log", "Log"),
          "read_log": ("logio", "read_log")}


def __getattr__(name: str):
    if name in _WHERE:
        import importlib

        module, attr = _WHERE[name]
        return getattr(importlib.import_module(f"hw.{module}"), attr)
    raise AttributeError(f"module 'hw' has no attribute {name!r}")
