"""The twin as an FMI co-simulation FMU (docs/fmu.md).

:mod:`twin.fmu.export` builds the FMU (C sources of the equations, a linux64 binary,
the model description); :mod:`twin.fmu.check` runs it under FMPy against the
variable-step reference and the numba twin.
"""

from .export import ExportError, FmuInfo, export_fmu, export_valve

__all__ = ["ExportError", "FmuInfo", "export_fmu", "export_valve"]
