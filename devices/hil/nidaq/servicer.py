"""NI's gRPC device API (``NiDAQmxServicer``): the RPCs nidaqmx's public API makes, on the
served device; every other RPC answers the DAQmx error of
a device without the feature, naming the RPC."""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import grpc
import numpy as np
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from session_pb2 import Session

from .device import ServedDevice, expand
from .engine import clock_ticks
from .peers import peer_port
from .rig import TwinRig
from .status import (
    ACQUIRED_INTO_BUFFER,
    ALLOW_REGEN,
    AO_FIFO_SAMPLES,
    BUS_PCIE,
    CHAN_TYPES,
    CONTINUOUS,
    COUNT_EDGES,
    DONT_ALLOW_REGEN,
    DRIVER_VERSION,
    E_ATTRIBUTE_NOT_SUPPORTED,
    E_CHAN_ALREADY_IN_TASK,
    E_DEV_CANNOT_BE_ACCESSED,
    E_DUPLICATE_TASK,
    E_EVENT_REGISTERED,
    E_EVERY_N_NON_BUFFERED,
    E_EVERY_N_NOT_SUPPORTED,
    E_FUNCTION_NOT_SUPPORTED,
    E_INVALID_ATTRIBUTE_VALUE,
    E_INVALID_DEVICE_ID,
    E_INVALID_TASK,
    E_INVALID_TERM,
    E_NO_CHANS,
    E_NO_MORE_SPACE,
    E_NUM_LINES_MISMATCH,
    E_OUTPUT_BUFFER_EMPTY,
    E_PHYS_CHAN_MEAS_TYPE,
    E_PHYSICAL_CHAN_DOES_NOT_EXIST,
    E_READ_BUFFER_TOO_SMALL,
    E_SAMP_RATE_TOO_HIGH,
    E_SAMPLES_CAN_NOT_YET_BE_WRITTEN,
    E_SAMPLES_NO_LONGER_AVAILABLE,
    E_SAMPLES_NOT_YET_AVAILABLE,
    E_SAMPLES_WILL_NEVER_BE_AVAILABLE,
    E_SAMPS_PER_CHAN_TOO_BIG,
    E_SIGNAL_EVENTS_NOT_SUPPORTED,
    E_TASK_NOT_RUNNING,
    E_TASK_RUNNING,
    E_TOO_MANY,
    E_WAIT_NEXT_CLK_MISSED,
    E_WAIT_NEXT_CLK_MISSED_3,
    E_WAIT_NEXT_CLK_NOT_SUPPORTED,
    E_WAIT_UNTIL_DONE,
    E_WRITE_FAILS_BUFFER_SIZE_AUTO,
    E_WRITE_NUM_CHANS_MISMATCH,
    FINITE,
    GROUP_BY_SCAN,
    HWTSP,
    MAX_BUFFER_VALUES,
    MAX_CHANNELS,
    MAX_EVENT_STREAMS,
    MAX_ON_DEMAND_SAMPLES,
    MAX_READ_VALUES,
    MAX_TASKS,
    MAX_WAIT_S,
    ON_DEMAND,
    PRODUCT_CATEGORY_X_SERIES,
    SAMPLE_CLOCK,
    TASK_ABORT_MODES,
    TERM_BITS,
    TERMINAL_CODES,
    TRANSFERRED_FROM_BUFFER,
    TRIG_DIGITAL_EDGE,
    TRIG_NONE,
    USAGE_CURRENT,
    USAGE_VOLTAGE,
    DaqmxStatus,
)
from .tasks import Acquisition, Chan, Task

log = logging.getLogger(__name__)


