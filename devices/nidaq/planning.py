"""What the NI-DAQmx rig can take, from its rig file alone (and the device's own timing
limits once it has been asked): the bench channels an acquisition samples and their
physical channels, the outputs it drives, the circuits the manifold wires, the load
valve, and the rates (:class:`NidaqCapabilities`); the rig file checked against what
the device reports (:func:`device_problems`). Nothing here opens a task."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from core.channels import SENSED, Circuit
from core.yamlspec import Problem

from ..base import FaultCode
from ..capabilities import Capabilities
from ..capabilities import Problem as TakeProblem
from ..rigfile import AnalogWiring, CounterWiring, RigFile

#: the channels an acquisition always samples: the interlocks watch the supply and oil
ALWAYS_SAMPLED = ("p_p", "oil_temp")


# ---- what an acquisition needs (from the rig file alone) ------------------------------------
@dataclass(frozen=True)
class DeviceLimits:
    """What the device reports of its timing: the AI's single- and multi-channel
    maxima, simultaneous sampling, the AO's maximum [Hz]."""

    ai_max_single_chan_rate_hz: float
    ai_max_multi_chan_rate_hz: float
    ai_simultaneous: bool
    ao_max_rate_hz: float
    product: str = ""

    def ai_max_rate_hz(self, channels: int) -> float:
        """The highest AI rate for ``channels`` channels (DAQmx: the single-channel rate,
        or the multi-channel rate divided by the channels of a multiplexed AI)."""
        if self.ai_simultaneous:
            return self.ai_max_multi_chan_rate_hz
        return min(self.ai_max_single_chan_rate_hz, self.ai_max_multi_chan_rate_hz / channels)


@dataclass(frozen=True)
class Needs:
    """What one acquisition takes on this rig: the bench channels sampled and their
    physical AI channels, the counter, the analogue outputs; ``problem`` if it cannot."""

    sampled: tuple[str, ...]
    ai: tuple[str, ...]
    counter: str | None
    ao: tuple[str, ...]
    absent: frozenset[str]
    problem: str | None = None


def acquisition_needs(
    rig: RigFile,
    circuit: Circuit | None,
    rate_hz: float,
    load: bool = False,
    channels: tuple[str, ...] | None = None,
    limits: DeviceLimits | None = None,
) -> Needs:
    """From the rig file alone (and the device's ``limits`` when known): the channels an
    acquisition samples, the outputs it drives, and why it cannot run (unwired channel,
    no lines for the circuit, no load valve, a rate beyond the rig's or the device's)."""
    want = [c for c in (SENSED if channels is None else channels) if c in SENSED]
    want += [c for c in ALWAYS_SAMPLED if c not in want]
    problem = None
    missing = [c for c in want if c not in rig.channels]
    sampled = tuple(c for c in SENSED if c in want and c in rig.channels)
    ai = tuple(
        rig.channels[c].physical for c in sampled if isinstance(rig.channels[c], AnalogWiring)
    )
    counter = (
        rig.channels["flow"].physical
        if isinstance(rig.channels.get("flow"), CounterWiring) and "flow" in sampled
        else None
    )
    ao = [rig.command.physical]
    for held in (rig.supply_setpoint, rig.tank_setpoint):  # held through the acquisition
        if held is not None:
            ao.append(held.physical)
    if load and rig.load_valve is not None:
        ao.append(rig.load_valve.physical)
    if missing and (channels is not None or any(c in ALWAYS_SAMPLED for c in missing)):
        problem = f"{', '.join(missing)} not wired in {rig.path} (channels:)"
    elif circuit is not None and Circuit(circuit) not in rig.manifold:
        problem = f"{rig.path} has no manifold lines for the {circuit} circuit (manifold:)"
    elif load and rig.load_valve is None:
        problem = f"{rig.path} has no load valve (load_valve:)"
    elif not 0 < rate_hz <= rig.max_rate_hz:
        problem = (
            f"{rate_hz:g} Hz is outside the rig's 0 … {rig.max_rate_hz:g} Hz (daq.max_rate_hz)"
        )
    elif limits is not None:
        top = limits.ai_max_rate_hz(max(1, len(ai)))
        if rate_hz > top:
            problem = (
                f"{rate_hz:g} Hz on {len(ai)} AI channels exceeds the device's {top:g} Hz "
                f"({limits.product})"
            )
        elif rate_hz > limits.ao_max_rate_hz:
            problem = f"{rate_hz:g} Hz exceeds the device's AO rate {limits.ao_max_rate_hz:g} Hz"
    absent = frozenset(SENSED) - set(sampled)
    return Needs(sampled, ai, counter, tuple(ao), absent, problem)


