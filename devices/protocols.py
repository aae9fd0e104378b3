"""The device contract (docs/architecture.md §2), one small runtime-checkable protocol per
capability in the manner of bluesky's ``protocols.py``: :class:`Device` is what every
device is; the optional ones say what some devices can do besides, and the bench asks
with ``isinstance`` instead of guessing attribute names.

Procedures and the sequencer use only these names; the implementations build on
:class:`devices.base.BaseDevice`.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, Self, runtime_checkable

from core.channels import Circuit

from .base import Chunk, Health, Sample
from .capabilities import Capabilities
from .waveforms import Waveform


@runtime_checkable
class Device(Protocol):
    """The rig as the bench sees it. Implementations: the embedded twin, the CAN DAQ,
    the NI-DAQmx rig (:data:`devices.registry.KINDS` lists them)."""

    @property
    def kind(self) -> str:
        """Short kind name: "twin", "can", "nidaq"."""
        ...

    @property
    def capabilities(self) -> Capabilities:
        """What the device can take (rates, circuits, load valve, buffer, trace)."""
        ...

    def open(self) -> None:
        """Connect; the rig is in its safe state afterwards."""

    def close(self) -> None:
        """Drive the rig safe, then disconnect. Idempotent."""

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    def configure(
        self,
        circuit: Circuit,
        supply_pressure_bar: float,
        tank_pressure_bar: float | None = None,
    ) -> None:
        """Switch the manifold to ``circuit``, set the supply; return once the pressures
        have settled (DeviceFault if they never do)."""

    def acquire(
        self,
        waveform: Waveform,
        sample_rate_hz: float,
        load: Waveform | None = None,
        channels: tuple[str, ...] | None = None,
    ) -> Iterator[Chunk]:
        """Play ``waveform`` hardware-timed and record, yielding chunks of about 50 ms;
        ends early after :meth:`stop`. ``load``: the opening of the rig's load
        restriction (0 … 1) over the acquisition, in the load circuit. ``channels``: those
        needed (None: all); a device may sample more, and names what it did not sample
        in :attr:`Chunk.absent`."""

    def read(self) -> Sample:
        """One instantaneous sample of every channel (monitoring)."""

    def stop(self) -> None:
        """Thread-safe: end the acquisition in progress as soon as possible."""

    def safe(self) -> None:
        """Command zero, depressurise, isolate. Idempotent, never raises, always fast."""

    def health(self) -> Health:
        """Heartbeat age and fault flags."""

    def describe(self) -> dict[str, Any]:
        """What this device is (twin parameters, DAQ identity), for the record."""


@runtime_checkable
class Traced(Protocol):
    """A device that records its bus traffic into the run folder."""

    def trace_into(self, folder: Path) -> None:
        """Record the traffic of the next ``open`` in ``folder``."""


@runtime_checkable
class Tunable(Protocol):
    """A twin whose parameters and faults change live (the twin console, tests)."""

    def set_valve(self, valve: Any) -> None:
        """Change the twin's parameters (``twin.params.ValveParams``)."""

    def inject(self, fault: Any) -> None:
        """Add a fault (``devices.faults.Fault``); its time counts from now."""

    def clear_faults(self, kind: str | None = None) -> list[Any]:
        """Remove the faults of ``kind`` (all when None); the removed faults."""


@runtime_checkable
class Pingable(Protocol):
    """A device whose link round trip can be measured."""

    def ping(self, counter: int, timeout: float = 0.5) -> float:
        """Round-trip time [s]."""
