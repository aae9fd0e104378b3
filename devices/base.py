"""What every device is made of (docs/architecture.md §2): the value types of the
:class:`~devices.protocols.Device` protocol (chunks, recordings, samples, health,
faults), the :class:`BaseDevice` template every implementation builds on — the embedded
twin (:mod:`devices.twin`), the CAN DAQ (:mod:`devices.can`) — and the helpers that
collect an acquisition.

The channels and their units are :mod:`core.channels`.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from types import TracebackType
from typing import TYPE_CHECKING, Any, ClassVar, Self

import numpy as np

from core.channels import CHANNELS, DAQ_MAX_RATE_HZ, UNITS, Circuit

from .capabilities import Capabilities
from .waveforms import Waveform

if TYPE_CHECKING:
    from .protocols import Device

__all__ = [
    "CHANNELS",
    "DAQ_MAX_RATE_HZ",
    "HEARTBEAT_LIMIT_S",
    "UNITS",
    "BaseDevice",
    "Chunk",
    "Circuit",
    "Collector",
    "DeviceFault",
    "FaultCode",
    "Health",
    "Recording",
    "Sample",
    "record",
    "supply_reached",
]


class FaultCode(enum.StrEnum):
    """What kind of fault a :class:`DeviceFault` is, for code that reacts to it (a person
    reads its ``reason``). The value is the text records and JSON carry."""

    FAULT = "fault"  #: unspecified
    CLOSED = "closed"  #: the device is not open
    NO_ANSWER = "no_answer"  #: the DAQ (or its server) does not answer: stale heartbeat
    NO_DRIVER = "no_driver"  #: no driver for the device on this machine
    BUS = "bus"  #: the bus cannot be opened, or a send fails
    DAQ_FAULT = "daq_fault"  #: the DAQ reports fault bits
    NOT_CONFIGURED = "not_configured"  #: acquire before configure
    NOT_SETTLED = "not_settled"  #: the pressures never settled
    SUPPLY = "supply"  #: the supply does not reach its setpoint
    CIRCUIT = "circuit"  #: the rig has no such circuit, load valve or tank setpoint
    RATE = "rate"  #: a sample rate the device cannot take
    BUFFER = "buffer"  #: an acquisition larger than the DAQ's buffer
    RIG = "rig"  #: the rig file's wiring cannot take the acquisition
    SEQUENCE = "sequence"  #: frames lost or out of order
    TRANSFER = "transfer"  #: a buffered transfer that cannot be completed
    RANGE = "range"  #: a reading at the end of its signal's range
    DAQMX = "daqmx"  #: an NI-DAQmx error; its number is :attr:`DeviceFault.daqmx_code`
    VALVE = "valve"  #: a digital valve reports a fault (emergency, FAULT state) or refuses


class DeviceFault(Exception):
    """The rig reports (or the driver detects) a fault; ``reason`` is for a person,
    ``code`` for code; ``daqmx_code`` the NI-DAQmx error number of a
    :attr:`FaultCode.DAQMX`."""

    def __init__(
        self, reason: str, code: FaultCode = FaultCode.FAULT, daqmx_code: int | None = None
    ) -> None:
        super().__init__(reason)
        self.reason = reason
        self.code = FaultCode(code)
        self.daqmx_code = daqmx_code

    @property
    def tag(self) -> str:
        """The code as records and the HiL's fault flags show it: ``daqmx-200284`` for
        an NI-DAQmx error, the code's value otherwise."""
        if self.code is FaultCode.DAQMX and self.daqmx_code is not None:
            return f"{self.code}{self.daqmx_code}"
        return str(self.code)


@dataclass(frozen=True)
class Sample:
    """One instantaneous reading of every channel (``values``) at ``time`` (epoch s)."""

    time: float
    values: dict[str, float]

    def __getitem__(self, name: str) -> float:
        return self.values[name]


@dataclass(frozen=True)
class Health:
    """Device liveness: age of the newest data [s], active fault flags, a state word."""

    heartbeat_age_s: float
    faults: tuple[str, ...] = ()
    state: str = "ok"

    @property
    def ok(self) -> bool:
        return not self.faults


@dataclass
class Chunk:
    """A block of samples from ``acquire`` (about 50 ms). ``t`` [s] from the start of
    the acquisition; ``data`` one array per channel; ``index`` of its first sample;
    ``absent``: channels this acquisition does not sample (NaN in ``data``: a DAQ that
    buffers only what the procedure needs)."""

    index: int
    t: np.ndarray
    data: dict[str, np.ndarray]
    absent: frozenset[str] = frozenset()
    #: a device's own samples of a channel at its own instants, (times [s] on the
    #: chunk's time base, values), where ``data`` interpolates them onto the DAQ's: a
    #: digital valve's actual value at its time stamps. Each belongs to one chunk
    native: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.size)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]


