"""Control: the lab report's controllers (the baseline) and the OSQP MPC beside them.

Modules: ``baseline`` (PD, LQR, LQR with integral action, eq. 8-20),
``design`` / ``qp`` / ``controller`` (the condensed, move-blocked MPC),
``travel`` (travel tracking), ``scenarios`` / ``metrics`` / ``compare`` /
``report`` (``heli-compare``), ``simcli`` (``heli-sim``), ``replay`` (a logged LQR / LQR+I
run flown again on a model, ``heli-sim replay``).
Names below are imported on first use, so importing the package is free.
"""

from __future__ import annotations

__all__ = ["LQR", "LQRI", "Mode", "MpcConfig", "MpcController", "PDPitch", "TravelLQR",
           "travel_mpc"]

_WHERE = {"LQR": "baseline", "LQRI": "baseline", "PDPitch": "baseline", "Mode": "design",
          "MpcConfig": "design", "MpcController": "controller", "TravelLQR": "travel",
          "travel_mpc": "travel"}


def __getattr__(name: str):
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f"mpc.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'mpc' has no attribute {name!r}")
