"""Rig files: one bench's hardware, separate from the test (``rigs/*.yaml``, docs/nidaq.md).

A recipe says what to test and runs on any bench; a rig file says what this bench is:
its DAQ (``daq: {kind: nidaqmx, device: Dev1}`` or ``{kind: can, ...bus settings}``),
for an NI rig every bench channel's physical channel, signal, range, terminal
configuration and linear scale, the manifold's digital lines per circuit, the supply's
enable line and setpoint output, the load valve, and the sensors' noise and ADC
resolution. :func:`load_rig` validates a file (every problem at its file, line and key)
into a frozen :class:`RigFile`; :meth:`RigFile.profile` is the :class:`RigProfile` the
twin, the sequencer's interlocks and the evaluations use, with a recipe's ``rig:`` block
applied on top (test conditions, and overrides).

Units: signals in V or mA as the transducer emits them (``SignalRange``), engineering
values in the bench channel's unit (:data:`devices.base.UNITS`); nidaqmx's own calls take
amperes, converted at the driver's edge.
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.channels import BENCH_CHANNELS, DAQ_MAX_RATE_HZ, UNITS, Circuit
from core.sensors import Accuracy, Calibration, Sensor
from core.signals import SignalRange, signal_problems
from core.validate import ParameterError, Range, did_you_mean, non_negative
from core.yamlspec import (
    NUMBER,
    Document,
    Key,
    KeyPath,
    Problem,
    SpecError,
    check_mapping,
    dotted,
    load,
    one_of,
    value_problem,
)
from twin.params import RigHydraulics

from .registry import KINDS, DeviceKind, rig_kind
from .rig import (
    CAN_KEYS,
    COMMAND_SENSOR_KEYS,
    RigProfile,
    accuracy_fields,
    accuracy_problems,
    command_sensor,
    default_sensors,
    rig_problems,
    span_problems,
)

#: the environment variable naming the rig file when ``--rig`` is not given
RIG_ENV = "BENCH_RIG"
#: the rig files' ``daq.kind``s, one per device kind that reads a rig file (devices.registry)
DAQ_KINDS = tuple(k.rig_kind for k in KINDS.values() if k.rig_kind)
#: DAQmx terminal configurations of an analogue input, by their rig-file names
TERMINALS = ("differential", "rse", "nrse", "pseudo_differential", "default")
#: physical channel names: ``Dev1/ai3``, ``cDAQ1Mod2/ao0``, ``Dev1/ctr0``, ``Dev1/port0/line4``
_NAME = r"[A-Za-z][A-Za-z0-9_-]{0,63}"
PHYSICAL = {
    "ai": re.compile(rf"^{_NAME}/ai\d{{1,3}}$"),
    "ao": re.compile(rf"^{_NAME}/ao\d{{1,3}}$"),
    "ctr": re.compile(rf"^{_NAME}/ctr\d{{1,3}}$"),
    "line": re.compile(rf"^{_NAME}/port\d{{1,2}}/line\d{{1,2}}$"),
}
DEVICE_NAME = re.compile(rf"^{_NAME}$")
#: what a signal range may span: ±10.5 V is the widest NI analogue range of a DAQ card,
#: ±50 mA the largest servovalve coil current
SIGNAL_LIMIT = {"voltage": 60.0, "current": 60.0}
#: the settling wait of configure: never more than this, never less than SETTLE_MIN_S [s]
SETTLE_LIMIT_S = 120.0
SETTLE_MIN_S = 1e-3

_ENGINEERING = Range(-1e6, 1e6)
SCALE_KEYS = {
    "low": Key(NUMBER, True, (_ENGINEERING,)),
    "high": Key(NUMBER, True, (_ENGINEERING,)),
}
AI_KEYS = {
    "physical": Key(str, True),
    "signal": Key(dict, True),
    "scale": Key(dict, True),
    "terminal": Key(str, False, (one_of(*TERMINALS),)),
    "range": Key(list),
    "shunt_ohm": Key(NUMBER, False, (Range(0.1, 1e5, low_open=True, unit="Ω"),)),
    "noise_rms": Key(NUMBER, False, (non_negative(),)),
    "adc_bits": Key(int, False, (Range(1, 32, integer=True),)),
    **COMMAND_SENSOR_KEYS,
}
COUNTER_KEYS = {
    "counter": Key(str, True),
    "pulses_per_litre": Key(NUMBER, True, (Range(0.01, 1e6, low_open=True, unit="1/l"),)),
    "max_lpm": Key(NUMBER, True, (Range(0, 1e5, low_open=True, unit="l/min"),)),
    "window_s": Key(NUMBER, False, (Range(0, 1, low_open=True, unit="s"),)),
    "noise_rms": Key(NUMBER, False, (non_negative(),)),
    **COMMAND_SENSOR_KEYS,
}
COMMAND_KEYS = {
    "physical": Key(str, True),
    "signal": Key(dict, True),
    "amplifier": Key(str),
    **COMMAND_SENSOR_KEYS,
}
AO_KEYS = {
    "physical": Key(str, True),
    "signal": Key(dict, True),
    "scale": Key(dict, True),
}
SUPPLY_KEYS = {
    "enable": Key(str, True),
    "setpoint": Key(dict, True),
}
TANK_KEYS = {"setpoint": Key(dict, True, doc="the back-pressure valve's setpoint output (bar)")}
DAQ_NI_KEYS = {
    "kind": Key(str, True),
    "device": Key(str, True),
    "max_rate_hz": Key(NUMBER, False, (Range(0, 1e7, low_open=True, unit="Hz"),)),
}
DAQ_CAN_KEYS = {"kind": Key(str, True), **CAN_KEYS}
TOP = {
    "rig": Key(int, True, (Range(1, 1, integer=True),)),
    "name": Key(str, True),
    "description": Key(str),
    "daq": Key(dict, True),
    "channels": Key(dict),
    "manifold": Key(dict),
    "supply": Key(dict),
    "tank": Key(dict),
    "load_valve": Key(dict),
    "sensors": Key(dict),
    "hydraulics": Key(dict),
    "settle_timeout_s": Key(NUMBER, False, (Range(SETTLE_MIN_S, SETTLE_LIMIT_S, unit="s"),)),
    "supply_ramp_bar_per_s": Key(NUMBER, False, (Range(0, 1e5, low_open=True),)),
    "valve_bus": Key(dict, doc="a digital valve's own fieldbus (docs/canopen.md)"),
}
#: a digital valve's bus (``valve_bus:``): CANopen, python-can's bus settings, the node
VALVE_BUS_KEYS = {
    "protocol": Key(str, True, (one_of("canopen"),)),
    **CAN_KEYS,
    "node_id": Key(int, True, (Range(1, 127, integer=True),)),
    "eds": Key(str, doc="the valve's EDS (relative to the rig file); default: the recipe's"),
    "sync_period_ms": Key(NUMBER, False, (Range(0.5, 100, unit="ms"),)),
    "heartbeat_ms": Key(int, False, (Range(10, 10_000, integer=True, unit="ms"),)),
    # node guarding instead of the heartbeat: 0x100C (UNSIGNED16 ms), 0x100D (UNSIGNED8)
    "guard_ms": Key(int, False, (Range(10, 65_535, integer=True, unit="ms"),)),
    "life_time_factor": Key(int, False, (Range(1, 255, integer=True),)),
}


@dataclass(frozen=True)
class Origin:
    """Where a value was written: file, line and dotted key (for messages about it)."""

    file: str
    line: int | None
    key: str

    def problem(self, message: str) -> Problem:
        return Problem(self.file, self.line, self.key, message)


@dataclass(frozen=True)
class AnalogWiring:
    """One analogue channel: ``physical`` (``Dev1/ai3``), ``direction`` (``ai``/``ao``),
    the ``signal`` at the terminals (V or mA), the engineering values ``low``/``high`` at
    the signal's min/max (for the command: −1/+1, the valve's rated signal), the DAQ's
    range ``range`` (signal units), the AI ``terminal`` configuration, an external
    ``shunt_ohm`` for current inputs, and the sensor's ``noise_rms`` and ``adc_bits``."""

    channel: str
    physical: str
    direction: str
    signal: SignalRange
    low: float
    high: float
    range: tuple[float, float]
    origin: Origin
    terminal: str = "differential"
    shunt_ohm: float | None = None
    noise_rms: float = 0.0
    adc_bits: int | None = 16
    accuracy: Accuracy | None = None
    calibration: Calibration | None = None

    @property
    def device(self) -> str:
        return self.physical.split("/", 1)[0]

    def to_signal(self, value: Any) -> Any:
        """Engineering value(s) → the signal (V or mA) at the terminals."""
        s = self.signal
        return s.min + (value - self.low) / (self.high - self.low) * s.span

    def to_value(self, signal: Any) -> Any:
        """Signal (V or mA) → engineering value(s), the scale's linear law."""
        s = self.signal
        return self.low + (signal - s.min) / s.span * (self.high - self.low)

    @property
    def si_factor(self) -> float:
        """Signal units → DAQmx's (V → V, mA → A)."""
        return 1e-3 if self.signal.kind == "current" else 1.0

    def sensor(self) -> Sensor:
        return Sensor(
            self.channel,
            UNITS.get(self.channel, ""),
            self.low,
            self.high,
            self.signal,
            self.noise_rms,
            self.adc_bits,
            self.accuracy,
            self.calibration,
        )