@dataclass
class Recording:
    """A whole acquisition: time base, every channel, units, rate, start time, and what
    the device was (``device``: twin parameters or DAQ identity)."""

    t: np.ndarray
    data: dict[str, np.ndarray]
    sample_rate_hz: float
    start_time: float
    units: dict[str, str] = field(default_factory=dict)
    device: dict[str, Any] = field(default_factory=dict)
    waveform: dict[str, Any] = field(default_factory=dict)
    circuit: str = ""
    supply_pressure_bar: float = float("nan")
    complete: bool = True
    #: the device's own samples of a channel at its own instants (:attr:`Chunk.native`),
    #: for an evaluation that reads them without the interpolation ``data`` holds
    native: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    def where(self, mask: np.ndarray) -> Recording:
        """The samples where ``mask`` holds (times kept as they were); the recording
        itself where it holds everywhere."""
        if mask.all():
            return self
        return dataclasses.replace(
            self, t=self.t[mask], data={k: v[mask] for k, v in self.data.items()}
        )


#: a device whose newest data is older than this has a stale heartbeat [s]
HEARTBEAT_LIMIT_S = 0.1


def supply_reached(actual_bar: float, setpoint_bar: float) -> bool:
    """Whether a settled supply is at its setpoint: within 2 % or 0.5 bar."""
    return abs(actual_bar - setpoint_bar) <= max(0.02 * setpoint_bar, 0.5)


class BaseDevice(ABC):
    """What every implementation shares (python-can's ``BusABC.recv`` →
    ``_recv_internal``: the public method does the shared work). ``with device:`` opens it
    and always closes it (which drives the rig safe first); :meth:`configure` checks the
    circuit against the kind's :attr:`capabilities` before the device's own
    :meth:`_configure`; :meth:`acquire` checks that the device is usable and configured
    and that its capabilities take the acquisition, then hands over to :meth:`_acquire`.

    Subclasses set ``kind`` and ``capabilities`` and implement the abstract methods
    (``open``, ``close``, ``_configure``, ``_acquire``, ``read``, ``stop``, ``safe``,
    ``health``, ``describe``: one missing is a TypeError at construction); a rig with
    ``capabilities.tank_pressure`` implements ``_set_tank`` too."""

    kind: ClassVar[str] = "device"
    capabilities: Capabilities = Capabilities("device")
    _configured: bool = False
    #: called once an acquisition's sample clock has started, with the monotonic time it
    #: started at (a composed device streams what it adds beside the DAQ on that time
    #: base: a digital valve's setpoints)
    on_started: Callable[[float], None] | None = None

    def _started(self, at: float) -> None:
        """Tell :attr:`on_started` that the sample clock started at monotonic time
        ``at``; never raises."""
        hook = self.on_started
        if hook is not None:
            try:
                hook(at)
            except Exception:
                logging.getLogger(__name__).exception("on_started")

    @abstractmethod
    def open(self) -> None:
        """Connect to the rig (bus, card, or the twin's state); the manifold isolated."""

    @abstractmethod
    def close(self) -> None:
        """Drive the rig safe and release it; idempotent."""

    @abstractmethod
    def read(self) -> Sample:
        """One instantaneous sample of every channel."""

    @abstractmethod
    def stop(self) -> None:
        """Thread-safe: end the acquisition in progress soon."""

    @abstractmethod
    def safe(self) -> None:
        """Command zero, depressurise, isolate. Idempotent, never raises, fast."""

    @abstractmethod
    def health(self) -> Health:
        """Heartbeat age and fault flags."""

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """What the device is, for the record."""

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _check_usable(self) -> None:  # noqa: B027 - a hook: most devices are always usable
        """DeviceFault when the device cannot be used at all now (closed, silent)."""

    def require_configured(self) -> None:
        """DeviceFault unless a configure has connected a circuit since the last safe()."""
        if not self._configured:
            raise DeviceFault(
                "acquire before configure: the manifold is isolated",
                code=FaultCode.NOT_CONFIGURED,
            )

    def configure(
        self,
        circuit: Circuit,
        supply_pressure_bar: float,
        tank_pressure_bar: float | None = None,
    ) -> None:
        """Switch the manifold to ``circuit``, set the supply (and the tank pressure, on a
        rig that sets it; None: as the rig has it); return once the pressures have settled
        (DeviceFault if the rig has no such circuit or cannot set the tank pressure, or the
        pressures never settle)."""
        problem = self.capabilities.circuit_problem(Circuit(circuit))
        if problem:
            raise DeviceFault(problem.reason, code=problem.code)
        if tank_pressure_bar is not None and not self.capabilities.tank_pressure:
            raise DeviceFault(
                f"the {self.kind} rig cannot set the tank pressure", code=FaultCode.CIRCUIT
            )
        self._check_usable()
        if self.capabilities.tank_pressure:  # every step sets it: None is the rig's own
            self._set_tank(None if tank_pressure_bar is None else float(tank_pressure_bar))
        self._configure(Circuit(circuit), float(supply_pressure_bar))

    def _set_tank(self, tank_pressure_bar: float | None) -> None:
        """The tank pressure [bar] for the step about to be configured (None: the rig's
        own, its profile's ``tank_pressure_bar``); only on a rig with ``tank_pressure``."""
        raise NotImplementedError  # pragma: no cover - a rig with tank_pressure has it

    def acquire(
        self,
        waveform: Waveform,
        sample_rate_hz: float,
        load: Waveform | None = None,
        channels: tuple[str, ...] | None = None,
    ) -> Iterator[Chunk]:
        """Play ``waveform`` hardware-timed and record, yielding chunks of about 50 ms
        (see :class:`~devices.protocols.Device`). DeviceFault before anything moves if the
        device is not usable or configured, or its capabilities do not take it."""
        self._check_usable()
        self.require_configured()
        problem = self.capabilities.take_problem(
            waveform.duration_s, sample_rate_hz, load, channels
        )
        if problem:
            raise DeviceFault(problem.reason, code=problem.code)
        return self._acquire(waveform, sample_rate_hz, load, channels)

    @abstractmethod
    def _configure(self, circuit: Circuit, supply_pressure_bar: float) -> None:
        """The device's own configure, after the shared checks."""

    @abstractmethod
    def _acquire(
        self,
        waveform: Waveform,
        sample_rate_hz: float,
        load: Waveform | None,
        channels: tuple[str, ...] | None,
    ) -> Iterator[Chunk]:
        """The device's own acquire, after the shared checks."""


