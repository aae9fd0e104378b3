"""The conditions a step's results were measured at (ISO/IEC 17025 §7.8.3.1 a, ISO 10770-1
§6: the test conditions with each result): the supply and return pressure and the oil
temperature as the rig's transducers measured them over the step's acquisitions — the
mean, the range and the standard deviation of the samples, beside the setpoint the step
asked for — not the recipe's nominal values."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from devices.base import Recording

#: each condition: the channel that measures it, and its unit
MEASURED = {
    "supply_pressure_bar": ("p_p", "bar"),
    "tank_pressure_bar": ("p_t", "bar"),
    "oil_temp_c": ("oil_temp", "°C"),
}
#: how a person reads each condition's name
LABELS = {
    "supply_pressure_bar": "supply",
    "tank_pressure_bar": "return",
    "oil_temp_c": "oil",
}


@dataclass(frozen=True)
class Condition:
    """One measured condition over a step: the mean, smallest and largest sample and the
    samples' standard deviation (unit of the channel), the number of samples, and the
    setpoint (None: none set)."""

    mean: float
    low: float
    high: float
    sd: float
    samples: int
    unit: str
    setpoint: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "mean": self.mean,
            "min": self.low,
            "max": self.high,
            "sd": self.sd,
            "samples": self.samples,
            "unit": self.unit,
            "setpoint": self.setpoint,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Condition | None:
        """A condition as a record holds it, or None where the record's is not one."""
        try:
            mean, low, high, sd = (float(d[k]) for k in ("mean", "min", "max", "sd"))
            setpoint = d.get("setpoint")
            return cls(
                mean,
                low,
                high,
                sd,
                int(d.get("samples") or 0),
                str(d.get("unit", "")),
                None if setpoint is None else float(setpoint),
            )
        except (KeyError, TypeError, ValueError):
            return None

    def text(self, digits: int = 1) -> str:
        """``99.8 bar (99.1 … 100.4)``: the mean and the range of the samples."""
        if self.high - self.low < 0.5 * 10**-digits:
            return f"{self.mean:.{digits}f} {self.unit}"
        return (
            f"{self.mean:.{digits}f} {self.unit} ({self.low:.{digits}f} … {self.high:.{digits}f})"
        )


def measured(
    recordings: Sequence[Recording], setpoints: Mapping[str, float | None] | None = None
) -> dict[str, Condition]:
    """The conditions of :data:`MEASURED` over every finite sample of ``recordings``
    (a channel a device did not sample, NaN throughout, gives none)."""
    out = {}
    for name, (channel, unit) in MEASURED.items():
        parts = [np.asarray(r.data[channel], dtype=float) for r in recordings if channel in r.data]
        x = np.concatenate(parts) if parts else np.empty(0)
        x = x[np.isfinite(x)]
        if not x.size:
            continue
        setpoint = (setpoints or {}).get(name)
        out[name] = Condition(
            float(np.mean(x)),
            float(np.min(x)),
            float(np.max(x)),
            float(np.std(x, ddof=1)) if x.size > 1 else 0.0,
            int(x.size),
            unit,
            None if setpoint is None or not math.isfinite(setpoint) else float(setpoint),
        )
    return out


def common(steps: Sequence[Mapping[str, Condition]], name: str, digits: int = 1) -> str | None:
    """The condition ``name`` as one text when every step that measured it ran at the same
    value (to ``digits``), else None: the certificate's header states only conditions
    common to all results; the rest it states per result."""
    found = [s[name] for s in steps if name in s]
    if not found:
        return None
    texts = {f"{c.mean:.{digits}f}" for c in found}
    if len(texts) != 1:
        return None
    low, high = min(c.low for c in found), max(c.high for c in found)
    joined = Condition(found[0].mean, low, high, 0.0, 0, found[0].unit)
    return joined.text(digits)
