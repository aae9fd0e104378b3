"""``--device canopen``: a CiA 408 digital valve on its own CANopen bus (the rig file's
``valve_bus:``), the hydraulic sensors on the rig file's DAQ (NI-DAQmx or the CAN DAQ).

:class:`CanopenRig` composes the two: the DAQ switches the manifold, sets the supply and
records every sensor, hardware-timed; the valve gets the waveform as a setpoint stream
(RPDO, then SYNC, every ``sync_period_ms``) and reports its spool by TPDO on each SYNC.
In each chunk the DAQ's ``command`` (its analogue output, wired to nothing on a digital
valve's rig) is replaced by the setpoint the valve was sent, and ``spool`` by the
valve's actual value, both on the DAQ's time base: the stream starts when the DAQ's
acquisition is started, and each TPDO counts at the SYNC it answers (docs/canopen.md,
"Timing").
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from core.channels import Circuit
from core.signals import SignalRange

from ..base import BaseDevice, Chunk, DeviceFault, FaultCode, Health, Sample
from ..capabilities import Capabilities
from ..registry import KINDS, DeviceOptions, RunSetup, rig_kind
from ..waveforms import Waveform
from . import profile as p
from .valve import Cia408Valve, PressureCheck

if TYPE_CHECKING:
    from ..rigfile import RigFile

log = logging.getLogger(__name__)

#: the setpoint stream's period when the rig file does not say [ms]
SYNC_PERIOD_MS = 2.0
#: how long the last chunks wait for the TPDOs that cover their samples [s]: a late
#: node's answers and the bus's round trip (a silent valve is the heartbeat check's)
COVER_WAIT_S = 0.5
#: the longest a chunk is held back for its TPDOs during an acquisition [s]
HOLD_S = 1.0


def capabilities(rig: RigFile | None, limits: Any = None) -> Capabilities:
    """What the composed rig takes: its DAQ's capabilities (the rig file's ``daq.kind``)."""
    if rig is None:
        raise ValueError("the capabilities of a canopen rig are its DAQ's, in its rig file")
    inner = rig_kind(rig.daq_kind).capabilities_of(rig, limits)
    return dataclasses.replace(inner, kind="canopen")


class CanopenRig(BaseDevice):
    """The ``valve`` (a :class:`Cia408Valve`) with the rig's ``daq`` device."""

    kind = "canopen"

    def __init__(
        self, valve: Cia408Valve, daq: BaseDevice, caps: Capabilities, signal: SignalRange
    ):
        self.valve = valve
        self.daq = daq
        self.capabilities = caps
        self.signal = signal
        self._open = False
        self._stop = threading.Event()
        self._tank_bar: float | None = None
        self._ran = False  # an acquisition has run since open
        self.run_streams: dict[str, Any] = {}  # every acquisition's streams, tallied
        self._draining = False  # the DAQ's acquisition has ended, TPDOs still awaited
        self._pressure = PressureCheck()

    # ---- lifecycle -------------------------------------------------------------------------
    def open(self) -> None:
        """The valve first (EDS, identity: refused before anything moves), then the DAQ."""
        import scipy.interpolate  # noqa: F401 - the spool's interpolation: loaded now, not mid-run

        self.valve.open()
        try:
            self.daq.open()
        except BaseException:
            self.valve.close()
            raise
        self._open = True

    def close(self) -> None:
        self.safe()
        try:
            self.daq.close()
        finally:
            self.valve.close()
            self._open = False

    def safe(self) -> None:
        """The valve's setpoint to null and the device disabled, then the DAQ's safe state;
        never raises."""
        try:
            self.valve.safe()
        finally:
            self.daq.safe()
        self._configured = False

    def stop(self) -> None:
        self._stop.set()
        self.daq.stop()

    # ---- the run ---------------------------------------------------------------------------
    def _check_usable(self) -> None:
        if not self._open:
            raise DeviceFault("device is not open", code=FaultCode.CLOSED)
        fault = self.valve.problem()
        if fault is not None:
            raise fault

    def _set_tank(self, tank_pressure_bar: float | None) -> None:
        self._tank_bar = tank_pressure_bar  # the DAQ's back-pressure valve, at configure

    def _configure(self, circuit: Circuit, supply_pressure_bar: float) -> None:
        """The valve back to ACTIVE if it is not (after a safe state), then the DAQ's
        manifold, supply and tank pressure."""
        if self.valve.read_state() is not p.State.ACTIVE:
            self.valve.enable()
        tank = self._tank_bar if self.capabilities.tank_pressure else None
        self.daq.configure(circuit, supply_pressure_bar, tank)
        self._configured = True

    def _acquire(
        self,
        waveform: Waveform,
        sample_rate_hz: float,
        load: Waveform | None,
        channels: tuple[str, ...] | None,
    ) -> Iterator[Chunk]:
        self._stop.clear()
        self._ran = True
        from devices.hil.process import before_timed_stream

        before_timed_stream()  # no full collection inside the stream (a paced run's)
        streams = self.valve.new_stream()
        started = threading.Event()

        def start(at: float | None = None) -> None:
            if not started.is_set():
                started.set()
                self.valve.start_stream(waveform.render, at)

        self.daq.on_started = start  # the stream's time base: the DAQ's sample clock
        chunks = self.daq.acquire(waveform, sample_rate_hz, load, channels)
        # chunks wait (up to HOLD_S) for the TPDOs that cover them, while the DAQ's are
        # taken as they come (its heartbeat stays fresh): a late node delays the record's
        # chunks, it does not make its spool values up
        pending: deque[tuple[float, Chunk]] = deque()
        try:
            for chunk in chunks:
                if not started.is_set():  # a DAQ that does not say when its clock runs
                    log.warning("the DAQ did not say when it started: stream from now")
                    start()
                fault = self.valve.problem()
                if fault is not None:
                    self.daq.stop()
                    raise fault
                now = time.monotonic()
                pending.append((now, chunk))
                while pending and (
                    self._covered(pending[0][1], streams) or now - pending[0][0] > HOLD_S
                ):
                    yield self._merge(pending.popleft()[1], streams, wait=False)
            # the DAQ's samples are all in: what is left waits for the valve's TPDOs, and
            # the DAQ's heartbeat (its newest data) ages meanwhile without meaning
            # anything; the valve's heartbeat is the one that counts (health)
            self._draining = True
            while pending:
                yield self._merge(pending.popleft()[1], streams, wait=True)
        finally:
            self._draining = False
            self.daq.on_started = None
            self.valve.stop_stream()
            if self.valve.answering():
                self.valve.write_setpoint(0.0)
        self.last_streams = streams.summary()
        self._tally(streams)

    def _tally(self, s: Any) -> None:
        """The run's streams so far, over every acquisition (the certificate's): how many,
        the time base, the valve's worst lateness (p99 and max of an acquisition), the
        SYNCs it left unanswered, the longest gap in the bench's setpoint stream and
        its pressure transducer against the rig's, pooled."""
        t = self.run_streams
        t["acquisitions"] = int(t.get("acquisitions", 0)) + 1
        summary = self.last_streams
        t["time_base"] = summary["time_base"]
        late = summary.get("valve_late_ms")
        if late:
            t["valve_late_p99_ms"] = max(float(t.get("valve_late_p99_ms", 0.0)), late["p99"])
            t["valve_late_max_ms"] = max(float(t.get("valve_late_max_ms", 0.0)), late["max"])
        t["unanswered"] = int(t.get("unanswered", 0)) + int(summary["unanswered"])
        stream = summary.get("setpoint_stream")
        if stream:  # the bench's own pauses: the longest time between two setpoints
            t["setpoint_max_gap_ms"] = max(
                float(t.get("setpoint_max_gap_ms", 0.0)), stream["max_gap_ms"]
            )
        self._pressure.merge(s.pressure_diff)
        if self._pressure.n:
            t["valve_pressure_vs_rig"] = self._pressure.summary()

    @staticmethod
    def _covered(chunk: Chunk, s: Any) -> bool:
        """Whether the TPDOs so far reach the chunk's last sample."""
        return not len(chunk.t) or bool(s.tpdo_s and s.tpdo_s[-1] >= chunk.t[-1])

    def _merge(self, chunk: Chunk, s: Any, wait: bool) -> Chunk:
        """The chunk with ``command`` the setpoint the valve held (from each TPDO's time
        on) and ``spool`` the actual value, interpolated between the TPDOs' times — the
        valve's own time stamps where it sends them, else the SYNCs they answer — and
        the actual values themselves at those times (``native["spool"]``: the TPDOs
        after the previous chunk's last sample, up to this one's; ``native["command"]``
        the setpoint held at each, where the TPDO maps it, ``native["command_lag"]``
        how late it was held, :meth:`_command_lag`). A chunk waits (up
        to :data:`COVER_WAIT_S`) for the TPDOs that cover it."""
        t = chunk.t
        if not len(t):
            return chunk
        t_end = time.monotonic() + COVER_WAIT_S
        while (not s.tpdo_s or s.tpdo_s[-1] < t[-1]) and time.monotonic() < t_end:
            time.sleep(self.valve.sync_period_s / 2)
        n_sp, n_act = len(s.setpoint_s), len(s.actual)
        n_held = min(len(s.held), n_act)
        data = dict(chunk.data)
        cmd = None
        if n_held:
            # the setpoint the valve reported holding at each SYNC, from that SYNC on:
            # the command the flow follows, wherever the setpoint was on its way
            th = np.asarray(s.tpdo_s[:n_held])
            k = np.clip(np.searchsorted(th, t, side="right") - 1, 0, n_held - 1)
            cmd = np.asarray(s.held[:n_held], float)[k] / p.FULL_SCALE
        elif n_sp:
            # a valve that cannot report it: each setpoint from its RPDO's send
            ts = np.asarray(s.setpoint_s[:n_sp])
            k = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, n_sp - 1)
            cmd = np.asarray(s.setpoint[:n_sp], float)[k] / p.FULL_SCALE
        if cmd is not None:
            data["command"] = cmd
            data["command_signal"] = np.asarray(self.signal.from_relative(cmd), float)
        native = dict(chunk.native)
        if n_act:
            ta = np.asarray(s.tpdo_s[:n_act])
            data["spool"] = self._spool(t, ta, s.actual[:n_act])
            # the valve's own samples up to the chunk's last instant, each with one chunk
            k0 = min(s.native_from, n_act)
            k1 = max(k0, k0 + int(np.searchsorted(ta[k0:], t[-1], side="right")))
            mine = ta[k0:k1] >= 0.0  # none before the acquisition's first sample (t = 0)
            native["spool"] = (
                ta[k0:k1][mine],
                np.asarray(s.actual[k0:k1], float)[mine] / p.FULL_SCALE,
            )
            if n_held >= k1:  # and the setpoint it held at each of them, where it says
                native["command"] = (
                    ta[k0:k1][mine],
                    np.asarray(s.held[k0:k1], float)[mine] / p.FULL_SCALE,
                )
            native["command_lag"] = (ta[k0:k1][mine], self._command_lag(s, k0, k1)[mine])
            s.native_from = k1
        self._check_pressure(chunk, s)
        return dataclasses.replace(chunk, data=data, native=native)

    @staticmethod
    def _command_lag(s: Any, k0: int, k1: int) -> np.ndarray:
        """For TPDOs ``k0:k1``: how long [s] after the waveform's time its setpoint was
        computed for the valve held it — the TPDO's time less the ``waveform_s`` of the
        SYNC it answers (NaN where that SYNC is not in the stream's record). Constant on
        a steady stream; it grows where the stream paused and caught up."""
        answers = np.asarray(s.tpdo_sync_s[k0:k1], float)
        # TPDO k answers SYNC k or a later one (one answer a SYNC, in order): the SYNCs
        # from k0 on, each recorded before it was sent
        n = min(len(s.sync_s), len(s.waveform_s))
        sent = np.asarray(s.sync_s[min(k0, n) : n], float)
        lag = np.full(answers.size, np.nan)
        if sent.size:
            j = np.clip(np.searchsorted(sent, answers), 0, sent.size - 1)
            found = np.abs(sent[j] - answers) < 1e-9
            w = np.asarray(s.waveform_s[min(k0, n) : n], float)[j]
            lag[found] = (np.asarray(s.tpdo_s[k0:k1], float) - w)[found]
        return lag

    @staticmethod
    def _spool(t: np.ndarray, ta: np.ndarray, counts: list[int]) -> np.ndarray:
        """The valve's actual value at the DAQ's instants ``t`` from its TPDOs (at
        ``ta``): a monotone cubic (PCHIP) through the TPDOs around the chunk, which a
        step does not overshoot and a sine of a few samples a period is not flattened by
        (linear joins lose sinc²(f·T) of its amplitude, 9 % at 110 Hz on a 2 ms SYNC, the
        more where the answers come unevenly); held before the first and after the last."""
        from scipy.interpolate import PchipInterpolator

        y = np.asarray(counts, float) / p.FULL_SCALE
        lo = max(0, int(np.searchsorted(ta, t[0])) - 3)
        hi = min(ta.size, int(np.searchsorted(ta, t[-1])) + 3)
        ta, y = ta[lo:hi], y[lo:hi]
        keep = np.concatenate([[True], np.diff(ta) > 0])  # equal times: the first
        ta, y = ta[keep], y[keep]
        if ta.size < 3:
            joined: np.ndarray = np.interp(t, ta, y)
            return joined
        out: np.ndarray = PchipInterpolator(ta, y, extrapolate=False)(t)
        out[t < ta[0]] = y[0]
        out[t > ta[-1]] = y[-1]
        return out

    @staticmethod
    def _check_pressure(chunk: Chunk, s: Any) -> None:
        """The valve's load pressures dated within the chunk against the rig's p_A − p_B
        there (linear between the DAQ's samples): into ``s.pressure_diff``."""
        if not s.pressure_s or "p_a" in chunk.absent or "p_b" in chunk.absent:
            return
        n = min(len(s.pressure_s), len(s.pressure_bar))
        tv = np.asarray(s.pressure_s[:n])
        t = chunk.t
        inside = (tv >= t[0]) & (tv <= t[-1])
        if inside.any():
            rig = np.interp(tv[inside], t, chunk.data["p_a"] - chunk.data["p_b"])
            s.pressure_diff.add(np.asarray(s.pressure_bar[:n])[inside] - rig)

    def read(self) -> Sample:
        s = self.daq.read()
        values = dict(s.values)
        values["spool"] = self.valve.actual()
        return Sample(s.time, values)

    def health(self) -> Health:
        """The DAQ's health with the valve's fault (``valve <code>: <reason>``) added;
        a silent valve makes the heartbeat as old as its last heartbeat. Once the DAQ's
        acquisition has delivered its last samples and the chunks wait for the valve's
        TPDOs, the age is the younger of the DAQ's and the valve's heartbeat."""
        h = self.daq.health()
        if self._draining:  # the DAQ has delivered; the chunks wait for the valve's TPDOs
            h = Health(min(h.heartbeat_age_s, self.valve.heartbeat_age_s()), h.faults, h.state)
        fault = self.valve.problem()
        if fault is None:
            return h
        age = h.heartbeat_age_s
        if fault.code is FaultCode.NO_ANSWER:
            age = max(age, min(self.valve.heartbeat_age_s(), 1e6))
        # the fault as the run's reason states it, whichever check sees it first (this
        # one, or the acquisition's): its code and what the valve said
        return Health(age, (*h.faults, f"valve {fault.code}: {fault.reason}"), h.state)

    def describe(self) -> dict[str, Any]:
        """The DAQ's description and the valve's (identity, snapshots, emergencies); once
        a run has acquired and the rig is safe again (the run's closing description), the
        "after" snapshot is read first, so that the record holds both."""
        if self._ran and not self._configured and self._open:
            self.valve.snapshot_after()
        d: dict[str, Any] = {
            "kind": self.kind,
            # the recorded command is the setpoint the valve held, not a DAC's output:
            # no half-sample hold delay (procedures.base.dac_delay_s)
            "command_dac": False,
            "daq": self.daq.describe(),
            "canopen": self.valve.describe(),
        }
        if hasattr(self, "last_streams"):
            d["canopen"]["last_streams"] = self.last_streams
            d["canopen"]["streams"] = dict(self.run_streams)
        return d


