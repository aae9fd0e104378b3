"""What a procedure is (docs/architecture.md §7): one object that owns everything about
one measurement — its recipe parameters and their checks, its plan (what the rig does,
with its exact duration known before it runs), its evaluation (recordings →
characteristics), each characteristic's readable name, unit and definition, the
catalogue figure it is compared with, what the operator UI shows live, and its plots.

``bench`` (recipe checks, runner, report, UI, characterize) asks the procedure and names
none. Procedures see the rig only through :mod:`devices.base` (the protocol); they never
import a concrete device. A new procedure is one module in this package defining
``PROCEDURE``, an instance of a :class:`Procedure` subclass; it is found by discovery.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np

from core.channels import SENSED
from core.validate import PERCENT, Range, positive
from devices.base import Circuit, Recording, record
from devices.protocols import Device
from devices.waveforms import Waveform, closed_cycles

# ---- plans --------------------------------------------------------------------------------


#: what a dynamic test samples: the command, both outputs (spool and flow) and the port
#: pressures — a buffering DAQ's 20 kHz go to these, not to every channel
DYNAMIC_CHANNELS = ("command", "spool", "flow", "p_a", "p_b")


@dataclass(frozen=True)
class Action:
    """One acquisition: connect ``circuit`` at ``supply_pressure_bar`` and play
    ``waveform`` at ``sample_rate_hz``; ``load``: the opening (0 closed … 1 open) of the
    rig's load restriction over the acquisition, for the load circuit; ``channels``: what
    the evaluation needs (None: every channel) — a DAQ that buffers samples at high rates
    takes only these (and the supply, for the interlocks)."""

    circuit: Circuit
    supply_pressure_bar: float
    waveform: Waveform
    sample_rate_hz: float
    label: str = ""
    load: Waveform | None = None
    channels: tuple[str, ...] | None = None
    #: the tank (return) pressure the rig sets for it (None: as the rig has it)
    tank_pressure_bar: float | None = None

    @property
    def duration_s(self) -> float:
        return self.waveform.duration_s


@dataclass
class Plan:
    """The actions of one procedure step, with the parameters they came from."""

    procedure: str
    params: dict[str, Any]
    actions: list[Action]

    @property
    def duration_s(self) -> float:
        """Exact acquisition time (configure/settling not included)."""
        return sum(a.duration_s for a in self.actions)


@dataclass(frozen=True)
class ValveInfo:
    """What an evaluation needs to know of the valve: rated figures and, for the
    ``nominal: catalogue`` limits and automatic sweep ranges, its catalogue figures."""

    rated_flow_lpm: float = 40.0
    rated_dp_bar: float = 70.0
    max_pressure_bar: float = 350.0
    figures: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_catalogue(cls, vf: Any) -> ValveInfo:
        """From a :class:`twin.catalogue.ValveFile`."""
        return cls(
            float(vf.figures["rated_flow_lpm"]),
            float(vf.figures["rated_dp_bar"]),
            float(vf.figures["max_pressure_bar"]),
            dict(vf.figures),
        )

    def figure(self, key: str) -> float | None:
        """A numeric catalogue figure, or None when the catalogue gives none."""
        v = self.figures.get(key)
        return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None

    def bode(self, amplitude_pct: float | None = None) -> list[dict[str, Any]]:
        rows = self.figures.get("frequency_response", []) or []
        if amplitude_pct is None:
            return list(rows)
        return [r for r in rows if math.isclose(r["amplitude_pct"], amplitude_pct)]

    def second_order(self) -> tuple[float, float] | None:
        """(f_n [Hz], ξ) of the spool's second-order term from the catalogue's
        smallest-amplitude Bode figures: f_n = f_−90, ξ from f_−3dB/f_−90 (0.7 without
        an f_−3dB); None when the catalogue gives no f_−90."""
        from twin.catalogue import damping_from_ratio

        rows = sorted(self.bode(), key=lambda r: r["amplitude_pct"])
        if not rows or not rows[0].get("f_minus90deg_hz"):
            return None
        f90 = float(rows[0]["f_minus90deg_hz"])
        f3 = rows[0].get("f_minus3db_hz")
        try:
            xi = damping_from_ratio(float(f3) / f90) if f3 else 0.7
        except ValueError:
            xi = 0.7
        return f90, xi

    def spool_lag_s(self) -> float:
        """Small-signal lag of the spool behind its command [s], ``2ξ/ω_n`` of the
        second-order term (its low-frequency phase delay, :meth:`second_order`); 0 when
        the catalogue gives none."""
        term = self.second_order()
        return 0.0 if term is None else 2 * term[1] / (2 * math.pi * term[0])

    def steps(self, amplitude_pct: float | None = None) -> list[dict[str, Any]]:
        rows = self.figures.get("step_response", []) or []
        if amplitude_pct is None:
            return list(rows)
        return [r for r in rows if math.isclose(r["amplitude_pct"], amplitude_pct)]


# ---- the sources definitions follow --------------------------------------------------------

#: Citations, each as far as a public source confirms it (docs/architecture.md §7): the
#: public table of contents of ISO 10770-1:2009 and its national adoptions (clause 6 the
#: instrument accuracy, clause 7 the electrical tests — for valves without integrated
#: electronics —, clause 8 the performance tests; no subclause is cited; ISO 10770-1 is
#: the part for four-port servo and proportional valves, ISO 10770-2 the three-port
#: part), the terms of SAE ARP490, manufacturers' public technical notes (Moog's
#: servovalve terminology), DIN 24311's terms as the HAWE fluid lexicon states them, and
#: IEC 60050-351 (IEV) for the control-engineering terms of a step response.
ISO_PERFORMANCE = "ISO 10770-1:2009, clause 8 (performance tests)"
ISO_ELECTRICAL = (
    "ISO 10770-1:2009, clause 7 (electrical tests, valves without integrated electronics)"
)
ARP490 = "SAE ARP490"
MOOG_TERMS = "Moog servovalve terminology"
DIN_24311 = "DIN 24311 (HAWE fluid lexicon)"
IEV_351 = "IEC 60050-351 (IEV)"
OURS = "ValveBench's own"


# ---- results ------------------------------------------------------------------------------


@dataclass
class Result:
    """Characteristics (flat, unit-suffixed names; None = could not be determined, with
    the reason in ``notes``), plus curves for the report."""

    procedure: str
    characteristics: dict[str, float | None] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)
    curves: dict[str, Any] = field(default_factory=dict)
    #: standard uncertainties the evaluation knows of its own method (an interpolation
    #: between measured points), by characteristic, same unit: the re-evaluating Monte
    #: Carlo cannot see them (procedures.uncertainty adds them)
    method_u: dict[str, float] = field(default_factory=dict)

    def missing(self, name: str, why: str) -> None:
        self.characteristics[name] = None
        self.notes[name] = why

    def set(self, name: str, value: float | None, why_missing: str = "not determined") -> None:
        if value is None or not np.isfinite(value):
            self.missing(name, why_missing)
        else:
            self.characteristics[name] = float(value)

    def all_missing(self, names: Sequence[str], why: str) -> Result:
        for n in names:
            self.missing(n, why)
        return self


@dataclass(frozen=True)
class Characteristic:
    """One thing a procedure measures: its flat ``name`` (unit-suffixed, per amplitude
    ``_a<A>``), a readable ``title``, the ``unit`` it prints with, its ``definition``
    (the procedure's own wording), the ISO ``clause`` and the ``resolution`` a report
    shows it to. ``quantity`` and ``amplitude_pct`` split per-amplitude names."""

    name: str
    title: str
    unit: str
    definition: str
    clause: str = ""
    resolution: float = 0.01
    quantity: str = ""
    amplitude_pct: float | None = None
    #: where the definition departs from the source it cites ("" where it does not)
    departs: str = ""
    #: whether a measurement uncertainty belongs to it (not to a sign or a location)
    has_uncertainty: bool = True

    @property
    def source(self) -> str:
        """The source the definition follows (the citation)."""
        return self.clause


def amp_suffix(amplitude_pct: float) -> str:
    """Per-amplitude suffix: 5 → ``_a5``, 2.5 → ``_a2.5``, 100 → ``_a100``."""
    return f"_a{amplitude_pct:g}"


@dataclass(frozen=True)
class Quantity:
    """A characteristic before it is named for its amplitude (or supply)."""

    key: str
    title: str
    unit: str
    definition: str
    resolution: float = 0.01
    #: the source this quantity's definition follows, where it is not the procedure's
    source: str = ""
    #: where the definition departs from its source ("" where it does not)
    departs: str = ""
    #: whether a measurement uncertainty belongs to it (not to a sign or a location)
    has_uncertainty: bool = True

    def at_pressure(self, clause: str, bar: float) -> Characteristic:
        """The characteristic at one supply pressure (a key ending ``_p``) or tank
        pressure (``_t``): ``<key><bar>``, e.g. ``null_bias_pct_p70``."""
        where = "tank pressure" if self.key.endswith("_t") else "supply"
        return dataclasses.replace(
            self.at(clause), name=f"{self.key}{bar:g}", title=f"{self.title} at {bar:g} bar {where}"
        )

    def at(self, clause: str, amplitude_pct: float | None = None) -> Characteristic:
        name = self.key if amplitude_pct is None else self.key + amp_suffix(amplitude_pct)
        title = self.title if amplitude_pct is None else f"{self.title} at ±{amplitude_pct:g} %"
        return Characteristic(
            name,
            title,
            self.unit,
            self.definition,
            self.source or clause,
            self.resolution,
            self.key,
            amplitude_pct,
            self.departs,
            self.has_uncertainty,
        )


# ---- what a measured step tells the fit of the valve's twin ------------------------------


class RecordedStep(Protocol):
    """A step as a run record holds it (:class:`bench.record.StepRecord` is one)."""

    @property
    def index(self) -> int: ...
    @property
    def procedure(self) -> str: ...
    @property
    def characteristics(self) -> dict[str, float | None]: ...
    @property
    def params(self) -> dict[str, Any]: ...
    @property
    def supply_pressure_bar(self) -> float | None: ...

    def value(self, name: str) -> float | None: ...


@dataclass
class FitEvidence:
    """What one measured step tells ``bench twin fit`` (docs/architecture.md §11).

    ``values``: static figures the step measured, by the fit's names
    (``rated_flow_pos``, ``rated_flow_neg``, ``hysteresis_pct``, ``null_bias_pct``,
    ``threshold_pct``, ``tank_null``, ``tank_full``, ``leak_supply``); ``fallback``:
    figures used only where no step measured them itself (the pressure test's null bias
    beside a flow test's); ``steps``/``bodes``: raw step responses and frequency responses
    of the spool for the identification of f_n, ξ and stroke time; ``gain_lines``: the
    flow curve's gain lines (slope, intercept) per side for the lap, measured at
    ``supply_bar``; ``twin_gain_lines``: the same lines as the procedure reads them off the
    twin of given parameters at a supply [bar] (``{"pos": [slope, intercept], "neg": …}``,
    slopes in l/min per %, intercepts in % of rated signal; None where the twin's curve
    has none) — what the fit inverts for the lap that shows the measured intercepts;
    ``uncertainty``: standard uncertainties the evaluation states of its own figures;
    ``figures``: catalogue-style figures (``step_response``, ``frequency_response``) for
    the fitted valve file."""

    values: dict[str, float] = field(default_factory=dict)
    fallback: dict[str, float] = field(default_factory=dict)
    steps: list[Any] = field(default_factory=list)
    bodes: list[Any] = field(default_factory=list)
    gain_lines: dict[str, Any] | None = None
    supply_bar: float | None = None
    twin_gain_lines: Callable[[Any, float], Mapping[str, Any] | None] | None = None
    uncertainty: dict[str, float] = field(default_factory=dict)
    figures: dict[str, list[dict[str, float]]] = field(default_factory=dict)


#: the raw columns of a step's acquisitions, as the record reads them (``t`` and channels)
Columns = Mapping[str, np.ndarray]


# ---- parameters ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Param:
    """A recipe parameter of a procedure: type(s), default, and a check that returns an
    error message or None (a :class:`~core.validate.Range` is one)."""

    types: tuple[type, ...]
    default: Any
    check: Callable[[Any], str | None] | None = None
    doc: str = ""


def with_defaults(params: Mapping[str, Any], spec: Mapping[str, Param]) -> dict[str, Any]:
    out = {k: p.default for k, p in spec.items()}
    out.update(params)
    return out


def positive_or_auto(unit: str) -> Callable[[Any], str | None]:
    """A positive finite number, or ``"auto"`` (the procedure chooses)."""
    rng = positive(unit)

    def check(x: Any) -> str | None:
        if x == "auto":
            return None
        bad = rng.problem(x)
        return None if bad is None else f"{bad} (or 'auto')"

    return check


def number_list(rng: Range, most: int, what: str = "value") -> Callable[[Any], str | None]:
    """A list of 1 … ``most`` numbers, each in ``rng``."""

    def check(xs: Any) -> str | None:
        if not xs:
            return f"needs at least one {what}"
        if len(xs) > most:
            return f"{len(xs)} {what}s; at most {most}"
        for x in xs:
            bad = rng.problem(x)
            if bad:
                return f"{what} {x!r}: {bad}"
        return None

    return check


#: a list of 1 … 12 amplitudes, each 0 < A ≤ 100 %
AMPLITUDES = number_list(PERCENT, 12, "amplitude")


def output_param() -> Param:
    """The measured channel of a dynamic procedure: spool position or flow."""
    return Param(
        (str,),
        "spool",
        lambda x: None if x in ("spool", "flow") else f"{x!r} is not spool or flow",
        "measured channel",
    )


def rate_param(default: float) -> Param:
    return Param(
        (int, float), default, Range(0, 100_000, low_open=True, unit="Hz"), "acquisition rate"
    )


# ---- what the operator UI shows -----------------------------------------------------------


@dataclass(frozen=True)
class LiveView:
    """The live plot of a procedure in the operator UI. ``kind="xy"``: the ``series``
    channels over ``x`` as samples arrive (``scale`` multiplies, e.g. 100 for relative
    channels in %); ``kind="bode"``: the amplitude ratio of ``y`` to the command for each
    sine acquisition, over its frequency."""

    kind: str = "xy"
    x: str = "command"
    series: tuple[str, ...] = ("flow",)
    title: str = ""
    scale: Mapping[str, float] = field(default_factory=lambda: {"command": 100, "spool": 100})


# ---- the procedure ------------------------------------------------------------------------


class Procedure:
    """A measurement procedure. Subclasses set the class attributes and implement
    :meth:`quantities` (or :meth:`characteristics`), :meth:`plan` and :meth:`evaluate`;
    the rest has defaults."""

    #: recipe name of the procedure
    name: ClassVar[str]
    #: readable name
    title: ClassVar[str]
    #: the source its definitions follow unless a quantity names its own (see the
    #: citations above: only what a public source confirms)
    clause: ClassVar[str] = ISO_PERFORMANCE
    #: the circuit its acquisitions use
    circuit: ClassVar[Circuit]
    #: recipe parameters and their checks
    params: ClassVar[Mapping[str, Param]] = {}
    #: what the operator UI draws live
    live: ClassVar[LiveView] = LiveView()
    #: quantities ``bench twin characterize`` sets beside their catalogue figures
    compared: ClassVar[tuple[str, ...]] = ()
    #: what it measures (characteristics without amplitude)
    quantity_list: ClassVar[Sequence[Quantity]] = ()
    #: the recorded channels its evaluation reads (the command included): what the
    #: uncertainty analysis perturbs (procedures.uncertainty)
    reads: ClassVar[tuple[str, ...]] = ("command", *SENSED)
    #: quantities (keys) that are a maximum over noisy values, which noise biases high:
    #: their noise bias is corrected in the value (procedures.uncertainty)
    noise_biased: ClassVar[tuple[str, ...]] = ()
    #: quantities (keys) that are an absolute value or a maximum bounded below by 0 (a
    #: fold): near 0 they are stated as a bound, never ± U
    folded: ClassVar[tuple[str, ...]] = ()

    def channels_read(self, params: Mapping[str, Any]) -> tuple[str, ...]:
        """The channels a step with ``params`` evaluates (default :attr:`reads`; the
        dynamic procedures read the command and their ``output``)."""
        if "output" in params and "output" in self.params:
            return ("command", str(params["output"]))
        return self.reads

    def evaluated(
        self, recordings: Sequence[Recording], params: Mapping[str, Any]
    ) -> list[Recording]:
        """The part of ``recordings`` the evaluation reads — its channels
        (:meth:`channels_read`) over the samples it uses — which evaluates as the whole
        does: what the uncertainty analysis perturbs and re-evaluates."""
        read = set(self.channels_read(params))
        return [
            dataclasses.replace(r, data={c: v for c, v in r.data.items() if c in read})
            for r in recordings
        ]

    # -- description
    def quantities(self) -> list[Quantity]:
        """The quantities it measures (characteristics without amplitude)."""
        return list(self.quantity_list)

    def characteristics(self, params: Mapping[str, Any]) -> list[Characteristic]:
        """Every characteristic a step with ``params`` produces, in order."""
        return [q.at(self.clause) for q in self.quantities()]

    def characteristic_names(self, params: Mapping[str, Any]) -> list[str]:
        return [c.name for c in self.characteristics(with_defaults(params, self.params))]

    def describe(self, name: str, params: Mapping[str, Any] | None = None) -> Characteristic | None:
        """The definition of characteristic ``name`` (None if this procedure has none):
        from the step's characteristics, or for a name of an amplitude (``_a<A>``) or a
        supply (``_p<bar>``) the parameters do not list, from its quantity."""
        for c in self.characteristics(with_defaults(params or {}, self.params)):
            if c.name == name:
                return c
        for q in self.quantities():
            rest = name[len(q.key) :] if name.startswith(q.key) else None
            if rest is None:
                continue
            if rest == "":  # a quantity the step's parameters do not list
                return q.at(self.clause)
            if rest.startswith("_a"):
                try:
                    return q.at(self.clause, float(rest[2:]))
                except ValueError:
                    continue
            if rest and q.key.endswith(("_p", "_t")):
                try:
                    return q.at_pressure(self.clause, float(rest))
                except ValueError:
                    continue
        return None

    def catalogue_figure(self, name: str, valve: ValveInfo, supply_bar: float) -> float | None:
        """The catalogue figure characteristic ``name`` is compared with under
        ``nominal: catalogue`` (None: the catalogue gives none)."""
        return None

    def resolve(self, params: Mapping[str, Any], supply_bar: float) -> dict[str, Any]:
        """A step's parameters with the defaults filled in and anything ``auto`` that
        depends on the step's supply decided (its characteristics' names may)."""
        return with_defaults(params, self.params)

    def true_value(self, name: str, params: Any, supply_bar: float) -> float | None:
        """What characteristic ``name`` truly is for a twin of ``params``
        (:class:`twin.params.ValveParams`) at ``supply_bar``: from the parameters' meaning
        for static ones, the twin's own noise-free figures for dynamic ones; None where
        the procedure defines no truth (a campaign then reports the characteristic
        without verdicts)."""
        return None

    # -- checks
    def check(
        self, params: Mapping[str, Any], valve: ValveInfo, max_rate_hz: float
    ) -> list[tuple[str, str]]:
        """Problems of a step's parameters together, as (key, message): what a single
        parameter's check cannot see (ranges against each other, the device's rate)."""
        rate = params.get("sample_rate_hz")
        if isinstance(rate, int | float) and rate > max_rate_hz:
            return [("sample_rate_hz", f"{rate:g} Hz exceeds the DAQ's {max_rate_hz:g} Hz")]
        return []

    def rig_problems(self, params: Mapping[str, Any], rig: Any) -> list[tuple[str, str]]:
        """Problems of a step's parameters on this bench (``rig``: the
        :class:`devices.rig.RigProfile`): what its instruments cannot follow. Default:
        none."""
        return []

    def rate_hint(self, max_rate_hz: float) -> str:
        """How to make this procedure fit a device of ``max_rate_hz``."""
        return f"set sample_rate_hz <= {max_rate_hz:g}"

    # -- the measurement
    def plan(self, params: Mapping[str, Any], valve: ValveInfo, supply_bar: float) -> Plan:
        raise NotImplementedError

    def evaluate(self, recordings: Sequence[Recording], plan: Plan, valve: ValveInfo) -> Result:
        raise NotImplementedError

    # -- reports and the catalogue comparison
    def plots(
        self, curves: Mapping[str, Any], valve: ValveInfo, checks: Sequence[Any]
    ) -> list[str]:
        """SVG plots of a step's curves, with what was checked drawn (limits, catalogue
        figures). Default: none."""
        return []

    def catalogue_comparison(self, valve: ValveInfo) -> dict[str, Any] | None:
        """Parameters that measure this valve's catalogue figures on the twin (``bench
        twin characterize``), or None when it has none to compare."""
        return None

    def tested_interval(
        self, name: str, value: float, params: Mapping[str, Any]
    ) -> tuple[float, float] | None:
        """For a characteristic whose value is one of the levels the step tested (a
        discrete result, censored at the smallest level), the interval of true values that
        give it, [low, high]; None for a continuous result (the default). Its uncertainty
        is stated as that interval, never ± U (procedures.uncertainty)."""
        return None

    # -- the twin of one valve
    def fit_evidence(
        self,
        step: RecordedStep,
        curves: Mapping[str, Any],
        recordings: Callable[[], Iterable[Columns]],
        label: str,
    ) -> FitEvidence | None:
        """What this recorded step tells the fit of the valve's twin (None: nothing).
        ``curves``: the step's curves as evaluated; ``recordings()``: its completed
        acquisitions' raw columns; ``label``: where the evidence comes from, for the
        fitted file's sources."""
        return None

    def __repr__(self) -> str:
        return f"<procedure {self.name}>"