def acquisition_problem(
    rig: RigFile, action: Any, limits: DeviceLimits | None = None
) -> str | None:
    """Why this rig cannot take ``action`` (a procedure's acquisition), before anything
    moves; None if it can (see :func:`acquisition_needs`)."""
    return acquisition_needs(
        rig, action.circuit, action.sample_rate_hz, action.load is not None, action.channels, limits
    ).problem


# ---- the rig file against the device ------------------------------------------------------------
def device_limits(device: Any) -> DeviceLimits:
    """The timing limits a nidaqmx ``Device`` reports."""
    return DeviceLimits(
        float(device.ai_max_single_chan_rate),
        float(device.ai_max_multi_chan_rate),
        bool(device.ai_simultaneous_sampling_supported),
        float(device.ao_max_rate),
        str(device.product_type),
    )


def device_problems(rig: RigFile, device: Any) -> list[Problem]:
    """Every way the rig file does not fit the nidaqmx ``device`` (its physical
    channels and ranges, as the device reports them), each at the rig file's key."""
    from nidaqmx.constants import TerminalConfiguration

    found: list[Problem] = []
    name = device.name
    ai = set(device.ai_physical_chans.channel_names)
    ao = set(device.ao_physical_chans.channel_names)
    ci = set(device.ci_physical_chans.channel_names)
    lines = set(device.do_lines.channel_names)
    ai_v = _ranges(device.ai_voltage_rngs)
    ai_i = _ranges(device.ai_current_rngs)
    ao_v = _ranges(device.ao_voltage_rngs)
    ao_i = _ranges(device.ao_current_rngs)
    terms = {
        TerminalConfiguration.DIFF: "differential",
        TerminalConfiguration.RSE: "rse",
        TerminalConfiguration.NRSE: "nrse",
        TerminalConfiguration.PSEUDO_DIFF: "pseudo_differential",
    }
    for w in rig.channels.values():
        if isinstance(w, CounterWiring):
            if w.physical not in ci:
                found.append(w.origin.problem(f"{name} has no counter {w.physical}"))
            continue
        pool = ai if w.direction == "ai" else ao
        if w.physical not in pool:
            kind = "analogue input" if w.direction == "ai" else "analogue output"
            found.append(
                w.origin.problem(f"{name} ({device.product_type}) has no {kind} {w.physical}")
            )
            continue
        found += _range_problems(w, ai_v, ai_i, ao_v, ao_i, device.product_type)
        if w.direction == "ai" and w.terminal != "default":
            have = [terms.get(t) for t in device.ai_physical_chans[w.physical].ai_term_cfgs]
            if w.terminal not in have:
                found.append(
                    w.origin.problem(
                        f"{w.physical} cannot be wired {w.terminal}; it can be "
                        + ", ".join(map(str, have))
                    )
                )
    for out in (rig.supply_setpoint, rig.tank_setpoint, rig.load_valve):
        if out is None:
            continue
        if out.physical not in ao:
            found.append(out.origin.problem(f"{name} has no analogue output {out.physical}"))
        else:
            found += _range_problems(out, ai_v, ai_i, ao_v, ao_i, device.product_type)
    for key, origin in rig.manifold_origin.items():
        circuit = Circuit(key.split(".", 1)[1])
        for line in rig.manifold[circuit]:
            if line not in lines:
                found.append(origin.problem(f"{name} has no digital line {line}"))
    if rig.supply_enable and rig.supply_enable not in lines:
        enable = rig.supply_enable_origin
        assert enable is not None
        found.append(enable.problem(f"{name} has no digital line {rig.supply_enable}"))
    return found


