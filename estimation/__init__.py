"""State estimation for the rig: IMU conversions, the Kalman filter, noise and tuning.

Modules: ``convert`` (IMU readings to the filter's measurement, eq. 22, 25,
26), ``kalman`` (time-varying multirate filter and fixed-gain fast paths),
``noise`` (R, Welch PSD, whiteness), ``tuning`` (Q from data, NEES/NIS),
``offline`` (the filter over a log), ``estimators`` (the observers of the
loop), ``factory`` (:func:`make_estimator`), ``cli`` (``heli-estimate``).
Names below are imported on first use, so importing the package is free.
"""

from __future__ import annotations

__all__ = ["ESTIMATORS", "KalmanFilter", "KalmanModel", "make_estimator", "model_for"]

_WHERE = {"ESTIMATORS": "factory", "make_estimator": "factory", "KalmanFilter": "kalman",
          "KalmanModel": "kalman", "model_for": "kalman"}


def __getattr__(name: str):
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f"estimation.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'estimation' has no attribute {name!r}")
