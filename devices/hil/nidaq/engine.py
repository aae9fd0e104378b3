"""The served device's timing engine for streaming tasks: one sample clock on the twin
that every running timed task takes its samples from, at its own rate and start.

It runs the twin continuously (one real-time acquisition of open-ended length) at the
engine's rate ``R`` — the fastest rate of the tasks that started it — while tasks join
and leave: continuous and finite AI, counter and digital inputs; continuous AO with or
without regeneration; finite AO on an independent clock or a start trigger;
hardware-timed single point (HWTSP). Definitions:

- A task that starts at engine sample ``s`` with rate ``r`` has its sample ``k`` at
  ``t = s/R + k/r``. An input's sample ``k`` is the engine's sample nearest that instant
  (index ``s + round(k·R/r)``: exact when ``R/r`` is a whole number, as for tasks on a
  shared clock; otherwise at most half an engine period off).
- An output's sample ``k`` is held from ``t_k`` until ``t_{k+1}`` (a DAC's zero-order
  hold) on the twin's own steps; the command and the load valve follow it within a
  step, the supply and tank setpoints at the next chunk (2 ms). Before its first and
  after its last sample the channel holds what was written on demand (a finite task's
  last sample once it has ended, as a DAC keeps it).
- Regeneration: sample ``k`` is the buffer's ``k mod B``. Without it the samples are
  consumed once; when the clock reaches a sample not yet written the generation stops
  with −200290 (DAQmx's GenStoppedToPreventRegenOfOldSamples), the output holding its
  last sample.
- Tasks that start together (a master and the tasks on its clock or start trigger)
  share one start sample, so their samples align to the engine's sample.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from ...base import Chunk
from ...rigfile import AnalogWiring
from ...waveforms import Waveform
from .status import (
    CONTINUOUS,
    E_GEN_STOPPED_TO_PREVENT_REGEN,
    FINITE,
    DaqmxStatus,
)
from .tasks import Task

if TYPE_CHECKING:
    from .rig import TwinRig

log = logging.getLogger(__name__)

#: the engine's acquisition is open-ended: this long at most [s] (about 115 days)
OPEN_ENDED_S = 1e7


def own_index(task: Task, engine_rate: float, t: np.ndarray) -> np.ndarray:
    """The task's sample index in force at engine times ``t`` [s] (−1 before its first
    sample): ``floor((t − s/R)·r)``, with a tolerance of 1e-9 of a sample for times that
    fall on a sample clock edge."""
    k = np.floor((np.asarray(t, float) - task.start_index / engine_rate) * task.rate + 1e-9)
    return np.where(k < 0, -1, k).astype(np.int64)


def clock_ticks(task: Task) -> int:
    """Sample clocks of ``task`` since its first, on the wall clock the engine is paced
    to (what a HWTSP wait counts)."""
    return max(0, math.floor((time.monotonic() - task.t0_wall) * task.rate + 1e-9))


class Engine:
    """The timing engine of the served device on ``rig`` at ``rate`` [Hz]; the rig's
    thread calls :meth:`run`, RPCs call :meth:`add` and :meth:`remove`. Lock order: the
    twin device's lock, then :attr:`lock` (the sample loop renders the outputs under
    the device's); nothing that holds :attr:`lock` calls into the device."""

    def __init__(self, rig: TwinRig, rate: float) -> None:
        self.rig = rig
        self.rate = float(rate)
        self.members: list[Task] = []
        #: engine samples delivered so far; the newest fine time the twin has rendered
        self.index = 0
        self.rendered_s = -1.0
        self.wall0 = time.monotonic()
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.finished = threading.Event()
        self.running = threading.Event()
        self._origin: float | None = None  # when the first task's StartTask started it

    # ---- membership (RPC threads) ------------------------------------------------------
    def next_start(self) -> int:
        """The first engine sample a task starting now can have: after every sample
        delivered and every instant the twin has already been commanded for."""
        rendered = math.floor(self.rendered_s * self.rate + 1e-9) + 1
        return max(self.index, rendered)

    def add(self, tasks: list[Task]) -> bool:
        """Start ``tasks`` together at the engine's next sample; False if the engine is
        ending (its last task left) and cannot take them."""
        with self.lock:
            if self.stop.is_set():
                return False
            s = self.next_start()
            if self.running.is_set():
                now = self.wall0 + s / self.rate
            else:
                # the clock starts now, in the StartTask call, as a card's does: the rig's
                # thread that runs it wakes later (up to a few ms) and catches up
                now = time.monotonic()
                if self._origin is None:
                    self._origin = now
            for t in tasks:
                t.start_index, t.next_k, t.generated, t.ticks_seen = s, 0, 0, 0
                t.t0_wall = now
                t.armed = False
                t.running = True
                if t not in self.members:
                    self.members.append(t)
            return True

    def remove(self, task: Task) -> bool:
        """Take ``task`` off the clock; True when no task is left on it."""
        with self.lock:
            left = task in self.members
            if left:
                self.members.remove(task)
            empty = not self.members
        if left:  # outside the lock: the twin's loop holds the device's, then takes ours
            self._hold_last(task)
        return empty

    # ---- what the twin is commanded (the rig's thread, inside the sample loop) ----------
    def analog(self, wiring: AnalogWiring, t: np.ndarray, held: float) -> np.ndarray:
        """The value [the wiring's engineering unit] a wired AO has at engine times ``t``:
        the samples of the tasks generating on it, else ``held`` (engineering unit)."""
        out = np.full(t.shape, held, float)
        with self.lock:
            members = [m for m in self.members if m.kind == "ao" and not m.hwtsp]
        for task in members:
            for i, c in enumerate(task.chans):
                if c.wiring is not wiring or task.out is None or not task.out_size:
                    continue
                k = own_index(task, self.rate, t)
                on = k >= 0
                if not np.any(on):
                    continue
                volts = task.out[i, self._slot(task, k[on])]
                out[on] = wiring.to_value(volts / wiring.si_factor)
        self.rendered_s = max(self.rendered_s, float(np.max(t)) if t.size else -1.0)
        return out

    def _slot(self, task: Task, k: np.ndarray) -> np.ndarray:
        """Buffer positions of a generating task's samples ``k`` (its last sample held
        after a finite task's end and when a non-regenerating one runs dry)."""
        size = task.out_size
        k = np.asarray(k, np.int64)
        if task.sample_mode == FINITE:
            slots = np.minimum(k, task.samps_per_chan - 1) % size
        elif task.regen:
            slots = k % max(1, min(size, task.written))
        else:
            slots = np.minimum(k, max(0, task.written - 1)) % size
        return np.asarray(slots, np.int64)

    def _hold_last(self, task: Task) -> None:
        """An output leaving the clock keeps its last generated sample (a DAC holds)."""
        if task.kind != "ao" or task.out is None or not task.out_size or task.hwtsp:
            return
        last = task.generated - 1
        if last < 0:
            return
        slot = int(self._slot(task, np.array([last]))[0])
        self.rig.hold_ao({c.physical: float(task.out[i, slot]) for i, c in enumerate(task.chans)})

    # ---- samples delivered (the rig's thread, after each chunk) -------------------------
    def deliver(self, chunk: Chunk) -> None:
        j0, j1 = chunk.index, chunk.index + len(chunk)
        with self.lock:
            members = list(self.members)
        ended: list[Task] = []
        for task in members:
            if task.kind == "ao":
                if self._advance_output(task, j1):
                    ended.append(task)
            elif self._deliver_input(task, chunk, j0, j1):
                ended.append(task)
        self.index = j1
        for task in ended:
            self.remove(task)
            task.end()

    def _deliver_input(self, task: Task, chunk: Chunk, j0: int, j1: int) -> bool:
        """Push the task's samples that fall in engine samples j0 … j1−1; True once a
        finite task has all of its samples."""
        ratio = self.rate / task.rate
        ks = np.arange(task.next_k, task.next_k + math.ceil((j1 - j0) / ratio) + 2)
        idx = task.start_index + np.round(ks * ratio).astype(np.int64)
        keep = (idx >= j0) & (idx < j1)
        if not np.any(keep):
            return False
        ks, idx = ks[keep], idx[keep]
        rows = self.rig.block(task, chunk.data, 1.0 / self.rate)
        task.push(rows[:, idx - j0])
        task.next_k = int(ks[-1]) + 1
        return task.sample_mode == FINITE and task.produced >= task.samps_per_chan

    def _advance_output(self, task: Task, j1: int) -> bool:
        """Count the samples the output has generated up to engine sample j1−1; True
        when it has ended (finite: all generated; non-regenerating: run dry)."""
        if task.hwtsp:
            with task.cond:
                task.generated = clock_ticks(task)
            return False
        last_t = (j1 - 1) / self.rate
        generated = int(own_index(task, self.rate, np.array([last_t]))[0]) + 1
        if task.sample_mode == FINITE:  # a block past the end generates no more than asked
            generated = min(generated, task.samps_per_chan)
        with task.cond:
            task.generated = max(task.generated, generated)
            task.cond.notify_all()
        self._apply_slow_channels(task)
        if task.sample_mode == FINITE:
            return task.generated >= task.samps_per_chan
        if task.sample_mode == CONTINUOUS and not task.regen and task.generated > task.written:
            task.error = DaqmxStatus(
                E_GEN_STOPPED_TO_PREVENT_REGEN,
                f"{task.name}: the generation has stopped to prevent the regeneration of "
                f"old samples: {task.generated} samples a channel were due and "
                f"{task.written} written; write faster, use a larger buffer, or allow "
                "regeneration",
            )
            with task.cond:
                task.generated = task.written
            log.warning("%s", task.error.message)
            return True
        return False

    def _apply_slow_channels(self, task: Task) -> None:
        """Outputs the twin takes as held values (supply and tank setpoints, unwired
        AOs): the sample in force now, at chunk pace."""
        if task.out is None or not task.out_size or task.generated < 1:
            return
        slot = int(self._slot(task, np.array([task.generated - 1]))[0])
        rig = self.rig.rig
        fast = {rig.command.physical} | ({rig.load_valve.physical} if rig.load_valve else set())
        values = {
            c.physical: float(task.out[i, slot])
            for i, c in enumerate(task.chans)
            if c.physical not in fast
        }
        if values:
            self.rig.hold_ao(values, wake=False)

    # ---- the run (the rig's thread) ----------------------------------------------------
    def run(self) -> int:
        """Run the twin on this clock until no task is left or :attr:`stop` is set;
        the samples the twin produced."""
        rig = self.rig
        load = _Live(self, rig.rig.load_valve) if rig.rig.load_valve is not None else None
        produced = 0
        with self.lock:
            self.wall0 = time.monotonic() if self._origin is None else self._origin
            if self.stop.is_set():  # stopped before it ran
                return 0
            self.running.set()
        try:
            with self.lock:
                for t in self.members:  # they started with the clock
                    t.t0_wall = self.wall0 + t.start_index / self.rate
            # the samples are due on this clock, from its start (devices/lateness.py)
            rig.device.clock_origin = self.wall0
            chunks = rig.device.acquire(_Live(self, rig.rig.command), self.rate, load)
            for chunk in chunks:
                if self.stop.is_set():
                    rig.device.stop()
                self.deliver(chunk)
                produced += len(chunk)
                rig.frames_sent += len(chunk)
                rig.retarget()
                with self.lock:
                    if not self.members:
                        self.stop.set()
                if self.stop.is_set():
                    rig.device.stop()
        finally:
            self.running.clear()
        return produced


class _Live(Waveform):
    """The command (or the load valve's opening) as the engine's outputs give it at
    each instant, relative; open-ended."""

    kind = "live"

    def __init__(self, engine: Engine, wiring: AnalogWiring) -> None:
        self.engine = engine
        self.wiring = wiring
        self.duration_s = OPEN_ENDED_S

    def _value(self, t: np.ndarray) -> np.ndarray:
        w = self.wiring
        held = float(w.to_value(self.engine.rig.held_signal(w)))
        v: np.ndarray = np.clip(self.engine.analog(w, np.atleast_1d(t), held), -1.0, 1.0)
        return v

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "duration_s": self.duration_s}
