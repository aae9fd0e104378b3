"""Fault injection for the twin device (a recipe's ``twin: faults:`` list).

Each fault has a trigger time ``at_s`` on the device's clock (simulated seconds since the
device was opened) and surfaces the way a real rig would show it: bad readings, a
:class:`~devices.base.DeviceFault`, or a stale heartbeat — never a traceback.

| kind | effect |
|---|---|
| ``sensor_dropout`` | the channel's signal falls to 0 V / 0 mA (wire break) |
| ``sensor_stuck`` | the channel's reading freezes at its value at the trigger |
| ``spool_stuck`` | the spool stops where it is (velocity limit 0) |
| ``supply_loss`` | supply pressure decays to 0 (pump trip, 50 ms time constant) |
| ``overpressure`` | supply rises to ``value_bar`` (relief valve failure) |
| ``no_answer`` | the device stops answering: no data, heartbeat goes stale |
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from core.channels import SENSED
from core.validate import Range, did_you_mean, non_negative
from core.yamlspec import NUMBER, Document, Key, KeyPath, Problem, check_mapping

KINDS = (
    "sensor_dropout",
    "sensor_stuck",
    "spool_stuck",
    "supply_loss",
    "overpressure",
    "no_answer",
)
NEEDS_CHANNEL = ("sensor_dropout", "sensor_stuck")
#: the sensors a sensor fault can hit (the rig profile's sensors)
SENSOR_CHANNELS = SENSED
#: a fault in a recipe's ``twin: faults:`` list or a campaign's ``faults:``
FAULT_KEYS = {
    "kind": Key(str, True),
    "at_s": Key(NUMBER, True, (non_negative("s"),)),
    "channel": Key(str, False),
    "value_bar": Key(NUMBER, False, (Range(0, 2000, low_open=True, unit="bar"),)),
}


def fault_problems(
    doc: Document, path: KeyPath, raw: Any, extra: Mapping[str, Key] | None = None
) -> list[Problem]:
    """Every problem of one fault spec at its file, line and key: keys and finite
    numbers, a known kind, a known sensor channel where the kind needs one (and none
    where it does not), ``value_bar`` for an overpressure. ``extra``: further keys the
    caller allows (a campaign's ``share``)."""
    found = check_mapping(doc, path, raw, {**FAULT_KEYS, **(extra or {})})
    if not isinstance(raw, dict) or not isinstance(raw.get("kind"), str):
        return found
    kind = raw["kind"]
    if kind not in KINDS:
        return [
            doc.problem(
                (*path, "kind"),
                f"{kind!r} is not a fault kind" + did_you_mean(kind, KINDS, "kinds"),
            )
        ]
    channel = raw.get("channel")
    if not (channel is None or isinstance(channel, str)):
        return found  # its type is reported already
    if kind in NEEDS_CHANNEL:
        if channel is None:
            found.append(doc.problem(path, f"a {kind} fault needs a channel"))
        elif channel not in SENSOR_CHANNELS:
            found.append(
                doc.problem(
                    (*path, "channel"),
                    f"{channel!r} is not a sensor"
                    + did_you_mean(channel, SENSOR_CHANNELS, "sensors"),
                )
            )
    elif channel is not None:
        found.append(doc.problem((*path, "channel"), f"a {kind} fault has no channel"))
    if kind == "overpressure" and "value_bar" not in raw:
        found.append(doc.problem(path, "an overpressure fault needs value_bar"))
    return found


@dataclass(frozen=True)
class Fault:
    """One injected fault: ``kind`` at ``at_s``; ``channel`` for sensor faults;
    ``value_bar`` for overpressure."""

    kind: str
    at_s: float
    channel: str | None = None
    value_bar: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"fault kind {self.kind!r} is not one of {', '.join(KINDS)}")
        if not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise ValueError(f"fault at_s must be a finite number >= 0, got {self.at_s!r}")
        if self.kind in NEEDS_CHANNEL and self.channel not in SENSOR_CHANNELS:
            raise ValueError(
                f"fault {self.kind} needs a sensor channel ({', '.join(SENSOR_CHANNELS)}), "
                f"got {self.channel!r}"
            )
        if self.kind == "overpressure" and not (
            self.value_bar is not None and math.isfinite(self.value_bar) and self.value_bar > 0
        ):
            raise ValueError(
                f"fault overpressure needs a finite value_bar > 0, got {self.value_bar!r}"
            )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Fault:
        unknown = set(d) - {"kind", "at_s", "channel", "value_bar"}
        if unknown:
            raise ValueError(f"unknown fault key {sorted(unknown)[0]!r}")
        return cls(
            str(d["kind"]),
            float(d["at_s"]),
            d.get("channel"),
            None if d.get("value_bar") is None else float(d["value_bar"]),
        )


class FaultSchedule:
    """The faults of one device and which of them are active at the device's time."""

    def __init__(self, faults: Iterable[Fault] = ()) -> None:
        self.faults = sorted(faults, key=lambda f: f.at_s)
        self.active: list[Fault] = []
        self.stuck_values: dict[str, float] = {}

    def due(self, now_s: float) -> list[Fault]:
        """Faults that trigger at or before ``now_s`` and were not active yet."""
        new = [f for f in self.faults if f.at_s <= now_s and f not in self.active]
        self.active += new
        return new

    def next_time(self, after_s: float) -> float | None:
        """Trigger time of the next pending fault after ``after_s``, if any."""
        pending = [f.at_s for f in self.faults if f not in self.active and f.at_s > after_s]
        return min(pending) if pending else None

    def clear(self, kind: str | None = None) -> list[Fault]:
        """Remove the faults of ``kind`` (every fault when None), active or pending; the
        removed ones."""
        gone = [f for f in self.faults if kind is None or f.kind == kind]
        self.faults = [f for f in self.faults if f not in gone]
        self.active = [f for f in self.active if f not in gone]
        for f in gone:
            if f.kind == "sensor_stuck" and f.channel:
                self.stuck_values.pop(f.channel, None)
        return gone

    def has(self, kind: str) -> bool:
        return any(f.kind == kind for f in self.active)

    def of(self, kind: str) -> list[Fault]:
        return [f for f in self.active if f.kind == kind]
