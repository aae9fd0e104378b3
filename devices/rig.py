"""The rig profile: supply, tank, oil temperature, sensor ranges and signals, hydraulics.

Defaults in code, overridable by a recipe's ``rig:`` block (:meth:`RigProfile.with_overrides`).
Sensors are :class:`core.sensors.Sensor` (range, signal, noise, ADC resolution).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from core.sensors import (
    ACCURACY_KEYS,
    CALIBRATION_KEYS,
    Accuracy,
    Calibration,
    Sensor,
    calibration_problem,
)
from core.signals import SignalRange, signal_problems
from core.validate import ParameterError, Range, did_you_mean, non_negative
from core.yamlspec import (
    NUMBER,
    Document,
    Key,
    KeyPath,
    Problem,
    check_mapping,
    one_of,
    value_problem,
)
from twin.params import RigHydraulics

MA_4_20 = SignalRange("current", 4.0, 20.0)
V_10 = SignalRange("voltage", -10.0, 10.0)


#: the default bench's accuracies: class values typical of a valve test rig's
#: transducers (spool LVDT ±0.2 % FS, turbine flow meter ±0.5 % of reading, pressure
#: transmitters ±0.1 % FS, leakage meter ±1 % of reading, Pt100 ±0.3 °C), the command
#: output ±0.05 % FS — a real rig states its own (rig file or rig: sensors:)
DEFAULT_ACCURACY = {
    "command": Accuracy(pct_fs=0.05),
    "spool": Accuracy(pct_fs=0.2),
    "flow": Accuracy(pct_reading=0.5, offset=0.02),
    "p_a": Accuracy(pct_fs=0.1),
    "p_b": Accuracy(pct_fs=0.1),
    "p_p": Accuracy(pct_fs=0.1),
    "p_t": Accuracy(pct_fs=0.1),
    "tank_flow": Accuracy(pct_reading=1.0, offset=0.002),
    "oil_temp": Accuracy(offset=0.3),
}


def default_sensors() -> dict[str, Sensor]:
    """A typical valve test rig: flow meter 0–100 l/min as 0–10 V, pressure transducers
    0–400 bar as 4–20 mA, spool position ±125 % of rated stroke as ±10 V (headroom past the
    stroke: a full-stroke step, with the transducer's offset, stays inside the range
    rather than clipping at its end), leakage meter 0–10 l/min as 4–20 mA,
    oil temperature 0–100 °C as 4–20 mA; 16-bit ADC; modest noise; the accuracies of
    DEFAULT_ACCURACY."""
    a = DEFAULT_ACCURACY
    return {
        "spool": Sensor("spool", "rel", -1.25, 1.25, V_10, 2e-4, accuracy=a["spool"]),
        "flow": Sensor("flow", "l/min", -100.0, 100.0, V_10, 0.02, accuracy=a["flow"]),
        "p_a": Sensor("p_a", "bar", 0.0, 400.0, MA_4_20, 0.05, accuracy=a["p_a"]),
        "p_b": Sensor("p_b", "bar", 0.0, 400.0, MA_4_20, 0.05, accuracy=a["p_b"]),
        "p_p": Sensor("p_p", "bar", 0.0, 400.0, MA_4_20, 0.05, accuracy=a["p_p"]),
        "p_t": Sensor("p_t", "bar", 0.0, 40.0, MA_4_20, 0.01, accuracy=a["p_t"]),
        "tank_flow": Sensor(
            "tank_flow", "l/min", 0.0, 10.0, MA_4_20, 0.002, accuracy=a["tank_flow"]
        ),
        "oil_temp": Sensor("oil_temp", "°C", 0.0, 100.0, MA_4_20, 0.05, accuracy=a["oil_temp"]),
    }


def command_sensor(accuracy: Accuracy | None = DEFAULT_ACCURACY["command"]) -> Sensor:
    """The command output as a channel: ±1 (±100 % of rated signal) on ±10 V, with the
    AO's accuracy (its span is 2: ±0.05 % FS is ±0.1 % of rated signal)."""
    return Sensor("command", "rel", -1.0, 1.0, V_10, 0.0, None, accuracy=accuracy)


