"""The rig's plant as an FMU (FMI 2.0 and 3.0): export, check, command line.

``export_fmu(params, "heli.fmu", fmi=2)`` builds the FMU; ``check_fmu(path)``
validates it and compares it with the Python simulator. Driving an FMU as
the plant of a closed loop is :mod:`hw.fmuplant`.
"""

from hw.fmu.check import CheckReport, check_fmu
from hw.fmu.export import ExportResult, export_fmu

__all__ = ["CheckReport", "ExportResult", "check_fmu", "export_fmu"]
