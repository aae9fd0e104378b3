"""Analogue signal ranges (±10 V, ±10 mA, 4–20 mA): a value's relative −1…1 form and back,
and the file schema of a range. Used by the valve's command input, the rig's transducers,
the DAQ drivers and the twin alike."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .validate import ParameterError
from .yamlspec import NUMBER, Document, Key, KeyPath, Problem, check_mapping, one_of

#: the unit of each signal kind
UNITS = {"voltage": "V", "current": "mA"}
#: the file schema of a signal range (``{kind: voltage, min: -10, max: 10}``)
SIGNAL_KEYS = {
    "kind": Key(str, True, (one_of("voltage", "current"),)),
    "min": Key(NUMBER, True),
    "max": Key(NUMBER, True),
}


def signal_problems(doc: Document, path: KeyPath, value: Any) -> list[Problem]:
    """Problems of a signal-range mapping: keys, finite numbers, min below max."""
    found = check_mapping(doc, path, value, SIGNAL_KEYS)
    if not found and not value["min"] < value["max"]:
        found.append(doc.problem((*path, "min"), "min must be below max"))
    return found


@dataclass(frozen=True)
class SignalRange:
    """An analogue signal range, e.g. ±10 V, ±10 mA or 4–20 mA (``min`` maps to −1 or 0)."""

    kind: str = "voltage"
    min: float = -10.0
    max: float = 10.0

    def __post_init__(self) -> None:
        if self.kind not in UNITS:
            raise ParameterError("signal.kind", f"{self.kind!r} is not voltage or current")
        if not self.min < self.max:
            raise ParameterError("signal.min", f"min {self.min:g} must be below max {self.max:g}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SignalRange:
        return cls(str(d["kind"]), float(d["min"]), float(d["max"]))

    @property
    def unit(self) -> str:
        return UNITS[self.kind]

    @property
    def span(self) -> float:
        return self.max - self.min

    def from_relative(self, rel: np.ndarray | float) -> np.ndarray | float:
        """Signal value for a relative value −1..1 (the range's midpoint is 0)."""
        value: np.ndarray | float = self.min + (np.asarray(rel) + 1.0) * 0.5 * self.span
        return value

    def to_relative(self, signal: np.ndarray | float) -> np.ndarray | float:
        """Relative value −1..1 of a signal value (4–20 mA: 12 mA is 0)."""
        value: np.ndarray | float = (np.asarray(signal) - self.min) / (0.5 * self.span) - 1.0
        return value

    def __str__(self) -> str:
        return f"{self.min:g}…{self.max:g} {self.unit}"