def run(
    proc: Procedure, params: Mapping[str, Any], device: Device, valve: ValveInfo, supply_bar: float
) -> Result:
    """Plan, acquire every action and evaluate. The simple runner behind ``bench twin
    characterize``; the sequencer (bench) adds states, pause/abort, interlocks and
    records."""
    plan = proc.plan(with_defaults(params, proc.params), valve, supply_bar)
    return proc.evaluate(acquire(plan, device), plan, valve)


def acquire(plan: Plan, device: Device) -> list[Recording]:
    """Every action of ``plan`` recorded on ``device`` (configured whenever the circuit or
    a pressure changes), in order."""
    recs: list[Recording] = []
    current = None
    for a in plan.actions:
        if current != (a.circuit, a.supply_pressure_bar, a.tank_pressure_bar):
            device.configure(a.circuit, a.supply_pressure_bar, a.tank_pressure_bar)
            current = (a.circuit, a.supply_pressure_bar, a.tank_pressure_bar)
        recs.append(
            record(
                device, a.waveform, a.sample_rate_hz, str(a.circuit), a.supply_pressure_bar, a.load
            )
        )
    return recs


def has_command_dac(rec: Recording) -> bool:
    """Whether a DAC drove the valve with the recorded command (held for a sample
    period each): false for a digital valve, whose recorded command is the setpoint it
    held, from the instant it held it (``device["command_dac"]`` false)."""
    return not (isinstance(rec.device, dict) and rec.device.get("command_dac", True) is False)


