"""Electrical tests the operator makes and enters (ISO 10770-1:2009 clause 7, electrical
tests, which are for valves without integrated electronics): the coil resistance and the
insulation resistance, measured with the operator's own instruments (an ohmmeter across
the coil, an insulation tester between coil and body) and entered with the run —
``bench run ... --entered coil_resistance_ohm=205.3 --entered
insulation_resistance_mohm=520`` — or written into the step (a value measured before the
run). No acquisition: the step checks what was entered against its limits, and the
certificate states it as entered.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

from core.validate import Range
from devices.base import Circuit, Recording

from .base import ISO_ELECTRICAL, Param, Plan, Procedure, Quantity, Result, ValveInfo, with_defaults

ENTERED = "entered"
QUANTITIES = [
    Quantity(
        "coil_resistance_ohm",
        "Coil resistance",
        "Ω",
        "The resistance of the valve's coil (each coil, or the coils as connected), as the "
        "operator measured and entered it.",
        0.1,
        ISO_ELECTRICAL,
        "measured by the operator, not by the bench",
    ),
    Quantity(
        "insulation_resistance_mohm",
        "Insulation resistance",
        "MΩ",
        "The insulation resistance between the coil and the valve body at the test voltage, "
        "as the operator measured and entered it.",
        1.0,
        ISO_ELECTRICAL,
        "measured by the operator, not by the bench",
    ),
]
NAMES = [q.key for q in QUANTITIES]
POSITIVE = Range(0, 1e9, low_open=True)


def _entered_or_number(unit: str) -> Any:
    rng = Range(0, 1e9, low_open=True, unit=unit)

    def check(x: Any) -> str | None:
        if x == ENTERED:
            return None
        bad = rng.problem(x)
        return None if bad is None else f"{bad} (or '{ENTERED}': given with --entered)"

    return check


class Electrical(Procedure):
    name = "electrical"
    title = "Electrical tests (entered)"
    clause = ISO_ELECTRICAL
    circuit = Circuit.BLOCKED
    reads = ()
    params: ClassVar[Mapping[str, Param]] = {
        "coil_resistance_ohm": Param(
            (int, float, str), ENTERED, _entered_or_number("Ω"), "as measured, or entered"
        ),
        "insulation_resistance_mohm": Param(
            (int, float, str), ENTERED, _entered_or_number("MΩ"), "as measured, or entered"
        ),
    }
    quantity_list = QUANTITIES

    def catalogue_figure(self, name: str, valve: ValveInfo, supply_bar: float) -> float | None:
        return valve.figure(name) if name == "coil_resistance_ohm" else None

    def missing_entries(self, params: Mapping[str, Any]) -> list[str]:
        """The values the operator has still to enter."""
        p = with_defaults(params, self.params)
        return [k for k in NAMES if p[k] == ENTERED]

    def plan(self, params: Mapping[str, Any], valve: ValveInfo, supply_bar: float) -> Plan:
        return Plan(self.name, with_defaults(params, self.params), [])

    def evaluate(self, recordings: Sequence[Recording], plan: Plan, valve: ValveInfo) -> Result:
        res = Result(self.name)
        for k in NAMES:
            v = plan.params.get(k)
            if isinstance(v, int | float) and not isinstance(v, bool):
                res.set(k, float(v))
                res.notes[k] = "entered by the operator"
            else:
                res.missing(k, "not entered")
        return res


PROCEDURE = Electrical()
