"""The served device's tasks: channels, timing, the buffers a hardware-timed task fills
and reads."""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field

import numpy as np

from ...rigfile import AnalogWiring, CounterWiring
from ...waveforms import Arbitrary
from .status import FINITE, HWTSP, MAX_BUFFER_VALUES, DaqmxStatus

log = logging.getLogger(__name__)


# ---- tasks --------------------------------------------------------------------------------------
@dataclass
class Chan:
    """One virtual channel: ``kind`` ai/ao/do/ci, its physical channel, range (SI) and
    what the rig file wires to it (None: nothing, it reads 0)."""

    name: str
    physical: str
    kind: str
    min: float = 0.0
    max: float = 0.0
    current: bool = False
    wiring: AnalogWiring | CounterWiring | None = None
    line: str = ""


@dataclass
class Task:
    """A DAQmx task on the server: channels, timing, start trigger, state, buffers."""

    name: str
    chans: list[Chan] = field(default_factory=list)
    rate: float = 0.0
    clock_source: str = ""
    sample_mode: int = 0
    samps_per_chan: int = 0
    trigger_source: str = ""
    running: bool = False
    done: bool = False
    started_at: float = 0.0
    #: AO: the written samples (channels × samples); AI/CI: unread samples in blocks
    out: np.ndarray | None = None
    written: int = 0
    blocks: list[np.ndarray] = field(default_factory=list)
    available: int = 0
    produced: int = 0
    ended: bool = False
    #: a continuous task's buffer overran: samples were lost before they were read
    overrun: bool = False
    #: the input buffer the client set (``in_stream.input_buf_size``; 0: DAQmx's default)
    input_buf: int = 0
    cond: threading.Condition = field(default_factory=threading.Condition)
    #: the client connection (grpc peer) the task belongs to; "" none known
    owner: str = ""
    #: the owner's connection was missing at the last check (cleared at the next)
    orphaned: bool = False
    #: AO: regeneration allowed (``out_stream.regen_mode``, DAQmx's default) and the
    #: output buffer the client set (``out_stream.output_buf_size``; 0: auto, the
    #: samples written before the start)
    regen: bool = True
    output_buf: int = 0
    #: on the timing engine: the engine's sample index of this task's first sample,
    #: its next own sample (inputs), samples generated (outputs), the wall time of its
    #: first sample clock and the sample clocks a HWTSP wait has seen
    start_index: int = 0
    next_k: int = 0
    generated: int = 0
    t0_wall: float = 0.0
    ticks_seen: int = 0
    #: armed: started, waiting for the task whose clock or start trigger it follows
    armed: bool = False
    #: a registered every-N-samples event: (event type, N); None: none
    every_n: tuple[int, int] | None = None
    #: an error the generation or acquisition met while running (DAQmx reports it at
    #: the next write, IsTaskDone or WaitUntilTaskDone), e.g. −200290
    error: DaqmxStatus | None = None

    @property
    def buffer(self) -> int:
        """A continuous task's buffer [samples a channel]: the client's, else what the
        timing asked for, at
        least DAQmx's default for the rate (1 kS to 100 S/s, 10 kS to 10 kS/s, 100 kS
        to 1 MS/s, else 1 MS), within the server's bound."""
        if self.input_buf:
            return min(self.input_buf, MAX_BUFFER_VALUES // max(1, len(self.chans)))
        r = self.rate
        default = 1_000 if r <= 100 else 10_000 if r <= 10_000 else 100_000 if r <= 1e6 else 10**6
        return min(max(self.samps_per_chan, default), MAX_BUFFER_VALUES // max(1, len(self.chans)))

    @property
    def hwtsp(self) -> bool:
        """Hardware-timed single point: no buffer, one sample a clock."""
        return self.timed and self.sample_mode == HWTSP

    @property
    def out_size(self) -> int:
        """An AO task's buffer [samples a channel] (``out`` holds it)."""
        return 0 if self.out is None else int(self.out.shape[1])

    @property
    def kind(self) -> str:
        return self.chans[0].kind if self.chans else ""

    @property
    def timed(self) -> bool:
        return self.rate > 0

    @property
    def slave(self) -> bool:
        """Clocked or triggered by another task's signal (``/Dev1/ao/SampleClock``,
        ``/Dev1/ai/StartTrigger``)."""
        return self.clocked_by_other or bool(self.trigger_source)

    @property
    def clocked_by_other(self) -> bool:
        """Its sample clock is another task's (not the onboard clock)."""
        return bool(self.clock_source and "onboardclock" not in self.clock_source.lower())

    def push(self, block: np.ndarray) -> None:
        with self.cond:
            room = self.samps_per_chan - self.produced if self.sample_mode == FINITE else None
            if room is not None:
                block = block[:, : max(0, room)]
            if self.hwtsp and block.shape[1]:  # no buffer: the newest sample only
                self.produced += block.shape[1]
                self.blocks, self.available = [block[:, -1:]], 1
                self.cond.notify_all()
                return
            if block.shape[1]:
                self.blocks.append(block)
                self.available += block.shape[1]
                self.produced += block.shape[1]
            if room is None and self.available > self.buffer:  # the ring buffer overran
                self.overrun = True
                self.take(self.available - self.buffer)
            self.cond.notify_all()

    def end(self) -> None:
        with self.cond:
            self.ended = True
            self.done = True
            self.cond.notify_all()

    def take(self, n: int) -> np.ndarray:
        """The oldest ``n`` unread samples (channels × n); the caller holds ``cond``."""
        parts, got = [], 0
        while got < n and self.blocks:
            b = self.blocks[0]
            k = min(n - got, b.shape[1])
            parts.append(b[:, :k])
            if k == b.shape[1]:
                self.blocks.pop(0)
            else:
                self.blocks[0] = b[:, k:]
            got += k
        self.available -= got
        if not parts:
            return np.empty((len(self.chans), 0))
        return np.concatenate(parts, axis=1)


def ao_waveform(values: np.ndarray, rate_hz: float) -> Arbitrary:
    """The command the twin takes from an analogue output's samples (relative), played
    at their own rate: the twin device puts sample k out at k/rate and holds it to the
    next (a DAC's zero-order hold), as it holds the samples of an embedded run's
    waveform — so a served run and an embedded one see one command."""
    return Arbitrary(np.clip(values, -1.0, 1.0), rate_hz)


@dataclass
class Acquisition:
    """One hardware-timed run on the twin: the clock master and the tasks it clocks."""

    master: Task
    inputs: list[Task]
    outputs: list[Task]
    n: int
    rate: float
    continuous: bool = False
    stop: threading.Event = field(default_factory=threading.Event)
    #: set by the rig's thread once the run has ended (a stop waits for it)
    finished: threading.Event = field(default_factory=threading.Event)