def held_edge(rec: Recording, hold_s: float) -> Callable[[np.ndarray, float], float]:
    """For a digital valve (no DAC: the recorded command is the setpoint it held, from
    the instant it held it): the edge of a level planned at ``planned_s`` is the first
    sample at or after it where the recorded command has moved past half the way to
    the new level (its value 0.9 of a hold, ``hold_s``, after the plan: the level's own
    for a valve up to 0.9 of a hold late) — when the valve took the step, a SYNC period
    or more after the plan (the planned instant where it never does, or past the
    end)."""
    u = np.asarray(rec["command"], float)

    def edge(t: np.ndarray, planned_s: float) -> float:
        k0 = int(np.searchsorted(t, planned_s * (1 - 1e-9) - 1e-12))
        if k0 == 0 or k0 >= t.size:
            return float(planned_s)
        before = u[k0 - 1]
        after = u[min(t.size - 1, int(np.searchsorted(t, planned_s + 0.9 * hold_s)))]
        if not abs(after - before) > 0:
            return float(planned_s)
        moved = np.flatnonzero(np.abs(u[k0:] - before) > 0.5 * abs(after - before))
        return float(t[k0 + moved[0]]) if moved.size else float(planned_s)

    return edge


def dac_delay_s(rec: Recording) -> float:
    """The command DAC's delay [s]: each sample is held for a sample period T, so a
    slowly varying command reaches the valve T/2 late (the hold's half-sample delay).
    0 where no DAC drives the valve (``device["command_dac"]`` false: a digital valve
    whose recorded command is the setpoint it held, from the instant it held it)."""
    if not has_command_dac(rec):
        return 0.0
    return 0.5 / rec.sample_rate_hz if rec.sample_rate_hz > 0 else 0.0


