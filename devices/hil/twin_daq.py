"""The DAQ side of the rig's CAN protocol, played by the twin (hardware in the loop).

:class:`TwinDaq` obeys the bench's frames — manifold and supply, setpoints, the waveform
generator, emergency stop — on a real-time :class:`~devices.twin.TwinDevice`, and streams
measurement, status and monitor frames. It talks through two callables, so the same logic
serves any python-can bus (:func:`serve_on_bus`, e.g. the ``virtual`` interface in tests)
and the socketcand server of ``bench twin serve``.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import can
import numpy as np

from core.channels import Circuit

from ..base import DeviceFault, FaultCode
from ..can.blocks import BlockSender, buffer_problem, channels_of, to_counts
from ..can.generator import GeneratorSetup
from ..can.protocol import (
    ADJUSTABLE,
    CIRCUIT_CODE,
    CODE_CIRCUIT,
    MEASURED_CHANNELS,
    MEASUREMENT_SIGNALS,
    MONITOR_HZ,
    MONITOR_SIGNALS,
    STATES,
    STATUS_HZ,
    channel_frames,
    decode,
    fault_bits,
    message,
    saturated,
)
from ..twin import PacingStats, TwinDevice
from ..waveforms import Waveform, sample_count

log = logging.getLogger(__name__)


class TwinDaq:
    """A simulated DAQ backed by ``device`` (opened here, real-time paced); ``send``
    puts a frame on the bus."""

    def __init__(self, device: TwinDevice, send: Callable[[can.Message], None]) -> None:
        self.device = device
        self.send = send
        self.state = "idle"
        self.faults: set[str] = set()
        self.setup = GeneratorSetup()
        self.supply_setpoint = 0.0
        self.frames_sent = 0
        self.commands: queue.Queue[tuple[Any, ...] | None] = queue.Queue()
        self._busy = threading.Event()
        self._halt = threading.Event()
        self._silent = False
        self._hb = 0
        self._status_lock = threading.Lock()
        self._status_sent = -1.0  # time.monotonic() of the last status frame
        self._threads: list[threading.Thread] = []
        #: real-time loop health of every acquisition served
        self.pacing: list[PacingStats] = []
        #: the block transfer of the latest buffered acquisition (kept for resends)
        self.blocks: BlockSender | None = None
        #: what the adjust channel (TWIN_ADJUST) did: (device time [s], parameter, value,
        #: None if applied, else why it was refused), oldest first
        self.adjustments: list[tuple[float, str, float, str | None]] = []

    # ---- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        self.device.open()
        for target in (self._worker, self._heartbeat):
            t = threading.Thread(target=target, daemon=True, name=f"twin-daq-{target.__name__}")
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        self._halt.set()
        if self.blocks is not None:
            self.blocks.cancel()
        self.device.stop()
        self.commands.put(None)
        for t in self._threads:
            t.join(timeout=2)
        self.device.close()

    # ---- frames from the bench ---------------------------------------------------------
    def handle(self, msg: can.Message) -> None:
        """One received frame (any thread). Unknown or malformed frames are ignored."""
        try:
            name, sig = decode(msg)
        except Exception:
            return
        if name == "ESTOP" and sig["ESTOP_ACTIVE"]:
            self.device.stop()
            self.device.safe()
            self.faults.add("estop")
            self.state = "safe"
        elif name == "SETPOINT":
            self.device.hold_command(sig["SP_COMMAND"])
        elif name == "MANIFOLD":
            self.faults.discard("estop")
            self.commands.put(
                ("configure", CODE_CIRCUIT.get(int(sig["MF_CIRCUIT"])), float(sig["MF_SUPPLY"]))
            )
        elif name == "GEN_CONFIG":
            self.setup = GeneratorSetup(
                int(sig["GEN_KIND"]),
                float(sig["GEN_RATE"]),
                int(sig["GEN_POINTS"]),
                int(sig["GEN_PERIODS"]),
                int(sig["GEN_RUN_ID"]),
                points={},
            )
        elif name == "GEN_SINE":
            self.setup.sine = sig
        elif name in ("GEN_CHIRP", "GEN_CHIRP_B"):
            self.setup.chirp = {**(self.setup.chirp or {}), **sig}
        elif name == "GEN_POINT":
            if self.setup.points is not None:
                self.setup.points[int(sig["PT_INDEX"])] = (
                    float(sig["PT_TIME"]),
                    float(sig["PT_LEVEL"]),
                )
        elif name == "ACQ_MODE":
            if int(sig["ACQ_RUN_ID"]) == self.setup.run_id:
                self.setup.mask = int(sig["ACQ_MASK"])
                self.setup.buffered = bool(sig["ACQ_BUFFERED"])
        elif name == "BLK_RESEND":
            blocks = self.blocks
            if blocks is not None and int(sig["RS_RUN_ID"]) == self.setup.run_id:
                blocks.resend(int(sig["RS_BLOCK"]), int(sig["RS_COUNT"]))
        elif name == "GEN_START":
            if sig["START_RUN"]:
                self.commands.put(("run", self.setup))
            else:
                self.device.stop()
                if self.blocks is not None:
                    self.blocks.cancel()
        elif name == "PING":
            self._send(message("PONG", PONG_COUNTER=sig["PING_COUNTER"]))
        elif name == "TWIN_ADJUST":
            self.adjust(ADJUSTABLE.get(int(sig["TA_PARAM"]), ""), float(sig["TA_VALUE"]))

    def adjust(self, param: str, value: float) -> str | None:
        """The adjust channel: set the twin's parameter ``param`` to ``value`` live (a
        technician's null adjuster, gain or balance on the twin); None when applied, else
        why it was refused (an unknown parameter, a value the parameters refuse) — logged
        and kept in :attr:`adjustments` either way."""
        why: str | None = None
        if param not in ADJUSTABLE.values():
            why = f"no adjustable parameter {param!r}"
        else:
            try:
                self.device.set_valve(self.device.valve.replace(**{param: value}))
            except ValueError as e:  # ParameterError: out of its range
                why = str(e)
        self.adjustments.append((self.device.time_s, param, value, why))
        if why is None:
            log.warning("adjust channel: %s = %g (t = %.3f s)", param, value, self.device.time_s)
        else:
            log.warning("adjust channel: %s = %g refused: %s", param, value, why)
        return why

    # ---- work ----------------------------------------------------------------------------
    def _send(self, msg: can.Message) -> None:
        if self._silent:
            return
        try:
            self.send(msg)
            self.frames_sent += 1
        except Exception as e:  # a bus gone away: keep running, the bench sees silence
            log.debug("send failed: %s", e)

    def _worker(self) -> None:
        while not self._halt.is_set():
            job = self.commands.get()
            if job is None:
                return
            self._busy.set()
            try:
                if job[0] == "configure":
                    self._configure(job[1], job[2])
                else:
                    self._run(job[1])
            except DeviceFault as e:
                self._on_fault(e)
            except Exception:
                log.exception("twin DAQ: job %s failed", job[0])
                self.faults.add("generator")
                self.state = "fault"
            finally:
                self._busy.clear()

    def _on_fault(self, e: DeviceFault) -> None:
        if e.code is FaultCode.NO_ANSWER:
            log.warning("twin DAQ goes silent: %s", e.reason)
            self._silent = True
            return
        bit = {FaultCode.NOT_SETTLED: "not_settled", FaultCode.SUPPLY: "supply_low"}.get(
            e.code, "generator"
        )
        self.faults.add(bit)
        self.state = "fault"
        log.warning("twin DAQ fault: %s", e.reason)

    def _configure(self, circuit: Circuit | None, supply_bar: float) -> None:
        if circuit is None:
            self.device.safe()
            self.state = "safe"
            self.supply_setpoint = 0.0
            return
        self.state = "configuring"
        self.faults -= {"not_settled", "supply_low", "overpressure"}
        self.supply_setpoint = supply_bar
        self.device.configure(circuit, supply_bar)
        self.state = "settled"

    def _run(self, setup: GeneratorSetup) -> None:
        try:
            wave = setup.waveform()
        except ValueError:
            self.faults.add("generator")
            self.state = "fault"
            self._send(
                message("ACQ_DONE", DONE_RUN_ID=setup.run_id, DONE_SAMPLES=0, DONE_COMPLETE=0)
            )
            return
        self.faults.discard("generator")
        if self.blocks is not None:  # the previous acquisition's blocks are not wanted now
            self.blocks.cancel()
            self.blocks = None
        expected = sample_count(wave.duration_s, setup.rate_hz)
        if setup.buffered:
            n = self._run_buffered(setup, wave, expected)
        else:
            n = self._run_streamed(setup, wave)
        self.pacing.append(self.device.pacing_stats)
        self.state = "settled"
        self._send(
            message(
                "ACQ_DONE",
                DONE_RUN_ID=setup.run_id,
                DONE_SAMPLES=n,
                DONE_COMPLETE=int(n == expected),
            )
        )

    def _run_streamed(self, setup: GeneratorSetup, wave: Waveform) -> int:
        """Every channel of every sample as it is taken (MEAS_A/B/C); the samples sent."""
        self.state = "running"
        n = 0
        t0 = self.device.time_s
        for chunk in self.device.acquire(wave, setup.rate_hz):
            d = chunk.data
            for k in range(len(chunk)):
                row = {ch: d[ch][k] for ch in MEASURED_CHANNELS}
                row["clock"] = (t0 + chunk.t[k]) % 0.65535
                for frame in channel_frames(MEASUREMENT_SIGNALS, row, (chunk.index + k) & 0xFFFF):
                    self._send(frame)
            n += len(chunk)
            self._status_if_due()  # the stream's own loop keeps the heartbeat going too
        return n

    def _run_buffered(self, setup: GeneratorSetup, wave: Waveform, expected: int) -> int:
        """The mask's channels into the buffer, hardware-timed on the twin's own clock
        (sample k at k / rate, whenever the loop wakes), handed to the block sender as
        they come; the samples taken."""
        channels = channels_of(setup.mask)
        problem = buffer_problem(expected, len(channels)) if channels else "no channels"
        if problem:
            log.warning("twin DAQ refuses the acquisition: %s", problem)
            self.faults.add("generator")
            self.state = "fault"
            return 0
        buffer = np.zeros((expected, len(channels)), np.int16)
        self.state = "running"
        t0 = self.device.time_s
        sender = BlockSender(self._send, buffer, setup.rate_hz, t0)
        self.blocks = sender
        n = 0
        for chunk in self.device.acquire(wave, setup.rate_hz):
            m = min(len(chunk), expected - n)
            values = np.column_stack([chunk.data[ch][:m] for ch in channels])
            buffer[n : n + m] = to_counts(values, channels)
            n += m
            sender.filled_to(n)
            self._status_if_due()
        sender.finish(n)
        return n

    def _heartbeat(self) -> None:
        """Status at STATUS_HZ (50 Hz), monitor frames at 10 Hz; while idle, the twin runs on."""
        period = 1.0 / STATUS_HZ
        k = 0
        next_t = time.monotonic()
        while not self._halt.is_set():
            if not self._busy.is_set() and not self._silent and self.state != "safe":
                try:
                    self.device.idle(period)
                except DeviceFault as e:
                    self._on_fault(e)
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()
            self._status_if_due()
            if k % round(STATUS_HZ / MONITOR_HZ) == 0:
                self._monitor()
            k += 1

    def _status_if_due(self) -> None:
        """One status frame if the last is a period old. Called by the heartbeat thread and,
        during an acquisition, by the worker between chunks: in one Python process (the
        virtual bus) a thread that sleeps can wait tens of ms for the GIL behind the
        measurement stream, while the stream's own loop is running anyway."""
        with self._status_lock:
            now = time.monotonic()
            if now - self._status_sent < 0.95 / STATUS_HZ:
                return
            self._status_sent = now
        self._status()

    def _status(self) -> None:
        if self._silent:
            return
        try:
            s = self.device.read()
        except DeviceFault as e:
            self._on_fault(e)
            return
        v = s.values
        if self.state in ("settled", "running") and self.supply_setpoint > 0:
            if v["p_p"] > 1.1 * self.supply_setpoint + 5:
                self.faults.add("overpressure")
            if v["p_p"] < 0.5 * self.supply_setpoint:
                self.faults.add("supply_low")
        self._hb = (self._hb + 1) & 0xFF
        circuit = CIRCUIT_CODE.get(self.device.circuit, 0)
        self._send(
            saturated(
                "STATUS",
                ST_STATE=STATES.index(self.state),
                ST_CIRCUIT=circuit,
                ST_FAULTS=fault_bits(self.faults),
                ST_HEARTBEAT=self._hb,
                ST_OIL_TEMP=v["oil_temp"],
                ST_SUPPLY=v["p_p"],
            )
        )

    def _monitor(self) -> None:
        """The live values for monitors and the twin console (10 Hz)."""
        if self._silent:
            return
        try:
            v = self.device.read().values
        except DeviceFault as e:
            self._on_fault(e)
            return
        for frame in channel_frames(MONITOR_SIGNALS, v):
            self._send(frame)


def serve_on_bus(
    daq_factory: Callable[[Callable[[can.Message], None]], TwinDaq], bus: can.BusABC
) -> tuple[TwinDaq, threading.Event]:
    """Run a TwinDaq on a python-can bus (frames in through a reader thread); set the
    returned event to stop."""
    daq = daq_factory(bus.send)
    stop = threading.Event()

    def reader() -> None:
        while not stop.is_set():
            msg = bus.recv(timeout=0.05)
            if msg is not None:
                daq.handle(msg)

    daq.start()
    threading.Thread(target=reader, daemon=True, name="twin-daq-reader").start()
    return daq, stop
