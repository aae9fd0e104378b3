"""The valve's digital twin: model, circuits, solvers, catalogue parameterisation.

``twin`` imports nothing of ``devices``, ``procedures`` or ``bench``.
"""

from .catalogue import ValveFile, fit_for, from_catalogue, list_valves, load_valve
from .circuits import Circuit
from .params import ParameterError, RigHydraulics, ValveParams
from .solver import Twin, reference

__all__ = [
    "Circuit",
    "ParameterError",
    "RigHydraulics",
    "Twin",
    "ValveFile",
    "ValveParams",
    "fit_for",
    "from_catalogue",
    "list_valves",
    "load_valve",
    "reference",
]