@dataclass(frozen=True)
class CounterWiring:
    """A gear flow meter's pulses on a counter input (VSE-type meters): ``physical``
    (``Dev1/ctr0``), ``pulses_per_litre``, the flow range ±``max_lpm`` and the window
    ``window_s`` over which counts are differenced into a flow."""

    channel: str
    physical: str
    pulses_per_litre: float
    max_lpm: float
    origin: Origin
    window_s: float = 0.01
    noise_rms: float = 0.0
    direction: str = "ci"
    accuracy: Accuracy | None = None
    calibration: Calibration | None = None

    @property
    def device(self) -> str:
        return self.physical.split("/", 1)[0]

    def sensor(self) -> Sensor:
        # the twin's flow model with the meter's range; pulses are counted, not converted
        return Sensor(
            self.channel,
            "l/min",
            -self.max_lpm,
            self.max_lpm,
            SignalRange("voltage", -10.0, 10.0),
            self.noise_rms,
            None,
            self.accuracy,
            self.calibration,
        )


Wiring = AnalogWiring | CounterWiring


@dataclass(frozen=True)
class RigFile:
    """A validated rig file. ``channels``: the wired bench channels (``command`` included);
    ``manifold``: the digital lines set high for each circuit (every other manifold line
    low); ``supply_enable``: the line that switches the supply on (low dumps it);
    ``supply_setpoint``: the proportional relief valve's setpoint output (bar);
    ``tank_setpoint``: the return line's back-pressure valve's setpoint output (bar; a rig
    without one has the tank pressure it has);
    ``load_valve``: the load restriction's output (opening 0 … 1)."""

    path: str
    name: str
    daq_kind: str
    device: str = ""
    max_rate_hz: float = DAQ_MAX_RATE_HZ
    can: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, Wiring] = field(default_factory=dict)
    manifold: dict[Circuit, tuple[str, ...]] = field(default_factory=dict)
    manifold_origin: dict[str, Origin] = field(default_factory=dict)
    supply_enable: str | None = None
    supply_enable_origin: Origin | None = None
    supply_setpoint: AnalogWiring | None = None
    tank_setpoint: AnalogWiring | None = None
    load_valve: AnalogWiring | None = None
    sensor_overrides: dict[str, Any] = field(default_factory=dict)
    hydraulics: dict[str, Any] = field(default_factory=dict)
    settle_timeout_s: float | None = None
    supply_ramp_bar_per_s: float | None = None
    #: a digital valve's bus (``valve_bus:``, its ``eds`` resolved against the file)
    valve_bus: dict[str, Any] = field(default_factory=dict)

    @property
    def command(self) -> AnalogWiring:
        return self.channels["command"]  # type: ignore[return-value]

    @property
    def lines(self) -> tuple[str, ...]:
        """Every digital line the rig drives: the manifold's, then the supply's."""
        seen = dict.fromkeys(line for ls in self.manifold.values() for line in ls)
        if self.supply_enable:
            seen[self.supply_enable] = None
        return tuple(seen)

    @property
    def outputs(self) -> tuple[AnalogWiring, ...]:
        """The analogue outputs: command, supply and tank setpoints, load valve (those
        wired)."""
        out = (
            self.channels.get("command"),
            self.supply_setpoint,
            self.tank_setpoint,
            self.load_valve,
        )
        return tuple(w for w in out if isinstance(w, AnalogWiring))

    def sensors(self) -> dict[str, Sensor]:
        """The rig's sensors: code defaults, replaced by the wired channels', with the
        rig file's ``sensors:`` block (CAN rigs) applied."""
        sensors = default_sensors()
        for name, w in self.channels.items():
            if name in sensors:
                sensors[name] = w.sensor()
        return sensors

    def profile(self, overrides: Mapping[str, Any] | None = None) -> RigProfile:
        """The :class:`RigProfile` of this bench (sensors, hydraulics, settling), with a
        recipe's ``rig:`` block (checked by :func:`devices.rig.rig_problems`) on top."""
        kw: dict[str, Any] = {"sensors": self.sensors()}
        if self.settle_timeout_s is not None:
            kw["settle_timeout_s"] = self.settle_timeout_s
        if self.supply_ramp_bar_per_s is not None:
            kw["supply_ramp_bar_per_s"] = self.supply_ramp_bar_per_s
        cmd = self.channels.get("command")
        if cmd is not None:  # the command output's accuracy as the rig file states it
            kw["command"] = command_sensor(cmd.accuracy)
            if cmd.calibration is not None:
                kw["command"] = dataclasses.replace(kw["command"], calibration=cmd.calibration)
        base = RigProfile(**kw)
        own: dict[str, Any] = {}
        if self.sensor_overrides:
            own["sensors"] = self.sensor_overrides
        if self.hydraulics:
            own["hydraulics"] = self.hydraulics
        if not rig_kind(self.daq_kind).wired:  # a CAN DAQ: its bus settings
            own["can"] = dict(self.can)
        profile = base.with_overrides(own) if own else base
        return profile.with_overrides(dict(overrides)) if overrides else profile

    def wiring_table(self) -> list[dict[str, str]]:
        """What is wired: one row per bench channel and output, for ``bench validate``
        and the docs (channel, physical, direction, signal, scale, terminal)."""
        rows = []
        for name, w in self.channels.items():
            if isinstance(w, CounterWiring):
                rows.append(
                    {
                        "channel": name,
                        "physical": w.physical,
                        "kind": "counter input",
                        "signal": f"{w.pulses_per_litre:g} pulses/l",
                        "scale": f"±{w.max_lpm:g} l/min over {w.window_s * 1e3:g} ms",
                        "terminal": "",
                    }
                )
                continue
            rows.append(_row(name, w))
        outputs = (
            ("supply setpoint", self.supply_setpoint),
            ("tank setpoint", self.tank_setpoint),
            ("load valve", self.load_valve),
        )
        for label, out in outputs:
            if out is not None:
                rows.append(_row(label, out))
        for circuit, lines in self.manifold.items():
            rows.append(
                {
                    "channel": f"manifold {circuit}",
                    "physical": ", ".join(lines) or "(all low)",
                    "kind": "digital out",
                    "signal": "high",
                    "scale": "",
                    "terminal": "",
                }
            )
        if self.supply_enable:
            rows.append(
                {
                    "channel": "supply on",
                    "physical": self.supply_enable,
                    "kind": "digital out",
                    "signal": "high: on, low: dumped",
                    "scale": "",
                    "terminal": "",
                }
            )
        return rows

    def origin(self, key: str) -> Origin:
        """Where ``key`` (dotted, e.g. ``channels.p_a.physical``) was written."""
        for w in (*self.channels.values(), *self.outputs):
            if w is not None and w.origin.key.startswith(key):
                return w.origin
        return self.manifold_origin.get(key, Origin(self.path, None, key))