def record(
    device: Device,
    waveform: Waveform,
    sample_rate_hz: float,
    circuit: str = "",
    supply_pressure_bar: float = float("nan"),
    load: Waveform | None = None,
    channels: tuple[str, ...] | None = None,
) -> Recording:
    """Run ``acquire`` to the end and collect the chunks into a :class:`Recording`."""
    c = Collector(waveform, sample_rate_hz)
    for chunk in device.acquire(waveform, sample_rate_hz, load, channels):
        c.add(chunk)
    return c.recording(device.describe(), circuit, supply_pressure_bar)


def join_native(
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]],
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each channel's native samples of successive chunks as one (times, values) pair,
    in time order (a device's own clock may date one a hair before the last)."""
    out = {}
    for name, chunks in parts.items():
        if not chunks:
            continue
        t = np.concatenate([np.asarray(t, float) for t, _ in chunks])
        v = np.concatenate([np.asarray(v, float) for _, v in chunks])
        order = np.argsort(t, kind="stable")
        out[name] = (t[order], v[order])
    return out


class Collector:
    """Chunks of one acquisition → a :class:`Recording`, copied into arrays allocated
    once for the whole waveform (its sample count is known before it runs), so an
    acquisition is held in memory once, not as chunks and again joined."""

    def __init__(self, waveform: Waveform, sample_rate_hz: float) -> None:
        from .waveforms import sample_count

        self.waveform = waveform
        self.sample_rate_hz = sample_rate_hz
        self.expected = sample_count(waveform.duration_s, sample_rate_hz)
        self.start_time = time.time()
        self.n = 0
        self.t = np.empty(self.expected)
        self.data: dict[str, np.ndarray] = {}
        self.native: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}

    def add(self, chunk: Chunk) -> None:
        m = min(len(chunk), self.expected - self.n)  # a device never sends more, but
        if m <= 0:  # the buffer does not grow if one did
            return
        if not self.data:
            self.data = {name: np.empty(self.expected) for name in chunk.data}
        self.t[self.n : self.n + m] = chunk.t[:m]
        for name, arr in self.data.items():
            arr[self.n : self.n + m] = chunk.data[name][:m]
        last = chunk.t[m - 1]
        for name, (tn, vn) in chunk.native.items():  # none past the samples kept
            keep = np.asarray(tn) <= last
            self.native.setdefault(name, []).append((np.asarray(tn)[keep], np.asarray(vn)[keep]))
        self.n += m

    def recording(
        self, device: dict[str, Any], circuit: str = "", supply_pressure_bar: float = float("nan")
    ) -> Recording:
        """The samples so far; ``complete`` says whether the whole waveform was recorded."""
        n = self.n
        names = self.data or dict.fromkeys(CHANNELS)
        return Recording(
            t=self.t[:n],
            data={k: (self.data[k][:n] if self.data else np.empty(0)) for k in names},
            sample_rate_hz=self.sample_rate_hz,
            start_time=self.start_time,
            units=dict(UNITS) | device.get("units", {}),
            device=device,
            waveform=self.waveform.describe(),
            circuit=str(circuit),
            supply_pressure_bar=supply_pressure_bar,
            complete=n == self.expected,
            native=join_native(self.native),
        )