def chain_lag_s(rec: Recording, valve: ValveInfo) -> float:
    """The measuring chain's lag of the flow behind the command [s]: the command DAC's
    half-sample delay (:func:`dac_delay_s`), the spool's small-signal lag
    (:meth:`ValveInfo.spool_lag_s`) and the flow meter's time constant from the rig's
    description (0 where the rig does not state it)."""
    dev = rec.device if isinstance(rec.device, dict) else {}
    # a composed device (a digital valve's rig) describes its rig in its DAQ's description
    rig = dev.get("rig") or (dev.get("daq") or {}).get("rig") or {}
    meter_s = float(rig.get("meter_lag_ms", 0.0) or 0.0) * 1e-3
    return dac_delay_s(rec) + valve.spool_lag_s() + meter_s


#: the window over which a command's movement is judged against its sweep's [s]: two
#: SYNC periods of a digital valve's 10 ms setpoint stream
JUMP_WINDOW_S = 0.02
#: a movement this many times the sweep's typical one in the window is a jump
JUMP_FACTOR = 3.0


def quasi_static(rec: Recording, settle_s: float) -> np.ndarray:
    """Which samples of a slow sweep are quasi-static (ISO 10770-1's slow cycle: the
    signal varied slowly enough that the valve's dynamics do not show): all, except
    ``settle_s`` from each jump of the recorded command — a movement over
    :data:`JUMP_WINDOW_S` more than :data:`JUMP_FACTOR` times the sweep's typical one
    there (the median of the moving samples'). A smooth or finely stepped command has
    none; a digital valve that took its setpoints late (its stream held, then caught
    up at once) has one where it caught up, and its step response there is not a
    point of the static characteristic."""
    u = np.asarray(rec["command"], float)
    ok = np.ones(u.size, bool)
    m = max(1, round(JUMP_WINDOW_S * rec.sample_rate_hz))
    if u.size <= m or not settle_s > 0:
        return ok
    d = np.abs(u[m:] - u[:-m])
    moving = d[d > 0]
    if not moving.size:
        return ok
    jumps = np.flatnonzero(d > JUMP_FACTOR * float(np.median(moving))) + m
    n_settle = max(1, round(settle_s * rec.sample_rate_hz))
    for j in jumps:  # from the window's start, where the jump may have begun
        ok[max(0, j - m) : j + n_settle] = False
    return ok