def _row(name: str, w: AnalogWiring) -> dict[str, str]:
    unit = {**UNITS, "supply setpoint": "bar", "tank setpoint": "bar", "load valve": "opening"}.get(
        name, ""
    )
    kind = {"ai": "analogue in", "ao": "analogue out"}[w.direction]
    if w.shunt_ohm:
        kind += f" ({w.shunt_ohm:g} Ω shunt)"
    return {
        "channel": name,
        "physical": w.physical,
        "kind": kind,
        "signal": str(w.signal),
        "scale": f"{w.low:g} … {w.high:g} {unit}".strip(),
        "terminal": w.terminal if w.direction == "ai" else "",
    }


def rig_path(arg: str | None) -> str | None:
    """The rig file to use: ``--rig``, else ``$BENCH_RIG``, else None."""
    return arg or os.environ.get(RIG_ENV) or None


def _rig_kind(name: Any) -> DeviceKind | None:
    """The device kind of a rig file's ``daq.kind`` (its name or an alias, any case)."""
    try:
        return rig_kind(name) if isinstance(name, str) else None
    except ValueError:
        return None


def load_rig(path: str | Path) -> RigFile:
    """Load and validate a rig file; SpecError listing every problem (file, line, key)."""
    doc = load(path)
    problems = check_mapping(doc, (), doc.data, TOP)
    d = doc.data
    daq = d.get("daq")
    kind = daq.get("kind") if isinstance(daq, dict) else None
    entry = _rig_kind(kind)
    if isinstance(daq, dict):
        if entry is None:
            problems.append(
                doc.problem(
                    ("daq", "kind"),
                    f"{kind!r} is not a DAQ kind" + did_you_mean(str(kind), DAQ_KINDS, "kinds"),
                )
            )
        else:
            problems += check_mapping(
                doc, ("daq",), daq, DAQ_NI_KEYS if entry.wired else DAQ_CAN_KEYS
            )
            if entry.wired and isinstance(daq.get("device"), str):
                if not DEVICE_NAME.match(daq["device"]):
                    problems.append(
                        doc.problem(("daq", "device"), f"{daq['device']!r} is not a device name")
                    )
    if entry is not None and not entry.wired:
        for key in ("channels", "manifold", "supply", "tank", "load_valve"):
            if key in d:
                problems.append(
                    doc.problem(
                        (key,),
                        "a CAN rig's DAQ wires its own channels (devices/can/rig.dbc); "
                        f"{key} is for a nidaqmx rig",
                    )
                )
    bus = d.get("valve_bus")
    if isinstance(bus, dict):
        problems += check_mapping(doc, ("valve_bus",), bus, VALVE_BUS_KEYS)
        problems += _supervision_problems(doc, bus)
        if isinstance(bus.get("eds"), str):
            eds = Path(path).parent / bus["eds"]
            if not eds.is_file():
                problems.append(doc.problem(("valve_bus", "eds"), f"no such file: {eds}"))
    if isinstance(d.get("sensors"), dict):
        # the recipe's rig-block checks, for the sensor and hydraulics keys they share
        problems += rig_problems(doc, (), {"sensors": d["sensors"]})
    if isinstance(d.get("hydraulics"), dict):
        try:
            RigHydraulics().replace(**d["hydraulics"])
        except ParameterError as e:
            problems.append(doc.problem(("hydraulics", e.key), str(e).split(": ", 1)[1]))
    daq_kind = entry.rig_kind if entry else None
    if problems or daq_kind is None:
        raise SpecError(problems)
    rig = _load_rig(doc, problems, entry, daq_kind)
    if isinstance(bus, dict):
        bus = dict(bus)
        if "eds" in bus:
            bus["eds"] = str(Path(path).parent / bus["eds"])
        rig = dataclasses.replace(rig, valve_bus=bus)
    return rig


