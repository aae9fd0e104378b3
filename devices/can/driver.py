"""CanDaq: the rig's DAQ on a CAN bus, behind the :class:`~devices.base.Device` protocol.

Works on any python-can interface (socketcan, pcan, kvaser, slcan, socketcand, virtual…)
with python-can's own configuration conventions: with no interface given, ``can.Bus()``
reads the python-can config file and ``CAN_INTERFACE`` / ``CAN_CHANNEL``. Frames are
encoded and decoded with cantools from ``rig.dbc``.

Detects and reports: sequence gaps in the measurement stream, a stale heartbeat
(STATUS older than 100 ms → DeviceFault), the DAQ's fault bits, raw values at the ends of
their range. Unknown ids, wrong lengths and garbage are counted and logged, never a crash.

Heartbeat age: the bench's monotonic time now minus the receive time of the newest STATUS
frame, judged after every frame already received has been taken in. The receive time is
the frame's own ``Message.timestamp`` (python-can's convention: seconds of the wall clock,
``time.time()``; socketcan: the kernel's receive time; socketcand: the server's frame
time), converted to ``time.monotonic()`` by the wall-to-monotonic offset at the moment
the frame is taken in. A stamp of 0/None/non-finite, or one more than STAMP_TRUST_S from
the arrival (another host's or a hardware clock), is replaced by the arrival time; a stamp
after its arrival is clamped to it. When the age seen exceeds the limit, the watchdog
first waits (at most DRAIN_WAIT_S) for the receiver to take every frame pending, then
judges again: heartbeats that sat unread while the host froze the bench are not the DAQ's
silence; a DAQ that fell silent has no newer heartbeat pending and still faults.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from core.channels import CHANNELS, Circuit
from core.signals import SignalRange

from ..base import (
    HEARTBEAT_LIMIT_S,
    BaseDevice,
    Chunk,
    DeviceFault,
    FaultCode,
    Health,
    Sample,
    supply_reached,
)
from ..waveforms import Waveform, sample_count
from .blocks import BlockAssembler, BlockError, buffered_transfer
from .bus import BusTrace, bus_kwargs, resolved_bus_config
from .generator import generator_frames
from .planning import CAN, buffered_channels
from .protocol import (
    CIRCUIT_CODE,
    MAX_BUFFERED_RATE_HZ,
    MAX_STREAM_RATE_HZ,
    MEASURED_CHANNELS,
    MEASUREMENT_SIGNALS,
    MONITOR_SIGNALS,
    SIGNAL_RANGES,
    STATES,
    STATUS_HZ,
    decode,
    faults_of,
    message,
)

if TYPE_CHECKING:
    from ..registry import DeviceOptions, RunSetup

log = logging.getLogger(__name__)


#: signals a sample is complete with (all measurement frames of one sequence number)
SAMPLE_FIELDS = sum(len(signals) for signals in MEASUREMENT_SIGNALS.values())
CONNECT_TIMEOUT_S = 2.0
#: the measurement signal whose scaling and range a channel has
CHANNEL_SIGNAL = {
    ch: key for signals in MEASUREMENT_SIGNALS.values() for key, ch in signals.items()
}
#: a missing block is asked for again after this long without it, at most this often
RESEND_WAIT_S = 0.25
RESEND_ATTEMPTS = 3
#: a value within this share of its DBC signal's end is "raw value out of range": the
#: DAQ saturated it (sensor or ADC over range)
RAW_END = 0.999
#: a frame stamp further than this from the frame's arrival is not in the bench's wall
#: clock (another host's, a hardware counter): the arrival time stands for it [s]
STAMP_TRUST_S = 1.0
#: how long the watchdog waits for the receiver to take the frames pending before it
#: judges a stale-looking heartbeat: half the limit, so a receiver still busy after it is
#: judged on what it has (fail safe), and a real silence faults within limit + period +
#: the receiver's 10 ms poll (nothing is pending then) [s]
DRAIN_WAIT_S = HEARTBEAT_LIMIT_S / 2


class CanDaq(BaseDevice):
    """The bench's CAN DAQ driver. ``interface``/``channel``/``options`` as for
    ``can.Bus``; ``signal``: the valve's command signal range (for ``command_signal``)."""

    kind = "can"
    capabilities = CAN

    def __init__(
        self,
        interface: str | None = None,
        channel: str | None = None,
        options: dict[str, Any] | None = None,
        *,
        signal: SignalRange | None = None,
        settle_timeout_s: float = 5.0,
        chunk_s: float = 0.05,
        rig: dict[str, Any] | None = None,
        trace: str = "blf",
    ) -> None:
        self.interface = interface
        self.channel = channel
        self.options = dict(options or {})
        self.signal = signal or SignalRange()
        self.rig = dict(rig or {})
        self.settle_timeout_s = settle_timeout_s
        self.chunk_s = chunk_s
        self.counters: Counter[str] = Counter()
        self.bus: can.BusABC | None = None
        self.status: dict[str, Any] = {}
        self.monitor: dict[str, Any] = {}
        self._last_status = 0.0  # time.monotonic() the newest STATUS was received (stamp)
        self._drained = 0.0  # time.monotonic() the receiver last found nothing waiting
        #: guards the two above and ``status``; notified when the receiver has drained
        self._rx_cond = threading.Condition()
        self._untrusted_logged = False
        self._meas: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue()
        self._pongs: queue.Queue[tuple[int, float]] = queue.Queue()
        self._stop = threading.Event()
        self._halt = threading.Event()
        self._run_id = 0
        self._sp_seq = 0
        self._rx: threading.Thread | None = None
        self._configured = False
        self._estopped = False
        #: worst distance of the DAQ's block clocks from the ideal sample grid [s]
        self.clock_error_max_s = 0.0
        #: the bus as opened: python-can's resolved configuration (for the record)
        self.bus_config: dict[str, Any] = {}
        #: the bus traffic log in the run folder (format blf, asc or none)
        self.trace = BusTrace(trace)

    @classmethod
    def from_config(
        cls,
        rig_can: dict[str, Any],
        cli: dict[str, Any],
        signal: SignalRange | None = None,
        rig: dict[str, Any] | None = None,
    ) -> CanDaq:
        """Recipe ``rig: can: {interface, channel, bitrate, fd, data_bitrate, options,
        trace}`` overridden by the command line's (python-can's bus arguments,
        ``--can-option KEY=VALUE``, ``--can-trace``); ``rig``: what the rig profile says
        of the rig's instruments (``meter_lag_ms``), for the record and the evaluations."""
        bus_keys = {k: rig_can[k] for k in ("bitrate", "fd", "data_bitrate") if k in rig_can}
        options = {
            **bus_keys,
            **dict(rig_can.get("options", {}) or {}),
            **dict(cli.get("options") or {}),
        }
        return cls(
            cli.get("interface") or rig_can.get("interface"),
            cli.get("channel") or rig_can.get("channel"),
            options,
            signal=signal,
            rig=rig,
            trace=cli.get("trace") or rig_can.get("trace") or "blf",
        )

    def trace_into(self, folder: Path) -> None:
        """Record the bus traffic of the next :meth:`open` in ``folder`` (the run's)."""
        self.trace.into(folder)

    @property
    def trace_path(self) -> Path | None:
        return self.trace.path

    @property
    def trace_frames(self) -> int:
        return self.trace.frames

    # ---- lifecycle ---------------------------------------------------------------------
    def open(self) -> None:
        kw = bus_kwargs(self.interface, self.channel, self.options)
        try:
            self.bus = can.Bus(**kw)
        except Exception as e:
            raise DeviceFault(f"cannot open the CAN bus {kw}: {e}", code=FaultCode.BUS) from e
        self.bus_config = resolved_bus_config(kw, self.bus)
        self.trace.start()
        self._halt.clear()
        self._rx = threading.Thread(target=self._receive, daemon=True, name="can-daq-rx")
        self._rx.start()
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while not self.status:
            if time.monotonic() > deadline:
                self.close()
                raise DeviceFault(
                    f"no DAQ answering on the CAN bus ({self._where()})", code=FaultCode.NO_ANSWER
                )
            time.sleep(0.01)
        if "estop" in faults_of(int(self.status.get("ST_FAULTS", 0))):
            # latched by an earlier session's safe(): the rig is in its safe state, and
            # the next MANIFOLD (configure) clears the latch, as the protocol says
            self._estopped = True
            log.warning("CAN DAQ on %s has a latched e-stop; configure() clears it", self._where())
        log.info("CAN DAQ on %s: state %s", self._where(), self.status_state)

    def close(self) -> None:
        self.safe()
        self._halt.set()
        if self._rx:
            self._rx.join(timeout=1)
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception as e:
                log.debug("bus shutdown: %s", e)
            self.bus = None
        self.trace.stop()

    # ---- receiving -----------------------------------------------------------------------
    def _receive(self) -> None:
        while not self._halt.is_set():
            try:
                msg = self.bus.recv(timeout=0) if self.bus else None
                if msg is None:
                    self._mark_drained()
                    msg = self.bus.recv(timeout=0.01) if self.bus else None
                    if msg is None:  # nothing came for 10 ms: caught up again
                        self._mark_drained()
            except Exception as e:
                self._mark_drained()  # nothing more will come from it
                self.counters["bus_errors"] += 1
                log.warning("CAN receive error: %s", e)
                time.sleep(0.05)
                continue
            if msg is None:
                continue
            self.trace.add(msg)
            if msg.is_error_frame:
                self.counters["error_frames"] += 1
                continue
            try:
                name, sig = decode(msg)
            except KeyError:
                self.counters["unknown_id"] += 1
                log.debug("unknown CAN id 0x%X", msg.arbitration_id)
                continue
            except Exception as e:
                self.counters["bad_frame"] += 1
                log.debug("bad frame 0x%X: %s", msg.arbitration_id, e)
                continue
            self.counters["frames"] += 1
            if name == "STATUS":
                stamp = self._stamp(msg.timestamp)
                with self._rx_cond:
                    self.status = sig
                    self._last_status = max(self._last_status, stamp)
            elif name.startswith("MONITOR"):
                self.monitor.update(sig)
            elif name.startswith(("MEAS_", "BLK_")) or name == "ACQ_DONE":
                self._meas.put((name, sig))
            elif name == "PONG":
                self._pongs.put((sig["PONG_COUNTER"], time.perf_counter()))

    def _mark_drained(self) -> None:
        with self._rx_cond:
            self._drained = time.monotonic()
            self._rx_cond.notify_all()

    def _stamp(self, timestamp: float | None) -> float:
        """A received frame's receive time in ``time.monotonic()`` [s]: its wall-clock
        ``timestamp`` converted, or its arrival now where that cannot be trusted."""
        arrival = time.monotonic()
        if not timestamp or not math.isfinite(timestamp):
            return arrival
        stamp = timestamp - (time.time() - arrival)
        if abs(stamp - arrival) > STAMP_TRUST_S:
            self.counters["untrusted_stamps"] += 1
            if not self._untrusted_logged:
                self._untrusted_logged = True
                log.warning(
                    "CAN frame stamps are %.3f s off the bench's clock: the heartbeat is "
                    "judged by arrival time",
                    stamp - arrival,
                )
            return arrival
        return min(stamp, arrival)

    @property
    def status_state(self) -> str:
        i = int(self.status.get("ST_STATE", 0))
        return STATES[i] if i < len(STATES) else f"state {i}"

    def _where(self) -> str:
        return f"{self.interface or 'configured interface'} {self.channel or ''}".strip()

    def _send(self, msg: can.Message) -> None:
        if self.bus is None:
            raise DeviceFault("CAN bus not open", code=FaultCode.CLOSED)
        try:
            self.bus.send(msg)
            self.trace.add(msg, sent=True)
        except (can.CanError, OSError) as e:  # e.g. the socketcand peer went away
            raise DeviceFault(
                f"CAN send failed ({type(e).__name__}: {e}); the DAQ connection is lost",
                code=FaultCode.BUS,
            ) from e

    def status_age(self) -> float:
        """Age of the newest STATUS frame [s]: now minus its receive time (its own stamp,
        see the module's docstring), both ``time.monotonic()``. An age over the limit is
        judged again once the receiver has taken every frame pending (waiting at most
        DRAIN_WAIT_S): heartbeats queued while the host froze the bench are not the
        DAQ's silence; a receiver that does not catch up is judged on what it has."""
        with self._rx_cond:
            woke = time.monotonic()
            if woke - self._last_status > HEARTBEAT_LIMIT_S:
                self._rx_cond.wait_for(lambda: self._drained >= woke, timeout=DRAIN_WAIT_S)
            if not self._last_status:
                return math.inf
            return max(0.0, time.monotonic() - self._last_status)

    def _check_alive(self) -> None:
        age = self.status_age()
        if age > HEARTBEAT_LIMIT_S:
            raise DeviceFault(
                f"DAQ heartbeat stale: no status for {age * 1e3:.0f} ms", code=FaultCode.NO_ANSWER
            )
        bits = self._fault_bits()
        if bits:
            raise DeviceFault(f"DAQ reports {', '.join(bits)}", code=FaultCode.DAQ_FAULT)

    def _fault_bits(self) -> tuple[str, ...]:
        """The DAQ's fault bits, less the e-stop this driver latched itself in safe()."""
        bits = faults_of(int(self.status.get("ST_FAULTS", 0)))
        return tuple(b for b in bits if not (b == "estop" and self._estopped))

    # ---- protocol ------------------------------------------------------------------------
    def _configure(self, circuit: Circuit, supply_pressure_bar: float) -> None:
        self._configured = False
        self._estopped = False  # MANIFOLD clears the DAQ's latched e-stop
        self._send(
            message("MANIFOLD", MF_CIRCUIT=CIRCUIT_CODE[circuit], MF_SUPPLY=supply_pressure_bar)
        )
        time.sleep(3 / STATUS_HZ)  # three status frames: the DAQ has taken the setpoint
        deadline = time.monotonic() + self.settle_timeout_s
        while True:
            self._check_alive()
            s = self.status
            if (
                self.status_state == "settled"
                and int(s["ST_CIRCUIT"]) == CIRCUIT_CODE[circuit]
                and supply_reached(s["ST_SUPPLY"], supply_pressure_bar)
            ):
                break
            if time.monotonic() > deadline:
                raise DeviceFault(
                    f"DAQ did not settle {circuit} at {supply_pressure_bar:g} bar "
                    f"within {self.settle_timeout_s:g} s (state "
                    f"{self.status_state}, supply {s.get('ST_SUPPLY', 0):.1f} bar)",
                    code=FaultCode.NOT_SETTLED,
                )
            time.sleep(0.01)
        self._configured = True

    def _acquire(
        self,
        waveform: Waveform,
        sample_rate_hz: float,
        load: Waveform | None,
        channels: tuple[str, ...] | None,
    ) -> Iterator[Chunk]:
        """Up to 1 kHz every channel streams sample by sample; above, the DAQ samples
        ``channels`` (and the command and supply) hardware-timed into its buffer and
        transfers them in blocks (``rig_dbc.md``), up to 20 kHz."""
        buffered = buffered_channels(channels) if CAN.buffered(sample_rate_hz) else None
        self._stop.clear()
        while not self._meas.empty():
            self._meas.get_nowait()
        self._run_id = (self._run_id + 1) & 0xFF
        for f in generator_frames(waveform, sample_rate_hz, self._run_id, buffered):
            self._send(f)
        self._send(message("GEN_START", START_RUN=1, START_RUN_ID=self._run_id))
        self._started(time.monotonic())  # the DAQ starts on the frame
        if buffered:
            yield from self._receive_blocks(waveform, sample_rate_hz, buffered)
        else:
            yield from self._receive_stream(waveform, sample_rate_hz)

    def _receive_stream(self, waveform: Waveform, sample_rate_hz: float) -> Iterator[Chunk]:
        n_total = sample_count(waveform.duration_s, sample_rate_hz)
        per_chunk = max(1, round(self.chunk_s * sample_rate_hz))
        parts: dict[int, dict[str, float]] = {}
        done: list[dict[str, float]] = []
        next_index, emitted, wraps, last_seq = 0, 0, 0, -1
        stopped_at = None
        checked = time.monotonic()
        while emitted < n_total:
            if time.monotonic() - checked > 0.02:  # heartbeat and fault bits, 50 times a s
                self._check_alive()
                checked = time.monotonic()
            try:
                name, sig = self._meas.get(timeout=0.02)
            except queue.Empty:
                self._check_alive()
                if self._stop.is_set() and stopped_at is None:
                    stopped_at = time.monotonic()
                if stopped_at is not None and time.monotonic() - stopped_at > 0.2:
                    break
                continue
            if name == "ACQ_DONE":
                if int(sig["DONE_RUN_ID"]) == self._run_id and not sig["DONE_COMPLETE"]:
                    break
                continue
            if not name.startswith("MEAS_"):
                continue
            seq = int(sig[f"{name[-1]}_SEQ"])
            if name == "MEAS_A":
                if seq < last_seq - 32768:
                    wraps += 1
                last_seq = seq
            index = wraps * 65536 + seq
            if index < next_index:
                continue
            parts.setdefault(index, {}).update(self._values(name, sig))
            if len(parts[index]) == SAMPLE_FIELDS:
                if index != next_index:
                    self.counters["sequence_gaps"] += 1
                    raise DeviceFault(
                        f"measurement sequence gap: samples {next_index}–{index - 1} missing",
                        code=FaultCode.SEQUENCE,
                    )
                done.append(parts.pop(index))
                next_index += 1
            if len(done) >= per_chunk or (done and next_index >= n_total):
                yield self._stream_chunk(done, emitted, sample_rate_hz)
                emitted += len(done)
                done = []
            if self._stop.is_set() and stopped_at is None:
                stopped_at = time.monotonic()
        if done:
            yield self._stream_chunk(done, emitted, sample_rate_hz)
        if self._stop.is_set():
            log.info("CAN acquisition stopped after %d of %d samples", emitted, n_total)

    def _receive_blocks(
        self, waveform: Waveform, sample_rate_hz: float, channels: tuple[str, ...]
    ) -> Iterator[Chunk]:
        """Reassemble the blocks of a buffered acquisition in order, asking again for
        lost or corrupted ones; DeviceFault if one cannot be had in RESEND_ATTEMPTS
        requests, or the transfer outlasts what its frames need."""
        n_total = sample_count(waveform.duration_s, sample_rate_hz)
        asm = BlockAssembler(n_total, channels, sample_rate_hz)
        absent = frozenset(MEASURED_CHANNELS) - set(channels)
        per_chunk = max(1, round(self.chunk_s * sample_rate_hz))
        cost = buffered_transfer(n_total, len(channels))
        deadline = time.monotonic() + 2 * (waveform.duration_s + cost["transfer_s"]) + 5.0
        asked: dict[int, tuple[int, float]] = {}  # block -> (requests, when last)
        done_seen = False
        last_rx = time.monotonic()
        checked = 0.0
        while not asm.complete:
            now = time.monotonic()
            if now - checked > 0.02:
                self._check_alive()
                checked = now
                if now > deadline:
                    raise DeviceFault(
                        f"block transfer incomplete after {now - deadline:.0f} s past its "
                        f"{cost['transfer_s']:.1f} s: blocks {_ranges(asm.missing())} missing",
                        code=FaultCode.TRANSFER,
                    )
            if self._stop.is_set():
                break
            try:
                name, sig = self._meas.get(timeout=0.02)
            except queue.Empty:
                name = None
            if name in ("BLK_DATA", "BLK_END"):
                last_rx = time.monotonic()
                try:
                    asm.add(name, sig)
                except BlockError as e:
                    self.counters["bad_blocks"] += 1
                    log.info("CAN DAQ: %s; asking again", e)
                    self._ask(asm, [e.block], asked)
                if name == "BLK_END":
                    self._ask(asm, asm.missing(asm.highest), asked)  # a block never seen
            elif name == "ACQ_DONE" and int(sig["DONE_RUN_ID"]) == self._run_id:
                done_seen = True
                asm.end_at(int(sig["DONE_SAMPLES"]))
            if done_seen and time.monotonic() - last_rx > RESEND_WAIT_S:
                self._ask(asm, asm.missing(), asked)  # the tail: nothing more is coming
            got = asm.take(per_chunk)
            if got is not None:
                index, t, x = got
                data = {ch: x[:, i] for i, ch in enumerate(channels)}
                for ch, values in data.items():
                    self._check_range(ch, values)
                yield self._chunk(index, t, data, absent)
        self.counters["blocks_resent"] += sum(n for n, _ in asked.values())
        self.clock_error_max_s = max(self.clock_error_max_s, asm.clock_error_max_s)
        if self._stop.is_set():
            log.info("CAN acquisition stopped after %d of %d samples", asm.emitted, n_total)

    def _ask(
        self, asm: BlockAssembler, blocks: list[int], asked: dict[int, tuple[int, float]]
    ) -> None:
        """BLK_RESEND for ``blocks`` not asked for in the last RESEND_WAIT_S; DeviceFault
        once one has been asked for RESEND_ATTEMPTS times in vain."""
        now = time.monotonic()
        due = [b for b in blocks if now - asked.get(b, (0, -math.inf))[1] > RESEND_WAIT_S]
        failed = [b for b in due if asked.get(b, (0, 0.0))[0] >= RESEND_ATTEMPTS]
        if failed:
            raise DeviceFault(
                f"blocks {_ranges(failed)} of the acquisition could not be had in "
                f"{RESEND_ATTEMPTS} requests ({asm.bad_blocks} bad blocks): data incomplete",
                code=FaultCode.TRANSFER,
            )
        for first, count in _runs(due):
            self._send(
                message("BLK_RESEND", RS_RUN_ID=self._run_id, RS_BLOCK=first, RS_COUNT=count)
            )
        for b in due:
            asked[b] = (asked.get(b, (0, 0.0))[0] + 1, now)

    def _values(self, name: str, sig: dict[str, Any]) -> dict[str, float]:
        for key, value in sig.items():
            lo, hi = SIGNAL_RANGES[key]
            if key.endswith("_SEQ") or key.endswith("_TIME"):
                continue
            if value >= RAW_END * hi or (lo < 0 and value <= RAW_END * lo):
                self.counters["raw_out_of_range"] += 1
                raise DeviceFault(
                    f"{key} = {value:g} at the end of its range {lo:g} … {hi:g}: "
                    "the DAQ reports a value out of range",
                    code=FaultCode.RANGE,
                )
        return {ch: float(sig[k]) for k, ch in MEASUREMENT_SIGNALS[name].items()}

    def _check_range(self, channel: str, values: np.ndarray) -> None:
        """DeviceFault for a buffered reading at the end of its DBC signal's range."""
        key = CHANNEL_SIGNAL[channel]
        lo, hi = SIGNAL_RANGES[key]
        bad = (values >= RAW_END * hi) | ((lo < 0) & (values <= RAW_END * lo))
        if bad.any():
            self.counters["raw_out_of_range"] += 1
            value = float(values[np.flatnonzero(bad)[0]])
            raise DeviceFault(
                f"{channel} ({key} scaling) = {value:g} at the end of its range {lo:g} … "
                f"{hi:g}: the DAQ reports a value out of range",
                code=FaultCode.RANGE,
            )

    def _stream_chunk(self, samples: list[dict[str, float]], index: int, rate: float) -> Chunk:
        data = {ch: np.array([s[ch] for s in samples]) for ch in MEASURED_CHANNELS}
        return self._chunk(index, (index + np.arange(len(samples))) / rate, data)

    def _chunk(
        self,
        index: int,
        t: np.ndarray,
        data: dict[str, np.ndarray],
        absent: frozenset[str] = frozenset(),
    ) -> Chunk:
        """A chunk of every channel: the DAQ's ``data``, NaN for ``absent`` ones, the
        command in the valve's signal unit, the oil temperature of the latest status."""
        n = t.size
        for ch in absent:
            data[ch] = np.full(n, math.nan)
        data["command_signal"] = np.asarray(self.signal.from_relative(data["command"]))
        data["oil_temp"] = np.full(n, float(self.status.get("ST_OIL_TEMP", math.nan)))
        return Chunk(index, t, {k: data[k] for k in CHANNELS}, absent)

    def read(self) -> Sample:
        self._check_alive()
        m, s = self.monitor, self.status
        v = {
            ch: m.get(key, 0.0)
            for signals in MONITOR_SIGNALS.values()
            for key, ch in signals.items()
        }
        if "MB_P_P" not in m:  # no monitor frame yet: the status carries the supply too
            v["p_p"] = s.get("ST_SUPPLY", 0.0)
        v["oil_temp"] = s.get("ST_OIL_TEMP", math.nan)
        v["command_signal"] = float(self.signal.from_relative(v["command"]))
        return Sample(time.time(), {k: float(v[k]) for k in CHANNELS})

    def stop(self) -> None:
        self._stop.set()
        try:
            self._send(message("GEN_START", START_RUN=0, START_RUN_ID=self._run_id))
        except DeviceFault:
            pass

    def safe(self) -> None:
        """ESTOP frame (highest priority), command 0, manifold isolated; never raises."""
        self._stop.set()
        self._configured = False
        self._estopped = True
        if self.bus is None:
            return
        for f in (
            message("ESTOP", ESTOP_ACTIVE=1),
            message("SETPOINT", SP_SEQ=self._next_sp(), SP_COMMAND=0.0),
        ):
            try:
                self.bus.send(f)
                self.trace.add(f, sent=True)
            except Exception as e:  # safe() never raises
                log.error("safe(): could not send %s: %s", f.arbitration_id, e)

    def _next_sp(self) -> int:
        self._sp_seq = (self._sp_seq + 1) & 0xFF
        return self._sp_seq

    def health(self) -> Health:
        age = self.status_age()
        bits = self._fault_bits()
        state = self.status_state if self.status else "no_status"
        if age > HEARTBEAT_LIMIT_S:
            return Health(age, (*bits, "heartbeat_stale"), state)
        return Health(age, bits, state)

    def ping(self, counter: int, timeout: float = 0.5) -> float:
        """Round-trip time of a PING/PONG [s]."""
        t0 = time.perf_counter()
        self._send(message("PING", PING_COUNTER=counter))
        while True:
            c, t = self._pongs.get(timeout=timeout)
            if c == counter:
                return float(t - t0)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "interface": self.interface,
            "channel": self.channel,
            "options": {k: str(v) for k, v in self.options.items()},
            "bus": self.bus_config,
            "trace": str(self.trace.path) if self.trace.path else None,
            "trace_frames": self.trace_frames,
            "max_sample_rate_hz": MAX_BUFFERED_RATE_HZ,
            "max_stream_rate_hz": MAX_STREAM_RATE_HZ,
            "clock_error_max_s": self.clock_error_max_s,
            "counters": dict(self.counters),
            "daq_state": self.status_state if self.status else None,
            "rig": self.rig,
            "units": {"command_signal": self.signal.unit},
        }


def _runs(blocks: list[int]) -> list[tuple[int, int]]:
    """Consecutive block numbers as (first, count) runs of at most 255."""
    runs: list[tuple[int, int]] = []
    for b in sorted(blocks):
        if runs and runs[-1][0] + runs[-1][1] == b and runs[-1][1] < 255:
            runs[-1] = (runs[-1][0], runs[-1][1] + 1)
        else:
            runs.append((b, 1))
    return runs


def _ranges(blocks: list[int]) -> str:
    return ", ".join(f"{a}" if n == 1 else f"{a}–{a + n - 1}" for a, n in _runs(blocks)) or "none"


def build(setup: RunSetup, options: DeviceOptions) -> CanDaq:
    """The CAN DAQ of a run (:data:`devices.registry.KINDS`): the rig profile's CAN
    settings overridden by ``options.can`` (the command line's)."""
    return CanDaq.from_config(
        setup.rig.can,
        dict(options.can),
        signal=SignalRange.from_dict(setup.valve.signal),
        rig={"meter_lag_ms": setup.rig.hydraulics.meter_lag_ms},
    )
