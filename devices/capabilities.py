"""What a kind of device can do, known without opening it: the sample rates it takes for
a number of channels, the circuits and load valve its rig has, its buffer, the time a
buffered acquisition's transfer takes, and whether it records a bus trace.

``bench validate`` reads a kind's :class:`Capabilities` before any bus or card is opened;
every device's :meth:`~devices.base.BaseDevice.acquire` asks the same value before it
moves anything, so a plan the device cannot take is refused the same way in both places.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from core.channels import DAQ_MAX_RATE_HZ, Circuit

if TYPE_CHECKING:
    from .base import FaultCode


class AcquisitionSpec(Protocol):
    """What an acquisition asks of a device (a procedure's ``Action`` is one)."""

    @property
    def duration_s(self) -> float: ...

    @property
    def sample_rate_hz(self) -> float: ...

    @property
    def load(self) -> object | None: ...

    @property
    def channels(self) -> tuple[str, ...] | None: ...


@dataclass(frozen=True)
class Problem:
    """Why a device cannot take an acquisition: a ``code`` (that of the
    :class:`~devices.base.DeviceFault` it becomes) and a reason for a person."""

    code: FaultCode
    reason: str


@dataclass(frozen=True)
class Capabilities:
    """A device kind's limits. Subclasses add what their hardware limits further
    (:meth:`_more_problems`) and what a transfer costs (:meth:`transfer_time_s`)."""

    kind: str
    #: the highest hardware-timed sample rate [Hz] of one channel
    max_rate_hz: float = DAQ_MAX_RATE_HZ
    #: the circuits its manifold connects
    circuits: frozenset[Circuit] = field(default_factory=lambda: frozenset(Circuit))
    #: whether the rig has a load valve (the load circuit's adjustable restriction)
    load_valve: bool = True
    #: whether the device records its bus traffic in the run folder
    traced: bool = False
    #: whether the rig sets the tank (return) pressure (a back-pressure valve)
    tank_pressure: bool = False

    def rate_limit_hz(self, channels: int) -> float:
        """The highest sample rate [Hz] for an acquisition of ``channels`` channels."""
        return self.max_rate_hz

    def circuit_problem(self, circuit: Circuit) -> Problem | None:
        from .base import FaultCode  # base builds on this module

        if Circuit(circuit) not in self.circuits:
            names = ", ".join(sorted(str(c) for c in self.circuits))
            return Problem(
                FaultCode.CIRCUIT, f"the {self.kind} rig has no {circuit} circuit ({names})"
            )
        return None

    def take_problem(
        self,
        duration_s: float,
        rate_hz: float,
        load: object | None = None,
        channels: tuple[str, ...] | None = None,
    ) -> Problem | None:
        """Why the device cannot take an acquisition of ``duration_s`` at ``rate_hz``
        (``load``: a load waveform; ``channels``: those needed, None for all), or None."""
        from .base import FaultCode  # base builds on this module

        n = len(channels) if channels is not None else 0
        top = self.rate_limit_hz(n)
        if not 0 < rate_hz <= top:
            return Problem(
                FaultCode.RATE, f"{rate_hz:g} Hz is outside the {self.kind} DAQ's 0 … {top:g} Hz"
            )
        if load is not None and not self.load_valve:
            return Problem(FaultCode.CIRCUIT, f"the {self.kind} rig has no load valve")
        return self._more_problems(duration_s, rate_hz, load, channels)

    def _more_problems(
        self,
        duration_s: float,
        rate_hz: float,
        load: object | None,
        channels: tuple[str, ...] | None,
    ) -> Problem | None:
        return None

    def acquisition_problem(self, action: AcquisitionSpec) -> str | None:
        """Why the device cannot take ``action`` (a procedure's acquisition), before
        anything moves; None if it can."""
        p = self.take_problem(
            action.duration_s, action.sample_rate_hz, action.load, action.channels
        )
        return p.reason if p else None

    def transfer_time_s(self, action: AcquisitionSpec) -> float:
        """Seconds the device needs after ``action`` to deliver its data (0: streamed)."""
        return 0.0


#: the embedded twin: every circuit, a load valve, the tank pressure, up to the top rate
TWIN = Capabilities("twin", tank_pressure=True)