def _supervision_problems(doc: Document, bus: dict[str, Any]) -> list[Problem]:
    """A valve is watched by its heartbeat or by node guarding, not both; a life time
    factor is node guarding's."""
    if "guard_ms" in bus and "heartbeat_ms" in bus:
        return [
            doc.problem(
                ("valve_bus", "guard_ms"),
                "guard_ms (node guarding) and heartbeat_ms (the heartbeat) both given: "
                "the valve is watched by one of them; drop one",
            )
        ]
    if "life_time_factor" in bus and "guard_ms" not in bus:
        return [
            doc.problem(
                ("valve_bus", "life_time_factor"),
                "a life time factor without guard_ms: it is node guarding's (give guard_ms)",
            )
        ]
    return []


def _load_rig(
    doc: Document, problems: list[Problem], entry: DeviceKind | None, daq_kind: str
) -> RigFile:
    d = doc.data
    daq = d["daq"]
    path = doc.file
    if not entry or not entry.wired:
        return RigFile(
            str(path),
            d["name"],
            daq_kind,
            can={k: v for k, v in daq.items() if k != "kind"},
            sensor_overrides=dict(d.get("sensors") or {}),
            hydraulics=dict(d.get("hydraulics") or {}),
            settle_timeout_s=d.get("settle_timeout_s"),
            supply_ramp_bar_per_s=d.get("supply_ramp_bar_per_s"),
        )
    return _nidaqmx(doc, problems, daq_kind)


