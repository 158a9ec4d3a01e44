"""The rig's plant as an FMU (FMI 2.0 and 3.0): export, check, command line."""

from hw.fmu.export import ExportResult, export_fmu

__all__ = ["ExportResult", "export_fmu"]
