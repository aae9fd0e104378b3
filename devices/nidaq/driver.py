"""NidaqDevice: the bench's NI-DAQmx rig behind the :class:`~devices.base.Device` protocol.

Driven through nidaqmx's public API only (tasks, channels, timing, stream readers and
writers): on a lab PC through the local NI-DAQmx driver, or with ``grpc_address``
through NI's gRPC device API — NI's gRPC device server, or the twin served by
:mod:`devices.hil.nidaq`. The rig file (:mod:`devices.rigfile`) says what is wired.

- ``configure``: supply setpoint and command 0 on the analogue outputs, then the
  circuit's manifold lines and the supply's enable line, then it waits until the
  measured pressures are steady and the supply at its setpoint.
- ``acquire``: the command (and the load valve, and the held supply setpoint) written
  to one AO task, finite and hardware-timed; the AI task (and a counter input for a
  gear flow meter) sampled on the AO's sample clock, so command and response share one
  clock; read in chunks of about 50 ms.
- ``read``/``health``: on-demand samples between acquisitions (the last chunk's during
  one); ``stop`` ends the acquisition; ``safe``: command 0, supply setpoint 0, every line
  low (supply dumped, manifold isolated) — every task cleared on every path, never
  raising, also when the driver or server is gone.

NI errors (``DaqError``: code and message) become :class:`DeviceFault` with the code in
the reason; a gRPC server that stops answering is a DeviceFault too (every call has a
deadline).
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from core.channels import CHANNELS, Circuit
from core.signals import SignalRange

from ..base import (
    BaseDevice,
    Chunk,
    DeviceFault,
    FaultCode,
    Health,
    Sample,
    supply_reached,
)
from ..registry import KINDS
from ..rig import RigProfile
from ..rigfile import AnalogWiring, CounterWiring, RigFile
from ..waveforms import Waveform, sample_count
from .planning import (
    DeviceLimits,
    Needs,
    NidaqCapabilities,
    acquisition_needs,
    device_limits,
    device_problems,
)

if TYPE_CHECKING:
    from ..registry import DeviceOptions, RunSetup

NIDAQ = KINDS["nidaq"]

log = logging.getLogger(__name__)

#: deadline of one gRPC call [s]; a read's is its own timeout plus this
RPC_TIMEOUT_S = 5.0
#: safe() gives each of its calls this long: a server that hangs does not hold it up
SAFE_RPC_TIMEOUT_S = 1.0
#: how long a chunk's read may wait beyond its samples' duration (the clock's start,
#: scheduling); past it the read times out as the DAQ's does (−200284)
READ_MARGIN_S = 1.0
#: values one write or read moves (a gRPC message stays well below its 4 MB default)
MAX_TRANSFER_VALUES = 2**18
#: settling: checked every 20 ms; steady when port and supply pressures move less than
#: max(1 % of the supply, 0.5 bar) between three successive checks (the readings carry
#: the transducers' noise, 0.05 bar rms by default)
SETTLE_CHECK_S = 0.02
SETTLE_TOL_FRACTION = 0.01
SETTLE_TOL_BAR = 0.5


# ---- gRPC deadlines -----------------------------------------------------------------------------
class _Details(
    collections.namedtuple(
        "_Details",
        ("method", "timeout", "metadata", "credentials", "wait_for_ready", "compression"),
    )
):
    pass


class _Deadlines:
    """A unary client interceptor that gives every call a deadline."""

    def __init__(self) -> None:
        self.default_s = RPC_TIMEOUT_S

    def intercept_unary_unary(self, continuation: Any, details: Any, request: Any) -> Any:
        timeout = details.timeout
        if timeout is None:
            wait = float(getattr(request, "timeout", 0.0) or 0.0)
            timeout = (wait if 0 < wait < 600 else 0.0) + self.default_s
        return continuation(
            _Details(
                details.method,
                timeout,
                details.metadata,
                details.credentials,
                details.wait_for_ready,
                details.compression,
            ),
            request,
        )


def _interceptor_base() -> type:
    import grpc

    return type(
        "DeadlineInterceptor",
        (_Deadlines, grpc.UnaryUnaryClientInterceptor),
        {},
    )


# ---- the device ------------------------------------------------------------------------------
class NidaqDevice(BaseDevice):
    """The bench's NI-DAQmx rig. ``rig``: the rig file; ``profile``: the rig profile in
    force (sensors, settling; the rig file's with a recipe's ``rig:`` block on top);
    ``signal``: the valve's command signal (for ``command_signal``); ``grpc_address``
    ``HOST:PORT`` of an NI gRPC device server (None: the local NI-DAQmx driver)."""

    kind = "nidaq"

    @property
    def capabilities(self) -> NidaqCapabilities:  # type: ignore[override]
        """The rig file's, and the device's own limits once it is open."""
        return NidaqCapabilities.of(self.rig, self.limits)

    def __init__(
        self,
        rig: RigFile,
        profile: RigProfile | None = None,
        *,
        signal: SignalRange | None = None,
        grpc_address: str | None = None,
        chunk_s: float = 0.05,
    ) -> None:
        if rig.daq_kind != NIDAQ.rig_kind:
            raise ValueError(f"{rig.path}: daq.kind is {rig.daq_kind}, not {NIDAQ.rig_kind}")
        self.rig = rig
        self.profile = profile or rig.profile()
        self.signal = signal or SignalRange()
        self.grpc_address = grpc_address
        self.chunk_s = chunk_s
        self.limits: DeviceLimits | None = None
        self.counters: collections.Counter[str] = collections.Counter()
        self._channel: Any = None
        self._deadlines: _Deadlines | None = None
        self._tasks: dict[str, Any] = {}
        self._tasks_lock = threading.Lock()
        self._names = itertools.count(1)
        self._stop = threading.Event()
        self._open = False
        self._configured = False
        self._is_safe = True
        self._acquiring = False
        self._gone = False  # the driver or server stopped answering
        self._last_data = 0.0
        self._last: dict[str, float] = {}
        self._supply_bar = 0.0
        self._tank_bar = 0.0  # the tank setpoint (a rig with a back-pressure valve)
        self._tank_request: float | None = None
        self._circuit: Circuit | None = None
        self._session = f"vb{id(self) % 100000:05d}"

    # ---- lifecycle ---------------------------------------------------------------------
    def open(self) -> None:
        """Connect, check the rig file against the device, and drive the rig safe."""
        import nidaqmx.system

        if self.grpc_address:
            self._channel, self._deadlines = _deadline_channel_with_base(self.grpc_address)
        self._gone = False
        try:
            with self._daq("opening"):
                dev = nidaqmx.system.Device(self.rig.device, **self._grpc())
                problems = device_problems(self.rig, dev)
                self.limits = device_limits(dev)
        except DeviceFault:
            self._close_channel()
            raise
        if problems:
            self._close_channel()
            raise DeviceFault(
                "the rig file does not fit the device: " + "; ".join(map(str, problems)),
                code=FaultCode.RIG,
            )
        self._open = True
        self._is_safe = False
        self.safe()
        if self._gone:
            self._open = False
            self._close_channel()
            raise DeviceFault(
                f"the NI-DAQmx device {self._where()} does not answer", FaultCode.NO_ANSWER
            )
        log.info("NI-DAQmx %s (%s) open", self._where(), self.limits.product)

    def close(self) -> None:
        self.safe()
        self._open = False
        self._close_channel()

    def _close_channel(self) -> None:
        if self._channel is not None:
            with contextlib.suppress(Exception):
                self._channel.close()
            self._channel = None

    def _where(self) -> str:
        where = f"via gRPC at {self.grpc_address}" if self.grpc_address else "local driver"
        return f"{self.rig.device} ({where})"

    def _grpc(self, name: str = "") -> dict[str, Any]:
        if not self.grpc_address:
            return {}
        import nidaqmx

        return {"grpc_options": nidaqmx.GrpcSessionOptions(self._channel, name)}

    @contextlib.contextmanager
    def _daq(self, what: str) -> Iterator[None]:
        """NI errors → DeviceFault with the DAQmx code; a lost server → no_answer."""
        import nidaqmx.errors

        try:
            yield
        except nidaqmx.errors.DaqError as e:
            self.counters["daq_errors"] += 1
            first = str(e.args[0] if e.args else e).strip().splitlines()[0]
            raise DeviceFault(
                f"NI-DAQmx error {e.error_code} while {what}: {first}",
                code=FaultCode.DAQMX,
                daqmx_code=e.error_code,
            ) from e
        except nidaqmx.errors.RpcError as e:
            self._gone = True
            raise DeviceFault(
                f"the NI gRPC device server at {self.grpc_address} does not answer while "
                f"{what} ({e.rpc_code.name}: {e})",
                code=FaultCode.NO_ANSWER,
            ) from e
        except (OSError, RuntimeError) as e:
            if "DaqNotFound" in type(e).__name__ or "nicaiu" in str(e) or "nidaqmx" in str(e):
                raise DeviceFault(
                    f"no NI-DAQmx driver on this machine: {e}", FaultCode.NO_DRIVER
                ) from e
            raise
        except Exception as e:
            if type(e).__name__ == "DaqNotFoundError":
                raise DeviceFault(
                    f"no NI-DAQmx driver on this machine: {e}", FaultCode.NO_DRIVER
                ) from e
            raise

    def _task(self, purpose: str) -> Any:
        """A new task, registered so that safe() can clear it from any thread."""
        import nidaqmx

        name = f"{self._session}-{purpose}-{next(self._names)}"
        task = nidaqmx.Task(name, **self._grpc(name))
        with self._tasks_lock:
            self._tasks[name] = task
        return task

    def _clear(self, task: Any) -> None:
        """Abort and clear ``task`` (idempotent; errors logged, never raised)."""
        with self._tasks_lock:
            name = next((k for k, t in self._tasks.items() if t is task), None)
            if name is None:
                return
            del self._tasks[name]
        try:
            task.close()  # aborts a running task, then clears it
        except Exception as e:
            log.debug("clearing task %s: %s", name, e)

    def _clear_all(self) -> None:
        with self._tasks_lock:
            tasks = list(self._tasks.values())
        for t in tasks:
            self._clear(t)

    # ---- channels --------------------------------------------------------------------
    def _add_ai(self, task: Any, w: AnalogWiring) -> None:
        from nidaqmx.constants import CurrentShuntResistorLocation, TerminalConfiguration

        term = {
            "differential": TerminalConfiguration.DIFF,
            "rse": TerminalConfiguration.RSE,
            "nrse": TerminalConfiguration.NRSE,
            "pseudo_differential": TerminalConfiguration.PSEUDO_DIFF,
            "default": TerminalConfiguration.DEFAULT,
        }[w.terminal]
        lo, hi = (x * w.si_factor for x in w.range)
        if w.signal.kind == "current":
            task.ai_channels.add_ai_current_chan(
                w.physical,
                name_to_assign_to_channel=w.channel,
                terminal_config=term,
                min_val=lo,
                max_val=hi,
                shunt_resistor_loc=CurrentShuntResistorLocation.EXTERNAL
                if w.shunt_ohm
                else CurrentShuntResistorLocation.LET_DRIVER_CHOOSE,
                ext_shunt_resistor_val=w.shunt_ohm or 249.0,
            )
        else:
            task.ai_channels.add_ai_voltage_chan(
                w.physical,
                name_to_assign_to_channel=w.channel,
                terminal_config=term,
                min_val=lo,
                max_val=hi,
            )

    def _add_ao(self, task: Any, w: AnalogWiring) -> None:
        lo, hi = (x * w.si_factor for x in w.range)
        name = w.channel.replace(".", "_")
        if w.signal.kind == "current":
            task.ao_channels.add_ao_current_chan(
                w.physical, name_to_assign_to_channel=name, min_val=lo, max_val=hi
            )
        else:
            task.ao_channels.add_ao_voltage_chan(
                w.physical, name_to_assign_to_channel=name, min_val=lo, max_val=hi
            )

    def _outputs(self, command: float, supply_bar: float, load: float | None) -> dict[str, float]:
        """The analogue outputs' values (SI: V or A) for a command (relative), a supply
        setpoint [bar] and a load valve opening (0 … 1); the tank setpoint is the step's
        (:meth:`_set_tank`)."""
        rig = self.rig
        out = {rig.command.physical: _si(rig.command, command)}
        if rig.supply_setpoint is not None:
            out[rig.supply_setpoint.physical] = _si(rig.supply_setpoint, supply_bar)
        if rig.tank_setpoint is not None:
            out[rig.tank_setpoint.physical] = _si(rig.tank_setpoint, self._tank_bar)
        if rig.load_valve is not None and load is not None:
            out[rig.load_valve.physical] = _si(rig.load_valve, load)
        return out

    def _write_static(self, command: float, supply_bar: float, load: float | None) -> None:
        """On-demand values on the analogue outputs (held once the task is cleared)."""
        from nidaqmx.stream_writers import AnalogMultiChannelWriter

        values = self._outputs(command, supply_bar, load)
        by_physical = {w.physical: w for w in self.rig.outputs}
        task = self._task("ao")
        try:
            for physical in values:
                self._add_ao(task, by_physical[physical])
            AnalogMultiChannelWriter(task.out_stream, auto_start=True).write_one_sample(
                np.array(list(values.values()))
            )
        finally:
            self._clear(task)

    def _write_lines(self, high: set[str]) -> None:
        from nidaqmx.constants import LineGrouping
        from nidaqmx.stream_writers import DigitalMultiChannelWriter

        lines = self.rig.lines
        task = self._task("do")
        try:
            task.do_channels.add_do_chan(", ".join(lines), line_grouping=LineGrouping.CHAN_PER_LINE)
            DigitalMultiChannelWriter(task.out_stream, auto_start=True).write_one_sample_one_line(
                np.array([line in high for line in lines], dtype=bool)
            )
        finally:
            self._clear(task)

    # ---- protocol ------------------------------------------------------------------------
    def _check_usable(self) -> None:
        self._check_open()

    def _set_tank(self, tank_pressure_bar: float | None) -> None:
        """The tank setpoint of the step being configured (None: the rig profile's)."""
        self._tank_request = tank_pressure_bar

    def _configure(self, circuit: Circuit, supply_pressure_bar: float) -> None:
        self._configured = False
        self._is_safe = False
        if self.rig.tank_setpoint is not None:
            own = float(self.profile.tank_pressure_bar)
            self._tank_bar = own if self._tank_request is None else self._tank_request
            self._tank_request = None
        with self._daq(f"configuring {circuit} at {supply_pressure_bar:g} bar"):
            self._write_static(0.0, supply_pressure_bar, 1.0)
            high = set(self.rig.manifold[circuit])
            if self.rig.supply_enable:
                high.add(self.rig.supply_enable)
            self._write_lines(high)
        self._circuit, self._supply_bar = circuit, supply_pressure_bar
        self._settle(circuit, supply_pressure_bar)
        self._configured = True

    def _settle(self, circuit: Circuit, supply_bar: float) -> None:
        timeout = self.profile.settle_timeout_s
        tol = max(SETTLE_TOL_FRACTION * supply_bar, SETTLE_TOL_BAR)
        t0 = time.monotonic()
        prev, steady = None, 0
        while True:
            time.sleep(SETTLE_CHECK_S)
            s = self.read()
            now = np.array([s["p_a"], s["p_b"], s["p_p"]])
            if prev is not None and np.all(np.abs(now - prev) < tol):
                steady += 1
            else:
                steady = 0
            prev = now
            if steady >= 3 and supply_reached(s["p_p"], supply_bar):
                log.info(
                    "configured %s at %g bar (settled after %.0f ms)",
                    circuit,
                    supply_bar,
                    (time.monotonic() - t0) * 1e3,
                )
                return
            if time.monotonic() - t0 > timeout:
                raise DeviceFault(
                    f"pressures did not settle within {timeout:g} s after configuring "
                    f"{circuit} at {supply_bar:g} bar (supply {s['p_p']:.1f} bar, A "
                    f"{s['p_a']:.1f} bar, B {s['p_b']:.1f} bar)",
                    code=FaultCode.NOT_SETTLED,
                )

    def _acquire(
        self,
        waveform: Waveform,
        rate: float,
        load: Waveform | None,
        channels: tuple[str, ...] | None,
    ) -> Iterator[Chunk]:
        """The AO task plays the command (and the load valve, and holds the supply
        setpoint); the AI task (and the counter) sample on the AO's sample clock."""
        needs = acquisition_needs(
            self.rig, self._circuit, rate, load is not None, channels, self.limits
        )
        return self._play(waveform, rate, load, needs)

    def _play(
        self, waveform: Waveform, rate: float, load: Waveform | None, needs: Needs
    ) -> Iterator[Chunk]:
        from nidaqmx.constants import AcquisitionType, CountDirection
        from nidaqmx.stream_readers import AnalogMultiChannelReader, CounterReader
        from nidaqmx.stream_writers import AnalogMultiChannelWriter

        rig = self.rig
        n = sample_count(waveform.duration_s, rate)
        t = np.arange(n) / rate
        command = np.clip(waveform.render(t), -1.0, 1.0)
        opening = None if load is None else np.clip(load.render(t), 0.0, 1.0)
        self._stop.clear()
        self._is_safe = False
        self._acquiring = True
        analog = [w for c in needs.sampled if isinstance(w := rig.channels[c], AnalogWiring)]
        counter = rig.channels.get("flow") if needs.counter else None
        per_chunk = max(1, round(self.chunk_s * rate))
        clock = f"/{rig.command.device}/ao/SampleClock"
        tasks: list[Any] = []
        j = 0
        try:
            with self._daq("setting up the acquisition"):
                ao = self._task("gen")
                tasks.append(ao)
                outs = [rig.command]
                rows = [_si(rig.command, command)]
                if rig.supply_setpoint is not None:
                    outs.append(rig.supply_setpoint)
                    rows.append(np.full(n, _si(rig.supply_setpoint, self._supply_bar)))
                if rig.tank_setpoint is not None:
                    outs.append(rig.tank_setpoint)
                    rows.append(np.full(n, _si(rig.tank_setpoint, self._tank_bar)))
                if opening is not None and rig.load_valve is not None:
                    outs.append(rig.load_valve)
                    rows.append(_si(rig.load_valve, opening))
                for w in outs:
                    self._add_ao(ao, w)
                ao.timing.cfg_samp_clk_timing(
                    rate, sample_mode=AcquisitionType.FINITE, samps_per_chan=n
                )
                data_out = np.vstack(rows)
                writer = AnalogMultiChannelWriter(ao.out_stream, auto_start=False)
                step = max(1, MAX_TRANSFER_VALUES // len(outs))
                for k in range(0, n, step):
                    writer.write_many_sample(np.ascontiguousarray(data_out[:, k : k + step]))
                ai = self._task("acq")
                tasks.append(ai)
                for w in analog:
                    self._add_ai(ai, w)
                ai.timing.cfg_samp_clk_timing(
                    rate, source=clock, sample_mode=AcquisitionType.FINITE, samps_per_chan=n
                )
                ci = None
                if counter is not None:
                    ci = self._task("count")
                    tasks.append(ci)
                    ci.ci_channels.add_ci_count_edges_chan(
                        counter.physical, count_direction=CountDirection.EXTERNAL_SOURCE
                    )
                    ci.timing.cfg_samp_clk_timing(
                        rate, source=clock, sample_mode=AcquisitionType.FINITE, samps_per_chan=n
                    )
                ai.start()  # armed on the AO's clock
                if ci is not None:
                    ci.start()
                t_call = time.monotonic()
                ao.start()  # the clock runs: command and response from here
                # the clock started during the call: its midpoint (± half the call)
                self._started((t_call + time.monotonic()) / 2)
            reader = AnalogMultiChannelReader(ai.in_stream)
            creader = CounterReader(ci.in_stream) if ci is not None else None
            flow = _CountedFlow(counter, rate) if isinstance(counter, CounterWiring) else None
            while j < n and not self._stop.is_set():
                k = min(per_chunk, n - j)
                buf = np.empty((len(analog), k))
                try:
                    with self._daq(f"reading samples {j}–{j + k - 1} of {n}"):
                        reader.read_many_sample(buf, k, timeout=k / rate + READ_MARGIN_S)
                        counts = None
                        if creader is not None:
                            counts = np.empty(k, np.uint32)
                            creader.read_many_sample_uint32(
                                counts, k, timeout=k / rate + READ_MARGIN_S
                            )
                except DeviceFault:
                    if self._stop.is_set():  # stopped or made safe meanwhile: not a fault
                        break
                    raise
                data = {w.channel: w.to_value(buf[i] / w.si_factor) for i, w in enumerate(analog)}
                if flow is not None and counts is not None:
                    data["flow"] = flow.add(counts)
                self._last_data = time.monotonic()
                chunk = self._chunk(j, t[j : j + k], command[j : j + k], data, needs.absent)
                self._last = {c: float(v[-1]) for c, v in chunk.data.items()}
                yield chunk
                j += k
            if self._stop.is_set() and j < n:
                log.info("NI-DAQmx acquisition stopped after %d of %d samples", j, n)
        finally:
            self._acquiring = False
            for task in reversed(tasks):
                self._clear(task)

    def _chunk(
        self,
        index: int,
        t: np.ndarray,
        command: np.ndarray,
        data: dict[str, np.ndarray],
        absent: frozenset[str],
    ) -> Chunk:
        n = t.size
        data = dict(data)
        data["command"] = command.copy()
        data["command_signal"] = np.asarray(self.signal.from_relative(command))
        for ch in absent:
            data[ch] = np.full(n, math.nan)
        return Chunk(index, t, {k: data[k] for k in CHANNELS}, absent)

    def read(self) -> Sample:
        """One on-demand sample of every wired channel (during an acquisition: its
        newest samples); unwired channels NaN."""
        self._check_open()
        if self._acquiring and self._last:
            return Sample(time.time(), dict(self._last))
        from nidaqmx.stream_readers import AnalogMultiChannelReader, CounterReader

        analog = [
            w
            for w in self.rig.channels.values()
            if isinstance(w, AnalogWiring) and w.direction == "ai"
        ]
        values = dict.fromkeys(CHANNELS, math.nan)
        with self._daq("reading the sensors"):
            task = self._task("read")
            try:
                for w in analog:
                    self._add_ai(task, w)
                buf = np.empty(len(analog))
                AnalogMultiChannelReader(task.in_stream).read_one_sample(buf, timeout=1.0)
            finally:
                self._clear(task)
            counter = self.rig.channels.get("flow")
            if isinstance(counter, CounterWiring):
                ct = self._task("count")
                try:
                    ct.ci_channels.add_ci_count_edges_chan(counter.physical)
                    r = CounterReader(ct.in_stream)
                    c0, t0 = r.read_one_sample_uint32(timeout=1.0), time.monotonic()
                    time.sleep(max(counter.window_s, 0.02))
                    c1, t1 = r.read_one_sample_uint32(timeout=1.0), time.monotonic()
                finally:
                    self._clear(ct)
                dc = ((int(c1) - int(c0) + 2**31) % 2**32) - 2**31
                values["flow"] = dc / (t1 - t0) / counter.pulses_per_litre * 60.0
        for i, w in enumerate(analog):
            values[w.channel] = float(w.to_value(buf[i] / w.si_factor))
        values["command"] = 0.0  # held between acquisitions (configure and safe write 0)
        values["command_signal"] = float(self.signal.from_relative(values["command"]))
        self._last_data = time.monotonic()
        return Sample(time.time(), values)

    def stop(self) -> None:
        self._stop.set()

    def safe(self) -> None:
        """Every task cleared, command 0, supply and tank setpoints 0, every line low (supply
        dumped, manifold isolated). Idempotent, never raises; a driver or server that
        is gone is logged (the rig's own fail-safe must then hold the valve)."""
        self._stop.set()
        self._configured = False
        try:
            self._clear_all()
            if not self._open or self._is_safe:
                return
            if self._gone:
                log.error(
                    "safe(): the NI-DAQmx device %s does not answer; its outputs hold "
                    "their last values — the rig's own fail-safe must act",
                    self._where(),
                )
                self._is_safe = True
                return
            if self._deadlines is not None:
                self._deadlines.default_s = SAFE_RPC_TIMEOUT_S
            self._tank_bar = 0.0
            try:
                steps: tuple[tuple[str, Callable[[], None]], ...] = (
                    ("command 0", lambda: self._write_static(0.0, 0.0, None)),
                    ("lines low", lambda: self._write_lines(set())),
                )
                for what, act in steps:
                    try:
                        with self._daq(f"making the rig safe ({what})"):
                            act()
                    except DeviceFault as e:
                        log.error("safe(): %s", e.reason)
                        if self._gone:
                            break
            finally:
                if self._deadlines is not None:
                    self._deadlines.default_s = RPC_TIMEOUT_S
                self._clear_all()
            self._is_safe = True
            self._circuit, self._supply_bar = None, 0.0
            log.info("NI-DAQmx rig safe: command 0, supply dumped, manifold isolated")
        except Exception:  # safe() must never raise
            log.exception("safe(): unexpected error; the rig's state is unknown")
            self._is_safe = True

    def health(self) -> Health:
        """During an acquisition: the age of the newest chunk; between: an on-demand
        read (its failure a fault, with the DAQmx code)."""
        if not self._open:
            return Health(math.inf, ("closed",), "closed")
        if self._acquiring:
            age = time.monotonic() - self._last_data if self._last_data else 0.0
            return Health(age, (), "running")
        try:
            self.read()
        except DeviceFault as e:
            return Health(math.inf, (e.reason,), "not_answering")
        state = "safe" if self._is_safe else ("configured" if self._configured else "open")
        return Health(0.0, (), state)

    def describe(self) -> dict[str, Any]:
        limits = self.limits
        max_rate = self.rig.max_rate_hz
        if limits is not None:
            analog = sum(
                1
                for w in self.rig.channels.values()
                if isinstance(w, AnalogWiring) and w.direction == "ai"
            )
            max_rate = min(max_rate, limits.ai_max_rate_hz(max(1, analog)), limits.ao_max_rate_hz)
        return {
            "kind": self.kind,
            "device": self.rig.device,
            "product": limits.product if limits else None,
            "interpreter": f"grpc {self.grpc_address}" if self.grpc_address else "local",
            "rig_file": self.rig.path,
            "rig_name": self.rig.name,
            "max_sample_rate_hz": max_rate,
            "limits": None if limits is None else limits.__dict__,
            "wiring": self.rig.wiring_table(),
            "counters": dict(self.counters),
            "rig": {"meter_lag_ms": self.profile.hydraulics.meter_lag_ms},
            "units": {"command_signal": self.signal.unit},
        }

    def _check_open(self) -> None:
        if not self._open:
            raise DeviceFault("the NI-DAQmx device is not open", code=FaultCode.CLOSED)


def _deadline_channel_with_base(address: str) -> tuple[Any, _Deadlines]:
    import grpc

    deadlines = _interceptor_base()()
    channel = grpc.intercept_channel(
        grpc.insecure_channel(
            address,
            options=[
                ("grpc.max_receive_message_length", 32 * 1024 * 1024),
                ("grpc.max_send_message_length", 32 * 1024 * 1024),
                # never idle the connection: the served device clears the tasks of a
                # client whose connection has ended
                ("grpc.client_idle_timeout_ms", 2**31 - 1),
            ],
        ),
        deadlines,
    )
    return channel, deadlines


def _si(w: AnalogWiring, value: Any) -> Any:
    """Engineering value(s) → the output's DAQmx value (V, or A), within its range."""
    lo, hi = w.range
    return np.clip(w.to_signal(np.asarray(value, float)), lo, hi) * w.si_factor


class _CountedFlow:
    """Flow [l/min] from a gear meter's counts sampled on the sample clock: the count
    difference over the last ``window_s`` (a shorter one at the start)."""

    def __init__(self, w: CounterWiring, rate_hz: float) -> None:
        self.w, self.rate = w, rate_hz
        self.window = max(1, round(w.window_s * rate_hz))
        self.tail = np.empty(0, np.int64)

    def add(self, counts: np.ndarray) -> np.ndarray:
        raw = counts.astype(np.int64)
        if self.tail.size:
            base = self.tail[-1]
            raw = base + ((raw - (base % 2**32) + 2**31) % 2**32) - 2**31
        else:
            raw = np.concatenate(
                [[raw[0]], raw[0] + np.cumsum(((np.diff(raw) + 2**31) % 2**32) - 2**31)]
            )
        both = np.concatenate([self.tail, raw])
        idx = np.arange(self.tail.size, both.size)
        back = np.maximum(idx - self.window, 0)
        span = np.maximum(idx - back, 1)
        flow = (both[idx] - both[back]) / (span / self.rate) / self.w.pulses_per_litre * 60.0
        self.tail = both[-self.window :]
        return np.asarray(flow, dtype=float)


__all__ = ["NidaqDevice"]


def build(setup: RunSetup, options: DeviceOptions) -> NidaqDevice:
    """The NI-DAQmx device of a run (:data:`devices.registry.KINDS`): the rig file's
    wiring (checked by the registry: given, for nidaqmx), the run's rig profile, through
    ``options.nidaq_grpc`` when given."""
    if options.rig is None:  # pragma: no cover - the registry refuses it first
        raise ValueError("an NI-DAQmx device needs its rig file")
    return NidaqDevice(
        options.rig,
        setup.rig,
        signal=SignalRange.from_dict(setup.valve.signal),
        grpc_address=options.nidaq_grpc,
    )