def _nidaqmx(doc: Document, problems: list[Problem], daq_kind: str) -> RigFile:
    d = doc.data
    if "sensors" in d:
        problems.append(
            doc.problem(
                ("sensors",),
                "a nidaqmx rig states its sensors in channels: (scale, noise_rms, adc_bits)",
            )
        )
    channels: dict[str, Wiring] = {}
    raw_channels = d.get("channels")
    if raw_channels is None:
        problems.append(doc.problem(("channels",), "missing: a nidaqmx rig wires its channels"))
        raw_channels = {}
    elif not isinstance(raw_channels, dict):
        raw_channels = {}
    for name, raw in raw_channels.items():
        path = ("channels", name)
        if name not in BENCH_CHANNELS:
            problems.append(
                doc.problem(
                    path,
                    "not a bench channel" + did_you_mean(str(name), BENCH_CHANNELS, "channels"),
                )
            )
            continue
        w: AnalogWiring | CounterWiring | None
        if name == "command":
            w = _analog(doc, path, raw, "ao", COMMAND_KEYS, problems, command=True)
        elif isinstance(raw, dict) and "counter" in raw:
            w = _counter(doc, path, raw, problems) if name == "flow" else None
            if name != "flow":
                problems.append(doc.problem(path, "only flow can be counted (a gear meter)"))
        else:
            w = _analog(doc, path, raw, "ai", AI_KEYS, problems)
        if w is not None:
            channels[name] = w
    if raw_channels and "command" not in raw_channels:
        problems.append(
            doc.problem(("channels",), "missing channels.command: the valve's command output")
        )
    manifold, m_origin = _manifold(doc, problems)
    enable, e_origin, setpoint = None, None, None
    supply = d.get("supply")
    if supply is None:
        problems.append(doc.problem(("supply",), "missing: the supply's enable line and setpoint"))
    elif check_mapping(doc, ("supply",), supply, SUPPLY_KEYS) == []:
        enable = supply["enable"]
        e_origin = Origin(doc.file, doc.line(("supply", "enable")), "supply.enable")
        if not PHYSICAL["line"].match(enable):
            problems.append(doc.problem(("supply", "enable"), _bad_physical(enable, "line")))
        setpoint = _setpoint(doc, "supply", supply, SUPPLY_KEYS, problems)
    else:
        problems += check_mapping(doc, ("supply",), supply, SUPPLY_KEYS)
    tank_setpoint = _setpoint(doc, "tank", d.get("tank"), TANK_KEYS, problems)
    load_valve = None
    if "load_valve" in d and isinstance(d["load_valve"], dict):
        load_valve = _analog(doc, ("load_valve",), d["load_valve"], "ao", AO_KEYS, problems)
        if load_valve is not None and sorted((load_valve.low, load_valve.high)) != [0.0, 1.0]:
            problems.append(
                doc.problem(
                    ("load_valve", "scale"),
                    "the load valve scales onto its opening: low 0 (closed) and high 1 (open), "
                    "or the reverse",
                )
            )
    used: dict[str, str] = {}
    wired: list[AnalogWiring | CounterWiring | None] = [
        *channels.values(),
        setpoint,
        tank_setpoint,
        load_valve,
    ]
    for w in wired:
        if w is None:
            continue
        # NI-DAQmx names are case-insensitive: DEV1/ai2 is Dev1/ai2
        other = used.get(w.physical.lower())
        if other:
            problems.append(w.origin.problem(f"{w.physical} is wired to {other} already"))
        used[w.physical.lower()] = w.origin.key
    if enable and any(enable.lower() in map(str.lower, ls) for ls in manifold.values()):
        problems.append(doc.problem(("supply", "enable"), f"{enable} is a manifold line too"))
    if problems:
        raise SpecError(problems)
    daq = d["daq"]
    return RigFile(
        doc.file,
        d["name"],
        daq_kind,
        device=daq["device"],
        max_rate_hz=float(daq.get("max_rate_hz", DAQ_MAX_RATE_HZ)),
        channels=channels,
        manifold=manifold,
        manifold_origin=m_origin,
        supply_enable=enable,
        supply_enable_origin=e_origin,
        supply_setpoint=setpoint,
        tank_setpoint=tank_setpoint,
        load_valve=load_valve,
        hydraulics=dict(d.get("hydraulics") or {}),
        settle_timeout_s=d.get("settle_timeout_s"),
        supply_ramp_bar_per_s=d.get("supply_ramp_bar_per_s"),
    )