def command_seen(rec: Recording, tau_s: float) -> np.ndarray:
    """The recorded command as the measuring chain's output sees it, a chain of lag
    ``tau_s`` behind it: a DAC's finely stepped command shifted by ``tau_s`` (a lag is a
    delay on a slow sweep); a digital valve's, whose setpoint moves in stairs of a SYNC
    period (coarse against the lag: the flow settles on each stair), passed through a
    first-order lag of ``tau_s``, exact for the held stairs (each sample's value held
    until the next: y[n] = a·y[n−1] + (1 − a)·u[n−1], a = e^(−dt/τ)). The shift would
    pair the flow's moves after each stair with the stair before it and read the loop
    narrower by up to a stair."""
    u = np.asarray(rec["command"], float)
    if has_command_dac(rec) or not tau_s > 0 or u.size < 2:
        shifted: np.ndarray = np.interp(rec.t - tau_s, rec.t, u)
        return shifted
    from scipy.signal import lfilter

    a = math.exp(-1.0 / (rec.sample_rate_hz * tau_s))
    y0 = u[0]
    out: np.ndarray = lfilter([0.0, 1.0 - a], [1.0, -a], u - y0) + y0
    return out


class PerAmplitude(Procedure):
    """A procedure that measures each of its quantities at every amplitude of its
    ``amplitudes_pct`` parameter, named ``<quantity>_a<A>``."""

    def characteristics(self, params: Mapping[str, Any]) -> list[Characteristic]:
        p = with_defaults(params, self.params)
        return [q.at(self.clause, a) for a in p["amplitudes_pct"] for q in self.quantities()]