#: what a recipe's ``rig: sensors: <name>:`` may change
SENSOR_KEYS = {
    "low": Key(NUMBER),
    "high": Key(NUMBER),
    "noise_rms": Key(NUMBER, checks=(non_negative(),)),
    "adc_bits": Key(int, checks=(Range(1, 32, integer=True),)),
    "signal": Key(dict),
    "accuracy": Key(dict, doc="pct_fs, pct_reading, offset (± each)"),
    "calibration": Key(dict, doc="the calibration certificate: id, date"),
}
#: what a recipe's ``rig: sensors: command:`` may state (the command output's accuracy)
COMMAND_SENSOR_KEYS = {k: SENSOR_KEYS[k] for k in ("accuracy", "calibration")}
#: a recipe's ``rig:`` block
RIG_KEYS = {
    "supply_pressure_bar": Key(NUMBER, checks=(Range(0, 1000, low_open=True),)),
    "tank_pressure_bar": Key(NUMBER, checks=(Range(0, 50),)),
    "oil_temp_c": Key(NUMBER, checks=(Range(-20, 120),)),
    "oil_temp_range_c": Key(list),
    "oil_temp_drift_c_per_min": Key(NUMBER, checks=(Range(-10, 10, unit="°C/min"),)),
    "noise": Key(bool),
    "seed": Key(int, checks=(Range(0, 2**63 - 1, integer=True),)),
    "sensors": Key(dict),
    "hydraulics": Key(dict),
    "can": Key(dict),
}
#: how a CAN run records the bus traffic in its run folder (python-can's own writers)
TRACE_FORMATS = ("blf", "asc", "none")
#: a recipe's ``rig: can:`` block: python-can's bus settings, and the bus trace
CAN_KEYS = {
    "interface": Key(str),
    "channel": Key(str),
    "bitrate": Key(int, checks=(Range(1, 8_000_000, integer=True, unit="bit/s"),)),
    "fd": Key(bool),
    "data_bitrate": Key(int, checks=(Range(1, 16_000_000, integer=True, unit="bit/s"),)),
    "options": Key(dict),
    "trace": Key(str, checks=(one_of(*TRACE_FORMATS),)),
}


def rig_problems(doc: Document, path: KeyPath, raw: Any) -> list[Problem]:
    """Every problem of a recipe's ``rig:`` block, nested specs included (sensor ranges
    and signals, the oil temperature window, hydraulics, CAN), each at its file, line
    and key — so that :meth:`RigProfile.with_overrides` only meets valid values."""
    found = check_mapping(doc, path, raw, RIG_KEYS)
    if not isinstance(raw, dict):
        return found
    typed = {k for k, v in raw.items() if k in RIG_KEYS and isinstance(v, list | dict)}
    window = raw.get("oil_temp_range_c") if "oil_temp_range_c" in typed else None
    if window is not None:
        wpath = (*path, "oil_temp_range_c")
        if len(window) != 2:
            found.append(doc.problem(wpath, f"must be [low, high], got {window!r}"))
        else:
            ends = [value_problem(x, NUMBER, Range(-20, 120, unit="°C")) for x in window]
            found += [doc.problem((*wpath, i), bad) for i, bad in enumerate(ends) if bad]
            if not any(ends) and not window[0] < window[1]:
                found.append(
                    doc.problem(wpath, f"low {window[0]:g} °C must be below high {window[1]:g} °C")
                )
    known = {**default_sensors(), "command": command_sensor()}
    sensors = raw.get("sensors") if "sensors" in typed else {}
    for name, over in (sensors or {}).items():
        spath = (*path, "sensors", name)
        if name not in known:
            found.append(
                doc.problem(spath, "unknown sensor" + did_you_mean(name, known, "sensors"))
            )
            continue
        schema = COMMAND_SENSOR_KEYS if name == "command" else SENSOR_KEYS
        bad = check_mapping(doc, spath, over, schema)
        if not bad:
            bad = accuracy_problems(doc, spath, over)
        if not bad and "signal" in over:
            bad = signal_problems(doc, (*spath, "signal"), over["signal"])
        if not bad:
            low = over.get("low", known[name].low)
            high = over.get("high", known[name].high)
            if not low < high:
                bad.append(doc.problem(spath, f"low {low:g} must be below high {high:g}"))
            else:
                bad += span_problems(doc, spath, over, high - low, known[name].unit)
        found += bad
    if "hydraulics" in typed:
        try:
            RigHydraulics().replace(**raw["hydraulics"])
        except ParameterError as e:
            found.append(doc.problem((*path, "hydraulics", e.key), str(e).split(": ", 1)[1]))
    if "can" in typed:
        found += check_mapping(doc, (*path, "can"), raw["can"], CAN_KEYS)
    return found