def _setpoint(
    doc: Document,
    name: str,
    raw: Any,
    schema: Mapping[str, Key],
    problems: list[Problem],
) -> AnalogWiring | None:
    """``<name>.setpoint``: an analogue output scaled onto 0 … p bar (None when the block
    is absent, or wrong — its problems added)."""
    if raw is None:
        return None
    found = check_mapping(doc, (name,), raw, schema)
    if found:
        problems += found
        return None
    w = _analog(doc, (name, "setpoint"), raw["setpoint"], "ao", AO_KEYS, problems)
    if w is not None and not (w.low >= 0 and w.high > w.low):
        problems.append(
            doc.problem(
                (name, "setpoint", "scale"),
                f"a {name} setpoint scales onto 0 … p bar (low ≥ 0, high above it)",
            )
        )
        return None
    return w


def _bad_physical(name: str, kind: str) -> str:
    example = {
        "ai": "Dev1/ai3",
        "ao": "Dev1/ao0",
        "ctr": "Dev1/ctr0",
        "line": "Dev1/port0/line4",
    }[kind]
    return f"{name!r} is not a physical {kind} channel (write it as {example})"


def _analog(
    doc: Document,
    path: KeyPath,
    raw: Any,
    direction: str,
    schema: Mapping[str, Key],
    problems: list[Problem],
    command: bool = False,
) -> AnalogWiring | None:
    found = check_mapping(doc, path, raw, schema)
    found += [] if found else accuracy_problems(doc, path, raw)
    if found:
        problems += found
        return None
    bad: list[Problem] = []
    if not PHYSICAL[direction].match(raw["physical"]):
        bad.append(doc.problem((*path, "physical"), _bad_physical(raw["physical"], direction)))
    bad += signal_problems(doc, (*path, "signal"), raw["signal"])
    if bad:
        problems += bad
        return None
    signal = SignalRange.from_dict(raw["signal"])
    limit = SIGNAL_LIMIT[signal.kind]
    for end in ("min", "max"):
        if abs(getattr(signal, end)) > limit:
            bad.append(
                doc.problem(
                    (*path, "signal", end),
                    f"{getattr(signal, end):g} {signal.unit} is beyond ±{limit:g} {signal.unit}",
                )
            )
    if command:
        low, high = -1.0, 1.0
    else:
        scale = raw["scale"]
        s_bad = check_mapping(doc, (*path, "scale"), scale, SCALE_KEYS)
        if not s_bad and scale["low"] == scale["high"]:
            s_bad.append(doc.problem((*path, "scale"), "low and high must differ"))
        if s_bad:
            problems += bad + s_bad
            return None
        low, high = float(scale["low"]), float(scale["high"])
        if direction == "ai" and not low < high:
            bad.append(doc.problem((*path, "scale"), f"low {low:g} must be below high {high:g}"))
    bad += span_problems(doc, path, raw, abs(high - low), "rel" if command else "")
    rng = (signal.min, signal.max)
    if "range" in raw:
        r = raw["range"]
        if len(r) != 2 or any(value_problem(x, NUMBER, Range(-limit, limit)) for x in r):
            bad.append(
                doc.problem(
                    (*path, "range"),
                    f"must be [min, max] in {signal.unit}, each within ±{limit:g}, got {r!r}",
                )
            )
        elif not r[0] < r[1]:
            bad.append(doc.problem((*path, "range"), "min must be below max"))
        elif r[0] > signal.min or r[1] < signal.max:
            bad.append(
                doc.problem(
                    (*path, "range"),
                    f"{r[0]:g} … {r[1]:g} {signal.unit} does not hold the signal {signal}",
                )
            )
        else:
            rng = (float(r[0]), float(r[1]))
    shunt = raw.get("shunt_ohm")
    if shunt is not None and signal.kind != "current":
        bad.append(doc.problem((*path, "shunt_ohm"), "a shunt is for a current signal"))
    if bad:
        problems += bad
        return None
    line = doc.line((*path, "physical"))
    return AnalogWiring(
        str(path[-1]) if path[0] == "channels" else dotted(path),
        raw["physical"],
        direction,
        signal,
        low,
        high,
        rng,
        Origin(doc.file, line, dotted((*path, "physical"))),
        terminal=raw.get("terminal", "differential"),
        shunt_ohm=None if shunt is None else float(shunt),
        noise_rms=float(raw.get("noise_rms", 0.0)),
        adc_bits=raw.get("adc_bits", 16),
        **accuracy_fields(raw),
    )