def build(setup: RunSetup, options: DeviceOptions) -> CanopenRig:
    """The composed rig of a run: the valve from the rig file's ``valve_bus`` (its EDS, or
    one generated from the recipe's valve file), the DAQ its ``daq.kind``'s device."""
    rig = options.rig
    if rig is None:  # pragma: no cover - the registry refuses it first
        raise ValueError("a canopen rig needs its rig file")
    bus = dict(rig.valve_bus)
    eds = bus.pop("eds", None)
    if eds is None:
        eds = _generated_eds(setup)
    valve = Cia408Valve(
        {k: bus[k] for k in ("interface", "channel", "bitrate", "options") if k in bus},
        int(bus["node_id"]),
        eds,
        setup.valve,
        sync_period_s=float(bus.get("sync_period_ms", SYNC_PERIOD_MS)) / 1e3,
        heartbeat_ms=int(bus.get("heartbeat_ms", p.HEARTBEAT_MS)),
        part=options.part_identity,
        guard_ms=int(bus["guard_ms"]) if "guard_ms" in bus else None,
        life_time_factor=int(bus.get("life_time_factor", 3)),
    )
    inner = rig_kind(rig.daq_kind)
    daq = inner.build(setup, options)
    if not isinstance(daq, BaseDevice):  # pragma: no cover - every DAQ kind is one
        raise TypeError(f"the {inner.name} device does not tell when its clock starts")
    assert KINDS["canopen"].valve_bus
    return CanopenRig(valve, daq, capabilities(rig), SignalRange.from_dict(setup.valve.signal))


def _generated_eds(setup: RunSetup) -> str:
    """The EDS of the recipe's valve as the twin's node has it (a file in the temp
    folder, named by the valve and the EDS text's hash: a newer profile's EDS is never
    read from an older one's file)."""
    import hashlib
    import tempfile
    from pathlib import Path

    ident = p.Identity.of(setup.valve)
    text = p.eds_text(ident, setup.valve.manufacturer, setup.valve.model)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f"valvebench-{setup.valve.id}-{digest}.eds"
    if not path.exists():
        path.write_text(text)
    return str(path)
