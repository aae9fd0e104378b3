"""One vocabulary for checking values from files and the command line: numbers with their
valid range and unit, and the "did you mean" hint for names.

A :class:`Range` prints as the readable limit it enforces (``0 < x ≤ 2000 Hz``, in the
spirit of openhtf's validators) and is itself a check: called with a value it returns
what is wrong with it, or None. Every number is first of all finite: NaN and infinity
are never in any range.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

#: how unit suffixes of keys print in messages
UNIT_TEXT = {"pct": "%", "lpm": "l/min", "c": "°C", "us": "µs"}


#: suffixes of two parts, read before the last part alone
COMPOUND_UNITS = {"mm2_s": "mm²/s"}


def unit_of(key: str) -> str:
    """The unit a unit-suffixed key names: ``supply_pressure_bar`` → ``bar``,
    ``hold_s`` → ``s``, ``overlap_pct`` → ``%``; "" when the key has no known suffix."""
    for compound, text in COMPOUND_UNITS.items():  # viscosity_mm2_s: mm²/s, not s
        if key.endswith(f"_{compound}"):
            return text
    suffix = key.rsplit("_", 1)[-1] if "_" in key else ""
    if suffix in ("bar", "s", "ms", "hz", "pct", "lpm", "c", "us", "mpa", "cm3"):
        return UNIT_TEXT.get(suffix, {"hz": "Hz", "mpa": "MPa", "cm3": "cm³"}.get(suffix, suffix))
    return ""


def yaml_number_hint(value: Any) -> str:
    """For text that reads as a number: why YAML kept it as text and how to write it."""
    if not isinstance(value, str):
        return ""
    try:
        x = float(value)
    except ValueError:
        return ""
    if math.isfinite(x) and "e" in value.lower():
        return (
            (
                f" (YAML reads {value} as text; write the exponent with a dot and a sign, "
                f"e.g. {x:.1e})"
            )
            .replace("e+0", "e+")
            .replace("e-0", "e-")
        )
    return " (quoted numbers are text; remove the quotes)"


def is_number(value: Any) -> bool:
    """An int or float, not a bool."""
    return isinstance(value, int | float) and not isinstance(value, bool)


@dataclass(frozen=True)
class Range:
    """Valid values of a number: ``low`` and ``high`` (None: unbounded), each closed or
    open, in ``unit`` (for messages); ``integer`` asks for a whole number."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    unit: str = ""
    integer: bool = False

    def contains(self, x: float) -> bool:
        """Whether the finite number ``x`` lies in the range."""
        if not math.isfinite(x):
            return False
        if self.low is not None and (x <= self.low if self.low_open else x < self.low):
            return False
        return not (self.high is not None and (x >= self.high if self.high_open else x > self.high))

    def problem(self, value: Any) -> str | None:
        """What is wrong with ``value`` (type, finiteness, range), or None."""
        if not is_number(value):
            kind = "a whole number" if self.integer else "a number"
            return f"must be {kind}, got {value!r}{yaml_number_hint(value)}"
        if self.integer and not isinstance(value, int):
            return f"must be a whole number, got {value!r}"
        if not math.isfinite(value):
            return f"must be a finite number, got {value!r}"
        if not self.contains(value):
            return f"{value:g}{self._u} is outside the valid range {self}"
        return None

    __call__ = problem

    @property
    def _u(self) -> str:
        return "" if not self.unit else (self.unit if self.unit == "%" else f" {self.unit}")

    def __str__(self) -> str:
        parts = []
        if self.low is not None:
            parts.append(f"{self.low:g} {'<' if self.low_open else '≤'} ")
        parts.append("x")
        if self.high is not None:
            parts.append(f" {'<' if self.high_open else '≤'} {self.high:g}")
        if self.low is None and self.high is None:
            return f"any finite number{self._u}"
        return "".join(parts) + self._u


#: any finite number
FINITE = Range()


def positive(unit: str = "") -> Range:
    return Range(0, None, low_open=True, unit=unit)


def non_negative(unit: str = "") -> Range:
    return Range(0, None, unit=unit)


#: a share of rated signal or stroke: 0 < x ≤ 100 %
PERCENT = Range(0, 100, low_open=True, unit="%")


def did_you_mean(word: Any, choices: Iterable[Any], what: str = "") -> str:
    """`` (did you mean 'x'?)`` for the closest choice, else ``; <what>: a, b, c``."""
    names = [str(c) for c in choices]
    hint = difflib.get_close_matches(str(word), names, n=1)
    if hint:
        return f" (did you mean {hint[0]!r}?)"
    return f"; {what or 'allowed'}: {', '.join(names)}"


class ParameterError(ValueError):
    """An invalid parameter (twin, rig, sensor); the message names the key and the valid
    range."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