def accuracy_problems(doc: Document, path: KeyPath, raw: Mapping[str, Any]) -> list[Problem]:
    """The problems of a channel's ``accuracy:`` and ``calibration:`` (a checked mapping
    holding either), at their file, line and key."""
    found: list[Problem] = []
    if isinstance(raw.get("accuracy"), dict):
        acc = raw["accuracy"]
        found += check_mapping(doc, (*path, "accuracy"), acc, ACCURACY_KEYS)
        if not found and not acc:
            found.append(
                doc.problem(
                    (*path, "accuracy"), "states nothing: give pct_fs, pct_reading or offset"
                )
            )
    if isinstance(raw.get("calibration"), dict):
        cal = raw["calibration"]
        bad = check_mapping(doc, (*path, "calibration"), cal, CALIBRATION_KEYS)
        if not bad and (why := calibration_problem(cal)):
            bad = [doc.problem((*path, "calibration", why[0]), why[1])]
        found += bad
    return found


def span_problems(
    doc: Document, path: KeyPath, raw: Mapping[str, Any], span: float, unit: str
) -> list[Problem]:
    """A sensor's ``noise_rms`` and ``accuracy: offset`` beyond its span (high − low):
    a noise or an offset larger than the whole range is no transducer (a typing slip
    such as ``1e+300`` would null every uncertainty), at their file, line and key."""
    limit = Range(0, span, unit="" if unit == "rel" else unit)
    found = []
    acc = raw.get("accuracy")
    for key, value in (
        (("noise_rms",), raw.get("noise_rms")),
        (("accuracy", "offset"), acc.get("offset") if isinstance(acc, dict) else None),
    ):
        if value is not None and (bad := limit(value)):
            found.append(doc.problem((*path, *key), f"{bad}: at most the sensor's span"))
    return found


def accuracy_fields(raw: Mapping[str, Any]) -> dict[str, Any]:
    """``accuracy:``/``calibration:`` of a checked channel mapping as Sensor fields."""
    out: dict[str, Any] = {}
    if "accuracy" in raw:
        out["accuracy"] = Accuracy.from_dict(dict(raw["accuracy"]))
    if "calibration" in raw:
        out["calibration"] = Calibration.from_dict(dict(raw["calibration"]))
    return out


@dataclass(frozen=True)
class RigProfile:
    """What the bench's rig is: pressures, oil, sensors, hydraulics, limits."""

    supply_pressure_bar: float = 70.0
    tank_pressure_bar: float = 0.0
    oil_temp_c: float = 40.0
    oil_temp_range_c: tuple[float, float] = (10.0, 70.0)
    #: the oil's warming (or cooling) during a run on the twin [°C/min] (0: constant)
    oil_temp_drift_c_per_min: float = 0.0
    supply_ramp_bar_per_s: float = 700.0
    settle_timeout_s: float = 2.0
    sensors: dict[str, Sensor] = field(default_factory=default_sensors)
    #: the command output (AO) as a channel, for its accuracy
    command: Sensor = field(default_factory=command_sensor)
    hydraulics: RigHydraulics = field(default_factory=RigHydraulics)
    noise: bool = True
    seed: int = 0
    can: dict[str, Any] = field(default_factory=dict)

    @property
    def transducers(self) -> tuple[Sensor, ...]:
        """The command output, then every sensor: the channels whose accuracy a run's
        uncertainty assumes."""
        return (self.command, *self.sensors.values())

    def with_overrides(self, values: Mapping[str, Any]) -> RigProfile:
        """A copy with a recipe's ``rig:`` block applied (checked first by
        :func:`rig_problems`); unknown keys raise ParameterError naming the key."""
        values = dict(values)
        kw: dict[str, Any] = {}
        if "sensors" in values:
            sensors = dict(self.sensors)
            for name, over in dict(values.pop("sensors")).items():
                if name == "command":
                    kw["command"] = dataclasses.replace(self.command, **accuracy_fields(over))
                    continue
                if name not in sensors:
                    raise ParameterError(
                        f"rig.sensors.{name}", "unknown sensor" + did_you_mean(name, sensors)
                    )
                over = {**dict(over), **accuracy_fields(over)}
                if "signal" in over:
                    over["signal"] = SignalRange.from_dict(over["signal"])
                sensors[name] = dataclasses.replace(sensors[name], **over)
            kw["sensors"] = sensors
        if "hydraulics" in values:
            kw["hydraulics"] = self.hydraulics.replace(**values.pop("hydraulics"))
        if "oil_temp_range_c" in values:
            kw["oil_temp_range_c"] = tuple(values.pop("oil_temp_range_c"))
        names = {f.name for f in dataclasses.fields(self)}
        for k, v in values.items():
            if k not in names:
                raise ParameterError(f"rig.{k}", "unknown key")
            kw[k] = v
        return dataclasses.replace(self, **kw)
