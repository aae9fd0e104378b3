"""The transducers' calibrations before a run (ISO/IEC 17025 §6.4.7, §6.5): a run refuses a
transducer whose calibration is past its due date — before anything moves — unless the
operator overrides it explicitly, which the certificate then states; it warns within the
last tenth of a calibration's interval (:data:`core.sensors.DUE_SOON_SHARE`)."""

from __future__ import annotations

import datetime
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from core.yamlspec import Problem

if TYPE_CHECKING:
    from .recipe import Recipe

#: the option that runs with an expired calibration, recorded on the certificate
OVERRIDE_OPTION = "--allow-expired-calibration"


@dataclass
class CalibrationCheck:
    """What the run's transducers' calibrations say on ``today``: the expired ones
    (``problems`` — refused unless overridden — or ``overridden``), and the ones due soon."""

    today: datetime.date
    problems: list[Problem] = field(default_factory=list)
    overridden: list[dict[str, str]] = field(default_factory=list)
    due_soon: list[dict[str, str]] = field(default_factory=list)

    def as_meta(self) -> dict[str, Any]:
        """The run record's account of it (``run.json``'s ``calibration_check``)."""
        return {
            "date": self.today.isoformat(),
            "overridden": self.overridden,
            "due_soon": self.due_soon,
        }


def check_calibrations(
    recipe: Recipe, today: datetime.date | None = None, allow_expired: bool = False
) -> CalibrationCheck:
    """The calibrations of every transducer of ``recipe``'s rig (the command output too)
    on ``today`` (default: the local date)."""
    today = today or datetime.date.today()
    out = CalibrationCheck(today)
    for s in recipe.rig.transducers:
        cal = s.calibration
        if cal is None or cal.due is None:
            continue
        state = cal.status(today)
        row = {"channel": s.name, "id": cal.id, "due": cal.due.isoformat()}
        if state == "due soon":
            out.due_soon.append(row)
        elif state == "expired" and allow_expired:
            out.overridden.append(row)
        elif state == "expired":
            days = (today - cal.due).days
            out.problems.append(
                Problem(
                    str(recipe.path),
                    None,
                    f"rig.sensors.{s.name}.calibration.due",
                    f"{s.name}: calibration {cal.id} was due on {cal.due.isoformat()} "
                    f"({days} day{'s' * (days != 1)} ago): recalibrate the transducer, or "
                    f"run with {OVERRIDE_OPTION} (stated on the certificate)",
                )
            )
    return out