def ramp_params(amplitude_pct: float, sample_rate_hz: float) -> dict[str, Param]:
    """The parameters of a slow-triangle procedure (flow, pressure, leakage)."""
    return {
        "amplitude_pct": Param(
            (int, float), amplitude_pct, PERCENT, "ramp amplitude, % of rated signal"
        ),
        "ramp_time_s": Param(
            (int, float), 20, Range(0, None, low_open=True, unit="s"), "one sweep from −A to +A"
        ),
        "sample_rate_hz": rate_param(sample_rate_hz),
    }


class RampProcedure(Procedure):
    """Whole slow cycles of a loop in the procedure's circuit (flow, pressure, leakage):
    0 → +A quickly, then +A → −A → +A ``cycles`` times (``ramp_time_s`` per sweep from −A
    to +A), then back to 0 (:func:`devices.waveforms.closed_cycles`); the evaluation uses
    the slow cycles only (:meth:`slow_cycles`)."""

    @staticmethod
    def approach_s(params: Mapping[str, Any]) -> float:
        """The quick approach to +A (and the return to 0) [s]: an eighth of a sweep, at
        least 0.5 s (the spool follows at a fraction of its velocity limit)."""
        return max(0.5, float(params["ramp_time_s"]) / 8)

    def plan(self, params: Mapping[str, Any], valve: ValveInfo, supply_bar: float) -> Plan:
        p = with_defaults(params, self.params)
        wave = closed_cycles(
            p["amplitude_pct"] / 100, p["ramp_time_s"], int(p.get("cycles", 1)), self.approach_s(p)
        )
        action = Action(self.circuit, supply_bar, wave, p["sample_rate_hz"], "ramp")
        return Plan(self.name, p, [action])

    def over_command(
        self, curves: Mapping[str, Any], key: str, label: str, ylabel: str
    ) -> list[str]:
        """The plot of ``curves[key]`` over the command (``curves["u"]``), or none."""
        if "u" not in curves or key not in curves:
            return []
        from . import plots

        return [
            plots.xy(
                [(np.array(curves["u"]), np.array(curves[key]), label)],
                "command [% of rated signal]",
                ylabel,
                self.title,
            )
        ]

    def evaluated(
        self, recordings: Sequence[Recording], params: Mapping[str, Any]
    ) -> list[Recording]:
        """As :meth:`Procedure.evaluated`, the first recording's slow cycles alone."""
        recs = super().evaluated(recordings, params)
        return [self.slow_cycles(recs[0], params), *recs[1:]] if recs else recs

    def slow_cycles(self, rec: Recording, params: Mapping[str, Any]) -> Recording:
        """The recording's slow cycles alone (the approach and the return left out)."""
        t0 = self.approach_s(params)
        t1 = t0 + 2 * int(params.get("cycles", 1)) * params["ramp_time_s"]
        return rec.where((rec.t >= t0 - 1e-9) & (rec.t <= t1 + 1e-9))