def _ranges(flat: list[float]) -> list[tuple[float, float]]:
    return [(float(flat[i]), float(flat[i + 1])) for i in range(0, len(flat) - 1, 2)]


def _range_problems(
    w: AnalogWiring,
    ai_v: list[tuple[float, float]],
    ai_i: list[tuple[float, float]],
    ao_v: list[tuple[float, float]],
    ao_i: list[tuple[float, float]],
    product: str,
) -> list[Problem]:
    lo, hi = (x * w.si_factor for x in w.range)
    current = w.signal.kind == "current"
    if w.direction == "ai" and current and w.shunt_ohm and not ai_i:
        # measured as the voltage across an external shunt
        lo, hi, pool, what = lo * w.shunt_ohm, hi * w.shunt_ohm, ai_v, "voltage across the shunt"
    elif w.direction == "ai":
        pool, what = (ai_i if current else ai_v), ("current" if current else "voltage")
    else:
        pool, what = (ao_i if current else ao_v), ("current" if current else "voltage")
    unit = "A" if current and "shunt" not in what else "V"
    if not pool:
        verb = "measure" if w.direction == "ai" else "generate"
        hint = " (give shunt_ohm: an external shunt)" if w.direction == "ai" and current else ""
        return [w.origin.problem(f"{product} cannot {verb} {what} on {w.physical}{hint}")]
    if not any(a <= lo + 1e-12 and hi <= b + 1e-12 for a, b in pool):
        have = ", ".join(f"{a:g}…{b:g} {unit}" for a, b in pool)
        return [
            w.origin.problem(
                f"{lo:g} … {hi:g} {unit} ({what}) is beyond every range of {w.physical}: {have}"
            )
        ]
    return []


@dataclass(frozen=True)
class NidaqCapabilities(Capabilities):
    """The NI-DAQmx rig of ``rig`` (and, once the device has said, its ``limits``): the
    circuits its manifold wires, its load valve, the rig file's top rate and the
    device's for the channels sampled, and everything wired that an acquisition needs."""

    kind: str = "nidaq"
    rig: RigFile | None = None
    limits: DeviceLimits | None = None
    circuits: frozenset[Circuit] = field(default_factory=frozenset)
    load_valve: bool = False

    @classmethod
    def of(cls, rig: RigFile, limits: DeviceLimits | None = None) -> NidaqCapabilities:
        top = rig.max_rate_hz
        if limits is not None:
            top = min(top, limits.ao_max_rate_hz, limits.ai_max_rate_hz(1))
        return cls(
            max_rate_hz=top,
            rig=rig,
            limits=limits,
            circuits=frozenset(rig.manifold),
            load_valve=rig.load_valve is not None,
            tank_pressure=rig.tank_setpoint is not None,
        )

    def rate_limit_hz(self, channels: int) -> float:
        """The device's AI rate for ``channels`` inputs (0: every analogue input wired),
        within the rig file's top rate."""
        if self.limits is None or self.rig is None:
            return self.max_rate_hz
        wired = [w for w in self.rig.channels.values() if isinstance(w, AnalogWiring)]
        n = channels or sum(1 for w in wired if w.direction == "ai")
        return min(self.max_rate_hz, self.limits.ai_max_rate_hz(max(1, n)))

    def take_problem(
        self,
        duration_s: float,
        rate_hz: float,
        load: object | None = None,
        channels: tuple[str, ...] | None = None,
    ) -> TakeProblem | None:
        """Everything the rig file (and the card, once asked) says of an acquisition:
        the channels wired, the load valve, the rig's and the card's rates for the
        channels sampled (:func:`acquisition_needs`)."""
        assert self.rig is not None
        needs = acquisition_needs(self.rig, None, rate_hz, load is not None, channels, self.limits)
        if needs.problem is None:
            return None
        code = FaultCode.RATE if "Hz" in needs.problem else FaultCode.RIG
        return TakeProblem(code, needs.problem)
