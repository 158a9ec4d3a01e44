"""Gray-box identification of the 3-DOF helicopter from rig logs.

Public API: :func:`fit` (logs -> :class:`FitResult`), :class:`FitConfig`,
:func:`select_structure`, :func:`validate`, :func:`demo_fit` (the built-in
synthetic demo) and the ``heli-ident`` command (:mod:`ident.cli`); per-session, per-band
and cross-session scores in :mod:`ident.validation`, experiment design in :mod:`ident.design`.
Importing does no work; the native simulators compile on first use.
"""

from ident.fitting import (
           STRUCTURES,
           FitResult,
           demo_fit,
           demo_logs,
           fit,
           select_structure,
           validate,
)
from ident.problem import DEFAULT_FREE, FitConfig

__all__ = ["DEFAULT_FREE", "STRUCTURES", "FitConfig", "FitResult", "demo_fit", "demo_logs", "fit",
           "select_structure", "validate"]