def _counter(
    doc: Document, path: KeyPath, raw: dict[str, Any], problems: list[Problem]
) -> CounterWiring | None:
    found = check_mapping(doc, path, raw, COUNTER_KEYS)
    found += [] if found else accuracy_problems(doc, path, raw)
    if not found and not PHYSICAL["ctr"].match(raw["counter"]):
        found.append(doc.problem((*path, "counter"), _bad_physical(raw["counter"], "ctr")))
    if not found:  # the meter's range is ±max_lpm
        found += span_problems(doc, path, raw, 2 * float(raw["max_lpm"]), "l/min")
    if found:
        problems += found
        return None
    return CounterWiring(
        "flow",
        raw["counter"],
        float(raw["pulses_per_litre"]),
        float(raw["max_lpm"]),
        Origin(doc.file, doc.line((*path, "counter")), dotted((*path, "counter"))),
        window_s=float(raw.get("window_s", 0.01)),
        noise_rms=float(raw.get("noise_rms", 0.0)),
        **accuracy_fields(raw),
    )


def _manifold(
    doc: Document, problems: list[Problem]
) -> tuple[dict[Circuit, tuple[str, ...]], dict[str, Origin]]:
    raw = doc.data.get("manifold")
    if raw is None:
        problems.append(doc.problem(("manifold",), "missing: the digital lines of each circuit"))
        return {}, {}
    schema = {str(c): Key(list) for c in Circuit}
    found = check_mapping(doc, ("manifold",), raw, schema)
    if found:
        problems += found
        return {}, {}
    out: dict[Circuit, tuple[str, ...]] = {}
    origins: dict[str, Origin] = {}
    for name, lines in raw.items():
        path = ("manifold", name)
        ok = True
        for i, line in enumerate(lines):
            if not isinstance(line, str) or not PHYSICAL["line"].match(line):
                problems.append(doc.problem((*path, i), _bad_physical(str(line), "line")))
                ok = False
        if ok and len({line.lower() for line in lines}) != len(lines):  # case-insensitive
            problems.append(doc.problem(path, "a line is named twice"))
            ok = False
        if ok:
            out[Circuit(name)] = tuple(lines)
            origins[dotted(path)] = Origin(doc.file, doc.line(path), dotted(path))
    seen: dict[tuple[str, ...], str] = {}
    for circuit, lines in out.items():
        key = tuple(sorted(line.lower() for line in lines))
        if key in seen:
            problems.append(
                doc.problem(
                    ("manifold", str(circuit)),
                    f"the same lines as {seen[key]}: the circuits could not be told apart",
                )
            )
        seen[key] = str(circuit)
    return out, origins


__all__ = [
    "BENCH_CHANNELS",
    "RIG_ENV",
    "AnalogWiring",
    "CounterWiring",
    "Origin",
    "RigFile",
    "load_rig",
    "rig_path",
]
