"""What the CAN DAQ can take, from its protocol alone (no bus opened): up to 1 kHz every
channel streams; above, the channels asked for (and the command and supply) are sampled
into the DAQ's buffer and transferred in blocks, which its buffer and the block count
limit (``devices/can/rig_dbc.md``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from core.channels import Circuit

from ..base import FaultCode
from ..capabilities import AcquisitionSpec, Capabilities, Problem
from ..waveforms import sample_count
from .blocks import ALWAYS_SAMPLED, MASK_CHANNELS, buffer_problem, buffered_transfer
from .protocol import CIRCUIT_CODE, MAX_BUFFERED_RATE_HZ, MAX_STREAM_RATE_HZ


def buffered_channels(channels: tuple[str, ...] | None) -> tuple[str, ...]:
    """The channels a buffered acquisition takes: those asked for (all when None) and
    the command and supply, in the mask's order."""
    want = set(MASK_CHANNELS if channels is None else channels) | set(ALWAYS_SAMPLED)
    return tuple(ch for ch in MASK_CHANNELS if ch in want)


@dataclass(frozen=True)
class CanCapabilities(Capabilities):
    """The CAN DAQ of ``rig.dbc``: no load valve, streamed up to
    ``stream_rate_hz``, buffered above up to ``max_rate_hz``, a bus trace."""

    kind: str = "can"
    max_rate_hz: float = MAX_BUFFERED_RATE_HZ
    stream_rate_hz: float = MAX_STREAM_RATE_HZ
    circuits: frozenset[Circuit] = field(
        default_factory=lambda: frozenset(c for c in CIRCUIT_CODE if c is not None)
    )
    load_valve: bool = False
    traced: bool = True

    def buffered(self, rate_hz: float) -> bool:
        """Whether an acquisition at ``rate_hz`` is buffered and transferred in blocks."""
        return rate_hz > self.stream_rate_hz

    def _more_problems(
        self,
        duration_s: float,
        rate_hz: float,
        load: object | None,
        channels: tuple[str, ...] | None,
    ) -> Problem | None:
        if not self.buffered(rate_hz):
            return None
        n = sample_count(duration_s, rate_hz)
        problem = buffer_problem(n, len(buffered_channels(channels)))
        return Problem(FaultCode.BUFFER, problem) if problem else None

    def transfer_time_s(self, action: AcquisitionSpec) -> float:
        if not self.buffered(action.sample_rate_hz):
            return 0.0
        n = sample_count(action.duration_s, action.sample_rate_hz)
        return buffered_transfer(n, len(buffered_channels(action.channels)))["transfer_s"]


#: the CAN DAQ's capabilities
CAN = CanCapabilities()