# ---- the servicer -------------------------------------------------------------------------------
class NidaqServicer(pb_grpc.NiDAQmxServicer):
    """The RPCs of ``nidaqmx_grpc.NiDAQmx`` that nidaqmx's public API makes for this
    rig, on the twin's device; every other RPC answers the DAQmx error of a device
    without the feature (:func:`unsupported_code`)."""

    def __init__(self, rig: TwinRig, device: ServedDevice) -> None:
        self.rig = rig
        self.dev = device
        self.tasks: dict[str, Task] = {}
        self._lock = threading.Lock()
        self._unnamed = 0
        self._streams = 0
        self.counters: dict[str, int] = {"frames_in": 0, "errors": 0}
        self.calls: dict[str, int] = {}
        #: errors answered, by DAQmx code ("internal": an unexpected exception)
        self.error_codes: dict[str, int] = {}
        names = {k: set(device.physical(k)) for k in ("ai", "ao", "ctr", "line", "port")}
        self._physical = names
        self._canonical = {k: {n.lower(): n for n in v} for k, v in names.items()}

    # ---- helpers ------------------------------------------------------------------------
    def _task(self, session: Session) -> Task:
        with self._lock:
            task = self.tasks.get(session.name)
        if task is None:
            raise DaqmxStatus(E_INVALID_TASK, f"task {session.name!r} does not exist")
        return task

    def reap(self, connected: set[int]) -> list[str]:
        """Clear the tasks whose client connection has gone (its port not in
        ``connected``) at two checks in a row; the names cleared."""
        gone = []
        with self._lock:
            tasks = list(self.tasks.values())
        for task in tasks:
            port = peer_port(task.owner)
            if port is None or port in connected:
                task.orphaned = False
                continue
            if not task.orphaned:
                task.orphaned = True
                continue
            self._halt(task)
            with self._lock:
                if self.tasks.get(task.name) is task:
                    del self.tasks[task.name]
                    gone.append(task.name)
        if gone:
            log.info("cleared the tasks of clients gone: %s", ", ".join(gone))
        return gone

    def _check_physical(self, name: str, kind: str) -> str:
        """``name`` as the device spells it (DAQmx's names ignore case: ``dev1/AI0``)."""
        dev = name.split("/", 1)[0]
        if dev.lower() != self.dev.name.lower():
            raise DaqmxStatus(
                E_INVALID_DEVICE_ID,
                f"Device identifier is invalid: {dev!r} (this server has {self.dev.name})",
            )
        canonical = self._canonical[kind].get(name.lower())
        if canonical is None:
            raise DaqmxStatus(
                E_PHYSICAL_CHAN_DOES_NOT_EXIST,
                f"Physical channel specified does not exist on this device: {name}",
            )
        return canonical

    def _add(self, task: Task, chans: list[Chan]) -> None:
        if task.running and not task.done:
            raise DaqmxStatus(E_TASK_RUNNING, f"task {task.name} is running")
        if task.chans and task.kind != chans[0].kind:
            raise DaqmxStatus(
                E_PHYS_CHAN_MEAS_TYPE,
                f"a task holds channels of one type: {task.kind} and {chans[0].kind} given",
            )
        if len(task.chans) + len(chans) > MAX_CHANNELS:
            raise DaqmxStatus(E_TOO_MANY, f"more than {MAX_CHANNELS} channels in one task")
        known = {c.physical for c in task.chans}
        for c in chans:
            if c.physical in known:
                raise DaqmxStatus(E_CHAN_ALREADY_IN_TASK, f"{c.physical} is in the task already")
        task.chans += chans
        if task.kind == "ao" and task.timed:  # a channel after the timing: a new buffer
            task.out = np.zeros((len(task.chans), task.samps_per_chan))
            task.written = 0

    def _analog(self, request: Any, kind: str, current: bool, terminal: int | None = None) -> Chan:
        task = self._task(request.task)
        names = expand(request.physical_channel, required=True)
        lo, hi = float(request.min_val), float(request.max_val)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise DaqmxStatus(E_INVALID_ATTRIBUTE_VALUE, f"min {lo!r} must be below max {hi!r}")
        chans = []
        for i, given_name in enumerate(names):
            name = self._check_physical(given_name, kind)
            self._check_range(name, kind, current, lo, hi, request)
            if terminal is not None and terminal not in (-1, 0) and terminal not in TERMINAL_CODES:
                raise DaqmxStatus(E_INVALID_ATTRIBUTE_VALUE, f"terminal configuration {terminal}")
            given = request.name_to_assign_to_channel
            vname = (given if len(names) == 1 else f"{given}{i}") if given else name
            chans.append(Chan(vname, name, kind, lo, hi, current, self.rig.by_physical.get(name)))
        self._add(task, chans)
        return chans[0]

    def _check_range(
        self, name: str, kind: str, current: bool, lo: float, hi: float, request: Any
    ) -> None:
        d = self.dev
        if kind == "ao":
            rngs = d.ao_current_rngs if current else d.ao_voltage_rngs
            if not rngs:
                raise DaqmxStatus(
                    E_PHYS_CHAN_MEAS_TYPE,
                    f"{name} cannot generate {'current' if current else 'voltage'}",
                )
            top = max(abs(x) for x in rngs)
            if lo < -top or hi > top:
                raise DaqmxStatus(
                    E_INVALID_ATTRIBUTE_VALUE,
                    f"{name}: {lo:g} … {hi:g} is beyond the output's ±{top:g}",
                )
            return
        if current:
            shunt = float(getattr(request, "ext_shunt_resistor_val", 0.0))
            loc = int(getattr(request, "shunt_resistor_loc_raw", -1))
            if d.ai_current_rngs:
                top = max(abs(x) for x in d.ai_current_rngs)
            elif loc == 10167 and shunt > 0:  # EXTERNAL
                top = d.ai_voltage_max / shunt
            else:
                raise DaqmxStatus(
                    E_PHYS_CHAN_MEAS_TYPE,
                    f"{name} measures current only through an external shunt resistor",
                )
        else:
            top = d.ai_voltage_max
        if lo < -top * 1.0001 or hi > top * 1.0001:
            raise DaqmxStatus(
                E_INVALID_ATTRIBUTE_VALUE,
                f"{name}: {lo:g} … {hi:g} is beyond the input's largest range ±{top:g}",
            )

    # ---- tasks --------------------------------------------------------------------------
    def CreateTask(self, request, context):
        with self._lock:
            name = request.session_name
            if not name:
                self._unnamed += 1
                name = f"_unnamedTask<{self._unnamed}>"
            if name in self.tasks:
                if request.initialization_behavior != 2:  # only ATTACH attaches
                    raise DaqmxStatus(
                        E_DUPLICATE_TASK,
                        f"Task name specified conflicts with an existing task name: {name!r}",
                    )
                self.tasks[name].owner = _peer(context)  # attached: it belongs to this client
                return pb.CreateTaskResponse(task=Session(name=name), new_session_initialized=False)
            if request.initialization_behavior == 2:
                raise DaqmxStatus(E_INVALID_TASK, f"no task {name!r} to attach to")
            if len(self.tasks) >= MAX_TASKS:
                raise DaqmxStatus(
                    E_TOO_MANY, f"more than {MAX_TASKS} tasks: clear tasks you no longer use"
                )
            self.tasks[name] = Task(name, owner=_peer(context))
        return pb.CreateTaskResponse(task=Session(name=name), new_session_initialized=True)

    def ClearTask(self, request, context):
        task = self._task(request.task)
        self._halt(task)
        with self._lock:
            self.tasks.pop(task.name, None)
        return pb.ClearTaskResponse()

    def StartTask(self, request, context):
        self._start(self._task(request.task))
        return pb.StartTaskResponse()

    def StopTask(self, request, context):
        self._halt(self._task(request.task))
        return pb.StopTaskResponse()

    def TaskControl(self, request, context):
        task = self._task(request.task)
        if request.action_raw == 0:
            self._start(task)
        elif request.action_raw in TASK_ABORT_MODES:
            self._halt(task)
        return pb.TaskControlResponse()

    def IsTaskDone(self, request, context):
        task = self._task(request.task)
        self._raise_async(task)
        return pb.IsTaskDoneResponse(is_task_done=task.done or not task.running)

    def WaitUntilTaskDone(self, request, context):
        task = self._task(request.task)
        wait = _wait_s(request.time_to_wait)
        with task.cond:
            if not task.cond.wait_for(
                lambda: task.done or not task.running or task.error is not None, wait
            ):
                raise DaqmxStatus(E_WAIT_UNTIL_DONE, "Wait Until Done did not indicate completion")
        self._raise_async(task)
        return pb.WaitUntilTaskDoneResponse()

    def _start(self, task: Task) -> None:
        if task.running and not task.done:
            raise DaqmxStatus(
                E_TASK_RUNNING,
                f"Specified operation cannot be performed while the task is running: "
                f"{task.name} is started already (stop it first)",
            )
        if not task.chans:
            raise DaqmxStatus(E_NO_CHANS, f"task {task.name} has no channels")
        if not task.timed:
            task.running, task.done = True, False
            return  # on-demand: reads and writes act at once
        if task.kind == "do":
            raise DaqmxStatus(
                E_INVALID_ATTRIBUTE_VALUE,
                f"{task.name}: the twin's device writes digital lines on demand only "
                "(no sample clock for digital outputs)",
            )
        self._check_output_written(task)
        with task.cond:
            task.blocks, task.available, task.produced = [], 0, 0
            task.ended = task.done = task.overrun = False
            task.error = None
        task.started_at = time.monotonic()
        if task.slave:
            self._check_source(task)
            master = self._master_of(task)
            if master is not None and task.clocked_by_other and self.rig.engine is not None:
                self.rig.start_streaming([task], master.rate)  # the next edge of its clock
                return
            task.running, task.armed = True, True  # armed: it starts with its master
            return
        self._check_rate(task)
        with self._lock:
            others = [t for t in self.tasks.values() if t is not task and t.armed and t.timed]
        followers = [t for t in others if self._follows(t, task)]
        group = [task, *followers]
        for t in followers:
            if t.clocked_by_other:
                t.rate = task.rate  # on the master's clock: its rate
        n = task.samps_per_chan
        if task.sample_mode == FINITE and n < 2:
            raise DaqmxStatus(
                E_INVALID_ATTRIBUTE_VALUE,
                f"{task.name}: a finite task takes at least 2 samples a channel ({n} given)",
            )
        if self._classic(task, followers):
            inputs = [t for t in group if t.kind in ("ai", "ci", "di")]
            outputs = [t for t in group if t.kind == "ao"]
            task.running = True
            for t in followers:
                t.armed = False
            try:
                self.rig.submit(Acquisition(task, inputs, outputs, n, task.rate, False))
            except DaqmxStatus:
                task.running = False
                raise
            return
        self.rig.start_streaming(group, max(t.rate for t in group))

    def _classic(self, master: Task, followers: list[Task]) -> bool:
        """A finite run the twin plays in one piece (as the bench's driver makes it: a
        finite master and finite tasks on its sample clock, of its length), when no
        streaming task runs; everything else runs on the timing engine."""
        if self.rig.engine is not None or master.sample_mode != FINITE:
            return False
        return all(
            t.sample_mode == FINITE
            and t.clocked_by_other
            and t.samps_per_chan == master.samps_per_chan
            for t in followers
        )

    def _check_output_written(self, task: Task) -> None:
        if task.kind != "ao" or task.hwtsp:
            return
        if task.sample_mode == FINITE and task.written < task.samps_per_chan:
            raise DaqmxStatus(
                E_OUTPUT_BUFFER_EMPTY,
                f"{task.name}: {task.written} of {task.samps_per_chan} samples written; "
                "write the whole finite buffer before starting",
            )
        if task.sample_mode == CONTINUOUS and task.written < 2:
            raise DaqmxStatus(
                E_OUTPUT_BUFFER_EMPTY,
                f"{task.name}: the output buffer is empty: write at least 2 samples a "
                "channel before starting a continuous generation",
            )

    def _master_of(self, task: Task) -> Task | None:
        """The running task whose clock or start trigger ``task`` follows."""
        with self._lock:
            tasks = [t for t in self.tasks.values() if t is not task and t.running and t.timed]
        for t in tasks:
            if not t.slave and self._follows(task, t):
                return t
        return None

    def _check_source(self, task: Task) -> None:
        for src in (task.clock_source if task.clocked_by_other else "", task.trigger_source):
            if not src:
                continue
            s = src.lstrip("/").lower()
            ok = {f"{self.dev.name.lower()}/{k}/sampleclock" for k in ("ai", "ao", "di")}
            ok |= {f"{self.dev.name.lower()}/{k}/starttrigger" for k in ("ai", "ao", "di")}
            if s not in ok:
                raise DaqmxStatus(
                    E_INVALID_TERM,
                    f"{src}: the twin's device routes /{self.dev.name}/ai|ao|di/"
                    "SampleClock and StartTrigger between its tasks",
                )

    def _follows(self, t: Task, master: Task) -> bool:
        prefix = f"{self.dev.name.lower()}/{master.kind}/"
        srcs = [t.clock_source if t.clocked_by_other else "", t.trigger_source]
        return any(s.lstrip("/").lower().startswith(prefix) for s in srcs if s)

    def _check_rate(self, task: Task) -> None:
        d = self.dev
        limit = d.ao_max_rate if task.kind == "ao" else d.max_ai_rate(len(task.chans))
        if task.rate > limit:
            raise DaqmxStatus(
                E_SAMP_RATE_TOO_HIGH,
                f"{task.name}: {task.rate:g} Hz with {len(task.chans)} channel(s) exceeds "
                f"the device's {limit:g} Hz",
            )

    def _halt(self, task: Task) -> None:
        """Stop ``task``, synchronously: when it clocks the running acquisition, that
        has ended on the twin when this returns; off the timing engine at once."""
        acq = self.rig.acquisition or self.rig._pending
        if acq is not None and task is acq.master:
            self.rig.cancel(acq)
        if self.rig.engine is not None:
            self.rig.stop_streaming(task)
            with self._lock:  # tasks on its sample clock get no more clocks
                followers = [
                    t
                    for t in self.tasks.values()
                    if t is not task and t.clocked_by_other and self._follows(t, task)
                ]
            for t in followers:
                self.rig.stop_streaming(t)
        task.running = task.armed = False
        with task.cond:
            task.error = None  # a stop ends what the run met
            if task.kind == "ao" and task.sample_mode == CONTINUOUS:
                # regeneration restarts from the buffer's start; samples generated
                # without it are gone (the next start needs new ones)
                task.written = min(task.written, task.out_size) if task.regen else 0
            task.cond.notify_all()

    # ---- channels -----------------------------------------------------------------------
    def CreateAIVoltageChan(self, request, context):
        self._analog(request, "ai", False, request.terminal_config_raw)
        return pb.CreateAIVoltageChanResponse()

    def CreateAICurrentChan(self, request, context):
        self._analog(request, "ai", True, request.terminal_config_raw)
        return pb.CreateAICurrentChanResponse()

    def CreateAOVoltageChan(self, request, context):
        self._analog(request, "ao", False)
        return pb.CreateAOVoltageChanResponse()

    def CreateAOCurrentChan(self, request, context):
        self._analog(request, "ao", True)
        return pb.CreateAOCurrentChanResponse()

    def CreateDOChan(self, request, context):
        self._digital(request, "do")
        return pb.CreateDOChanResponse()

    def CreateDIChan(self, request, context):
        self._digital(request, "di")
        return pb.CreateDIChanResponse()

    def _digital(self, request: Any, kind: str) -> None:
        """Digital channels of ``lines`` (line names, ranges, whole ports): one channel a
        line (``CHAN_PER_LINE``) or one for all of them (``CHAN_FOR_ALL_LINES``)."""
        task = self._task(request.task)
        given = expand(request.lines, required=True)
        lines = [line for name in given for line in self._port_lines(name)]
        assign = request.name_to_assign_to_lines
        if request.line_grouping_raw == 1:  # one channel for all lines
            name = assign or (given[0] if len(given) == 1 else request.lines.strip())
            chans = [Chan(name, line, kind, line=line) for line in lines]
        else:
            chans = [
                Chan(
                    f"{assign}{i}" if assign and len(lines) > 1 else assign or line,
                    line,
                    kind,
                    line=line,
                )
                for i, line in enumerate(lines)
            ]
        self._add(task, chans)

    def _port_lines(self, name: str) -> list[str]:
        """The lines a digital name stands for: a port's every line, or the line."""
        port = self._canonical["port"].get(name.lstrip("/").lower())
        if port is None:
            return [self._check_physical(name.lstrip("/"), "line")]
        width = self.dev.ports[int(port.rsplit("port", 1)[1])]
        return [f"{port}/line{i}" for i in range(width)]

    def CreateCICountEdgesChan(self, request, context):
        task = self._task(request.task)
        name = self._check_physical(request.counter.lstrip("/"), "ctr")
        wiring = self.rig.by_physical.get(name)
        chan = Chan(request.name_to_assign_to_channel or name, name, "ci", wiring=wiring)
        self._add(task, [chan])
        if wiring is not None:
            self.rig.counts[name] = float(request.initial_count)
        return pb.CreateCICountEdgesChanResponse()

    # ---- timing and triggers ------------------------------------------------------------
    def CfgSampClkTiming(self, request, context):
        task = self._task(request.task)
        self._cfg_timing(
            task,
            float(request.rate),
            int(request.samps_per_chan),
            request.sample_mode_raw,
            request.source,
        )
        return pb.CfgSampClkTimingResponse()

    def _cfg_timing(self, task: Task, rate: float, n: int, mode: int, source: str) -> None:
        """Sample-clock timing: ``rate`` [Hz], ``n`` samples a channel, sample ``mode``,
        clock ``source`` (""/OnboardClock, or another task's SampleClock)."""
        if not (math.isfinite(rate) and rate > 0):
            raise DaqmxStatus(E_INVALID_ATTRIBUTE_VALUE, f"sample rate {rate!r}")
        if mode not in (FINITE, CONTINUOUS, HWTSP):
            raise DaqmxStatus(E_INVALID_ATTRIBUTE_VALUE, f"sample mode {mode}")
        if task.running and not task.done:
            raise DaqmxStatus(E_TASK_RUNNING, f"task {task.name} is running")
        if task.kind == "do":
            raise DaqmxStatus(
                E_INVALID_ATTRIBUTE_VALUE,
                f"{task.name}: the twin's device writes digital lines on demand only "
                "(no sample clock for digital outputs)",
            )
        if mode == HWTSP and task.kind not in ("ai", "ao"):
            raise DaqmxStatus(
                E_INVALID_ATTRIBUTE_VALUE,
                f"{task.name}: hardware-timed single point is served for AI and AO tasks",
            )
        channels = max(1, len(task.chans))
        if n < 1:
            raise DaqmxStatus(
                E_INVALID_ATTRIBUTE_VALUE, f"{n} samples per channel: at least 1 is needed"
            )
        if n * channels > MAX_BUFFER_VALUES:
            raise DaqmxStatus(
                E_SAMPS_PER_CHAN_TOO_BIG,
                f"{n} samples × {channels} channel(s) exceed the twin's buffer of "
                f"{MAX_BUFFER_VALUES:,} values",
            )
        task.rate, task.samps_per_chan = rate, n
        task.sample_mode = mode
        task.clock_source = source
        if task.kind == "ao":  # finite: the buffer is the samples; continuous: auto-sized
            task.out = np.zeros((channels, n)) if task.sample_mode == FINITE else None
            task.written = 0

    def CfgDigEdgeStartTrig(self, request, context):
        task = self._task(request.task)
        if task.running and not task.done:
            raise DaqmxStatus(E_TASK_RUNNING, f"task {task.name} is running")
        task.trigger_source = request.trigger_source
        return pb.CfgDigEdgeStartTrigResponse()

    def DisableStartTrig(self, request, context):
        task = self._task(request.task)
        task.trigger_source = ""
        return pb.DisableStartTrigResponse()

    # ---- writes -------------------------------------------------------------------------
    def WriteAnalogF64(self, request, context):
        task = self._task(request.task)
        if task.kind != "ao":
            raise DaqmxStatus(E_PHYS_CHAN_MEAS_TYPE, f"{task.name} has no analogue outputs")
        nch, n = len(task.chans), int(request.num_samps_per_chan)
        data = np.asarray(request.write_array, float)
        if n < 1 or data.size != n * nch:
            raise DaqmxStatus(
                E_WRITE_NUM_CHANS_MISMATCH,
                f"{data.size} values for {n} samples × {nch} channel(s)",
            )
        x = (
            data.reshape(nch, n)
            if request.data_layout_raw != GROUP_BY_SCAN
            else data.reshape(n, nch).T
        )
        self._write_ao(task, x, bool(request.auto_start), request.timeout)
        return pb.WriteAnalogF64Response(samps_per_chan_written=n)

    def WriteAnalogScalarF64(self, request, context):
        task = self._task(request.task)
        if task.kind != "ao" or len(task.chans) != 1:
            raise DaqmxStatus(E_WRITE_NUM_CHANS_MISMATCH, "one analogue output expected")
        x = np.array([[float(request.value)]])
        self._write_ao(task, x, bool(request.auto_start), request.timeout)
        return pb.WriteAnalogScalarF64Response()

    def _write_ao(self, task: Task, x: np.ndarray, auto_start: bool, timeout: float) -> None:
        """Write samples ``x`` (channels × n, SI): on demand and HWTSP at once, else into
        the task's buffer; ``auto_start`` starts a stopped task after the write."""
        for i, c in enumerate(task.chans):
            if (
                not np.all(np.isfinite(x[i]))
                or x[i].min() < c.min - 1e-9
                or x[i].max() > c.max + 1e-9
            ):
                raise DaqmxStatus(
                    E_INVALID_ATTRIBUTE_VALUE,
                    f"{c.name}: a value outside the channel's {c.min:g} … {c.max:g}",
                )
        self._raise_async(task)
        if not task.timed or task.hwtsp:
            if task.hwtsp and x.shape[1] != 1:
                raise DaqmxStatus(
                    E_INVALID_ATTRIBUTE_VALUE,
                    f"{task.name}: a hardware-timed single-point task writes one sample a "
                    f"channel at a time ({x.shape[1]} given)",
                )
            self.rig.write_ao({c.physical: float(x[i, -1]) for i, c in enumerate(task.chans)})
            if task.hwtsp and auto_start and not task.running:
                self._start(task)
            return
        if task.sample_mode == FINITE:
            self._write_finite(task, x)
        else:
            self._write_stream(task, x, timeout)
        if auto_start and not (task.running and not task.done):
            self._start(task)

    def _write_finite(self, task: Task, x: np.ndarray) -> None:
        n = x.shape[1]
        if task.running:
            raise DaqmxStatus(
                E_TASK_RUNNING, f"{task.name} is running (stop it first): its buffer is fixed"
            )
        assert task.out is not None
        if task.written + n > task.samps_per_chan:
            raise DaqmxStatus(
                E_NO_MORE_SPACE,
                f"{task.name}: {task.written} samples written and {n} more exceed the "
                f"buffer of {task.samps_per_chan}",
            )
        task.out[:, task.written : task.written + n] = x
        task.written += n

    def _write_stream(self, task: Task, x: np.ndarray, timeout: float) -> None:
        """A continuous generation's buffer. Before the start the samples fill it (its
        size: ``output_buf_size``, else every sample written before the start); while
        it runs a write waits (up to ``timeout``) until the samples it would overwrite
        have gone to the device's FIFO (``AO_FIFO_SAMPLES`` ahead of the clock), −200292
        when they have not."""
        nch, n = x.shape
        with task.cond:
            if not (task.running and not task.done):
                size = task.output_buf or task.written + n
                if size * nch > MAX_BUFFER_VALUES:
                    raise DaqmxStatus(
                        E_SAMPS_PER_CHAN_TOO_BIG,
                        f"an output buffer of {size} samples × {nch} channel(s) exceeds the "
                        f"twin's {MAX_BUFFER_VALUES:,} values",
                    )
                if task.written + n > size:
                    raise DaqmxStatus(
                        E_NO_MORE_SPACE,
                        f"{task.name}: {task.written} samples written and {n} more exceed "
                        f"the output buffer of {size}",
                    )
                if task.out is None or task.out_size != size:
                    out = np.zeros((nch, size))
                    if task.out is not None and task.written:
                        out[:, : task.written] = task.out[:, : task.written]
                    task.out = out
                task.out[:, task.written : task.written + n] = x
                task.written += n
                return
            assert task.out is not None
            size = task.out_size
            if n > size:
                raise DaqmxStatus(
                    E_WRITE_FAILS_BUFFER_SIZE_AUTO,
                    f"{task.name}: a write of {n} samples is larger than the output buffer "
                    f"of {size} (set out_stream.output_buf_size, or write less at a time)",
                )
            if task.regen:  # the generation regenerated what was there: write after it
                task.written = max(task.written, task.generated)
            fifo = AO_FIFO_SAMPLES // max(1, nch)
            ok = task.cond.wait_for(
                lambda: (
                    task.written + n - task.generated - fifo <= size
                    or task.error is not None
                    or not task.running
                ),
                _wait_s(timeout),
            )
            self._raise_async(task)
            if not ok:
                raise DaqmxStatus(
                    E_SAMPLES_CAN_NOT_YET_BE_WRITTEN,
                    f"{task.name}: some or all of the {n} samples could not be written to "
                    "the buffer yet: more space will free up as the samples in it are "
                    "generated",
                )
            slots = (task.written + np.arange(n)) % size
            task.out[:, slots] = x
            task.written += n

    @staticmethod
    def _raise_async(task: Task) -> None:
        """The error a running generation or acquisition met (DAQmx reports it at the
        next call on the task until the task is stopped)."""
        if task.error is not None:
            raise DaqmxStatus(task.error.code, task.error.message)

    def WriteDigitalLines(self, request, context):
        task = self._task(request.task)
        if task.kind != "do":
            raise DaqmxStatus(E_PHYS_CHAN_MEAS_TYPE, f"{task.name} has no digital outputs")
        data = np.frombuffer(request.write_array, np.uint8)
        lines = [c.line for c in task.chans]
        n = int(request.num_samps_per_chan)
        if n < 1 or data.size != n * len(lines):
            raise DaqmxStatus(
                E_NUM_LINES_MISMATCH, f"{data.size} values for {n} samples × {len(lines)} lines"
            )
        last = (
            data.reshape(n, len(lines))[-1]
            if request.data_layout_raw == GROUP_BY_SCAN
            else (data.reshape(len(lines), n)[:, -1])
        )
        self._write_lines(task, [bool(v) for v in last], bool(request.auto_start))
        return pb.WriteDigitalLinesResponse(samps_per_chan_written=n)

    def WriteDigitalU32(self, request, context):
        data = np.asarray(request.write_array, np.uint64)
        n = self._write_words(request, data)
        return pb.WriteDigitalU32Response(samps_per_chan_written=n)

    def WriteDigitalU16(self, request, context):
        data = np.asarray(request.write_array, np.uint64) & 0xFFFF
        n = self._write_words(request, data)
        return pb.WriteDigitalU16Response(samps_per_chan_written=n)

    def WriteDigitalU8(self, request, context):
        data = np.frombuffer(request.write_array, np.uint8).astype(np.uint64)
        n = self._write_words(request, data)
        return pb.WriteDigitalU8Response(samps_per_chan_written=n)

    def _write_words(self, request: Any, data: np.ndarray) -> int:
        """A port-style write: one word a channel and sample (bit i its i-th line)."""
        task = self._task(request.task)
        if task.kind != "do":
            raise DaqmxStatus(E_PHYS_CHAN_MEAS_TYPE, f"{task.name} has no digital outputs")
        groups = self._line_groups(task)
        n = int(request.num_samps_per_chan)
        if n < 1 or data.size != n * len(groups):
            raise DaqmxStatus(
                E_WRITE_NUM_CHANS_MISMATCH,
                f"{data.size} values for {n} samples × {len(groups)} channel(s)",
            )
        x = (
            data.reshape(n, len(groups)).T
            if request.data_layout_raw == GROUP_BY_SCAN
            else data.reshape(len(groups), n)
        )
        levels = [
            bool((int(x[g, -1]) >> bit) & 1)
            for g, lines in enumerate(groups)
            for bit in range(len(lines))
        ]
        self._write_lines(task, levels, bool(request.auto_start))
        return n

    def WriteDigitalScalarU32(self, request, context):
        task = self._task(request.task)
        groups = self._line_groups(task)
        if task.kind != "do" or len(groups) != 1:
            raise DaqmxStatus(E_WRITE_NUM_CHANS_MISMATCH, "one digital output channel expected")
        v = int(request.value)
        self._write_lines(task, [bool((v >> b) & 1) for b in range(len(groups[0]))], True)
        return pb.WriteDigitalScalarU32Response()

    def _write_lines(self, task: Task, levels: list[bool], auto_start: bool) -> None:
        """Drive the task's lines (in channel order) to ``levels``, on demand (a write
        with ``auto_start`` starts the task, as DAQmx's does)."""
        lines = [c.line for c in task.chans]
        self.rig.write_lines(dict(zip(lines, levels, strict=True)))
        if auto_start and not task.running:
            task.running, task.done = True, False

    @staticmethod
    def _line_groups(task: Task) -> list[list[str]]:
        """The task's channels as lists of their lines (a port or multi-line channel
        carries several lines; bit i of its u32 value is its i-th line)."""
        groups: dict[str, list[str]] = {}
        for c in task.chans:
            groups.setdefault(c.name, []).append(c.line)
        return list(groups.values())

    # ---- reads --------------------------------------------------------------------------
    def ReadAnalogF64(self, request, context):
        task = self._task(request.task)
        if task.kind != "ai":
            raise DaqmxStatus(E_PHYS_CHAN_MEAS_TYPE, f"{task.name} has no analogue inputs")
        x, status = self._read(task, request)
        if request.fill_mode_raw == GROUP_BY_SCAN:
            x = x.T
        return pb.ReadAnalogF64Response(
            status=status,
            read_array=x.ravel().tolist(),
            samps_per_chan_read=x.size // max(1, len(task.chans)),
        )

    def ReadAnalogScalarF64(self, request, context):
        task = self._task(request.task)
        if task.kind != "ai" or len(task.chans) != 1:
            raise DaqmxStatus(E_PHYS_CHAN_MEAS_TYPE, "one analogue input expected")
        self._on_demand_wait(request.timeout)
        return pb.ReadAnalogScalarF64Response(value=float(self.rig.sample_now(task.chans)[0]))

    def ReadCounterU32Ex(self, request, context):
        task = self._task(request.task)
        if task.kind != "ci":
            raise DaqmxStatus(E_PHYS_CHAN_MEAS_TYPE, f"{task.name} has no counters")
        x, status = self._read(task, request)
        counts = np.mod(x, 2**32).astype(np.uint32)
        if request.fill_mode_raw == GROUP_BY_SCAN:
            counts = counts.T
        return pb.ReadCounterU32ExResponse(
            status=status, read_array=counts.ravel().tolist(), samps_per_chan_read=x.shape[1]
        )

    def ReadCounterF64Ex(self, request, context):
        """Counts as float64 (``Task.read`` of a counter task)."""
        task = self._task(request.task)
        if task.kind != "ci":
            raise DaqmxStatus(E_PHYS_CHAN_MEAS_TYPE, f"{task.name} has no counters")
        x, status = self._read(task, request)
        counts = np.mod(x, 2**32)
        if request.fill_mode_raw == GROUP_BY_SCAN:
            counts = counts.T
        return pb.ReadCounterF64ExResponse(
            status=status, read_array=counts.ravel().tolist(), samps_per_chan_read=x.shape[1]
        )

    def ReadCounterScalarU32(self, request, context):
        task = self._task(request.task)
        if task.kind != "ci" or len(task.chans) != 1:
            raise DaqmxStatus(E_PHYS_CHAN_MEAS_TYPE, "one counter expected")
        self._on_demand_wait(request.timeout)
        v = int(self.rig.sample_now(task.chans)[0]) % 2**32
        return pb.ReadCounterScalarU32Response(value=v)

    def ReadDigitalLines(self, request, context):
        task = self._digital_task(request.task)
        x, status = self._read(task, _SizedRequest(request, request.array_size_in_bytes))
        groups = self._row_groups(task)
        n = x.shape[1]
        levels = (x > 0.5).astype(np.uint8)
        if request.fill_mode_raw == GROUP_BY_SCAN:
            flat = levels.T.ravel()
        else:  # channel by channel, each sample's lines together
            flat = np.concatenate([levels[rows].T.ravel() for rows in groups])
        return pb.ReadDigitalLinesResponse(
            status=status,
            read_array=flat.tobytes(),
            samps_per_chan_read=n,
            num_bytes_per_samp=max(len(g) for g in groups),
        )

    def ReadDigitalU32(self, request, context):
        words, status, n = self._read_words(request)
        return pb.ReadDigitalU32Response(
            status=status, read_array=words.ravel().tolist(), samps_per_chan_read=n
        )

    def ReadDigitalU16(self, request, context):
        words, status, n = self._read_words(request)
        return pb.ReadDigitalU16Response(
            status=status, read_array=(words.ravel() & 0xFFFF).tolist(), samps_per_chan_read=n
        )

    def ReadDigitalU8(self, request, context):
        words, status, n = self._read_words(request)
        return pb.ReadDigitalU8Response(
            status=status,
            read_array=(words.ravel() & 0xFF).astype(np.uint8).tobytes(),
            samps_per_chan_read=n,
        )

    def _read_words(self, request: Any) -> tuple[np.ndarray, int, int]:
        """A port-style read: words (channels × n, or n × channels by scan), its status
        and the samples a channel read."""
        task = self._digital_task(request.task)
        lines_per_word = len(task.chans) / len(self._row_groups(task))
        size = int(request.array_size_in_samps * lines_per_word)
        x, status = self._read(task, _SizedRequest(request, size))
        words = self._words(task, x)
        if request.fill_mode_raw == GROUP_BY_SCAN:
            words = words.T
        return words, status, int(x.shape[1])

    def ReadDigitalScalarU32(self, request, context):
        task = self._digital_task(request.task)
        if len(self._row_groups(task)) != 1:
            raise DaqmxStatus(E_PHYS_CHAN_MEAS_TYPE, "one digital channel expected")
        x = self.rig.sample_now(task.chans)[:, None]
        return pb.ReadDigitalScalarU32Response(value=int(self._words(task, x)[0, 0]))

    def _digital_task(self, session: Session) -> Task:
        task = self._task(session)
        if task.kind not in ("di", "do"):
            raise DaqmxStatus(E_PHYS_CHAN_MEAS_TYPE, f"{task.name} has no digital lines")
        return task

    @staticmethod
    def _row_groups(task: Task) -> list[list[int]]:
        groups: dict[str, list[int]] = {}
        for i, c in enumerate(task.chans):
            groups.setdefault(c.name, []).append(i)
        return list(groups.values())

    def _words(self, task: Task, x: np.ndarray) -> np.ndarray:
        """Levels (lines × n) as one u32 a channel and sample: bit i its i-th line."""
        groups = self._row_groups(task)
        words = np.zeros((len(groups), x.shape[1]), np.uint64)
        for g, rows in enumerate(groups):
            for bit, r in enumerate(rows):
                words[g] |= (x[r] > 0.5).astype(np.uint64) << np.uint64(bit)
        return words.astype(np.uint32)

    def WaitForNextSampleClock(self, request, context):
        """HWTSP: wait for the task's next sample clock. A clock that passed before the
        call is late: DAQmx's −209802 (−209803 for three or more), as with its default
        (late errors not converted to warnings)."""
        task = self._task(request.task)
        if not task.hwtsp:
            raise DaqmxStatus(
                E_WAIT_NEXT_CLK_NOT_SUPPORTED,
                f"{task.name}: Wait For Next Sample Clock needs hardware-timed single-point "
                "sample mode",
            )
        if not (task.running and not task.done) or task.armed:
            raise DaqmxStatus(E_TASK_NOT_RUNNING, f"{task.name} is not running")
        expected = task.ticks_seen + 1
        now = clock_ticks(task)
        if now > expected:
            missed = now - expected
            task.ticks_seen = now
            raise DaqmxStatus(
                E_WAIT_NEXT_CLK_MISSED_3 if missed >= 3 else E_WAIT_NEXT_CLK_MISSED,
                f"{task.name}: Wait For Next Sample Clock detected {missed} missed sample "
                f"clock(s) since its last call: the loop is slower than {task.rate:g} Hz",
            )
        due = task.t0_wall + expected / task.rate
        delay = due - time.monotonic()
        if delay > _wait_s(request.timeout):
            raise DaqmxStatus(E_WAIT_UNTIL_DONE, f"{task.name}: no sample clock within the timeout")
        if delay > 0:
            time.sleep(delay)
        task.ticks_seen = expected
        return pb.WaitForNextSampleClockResponse(is_late=False)

    @staticmethod
    def _check_overrun(task: Task) -> None:
        if task.overrun:
            raise DaqmxStatus(
                E_SAMPLES_NO_LONGER_AVAILABLE,
                f"{task.name}: the application is not able to keep up with the hardware "
                f"acquisition: samples were overwritten in the buffer of {task.buffer} "
                "samples a channel before they were read; stop and start the task again",
            )

    @staticmethod
    def _default_read(task: Task) -> int:
        """READ_ALL_AVAILABLE: a finite task's samples still to come (DAQmx waits for
        them), a continuous task's samples in the buffer, one on-demand sample."""
        if not task.timed:
            return 1
        with task.cond:
            if task.sample_mode == FINITE:
                return max(0, task.samps_per_chan - (task.produced - task.available))
            return task.available

    def _on_demand_wait(self, timeout: float) -> None:
        if not self.rig.answering:  # a silent twin: the read waits out its timeout
            time.sleep(_wait_s(timeout))
            raise DaqmxStatus(
                E_SAMPLES_NOT_YET_AVAILABLE,
                "Some or all of the samples requested have not yet been acquired.",
            )

    def _read(self, task: Task, request: Any) -> tuple[np.ndarray, int]:
        """Samples of ``task`` (channels × n) and a DAQmx status: all ``n`` asked for, or
        what there was when the timeout passed (status −200284)."""
        nch = len(task.chans)
        n = int(request.num_samps_per_chan)
        if not task.timed:
            n = 1 if n < 1 else n
            if n > MAX_ON_DEMAND_SAMPLES:
                raise DaqmxStatus(
                    E_TOO_MANY, f"{n} on-demand samples; at most {MAX_ON_DEMAND_SAMPLES}"
                )
            if request.array_size_in_samps < n * nch:
                raise DaqmxStatus(E_READ_BUFFER_TOO_SMALL, "the read array is too small")
            self._on_demand_wait(request.timeout)
            row = self.rig.sample_now(task.chans)
            return np.repeat(row[:, None], n, axis=1), 0
        wait = _wait_s(request.timeout)
        if not task.running and not task.ended and not task.available:
            self._start(task)  # DAQmx starts a task a read finds stopped (auto-start)
        self._raise_async(task)
        if task.hwtsp:
            if n not in (-1, 1):
                raise DaqmxStatus(
                    E_INVALID_ATTRIBUTE_VALUE,
                    f"{task.name}: a hardware-timed single-point read takes one sample a "
                    f"channel ({n} asked for)",
                )
            n = 1
        with task.cond:
            if n < 0:  # READ_ALL_AVAILABLE
                n = self._default_read(task)
            remaining = task.samps_per_chan - (task.produced - task.available)
            self._check_overrun(task)
            if task.sample_mode == FINITE and n > remaining:
                raise DaqmxStatus(
                    E_SAMPLES_WILL_NEVER_BE_AVAILABLE,
                    f"{n} samples asked for; the finite task has {remaining} more",
                )
            if n * nch > MAX_READ_VALUES or request.array_size_in_samps < n * nch:
                raise DaqmxStatus(E_READ_BUFFER_TOO_SMALL, f"{n} × {nch} values in one read")
            task.cond.wait_for(
                lambda: task.available >= n or task.ended or not task.running or task.overrun,
                wait,
            )
            self._check_overrun(task)
            got = task.take(min(n, task.available))
        status = 0 if got.shape[1] == n else E_SAMPLES_NOT_YET_AVAILABLE
        return got, status

    # ---- attributes ---------------------------------------------------------------------
    def _attribute(self, scope: str, attr: int, target: str = "") -> Any:
        d = self.dev
        if scope == "system":
            table: dict[int, Any] = {
                0x1272: DRIVER_VERSION[0],
                0x1923: DRIVER_VERSION[1],
                0x2F22: DRIVER_VERSION[2],
                0x193B: d.name,
            }
        elif scope == "device":
            if target.lower() != d.name.lower():
                raise DaqmxStatus(E_INVALID_DEVICE_ID, f"Device identifier is invalid: {target}")
            table = {
                0x631: d.product,
                0x632: d.serial,  # SerialNum
                0x29A9: PRODUCT_CATEGORY_X_SERIES,  # ProductCategory
                0x2326: BUS_PCIE,  # BusType
                0x22CA: True,  # IsSimulated: the twin is no hardware
                0x231E: ", ".join(d.physical("ai")),
                0x231F: ", ".join(d.physical("ao")),
                0x2324: ", ".join(d.physical("ctr")),
                0x2325: ", ".join(d.physical("ctr")),
                0x2320: ", ".join(d.physical("line")),
                0x2322: ", ".join(d.physical("line")),
                0x2321: ", ".join(d.physical("port")),
                0x2323: ", ".join(d.physical("port")),
                0x298C: d.ai_max_single_chan_rate,
                0x298D: d.ai_max_multi_chan_rate,
                0x2997: d.ao_max_rate,
                0x298F: False,
                0x2990: list(d.all_ai_voltage_rngs),
                0x2991: list(d.ai_current_rngs),
                0x299B: list(d.ao_voltage_rngs),
                0x299C: list(d.ao_current_rngs),
                0x2FD2: [USAGE_VOLTAGE, USAGE_CURRENT],
                0x2FD3: [USAGE_VOLTAGE],
            }
        elif scope == "physical":
            self._check_physical(target.lstrip("/"), "ai")
            table = {0x2342: sum(TERM_BITS.values())}
        else:
            task = self.tasks.get(target)
            if task is None:
                raise DaqmxStatus(E_INVALID_TASK, f"task {target!r} does not exist")
            names = list(dict.fromkeys(c.name for c in task.chans))
            per_chan = max((sum(c.name == n for c in task.chans) for n in names), default=0)
            table = {
                0x1276: task.name,
                0x1273: ", ".join(names),
                0x2181: len(names),
                0x230E: d.name if task.chans else "",
                0x217B: len(names),  # read: channels read
                0x217E: len(names),  # write: channels written
                0x217F: per_chan,  # write: booleans (lines) a digital channel
                0x1823: ", ".join(names),  # read: ChannelsToRead (every channel)
                0x31E8: self._default_read(task),  # read: DefaultNumberOfSamplesToRead
                0x1223: task.available if task.timed else 0,  # read: AvailSampPerChan
                0x192A: task.produced,  # read: TotalSampPerChanAcquired
                0x1221: task.produced - task.available,  # read: CurrReadPos
                0x1215: False,  # read: ReadAllAvailSamp
                0x1300: task.sample_mode if task.timed else FINITE,  # SampQuantSampMode
                0x1310: task.samps_per_chan,  # timing: SampQuantSampPerChan
                0x1344: task.rate,  # timing: SampClkRate
                0x1347: SAMPLE_CLOCK if task.timed else ON_DEMAND,  # timing: SampTimingType
                0x217C: per_chan,  # read: DI.NumBooleansPerChan (lines a channel)
                0x1453: ALLOW_REGEN if task.regen else DONT_ALLOW_REGEN,  # write: RegenMode
                0x1460: self._space(task),  # write: SpaceAvail
                0x192B: task.generated if task.kind == "ao" else 0,  # TotalSampPerChanGenerated
                0x1458: (task.written % task.out_size) if task.out_size else 0,  # CurrWritePos
            }
        if attr not in table:
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"attribute 0x{attr:X} is not supported by the twin's device ({scope})",
            )
        return table[attr]

    def GetSystemInfoAttributeUInt32(self, request, context):
        return pb.GetSystemInfoAttributeUInt32Response(
            value=self._attribute("system", request.attribute_raw)
        )

    def GetSystemInfoAttributeString(self, request, context):
        return pb.GetSystemInfoAttributeStringResponse(
            value=self._attribute("system", request.attribute_raw)
        )

    def GetDeviceAttributeString(self, request, context):
        v = self._attribute("device", request.attribute_raw, request.device_name)
        return pb.GetDeviceAttributeStringResponse(value=str(v))

    def GetDeviceAttributeUInt32(self, request, context):
        v = self._attribute("device", request.attribute_raw, request.device_name)
        return pb.GetDeviceAttributeUInt32Response(value=int(v))

    def GetDeviceAttributeInt32(self, request, context):
        v = self._attribute("device", request.attribute_raw, request.device_name)
        return pb.GetDeviceAttributeInt32Response(value_raw=int(v))

    def ResetDevice(self, request, context):
        """DAQmx's reset: every task on the device aborted (not cleared), the analogue
        outputs to 0 V, the digital lines low."""
        self._check_device(request.device_name)
        with self._lock:
            tasks = list(self.tasks.values())
        for task in tasks:
            self._halt(task)
        self.rig.write_lines(dict.fromkeys({*self.rig.lines, *self.rig.levels}, False))
        self.rig.write_ao(dict.fromkeys(self._physical["ao"], 0.0))
        return pb.ResetDeviceResponse()

    def SelfTestDevice(self, request, context):
        self._check_device(request.device_name)
        if not self.rig.answering:
            raise DaqmxStatus(E_DEV_CANNOT_BE_ACCESSED, f"{self.dev.name} cannot be accessed")
        return pb.SelfTestDeviceResponse()

    def _check_device(self, name: str) -> None:
        if name.lower() != self.dev.name.lower():
            raise DaqmxStatus(E_INVALID_DEVICE_ID, f"Device identifier is invalid: {name}")

    def GetDeviceAttributeDouble(self, request, context):
        v = self._attribute("device", request.attribute_raw, request.device_name)
        return pb.GetDeviceAttributeDoubleResponse(value=float(v))

    def GetDeviceAttributeBool(self, request, context):
        v = self._attribute("device", request.attribute_raw, request.device_name)
        return pb.GetDeviceAttributeBoolResponse(value=bool(v))

    def GetDeviceAttributeDoubleArray(self, request, context):
        v = self._attribute("device", request.attribute_raw, request.device_name)
        return pb.GetDeviceAttributeDoubleArrayResponse(value=list(v))

    def GetDeviceAttributeInt32Array(self, request, context):
        v = self._attribute("device", request.attribute_raw, request.device_name)
        return pb.GetDeviceAttributeInt32ArrayResponse(value_raw=list(v))

    def GetPhysicalChanAttributeInt32(self, request, context):
        v = self._attribute("physical", request.attribute_raw, request.physical_channel)
        return pb.GetPhysicalChanAttributeInt32Response(value_raw=int(v))

    def GetTaskAttributeString(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetTaskAttributeStringResponse(value=str(v))

    def GetTaskAttributeUInt32(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetTaskAttributeUInt32Response(value=int(v))

    def GetReadAttributeUInt32(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetReadAttributeUInt32Response(value=int(v))

    def GetReadAttributeUInt64(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetReadAttributeUInt64Response(value=int(v))

    def GetWriteAttributeUInt32(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetWriteAttributeUInt32Response(value=int(v))

    # ---- timing and trigger properties set one by one ----------------------------------
    def _settable(self, session: Session) -> Task:
        task = self._task(session)
        if task.running and not task.done:
            raise DaqmxStatus(E_TASK_RUNNING, f"task {task.name} is running")
        return task

    def _timing(self, task: Task, **changes: Any) -> None:
        """Change the task's timing as ``cfg_samp_clk_timing`` would, checked alike."""
        rate = float(changes.get("rate", task.rate or 1000.0))
        n = int(changes.get("n", task.samps_per_chan or 1000))
        mode = int(changes.get("mode", task.sample_mode or FINITE))
        source = str(changes.get("source", task.clock_source))
        self._cfg_timing(task, rate, n, mode, source)

    def SetTimingAttributeString(self, request, context):
        task = self._settable(request.task)
        if request.attribute_raw != 0x1852:  # SampClk_Src
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"timing attribute 0x{request.attribute_raw:X} is not supported by the twin",
            )
        source = request.value
        if task.timed:
            self._timing(task, source=source)
        else:
            task.clock_source = source  # taken up when the timing is set
        return pb.SetTimingAttributeStringResponse()

    def GetTimingAttributeString(self, request, context):
        task = self._task(request.task)
        if request.attribute_raw != 0x1852:
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"timing attribute 0x{request.attribute_raw:X} is not supported by the twin",
            )
        src = task.clock_source if task.clocked_by_other else "OnboardClock"
        return pb.GetTimingAttributeStringResponse(value=src)

    def SetTimingAttributeDouble(self, request, context):
        task = self._settable(request.task)
        if request.attribute_raw != 0x1344:  # SampClk_Rate
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"timing attribute 0x{request.attribute_raw:X} is not supported by the twin",
            )
        self._timing(task, rate=request.value)
        return pb.SetTimingAttributeDoubleResponse()

    def SetTimingAttributeUInt64(self, request, context):
        task = self._settable(request.task)
        if request.attribute_raw != 0x1310:  # SampQuant_SampPerChan
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"timing attribute 0x{request.attribute_raw:X} is not supported by the twin",
            )
        self._timing(task, n=min(int(request.value), 2**62))
        return pb.SetTimingAttributeUInt64Response()

    def SetTimingAttributeInt32(self, request, context):
        task = self._settable(request.task)
        attr, value = request.attribute_raw, int(request.value_raw)
        if attr == 0x1300:  # SampQuant_SampMode
            self._timing(task, mode=value)
        elif attr == 0x1347 and value == SAMPLE_CLOCK:  # SampTimingType
            self._timing(task)
        elif attr == 0x1347 and value == ON_DEMAND:
            task.rate, task.samps_per_chan, task.sample_mode = 0.0, 0, 0
            task.out, task.written = None, 0
        else:
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"timing attribute 0x{attr:X} = {value} is not supported by the twin",
            )
        return pb.SetTimingAttributeInt32Response()

    def SetTrigAttributeString(self, request, context):
        task = self._settable(request.task)
        if request.attribute_raw != 0x1407:  # StartTrig_DigEdge_Src
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"trigger attribute 0x{request.attribute_raw:X} is not supported by the twin",
            )
        task.trigger_source = request.value
        return pb.SetTrigAttributeStringResponse()

    def GetTrigAttributeString(self, request, context):
        task = self._task(request.task)
        if request.attribute_raw != 0x1407:
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"trigger attribute 0x{request.attribute_raw:X} is not supported by the twin",
            )
        return pb.GetTrigAttributeStringResponse(value=task.trigger_source)

    def SetTrigAttributeInt32(self, request, context):
        task = self._settable(request.task)
        attr, value = request.attribute_raw, int(request.value_raw)
        if attr != 0x1393 or value not in (TRIG_DIGITAL_EDGE, TRIG_NONE):  # StartTrig_Type
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"trigger attribute 0x{attr:X} = {value} is not supported by the twin",
            )
        if value == TRIG_NONE:
            task.trigger_source = ""
        return pb.SetTrigAttributeInt32Response()

    def GetTrigAttributeInt32(self, request, context):
        task = self._task(request.task)
        if request.attribute_raw != 0x1393:
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"trigger attribute 0x{request.attribute_raw:X} is not supported by the twin",
            )
        value = TRIG_DIGITAL_EDGE if task.trigger_source else TRIG_NONE
        return pb.GetTrigAttributeInt32Response(value_raw=value)

    def GetTimingAttributeDouble(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetTimingAttributeDoubleResponse(value=float(v))

    def SetBufferAttributeUInt32(self, request, context):
        task = self._task(request.task)
        attr = request.attribute_raw
        if attr not in (0x186C, 0x186D):  # Buf_Input_BufSize, Buf_Output_BufSize
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"buffer attribute 0x{attr:X} is not supported by the twin",
            )
        if task.running and not task.done:
            raise DaqmxStatus(E_TASK_RUNNING, f"task {task.name} is running")
        if request.value * max(1, len(task.chans)) > MAX_BUFFER_VALUES:
            raise DaqmxStatus(
                E_SAMPS_PER_CHAN_TOO_BIG, f"a buffer of {request.value} samples a channel"
            )
        if attr == 0x186C:
            task.input_buf = int(request.value)
        else:
            task.output_buf = int(request.value)
            if task.kind == "ao" and task.sample_mode != FINITE:
                task.out, task.written = None, 0
        return pb.SetBufferAttributeUInt32Response()

    def GetBufferAttributeUInt32(self, request, context):
        task = self._task(request.task)
        attr = request.attribute_raw
        if attr == 0x186C:
            return pb.GetBufferAttributeUInt32Response(
                value=task.buffer if task.timed and task.kind != "ao" and not task.hwtsp else 0
            )
        if attr == 0x186D:
            size = task.output_buf or task.out_size
            return pb.GetBufferAttributeUInt32Response(value=size if task.kind == "ao" else 0)
        raise DaqmxStatus(
            E_ATTRIBUTE_NOT_SUPPORTED,
            f"buffer attribute 0x{attr:X} is not supported by the twin",
        )

    def SetWriteAttributeInt32(self, request, context):
        task = self._task(request.task)
        if request.attribute_raw != 0x1453 or task.kind != "ao":  # RegenMode
            raise DaqmxStatus(
                E_ATTRIBUTE_NOT_SUPPORTED,
                f"write attribute 0x{request.attribute_raw:X} is not supported by the twin",
            )
        if request.value_raw not in (ALLOW_REGEN, DONT_ALLOW_REGEN):
            raise DaqmxStatus(E_INVALID_ATTRIBUTE_VALUE, f"regeneration mode {request.value_raw}")
        if task.running and not task.done:
            raise DaqmxStatus(E_TASK_RUNNING, f"task {task.name} is running")
        task.regen = request.value_raw == ALLOW_REGEN
        return pb.SetWriteAttributeInt32Response()

    def GetWriteAttributeInt32(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetWriteAttributeInt32Response(value_raw=int(v))

    def GetWriteAttributeUInt64(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetWriteAttributeUInt64Response(value=int(v))

    @staticmethod
    def _space(task: Task) -> int:
        """An output buffer's free space [samples a channel]."""
        if task.kind != "ao" or not task.out_size:
            return 0
        if not (task.running and not task.done):
            return task.out_size - task.written
        fifo = AO_FIFO_SAMPLES // max(1, len(task.chans))
        return max(0, min(task.out_size, task.out_size - (task.written - task.generated - fifo)))

    def GetChanAttributeDouble(self, request, context):
        task = self._task(request.task)
        c = self._chan(task, request.channel)
        attr = request.attribute_raw
        if attr in (0x1186, 0x17DD) and c.kind == ("ao" if attr == 0x1186 else "ai"):
            return pb.GetChanAttributeDoubleResponse(value=c.max)  # AO_Max, AI_Max
        if attr in (0x1187, 0x17DE) and c.kind == ("ao" if attr == 0x1187 else "ai"):
            return pb.GetChanAttributeDoubleResponse(value=c.min)  # AO_Min, AI_Min
        raise DaqmxStatus(
            E_ATTRIBUTE_NOT_SUPPORTED,
            f"channel attribute 0x{attr:X} is not supported by the twin ({c.kind})",
        )

    def _chan(self, task: Task, channel: str) -> Chan:
        names = {n.lower() for n in expand(channel)}
        chans = [
            c for c in task.chans if c.name.lower() in names or c.physical.lower() in names
        ] or task.chans
        if not chans:
            raise DaqmxStatus(E_INVALID_TASK, f"{task.name} has no channel {channel!r}")
        return chans[0]

    def GetTimingAttributeInt32(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetTimingAttributeInt32Response(value_raw=int(v))

    def GetReadAttributeString(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetReadAttributeStringResponse(value=str(v))

    def GetReadAttributeBool(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetReadAttributeBoolResponse(value=bool(v))

    def GetTimingAttributeUInt64(self, request, context):
        v = self._attribute("task", request.attribute_raw, request.task.name)
        return pb.GetTimingAttributeUInt64Response(value=int(v))

    def GetChanAttributeInt32(self, request, context):
        task = self._task(request.task)
        attr = request.attribute_raw
        names = {n.lower() for n in expand(request.channel)}
        chans = [
            c for c in task.chans if c.name.lower() in names or c.physical.lower() in names
        ] or task.chans
        if not chans:
            raise DaqmxStatus(E_INVALID_TASK, f"{task.name} has no channel {request.channel!r}")
        c = chans[0]
        if attr == 0x187F:  # ChanType
            return pb.GetChanAttributeInt32Response(value_raw=CHAN_TYPES[c.kind])
        if attr == 0x695 and c.kind == "ai":  # AI_MeasType
            value = USAGE_CURRENT if c.current else USAGE_VOLTAGE
            return pb.GetChanAttributeInt32Response(value_raw=value)
        if attr == 0x18A0 and c.kind == "ci":  # CI_MeasType
            return pb.GetChanAttributeInt32Response(value_raw=COUNT_EDGES)
        if attr == 0x1108 and c.kind == "ao":  # AO_OutputType
            value = USAGE_CURRENT if c.current else USAGE_VOLTAGE
            return pb.GetChanAttributeInt32Response(value_raw=value)
        raise DaqmxStatus(
            E_ATTRIBUTE_NOT_SUPPORTED,
            f"channel attribute 0x{attr:X} is not supported by the twin ({c.kind})",
        )

    # ---- events -------------------------------------------------------------------------
    def RegisterEveryNSamplesEvent(self, request, context):
        """A stream of one response each time ``n_samples`` more samples a channel have
        been acquired into the buffer (inputs) or transferred from it (outputs), while
        the task exists and the event stays registered. Checked before the stream opens,
        so nidaqmx's registration sees an error at once."""
        task = self._task(request.task)
        kind, n = int(request.every_n_samples_event_type_raw), int(request.n_samples)
        wanted = TRANSFERRED_FROM_BUFFER if task.kind == "ao" else ACQUIRED_INTO_BUFFER
        if kind != wanted:
            raise DaqmxStatus(
                E_EVERY_N_NOT_SUPPORTED,
                f"{task.name}: every-N-samples event type {kind}: a {task.kind} task has "
                f"type {wanted} only",
            )
        if not task.timed or task.hwtsp:
            raise DaqmxStatus(
                E_EVERY_N_NON_BUFFERED,
                f"{task.name}: every-N-samples events need a buffered (sample-clocked) task",
            )
        if n < 1 or n > MAX_BUFFER_VALUES:
            raise DaqmxStatus(E_INVALID_ATTRIBUTE_VALUE, f"every {n} samples")
        if task.every_n is not None:
            raise DaqmxStatus(E_EVENT_REGISTERED, f"{task.name}: the event is registered already")
        with self._lock:
            if self._streams >= MAX_EVENT_STREAMS:
                raise DaqmxStatus(E_TOO_MANY, f"more than {MAX_EVENT_STREAMS} event streams")
            self._streams += 1
        task.every_n = (kind, n)
        context.send_initial_metadata(())
        return self._every_n(task, kind, n, context)

    def _every_n(self, task: Task, kind: int, n: int, context: Any) -> Iterator[Any]:
        registered = task.every_n
        try:
            fired = 0
            while context.is_active() and task.every_n is registered:
                if self.tasks.get(task.name) is not task:
                    return  # cleared
                with task.cond:
                    count = task.generated if kind == TRANSFERRED_FROM_BUFFER else task.produced
                    if count < fired * n or not task.running:
                        fired = count // n  # a restart counts anew
                    if count < (fired + 1) * n:
                        task.cond.wait(0.1)
                        continue
                fired += 1
                yield pb.RegisterEveryNSamplesEventResponse(
                    status=0, every_n_samples_event_type_raw=kind, n_samples=n
                )
        finally:
            with self._lock:
                self._streams -= 1
            if task.every_n is registered:
                task.every_n = None

    def UnregisterEveryNSamplesEvent(self, request, context):
        task = self._task(request.task)
        task.every_n = None
        with task.cond:
            task.cond.notify_all()
        return pb.UnregisterEveryNSamplesEventResponse()

    def GetErrorString(self, request, context):
        return pb.GetErrorStringResponse(
            error_string=ERROR_STRINGS.get(request.error_code, f"DAQmx error {request.error_code}")
        )


#: what GetErrorString answers for the codes this server returns in a response's status
ERROR_STRINGS = {
    E_SAMPLES_NOT_YET_AVAILABLE: "Some or all of the samples requested have not yet been acquired.",
}


class _SizedRequest:
    """A digital read's request seen as an analogue one's: its array size in samples
    (lines for the line reads, channels for the word reads)."""

    def __init__(self, request: Any, size: int) -> None:
        self.num_samps_per_chan = request.num_samps_per_chan
        self.timeout = request.timeout
        self.array_size_in_samps = int(size)


def _peer(context: Any) -> str:
    try:
        return str(context.peer())
    except Exception:  # a context without a peer (tests calling the servicer directly)
        return ""


def _wait_s(timeout: float) -> float:
    """A DAQmx timeout [s] (−1: wait forever) as a bounded wait."""
    t = float(timeout)
    if not math.isfinite(t) or t < 0:
        return MAX_WAIT_S
    return min(t, MAX_WAIT_S)


def _wrap(name: str, method: Callable[..., Any], servicer: NidaqServicer) -> Callable[..., Any]:
    """An RPC handler: DaqmxStatus → the gRPC error nidaqmx turns into DaqError (code in
    ``ni-error``); any other exception → INTERNAL, never a crash."""

    def handler(request: Any, context: grpc.ServicerContext) -> Any:
        servicer.counters["frames_in"] += 1
        servicer.calls[name] = servicer.calls.get(name, 0) + 1
        try:
            return method(request, context)
        except DaqmxStatus as e:
            servicer.counters["errors"] += 1
            code = str(e.code)
            servicer.error_codes[code] = servicer.error_codes.get(code, 0) + 1
            log.info("%s: DAQmx error %d: %s", name, e.code, e.message)
            context.set_trailing_metadata((("ni-error", str(e.code)),))
            context.abort(grpc.StatusCode.UNKNOWN, e.message)
        except Exception as e:
            if isinstance(e, grpc.RpcError) or type(e).__name__ == "_AbortError":
                raise
            servicer.counters["errors"] += 1
            servicer.error_codes["internal"] = servicer.error_codes.get("internal", 0) + 1
            log.exception("%s failed", name)
            context.abort(grpc.StatusCode.INTERNAL, f"{name}: {type(e).__name__}: {e}")

    return handler


def unsupported_code(name: str) -> int:
    """The DAQmx error a device without the feature answers an RPC with: an attribute
    it lacks −200452, a channel type −200431 (the physical channel does not support the
    measurement), an every-N-samples event −200981, a signal event −200982, any other
    function −209876 (FunctionNotSupportedForDevice)."""
    if "Attribute" in name:
        return E_ATTRIBUTE_NOT_SUPPORTED
    if name.startswith("Create") and name.endswith("Chan"):
        return E_PHYS_CHAN_MEAS_TYPE
    if name == "RegisterEveryNSamplesEvent":
        return E_EVERY_N_NOT_SUPPORTED
    if name == "RegisterSignalEvent":
        return E_SIGNAL_EVENTS_NOT_SUPPORTED
    return E_FUNCTION_NOT_SUPPORTED


def _unimplemented(name: str, servicer: NidaqServicer) -> Callable[..., Any]:
    code = unsupported_code(name)

    def handler(request: Any, context: grpc.ServicerContext) -> Any:
        servicer.counters["frames_in"] += 1
        servicer.counters["errors"] += 1
        servicer.calls[name] = servicer.calls.get(name, 0) + 1
        servicer.error_codes[str(code)] = servicer.error_codes.get(str(code), 0) + 1
        log.info("unsupported RPC %s: DAQmx error %d", name, code)
        context.set_trailing_metadata((("ni-error", str(code)),))
        context.abort(
            grpc.StatusCode.UNKNOWN,
            f"{name} is not supported by the ValveBench twin's NI-DAQmx device",
        )

    return handler


def implemented_rpcs() -> list[str]:
    """The RPCs the twin's device answers (the rest answer the DAQmx error of a device
    without the feature: :func:`unsupported_code`)."""
    base = pb_grpc.NiDAQmxServicer
    return sorted(
        n
        for n, v in vars(NidaqServicer).items()
        if callable(v) and n[:1].isupper() and hasattr(base, n)
    )


def _bind(servicer: NidaqServicer, server: grpc.Server) -> None:
    """Register every RPC of the service: ours wrapped, the rest answering the DAQmx
    error of an unsupported feature, with their name."""
    ours = set(implemented_rpcs())
    proxy = type("Handlers", (), {})()
    for name in dir(pb_grpc.NiDAQmxServicer):
        if not name[:1].isupper():
            continue
        handler = (
            _wrap(name, getattr(servicer, name), servicer)
            if name in ours
            else _unimplemented(name, servicer)
        )
        setattr(proxy, name, handler)
    pb_grpc.add_NiDAQmxServicer_to_server(proxy, server)
