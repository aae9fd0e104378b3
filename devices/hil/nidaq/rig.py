"""The rig behind the served device: a real-time twin behind the rig file's physical
channels (manifold lines, outputs held, hardware-timed acquisitions on the twin's clock)."""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from typing import Any

import numpy as np

from core.channels import Circuit

from ...base import DeviceFault, FaultCode
from ...rigfile import AnalogWiring, CounterWiring, RigFile
from ...twin import TwinDevice
from .engine import Engine
from .status import (
    E_INVALID_ATTRIBUTE_VALUE,
    E_RESOURCE_RESERVED,
    IDLE_S,
    DaqmxStatus,
)
from .tasks import Acquisition, Chan, Task, ao_waveform

log = logging.getLogger(__name__)


# ---- the rig behind the device ------------------------------------------------------------------
class TwinRig:
    """The rig the served device is wired to: the rig file's channels on ``device`` (a
    real-time TwinDevice, opened here). Its thread runs the twin: idle with the held
    outputs, re-settling after a manifold or supply change, acquisitions on the clock of
    a started hardware-timed task. Attributes for the twin console: ``device``,
    ``state``, ``faults``, ``frames_sent`` (samples served), ``pacing``."""

    def __init__(self, device: TwinDevice, rig: RigFile) -> None:
        self.device = device
        self.rig = rig
        self.by_physical: dict[str, AnalogWiring | CounterWiring] = {
            w.physical: w for w in (*rig.channels.values(), *rig.outputs)
        }
        self.lines: dict[str, bool] = dict.fromkeys(rig.lines, False)
        #: every digital line's level (the rig file's lines and any other a DO drove);
        #: a line nothing drives reads low (an X-series line's pull-down)
        self.levels: dict[str, bool] = {}
        self.ao: dict[str, float] = {}  # physical → held value, SI (V or A)
        self.counts: dict[str, float] = {}  # counter physical → pulses so far
        self.state = "idle"
        self.faults: set[str] = set()
        self.frames_sent = 0
        self.pacing: list[Any] = []
        self.acquisition: Acquisition | None = None
        self._pending: Acquisition | None = None
        #: the timing engine of streaming tasks while it runs (or is about to)
        self.engine: Engine | None = None
        self._applied: tuple[Circuit, float, float | None] | None = None
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None

    # ---- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        self.device.open()
        self.device.configure(Circuit.BLOCKED, 0.0)  # isolated ports, supply dumped
        self._applied = self._wanted()
        self._thread = threading.Thread(target=self._run, daemon=True, name="nidaq-twin-rig")
        self._thread.start()

    def close(self) -> None:
        self._halt.set()
        acq = self.acquisition or self._pending
        if acq is not None:
            acq.stop.set()
        if self.engine is not None:
            self.engine.stop.set()
        self.device.stop()
        self._wake.set()
        if self._thread:
            self._thread.join(timeout=5)
        self.device.close()

    @property
    def answering(self) -> bool:
        return "no_answer" not in self.device.health().faults

    # ---- what RPCs ask -----------------------------------------------------------------
    def write_lines(self, values: dict[str, bool]) -> None:
        with self._lock:
            for line, v in values.items():
                self.levels[line] = bool(v)
                if line in self.lines:
                    self.lines[line] = bool(v)
        self._wake.set()

    def level(self, line: str) -> bool:
        """A digital line's level (what a DI reads: a DO's own output read back)."""
        with self._lock:
            return self.levels.get(line, False)

    def write_ao(self, values: dict[str, float]) -> None:
        self.hold_ao(values)

    def hold_ao(self, values: dict[str, float], wake: bool = True) -> None:
        """Analogue outputs held at ``values`` (physical → SI, V or A)."""
        with self._lock:
            self.ao.update(values)
        cmd = self.rig.command
        if cmd.physical in values:
            self.device.hold_command(float(cmd.to_value(values[cmd.physical] / cmd.si_factor)))
        if wake:
            self._wake.set()

    def held_signal(self, w: AnalogWiring) -> float:
        """The value an AO holds, in the wiring's signal unit (V, mA)."""
        return self._held(w)

    def retarget(self) -> None:
        """While the engine streams, and before a task runs: take up a manifold, supply
        or tank change at once (the supply ramps in the samples that follow), without
        waiting to settle — an output written while this thread settled the last change
        acts before the task's first sample."""
        want = self._wanted()
        if want != self._applied:
            self._applied = want
            log.info("while streaming: manifold %s, supply %g bar, tank %s bar", *want)
            self.device.retarget(*want)

    # ---- the timing engine ---------------------------------------------------------------
    def start_streaming(self, tasks: list[Task], rate: float) -> Engine:
        """Start ``tasks`` on the timing engine (started at ``rate`` if it is not
        running; it must run at least as fast as each of them)."""
        top = max(t.rate for t in tasks)
        for _ in range(3):  # an engine that is ending is let end, then a new one starts
            with self._lock:
                if self.acquisition is not None or self._pending is not None:
                    raise DaqmxStatus(
                        E_RESOURCE_RESERVED,
                        "the device's timing engine is in use by a finite acquisition",
                    )
                engine = self.engine
                if engine is None:
                    engine = self.engine = Engine(self, rate)
            if top > engine.rate * (1 + 1e-9):
                raise DaqmxStatus(
                    E_RESOURCE_RESERVED,
                    f"the twin's timing engine runs at {engine.rate:g} Hz for the tasks "
                    f"already running; a task at {top:g} Hz must start first (or alone)",
                )
            if engine.add(tasks):
                break
            engine.finished.wait(5.0)
            with self._lock:
                if self.engine is engine:
                    self.engine = None
        else:
            raise DaqmxStatus(E_RESOURCE_RESERVED, "the device's timing engine did not restart")
        self._wake.set()
        return engine

    def stop_streaming(self, task: Task, wait_s: float = 5.0) -> None:
        """Take ``task`` off the engine; the engine ends (synchronously) with its last task."""
        engine = self.engine
        if engine is None:
            return
        if engine.remove(task):
            with engine.lock:
                if engine.members:  # a task joined meanwhile: the engine goes on
                    return
                engine.stop.set()
                started = engine.running.is_set()
            if not started:  # never ran (the twin's thread was busy): it ends here
                with self._lock:
                    if self.engine is engine:
                        self.engine = None
                engine.finished.set()
                return
            self.device.stop()
            self._wake.set()
            if not engine.finished.wait(wait_s):
                log.warning("twin rig: the timing engine did not end within %g s", wait_s)

    def sample_now(self, chans: list[Chan]) -> np.ndarray:
        """One on-demand sample of ``chans`` (SI signals; counters in pulses; digital
        levels 0/1)."""
        if all(c.kind in ("di", "do") for c in chans):
            return np.array([float(self.level(c.line)) for c in chans])
        values = self.device.read().values
        return np.array([self._signal(c, values) for c in chans])

    def _signal(self, c: Chan, values: dict[str, float]) -> float:
        if c.kind in ("di", "do"):
            return float(self.level(c.line))
        w = c.wiring
        if isinstance(w, CounterWiring):
            return float(math.floor(self.counts.get(c.physical, 0.0)))
        if w is None or w.direction != "ai":
            return 0.0
        return float(w.to_signal(values[w.channel]) * w.si_factor)

    def cancel(self, acq: Acquisition, wait_s: float = 5.0) -> None:
        """Stop ``acq`` and return once the twin's thread has ended it (or it never ran)."""
        acq.stop.set()
        with self._lock:
            if self._pending is acq:
                self._pending = None
                acq.finished.set()
            running = self.acquisition is acq
        if running:
            self.device.stop()
            if not acq.finished.wait(wait_s):
                log.warning("twin rig: an acquisition did not end within %g s", wait_s)

    def submit(self, acq: Acquisition) -> None:
        with self._lock:
            if self.engine is not None or self.acquisition is not None or self._pending is not None:
                raise DaqmxStatus(
                    E_RESOURCE_RESERVED,
                    "the device's timing engine is in use by another running task",
                )
            self._pending = acq
        self._wake.set()

    # ---- the twin's thread -------------------------------------------------------------
    def _wanted(self) -> tuple[Circuit, float, float | None]:
        """The circuit, supply [bar] and tank pressure [bar] (None: no tank setpoint
        wired: the twin rig's own) the outputs ask for."""
        with self._lock:
            high = {line for line, v in self.lines.items() if v}
            ao = dict(self.ao)
        rig = self.rig
        circuit = Circuit.BLOCKED
        manifold_high = high - {rig.supply_enable}
        for c, lines in rig.manifold.items():
            if set(lines) == manifold_high:
                circuit = c
                break
        supply = 0.0
        sp = rig.supply_setpoint
        if rig.supply_enable in high and sp is not None:
            supply = max(0.0, float(sp.to_value(ao.get(sp.physical, 0.0) / sp.si_factor)))
        tank = None
        tp = rig.tank_setpoint
        if tp is not None:
            tank = round(max(0.0, float(tp.to_value(ao.get(tp.physical, 0.0) / tp.si_factor))), 3)
        return circuit, round(supply, 3), tank

    def _run(self) -> None:
        _above_the_rpc_threads()
        while not self._halt.is_set():
            try:
                self._wake.clear()  # set again by a change or a start: the idle ends
                with self._lock:
                    acq, self._pending = self._pending, None
                    self.acquisition = acq
                if acq is not None:
                    try:
                        self.retarget()  # what the outputs ask for since (docstring)
                        self._acquire(acq)
                    finally:
                        with self._lock:
                            self.acquisition = None
                        acq.finished.set()
                    continue
                engine = self.engine
                if engine is not None:
                    self._stream(engine)
                    continue
                want = self._wanted()
                if want != self._applied:
                    self._configure(*want)
                    continue
                t0 = time.monotonic()
                self.device.idle(IDLE_S, self._wake)
                self._count_idle(min(IDLE_S, time.monotonic() - t0))
            except DeviceFault as e:
                self._on_fault(e)
            except Exception:  # the twin thread must never die
                log.exception("twin rig: unexpected error")
                self.state = "fault"
                time.sleep(IDLE_S)

    def _stream(self, engine: Engine) -> None:
        self.state = "streaming"
        produced = 0
        try:
            # an output written while this thread settled the last change (the manifold's
            # DO after the supply's AO) acts before the task runs, as a rig's valves
            # switch when written: the task's samples are the new circuit's
            self.retarget()
            if not engine.stop.is_set():
                produced = engine.run()
                if produced:
                    self.pacing.append(self.device.pacing_stats)
                    self.pacing[:] = self.pacing[-100:]
        except DeviceFault as e:
            if e.code is not FaultCode.NO_ANSWER:
                log.warning("twin rig: streaming: %s", e.reason)
            self._on_fault(e)
        finally:
            with engine.lock:
                engine.stop.set()  # no task joins an engine that has ended
            with self._lock:
                if self.engine is engine:
                    self.engine = None
            with engine.lock:
                left = list(engine.members)
                engine.members.clear()
            if self.answering:
                for task in left:
                    task.end()
            engine.finished.set()
            self.state = "settled"
            log.info("timing engine at %g Hz ended: %d samples", engine.rate, produced)

    def _on_fault(self, e: DeviceFault) -> None:
        if e.code is FaultCode.NO_ANSWER:
            self.state = "fault"
            self.faults.add(FaultCode.NO_ANSWER)
            time.sleep(IDLE_S)  # silent: reads wait for their timeouts
            return
        self.faults.add(e.tag)
        log.warning("twin rig: %s", e.reason)
        time.sleep(IDLE_S)

    def _configure(self, circuit: Circuit, supply_bar: float, tank_bar: float | None) -> None:
        self._applied = (circuit, supply_bar, tank_bar)
        self.state = "configuring"
        log.info("manifold %s, supply %g bar, tank %s bar", circuit, supply_bar, tank_bar)
        try:
            self.device.configure(circuit, supply_bar, tank_bar)
            self.faults -= {FaultCode.NOT_SETTLED, FaultCode.SUPPLY}
            self.state = "settled" if supply_bar > 0 else "idle"
        except DeviceFault as e:
            if e.code is FaultCode.NO_ANSWER:
                raise
            self.faults.add(e.tag)
            self.state = "fault"
            log.warning("twin rig: %s", e.reason)

    def _count_idle(self, dt_s: float) -> None:
        counters = [w for w in self.by_physical.values() if isinstance(w, CounterWiring)]
        if not counters:
            return
        flow = self.device.read().values["flow"]
        for w in counters:
            self.counts[w.physical] = self.counts.get(w.physical, 0.0) + _pulses(w, flow, dt_s)

    def _acquire(self, acq: Acquisition) -> None:
        """Play the outputs' samples on the twin and fill the inputs as the clock runs."""
        rig, n, rate = self.rig, acq.n, acq.rate
        command = np.full(n, float(rig.command.to_value(self._held(rig.command))))
        load = None
        for task in acq.outputs:
            assert task.out is not None
            for i, c in enumerate(task.chans):
                w = c.wiring
                if not isinstance(w, AnalogWiring):
                    continue
                rel = np.clip(w.to_value(task.out[i, :n] / w.si_factor), -1.0, 1.0)
                if w is rig.command:
                    command = rel
                elif w is rig.load_valve:
                    load = ao_waveform(np.clip(rel, 0.0, 1.0), rate)
            task.running = True
        self.state = "running"
        produced = 0
        try:
            if n < 2:
                raise DaqmxStatus(E_INVALID_ATTRIBUTE_VALUE, "a finite task needs 2 samples")
            # the samples are due on the master task's clock, from its start
            self.device.clock_origin = acq.master.started_at
            log.info(
                "acquisition taken up %.2f ms after its task started",
                (time.monotonic() - acq.master.started_at) * 1e3,
            )
            chunks = self.device.acquire(ao_waveform(command, rate), rate, load)
            for chunk in chunks:
                if acq.stop.is_set():
                    self.device.stop()
                k = len(chunk)
                for task in acq.inputs:
                    if task.running:
                        task.push(self.block(task, chunk.data, 1.0 / rate))
                produced += k
                self.frames_sent += k
            self.pacing.append(self.device.pacing_stats)
            self.pacing[:] = self.pacing[-100:]
        except DeviceFault as e:
            if e.code is not FaultCode.NO_ANSWER:
                log.warning("twin rig: acquisition: %s", e.reason)
            self._on_fault(e)
        except DaqmxStatus as e:
            log.warning("twin rig: acquisition refused: %s", e.message)
        finally:
            for task in acq.outputs:  # what was generated; a DAC keeps the last sample
                task.generated = min(produced, n)
                if produced >= n and task.out is not None:
                    last = {c.physical: float(task.out[i, n - 1]) for i, c in enumerate(task.chans)}
                    self.hold_ao(last, wake=False)
            # a silent twin's clock just stops: reads wait out their timeouts (−200284)
            if self.answering:
                for task in (*acq.inputs, *acq.outputs):
                    task.end()
            self.state = "settled"
            log.info("acquisition of %d samples at %g Hz: %d played", n, rate, produced)

    def _held(self, w: AnalogWiring) -> float:
        return float(self.ao.get(w.physical, w.to_signal(0.0) * w.si_factor) / w.si_factor)

    def block(self, task: Task, data: dict[str, np.ndarray], dt_s: float) -> np.ndarray:
        """The task's channels over a chunk of the twin's samples (channels × samples):
        the signals its transducers emit (SI), counts, digital levels (0/1)."""
        n = len(next(iter(data.values())))
        rows = np.zeros((len(task.chans), n))
        for i, c in enumerate(task.chans):
            w = c.wiring
            if c.kind in ("di", "do"):
                rows[i] = float(self.level(c.line))
            elif isinstance(w, CounterWiring):
                q = np.nan_to_num(data["flow"])
                start = self.counts.get(c.physical, 0.0)
                cum = start + np.cumsum(_pulses(w, q, dt_s))
                self.counts[c.physical] = float(cum[-1])
                rows[i] = np.floor(cum)
            elif w is not None and w.direction == "ai":
                rows[i] = w.to_signal(data[w.channel]) * w.si_factor
        return rows


def _above_the_rpc_threads() -> None:
    """In a process at SCHED_FIFO (``--realtime-priority``), put the calling thread (the
    sample loop's) one priority above the others, so an RPC thread of the same priority
    never holds the CPU it is due on; elsewhere nothing changes."""
    try:
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            prio = os.sched_getparam(0).sched_priority
            top = os.sched_get_priority_max(os.SCHED_FIFO)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(prio + 1, top)))
            log.info("sample loop at SCHED_FIFO %d", min(prio + 1, top))
    except (OSError, AttributeError) as e:  # not Linux, or not permitted: as it was
        log.info("sample loop priority unchanged: %s", e)


def _pulses(w: CounterWiring, flow_lpm: Any, dt_s: float) -> Any:
    """Pulses a gear meter gives for ``flow_lpm`` over ``dt_s`` (signed: the meter's
    direction output sets the count direction)."""
    return np.asarray(flow_lpm) / 60.0 * dt_s * w.pulses_per_litre
