"""The twin as a CiA 408 valve: a ``canopen`` :class:`~canopen.LocalNode` built from the
EDS generated for the valve (:mod:`devices.canopen.profile`), with what LocalNode lacks
built on it (docs/canopen.md, "The twin's node"):

- the device control state machine on the control word (0x6040), the status word
  (0x6041), device and control mode checks, the customer's gain and zero offset, "save"
  and "load" (0x1010, 0x1011), the error register and history (0x1001, 0x1003);
- receive PDOs written into the object dictionary (LocalNode's RPDO only keeps the
  frame): asynchronous ones at once, synchronous ones at the next SYNC;
- transmit PDOs filled from the object dictionary and sent on SYNC (every n-th SYNC for
  transmission type n) or by their event timer — LocalNode's TPDO sends nothing of its
  own; the mapping is re-read whenever a master writes 0x14xx–0x1Axx;
- NMT resets (boot-up again, the saved parameters back) and emergency messages on the
  twin's faults; a twin that stops answering makes the node silent (no heartbeat, no
  PDO, no SDO answer);
- node guarding answered (the NMT state and the toggle bit; LocalNode has no guarding)
  and life guarding on guard time 0x100C × life time factor 0x100D (EMCY 0x8130).

The spool is the twin's: the node holds the twin's command at the setpoint while ACTIVE
(null otherwise) and reports the twin's spool as the actual value. :class:`NodeBus` is
the in-process python-can bus the node's ``canopen`` network sends on.
"""

from __future__ import annotations

import bisect
import logging
import threading
import time
from collections.abc import Callable
from typing import Any, cast

import can
import numpy as np

from ..base import DeviceFault
from ..canopen import profile as p
from ..canopen.timebase import MasterClock
from ..twin import TwinDevice

log = logging.getLogger(__name__)

#: the twin is advanced in steps of at least this much wall time [s]
TICK_S = 5e-4
#: a twin whose sample loop has not woken for this long is not advancing [s] (a DAQ
#: server that holds it, stopped): a TPDO is then sampled at once instead of when the
#: twin's state reaches its SYNC's time. A loop that runs late but runs is waited for:
#: its TPDOs come late, with the actual value of their SYNC's time
WAKE_GAP_S = 0.2
#: how long the spool command's history reaches back [s]
HISTORY_S = 2.0
#: with a twin the DAQ server advances, the node only watches it: this often [s]
SHARED_TICK_S = 5e-3
#: the longest step the node's clock takes at once (a stalled process catches up) [s]
MAX_STEP_S = 0.02
#: how long after its samples are due the DAQ server's loop computes the twin while this
#: node feeds it [s]: the node's thread handles a frame up to a few ms after it came
#: (0.2–7 ms measured, in bursts, on 2 cores beside the twin and the NI server), and a
#: setpoint the loop has computed past is applied late; the DAQ's samples and the TPDOs
#: leave that much later, each on its own time base
HOLDBACK_S = 0.008


def stamp_us(t: float) -> bytes:
    """The node's high-resolution time stamp (0x1013) of monotonic time ``t`` [s]: its
    microseconds modulo 2³², as the object's UNSIGNED32 bytes."""
    return (int(t * 1e6) & 0xFFFFFFFF).to_bytes(4, "little")


class NodeBus(can.BusABC):
    """The node's side of an in-process bus: ``send`` hands each frame to ``out`` (the
    socketcand server's send) unless ``muted``; frames for the node come through
    :meth:`deliver` (the network is fed directly, nothing is queued here)."""

    def __init__(self, out: Callable[[can.Message], None]) -> None:
        super().__init__(channel="canopen-node")
        self.out = out
        self.muted = False
        self.sent = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.muted:
            return
        msg.timestamp = time.time()
        self.out(msg)
        self.sent += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        time.sleep(min(timeout or 0.0, 0.05))
        return None, False


class Cia408Node:
    """The CiA 408 node ``node_id`` of the twin ``device`` with the object dictionary
    ``od`` (from the valve's EDS), sending through ``bus``. ``own_clock``: the node
    advances the twin in real time itself (no DAQ server does)."""

    def __init__(
        self, device: TwinDevice, od: Any, node_id: int, bus: NodeBus, *, own_clock: bool = True
    ) -> None:
        import canopen

        self.device = device
        self.bus = bus
        self.own_clock = own_clock
        self.network: Any = cast(Any, canopen.Network(bus))
        self.node: Any = cast(Any, canopen.LocalNode(node_id, od))
        self.network.add_node(self.node)
        self.id = node_id
        self.state = p.State.INIT
        self.control_word = 0
        self.fault_reason = ""
        self.history: list[int] = []
        self.error_register = 0
        self.counters = {"sync": 0, "rpdo": 0, "tpdo": 0, "emcy": 0, "guard": 0, "life_guard": 0}
        #: node guarding (CiA 301): the next answer's toggle bit (0x80 alternating from 0
        #: after a boot) and when the last guard request came (None: not guarded)
        self._guard_toggle = 0
        self._guarded_at: float | None = None
        self._lock = threading.RLock()
        self._halt = threading.Event()
        self._threads: list[threading.Thread] = []
        self._pdo_dirty = True
        self._pending: list[tuple[int, int, bytes]] = []  # synchronous RPDO data
        self._rpdo_cobs: dict[int, Any] = {}
        self._tpdo_timers: dict[int, float] = {}
        self._rpdo_seen: dict[int, float] = {}  # the last RPDO's arrival, by COB-ID
        self._known_faults: set[int] = set()
        self._actual = 0
        self._saved: dict[tuple[int, int], bytes] = {}
        self._hist_lock = threading.Lock()
        self._hist_t: list[float] = []  # when each spool command was set (monotonic)
        self._hist_u: list[float] = []
        # SYNC-triggered TPDOs to sample: the SYNC's time, the PDO, the setpoint (0x6300:01)
        # the node held at that SYNC
        self._tpdo_due: list[tuple[float, Any, bytes]] = []
        self._last_wake = 0.0
        self._last_apply = 0.0  # when the twin's command was last set (monotonic)
        #: how far the twin has read the command history (monotonic): a setpoint the node
        #: gets to after that is applied from there, and its answers say so
        self._read_to = 0.0
        self.late = {"count": 0, "max_s": 0.0}  # setpoints applied after their send
        self._rpdo_applied: float | None = None  # an RPDO's, since the last SYNC
        self._pdo_write = threading.local()  # .active: this thread writes a PDO's values
        device.valve_setpoint_at = self._setpoint_at
        device.after_wake = self._after_wake
        if not own_clock:  # a DAQ server paces the twin: it waits for the bus's frames
            device.bus_holdback_s = HOLDBACK_S
        # the master's time stamp on its setpoints (0x1013 mapped into an RPDO), on this
        # node's clock: when each setpoint was sent, not when this thread got to it
        self._master = MasterClock()
        sensor = device.rig.sensors.get("spool")
        self._noise_rms = (
            float(sensor.noise_rms) if sensor is not None and device.rig.noise else 0.0
        )
        # the valve's pressure transducer: as noisy as the rig's p_A and p_B together (a
        # twin's assumption: a catalogue states no figure for it)
        pa, pb = device.rig.sensors.get("p_a"), device.rig.sensors.get("p_b")
        self._pressure_noise_bar = (
            float(np.hypot(pa.noise_rms, pb.noise_rms))
            if pa is not None and pb is not None and device.rig.noise
            else 0.0
        )
        self._pressure = 0
        self._rng = np.random.default_rng(device.rig.seed)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        self.network.subscribe(0, self._on_nmt)
        self.network.subscribe(0x80, self._on_sync)
        self.network.subscribe(0x700 + node_id, self._on_guard)

    # ---- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        """Boot: the twin opened (its own), boot-up sent, pre-operational (heartbeat from
        0x1017)."""
        if self.own_clock:
            self.device.open()
        self._boot()
        for target in (self._loop,):
            t = threading.Thread(target=target, daemon=True, name=f"cia408-{target.__name__}")
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        self._halt.set()
        for t in self._threads:
            t.join(timeout=2)
        try:
            self.node.nmt.stop_heartbeat()
            self.node.tpdo.stop()
        except Exception:  # the bus may be gone already
            log.debug("stopping the node's tasks", exc_info=True)
        if self.own_clock:
            self.device.close()

    def deliver(self, msg: can.Message) -> None:
        """A frame from the bus (any thread); a silent node hears nothing either."""
        if self.bus.muted or msg.is_error_frame:
            return
        if msg.is_remote_frame:  # a remote frame (an in-process bus): only guarding's
            if msg.arbitration_id == 0x700 + self.id:
                self._guard_request()
            return
        if self._pdo_dirty and self.operational and msg.arbitration_id != 0x600 + self.id:
            self._configure_pdos()  # before a PDO that needs the new mapping
        try:
            self.network.notify(msg.arbitration_id, bytearray(msg.data), msg.timestamp)
        except Exception:  # one bad frame must not take the node down
            log.exception("frame 0x%X", msg.arbitration_id)

    # ---- NMT -----------------------------------------------------------------------------
    def _boot(self, reset: int = 0x81) -> None:
        """Boot (again): on a node reset (0x81) every value back to its default and the
        saved parameters over them; on a communication reset (0x82) the communication
        objects (0x1000–0x1FFF) only."""
        with self._lock:
            for index in list(self.node.data_store):
                if reset == 0x81 or index < 0x2000:
                    del self.node.data_store[index]
            for (index, sub), data in self._saved.items():
                self.node.data_store.setdefault(index, {})[sub] = data
            self._set_state(p.State.INIT)
            self._pdo_dirty = True
            self._guard_toggle, self._guarded_at = 0, None
        self.node.nmt.send_command(0x81)  # reset: boot-up message
        self.node.nmt.send_command(0x80)  # pre-operational: heartbeat starts (0x1017)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 2 or data[1] not in (0, self.id):
            return
        if data[0] == 0x01:  # start: the PDOs as configured now, before any arrives
            self._configure_pdos()
        elif data[0] in (0x81, 0x82):  # reset node / communication: boot again
            threading.Thread(target=self._boot, args=(data[0],), daemon=True).start()
        elif data[0] == 0x02:  # stopped: outputs to their safe value
            with self._lock:
                if self.state in (p.State.HOLD, p.State.ACTIVE):
                    self._set_state(p.State.DISABLED)

    def _on_guard(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """A frame on 0x700 + id: with no data, a guard request (python-can's socketcand
        interface sends a remote frame as a data frame of length 0); others are heartbeats
        or guard answers (of another node with this id: ignored)."""
        if not data:
            self._guard_request()

    def _guard_request(self) -> None:
        """Answer a guard request: one byte, the NMT state with the toggle bit (0x80),
        which alternates from 0 (CiA 301); life guarding armed from now."""
        from canopen.nmt import NMT_STATES

        codes = {name: code for code, name in NMT_STATES.items()}
        with self._lock:
            answer = codes.get(self.node.nmt.state, 0) | self._guard_toggle
            self._guard_toggle ^= 0x80
            self._guarded_at = time.monotonic()
            self.counters["guard"] += 1
        self.network.send_message(0x700 + self.id, bytes([answer]))

    def _check_life_guard(self, now: float) -> None:
        """Life guarding (CiA 301): guarded once, with guard time (0x100C) and life time
        factor (0x100D) both set, no guard request for their product is a life guarding
        event — EMCY 0x8130 and FAULT (the spool to null). Once per loss: the next guard
        request arms it again."""
        seen = self._guarded_at
        if seen is None:
            return
        try:
            life_s = self._raw(p.GUARD_TIME) * self._raw(p.LIFE_TIME_FACTOR) / 1e3
        except KeyError:  # an object dictionary without guarding
            return
        if life_s and now - seen > life_s:
            with self._lock:
                self._guarded_at = None
                self.counters["life_guard"] += 1
            self.fault(
                f"life guarding: no guard request for {(now - seen) * 1e3:.0f} ms "
                f"(life time {life_s * 1e3:.0f} ms)",
                p.EMCY_LIFE_GUARD,
            )

    @property
    def operational(self) -> bool:
        return bool(self.node.nmt.state == "OPERATIONAL")

    # ---- the object dictionary -----------------------------------------------------------
    def _raw(self, index: int, sub: int = 0) -> int:
        obj: Any = self.node.object_dictionary[index]
        if not hasattr(obj, "data_type"):
            obj = obj[sub]
        return int(obj.decode_raw(self.node.get_data(index, sub)))

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        if index == p.STATUS_WORD:
            return self.status_word
        if index == p.ACTUAL and subindex == 1:
            return self._read_actual()
        if index == p.ERROR_REGISTER:
            return self.error_register
        if index == p.PRESSURE_ACTUAL and subindex == 1:
            return self._read_pressure()
        if index == p.TIME_STAMP:
            return int.from_bytes(stamp_us(time.monotonic()), "little")
        if index == p.ERROR_HISTORY:
            if subindex == 0:
                return len(self.history)
            return self.history[subindex - 1] if subindex <= len(self.history) else 0
        return None

    def _recent(self, at: float | None, column: int) -> float | None:
        """The twin's value in ``column`` (1 spool, 2 load pressure [bar]) at monotonic
        time ``at``, interpolated between the paced loop's rows; None where they do not
        reach it (no DAQ server paces the twin: its state is now's)."""
        recent = self.device.recent
        if at is None or recent is None or not recent[0].size:
            return None
        wall = recent[0]
        if not wall[0] <= at <= wall[-1]:
            return None
        return float(np.interp(at, wall, recent[column]))

    def _read_actual(self, at: float | None = None) -> int:
        """The twin's spool at ``at`` (monotonic; None or beyond the rows: now), as
        INTEGER16 counts (the last one if it does not answer)."""
        try:
            sampled = self._recent(at, 1)
            u = self.device.spool_position() if sampled is None else sampled
            if self._noise_rms:  # the valve's own transducer's noise
                u += float(self._rng.normal(0.0, self._noise_rms))
            self._actual = p.to_counts(u)
        except DeviceFault:
            pass
        return self._actual

    def _read_pressure(self, at: float | None = None) -> int:
        """The twin's load pressure at ``at`` (as :meth:`_read_actual`), as 0x6381:01's
        counts (the last one if it does not answer), with the valve's transducer's
        noise."""
        try:
            sampled = self._recent(at, 2)
            bar = self.device.load_pressure_bar() if sampled is None else sampled
            if self._pressure_noise_bar:
                bar += float(self._rng.normal(0.0, self._pressure_noise_bar))
            self._pressure = p.pressure_counts(bar)
        except DeviceFault:
            pass
        return self._pressure

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        """Checks and effects of a write (SDO or PDO), before LocalNode stores it; an
        SdoAbortedError refuses it (the master gets the abort code)."""
        from canopen.sdo import SdoAbortedError

        value = od.decode_raw(data)
        if index == p.CONTROL_WORD:
            self._control(int(value))
        elif index in (p.DEVICE_MODE, p.CONTROL_MODE):
            modes = p.DEVICE_MODES if index == p.DEVICE_MODE else p.CONTROL_MODES
            if value not in modes:
                raise SdoAbortedError(p.ABORT_VALUE_RANGE)
        elif index == p.GAIN and subindex == 2 and value == 0:
            raise SdoAbortedError(p.ABORT_VALUE_RANGE)  # a zero denominator
        elif index == p.ERROR_HISTORY:
            if subindex != 0 or value != 0:
                raise SdoAbortedError(p.ABORT_VALUE_RANGE)
            with self._lock:
                self.history.clear()
        elif index == p.STORE and subindex == 1:
            if value != p.SAVE_SIGNATURE:
                raise SdoAbortedError(p.ABORT_STATE)
            with self._lock:
                self._saved = {
                    (i, s): self.node.data_store[i][s]
                    for i, s0 in p.STORED
                    for s in [s0 or 0]
                    if s in self.node.data_store.get(i, {})
                }
            log.info("parameters saved: %d values", len(self._saved))
        elif index == p.RESTORE and subindex == 1:
            if value != p.LOAD_SIGNATURE:
                raise SdoAbortedError(p.ABORT_STATE)
            with self._lock:
                for i, s0 in p.STORED:
                    self.node.data_store.get(i, {}).pop(s0 or 0, None)
                self._saved.clear()
        elif 0x1400 <= index <= 0x1BFF:
            self._pdo_dirty = True
        if index in (p.SETPOINT, p.GAIN, p.ZERO_OFFSET):
            with self._lock:  # LocalNode stores after the callbacks: store it first
                self.node.data_store.setdefault(index, {})[subindex] = bytes(data)
                self._apply()

    # ---- the device state machine ---------------------------------------------------------
    @property
    def status_word(self) -> int:
        if self.state is p.State.FAULT:
            return p.STATUS_FAULT
        if self.state is p.State.INIT:
            return 0
        return p.STATE_BITS[self.state] | p.STATUS_READY

    def _control(self, word: int) -> None:
        """A new control word: R resets a fault (to DISABLED, if the fault is gone); D,
        D|H, D|H|M select DISABLED, HOLD, ACTIVE one step up at a time (any step down)."""
        with self._lock:
            rising = word & ~self.control_word
            self.control_word = word
            if self.state is p.State.FAULT:
                if rising & p.BIT_R:
                    if self._fault_present():
                        log.warning("fault reset refused: %s", self.fault_reason)
                        return
                    self.fault_reason = ""
                    self.error_register = 0
                    self._emcy(0x0000)  # error reset
                    self._set_state(p.State.DISABLED if word & p.BIT_D else p.State.INIT)
                return
            target = self._target(word)
            order = [p.State.INIT, p.State.DISABLED, p.State.HOLD, p.State.ACTIVE]
            if order.index(target) <= order.index(self.state) + 1:
                self._set_state(target)
            else:
                log.info("control word 0x%04X: no step from %s to %s", word, self.state, target)

    @staticmethod
    def _target(word: int) -> p.State:
        bits = word & 0x7
        for state, want in p.STATE_BITS.items():
            if bits == want:
                return state
        return p.State.DISABLED if bits & p.BIT_D else p.State.INIT

    def _set_state(self, state: p.State) -> None:
        if state is not self.state:
            log.info("device state %s -> %s", self.state, state)
        self.state = state
        self._apply()

    def _command(self) -> float:
        """The spool command the state and setpoint ask for (relative, −1 … 1)."""
        if self.state is not p.State.ACTIVE:
            return 0.0  # HOLD: the hold setpoint (null); DISABLED, FAULT: unpowered, null
        try:
            sp = self._raw(p.SETPOINT, 1)
            num, den = self._raw(p.GAIN, 1), self._raw(p.GAIN, 2)
            offset = self._raw(p.ZERO_OFFSET, 1)
        except Exception:
            return 0.0
        return max(-1.0, min(1.0, (sp * num / (den or 1) + offset) / p.FULL_SCALE))

    def _apply(self, at: float | None = None) -> None:
        """The twin's spool command from now (or from monotonic ``at``: when the master
        sent the setpoint, by its time stamp; never before the history's last entry)
        in the history the twin reads it from, and as its present command. Inside a
        PDO's writes (:meth:`_write_all`) nothing: its values act together, from its
        time, once they are all in — applied at each write (the setpoint's, a control
        word's state change), the command would enter the history at this thread's
        time, the PDO's own time (the master's stamp) would fall before it, and be lost."""
        if getattr(self._pdo_write, "active", False):
            return
        try:
            u = self._command()
            with self._hist_lock:
                now = time.monotonic() if at is None else min(at, time.monotonic())
                if now < self._read_to:
                    # the twin has already computed past the send: the valve takes the
                    # setpoint when it can, and dates it (its SYNC answer) then — a late
                    # setpoint is never dated where it did not act
                    self.late["count"] += 1
                    self.late["max_s"] = max(self.late["max_s"], self._read_to - now)
                    now = self._read_to
                if self._hist_t:
                    now = max(now, self._hist_t[-1])
                self._last_apply = now
                self._hist_t.append(now)
                self._hist_u.append(u)
                if len(self._hist_t) > 4096:  # keep 2 s and the value before them
                    k = max(0, bisect.bisect_left(self._hist_t, now - HISTORY_S) - 1)
                    del self._hist_t[:k], self._hist_u[:k]
            self.device.set_valve_setpoint(u)
        except Exception:
            log.exception("holding the twin's command")

    def command_at(self, t: np.ndarray) -> np.ndarray:
        """The spool command in force at each monotonic time of ``t``."""
        with self._hist_lock:
            if not self._hist_t:
                return np.zeros_like(t)
            ht, hu = np.asarray(self._hist_t), np.asarray(self._hist_u)
        return _in_force(ht, hu, t)

    def _setpoint_at(self, wall: np.ndarray) -> np.ndarray:
        """The spool command over each fine step of the twin's loop, the steps starting
        at the monotonic times ``wall`` (evenly spaced; the last runs one step past, and
        the loop has read the history to its end): the command's mean over each step,
        so that a setpoint applied within a step acts from its instant to first order —
        held from the step's start or from the next it would act up to a step early or
        late, half a step late on average (0.05 ms at 10 kHz: 1° of phase at 58 Hz)."""
        with self._hist_lock:
            if not wall.size:
                return np.zeros_like(wall)
            h = float(wall[1] - wall[0]) if wall.size > 1 else 0.0
            self._read_to = max(self._read_to, float(wall[-1]) + h)
            if not self._hist_t:
                return np.zeros_like(wall)
            t, u = np.asarray(self._hist_t), np.asarray(self._hist_u)
        if h <= 0.0:
            return _in_force(t, u, wall)
        # the command's integral from t[0] (u[0] before it), at the steps' edges
        area = np.concatenate([[0.0], np.cumsum(u[:-1] * np.diff(t))])
        edges = np.append(wall, wall[-1] + h)
        k = np.clip(np.searchsorted(t, edges, side="right") - 1, 0, None)
        mean: np.ndarray = np.diff(area[k] + u[k] * (edges - t[k])) / h
        return mean

    def fault(self, reason: str, code: int) -> None:
        """Enter FAULT (spool to null) and send an emergency message with ``code``."""
        with self._lock:
            self.fault_reason = reason
            self.error_register |= 0x01 | (0x80 if code & 0xF000 == 0x8000 else 0)
            self.history.insert(0, code)
            del self.history[8:]
            self._set_state(p.State.FAULT)
        log.warning("node fault: %s (EMCY 0x%04X)", reason, code)
        self._emcy(code)

    def _emcy(self, code: int) -> None:
        try:
            self.node.emcy.send(code, self.error_register, b"")
            self.counters["emcy"] += 1
        except Exception:
            log.debug("EMCY not sent", exc_info=True)

    def _fault_present(self) -> bool:
        return any(f.kind in p.EMCY_CODES for f in self.device.faults.active)

    # ---- PDOs ------------------------------------------------------------------------------
    def _configure_pdos(self) -> None:
        """Re-read the PDO configuration from the object dictionary (LocalNode's PdoMap
        reads it through the node's own SDO server) and subscribe the enabled RPDOs."""
        for cob, cb in list(self._rpdo_cobs.items()):
            try:
                self.network.unsubscribe(cob, cb)
            except (KeyError, ValueError):
                pass
        self._rpdo_cobs.clear()
        for pdo in (*self.node.rpdo.map.values(), *self.node.tpdo.map.values()):
            try:
                pdo.read()
            except Exception as e:
                log.warning("PDO %s: configuration not readable: %s", pdo.com_record.od.name, e)
                pdo.enabled = False
        for pdo in self.node.rpdo.map.values():
            if pdo.enabled and pdo.cob_id:
                self.network.unsubscribe(pdo.cob_id, pdo.on_message)  # PdoMap.read's own
                cb = self._rpdo_handler(pdo)
                self.network.subscribe(pdo.cob_id, cb)
                self._rpdo_cobs[pdo.cob_id] = cb
        self._pdo_dirty = False

    def _rpdo_handler(self, pdo: Any) -> Callable[[int, bytearray, float], None]:
        def handle(can_id: int, data: bytearray, timestamp: float) -> None:
            if not self.operational:
                return
            self.counters["rpdo"] += 1
            self._rpdo_seen[pdo.cob_id] = time.monotonic()
            arrived = time.monotonic()
            pdo.data = bytearray(data)
            values = [(v.index, v.subindex, v.get_data()) for v in pdo.map]
            stamps = [int(v.raw) for v in pdo.map if v.index == p.TIME_STAMP]
            sent = self._master.add(stamps[0], arrived) if stamps else None
            if pdo.trans_type is not None and pdo.trans_type <= 240:
                with self._lock:
                    self._pending += values  # applied at the next SYNC
                return
            self._write_all(values, sent)
            self._rpdo_applied = self._last_apply

        return handle

    def _write_all(self, values: list[tuple[int, int, bytes]], at: float | None = None) -> None:
        """A PDO's values into the object dictionary (each checked as an SDO write
        would be), then the twin's command from ``at`` (monotonic; None: now) — once,
        for all of them."""
        from canopen.sdo import SdoAbortedError

        with self._lock:
            self._pdo_write.active = True
            try:
                for index, sub, data in values:
                    try:
                        self.node.set_data(index, sub, data, check_writable=True)
                    except SdoAbortedError as e:
                        log.info("RPDO write 0x%04X:%d refused (0x%08X)", index, sub, e.code)
            finally:  # what was written acts, whatever a later value's write raised
                self._pdo_write.active = False
                self._apply(at)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self.operational:
            return
        self.counters["sync"] += 1
        with self._lock:
            pending, self._pending = self._pending, []
        if pending:
            self._write_all(pending)
        if self._pdo_dirty:
            self._configure_pdos()
        n = self.counters["sync"]
        # the SYNC's instant: when the setpoint sent just before it was applied, if one
        # was since the last SYNC (the master sends the two back to back; this thread
        # may have waited for the interpreter between them, and the twin follows the
        # setpoint from when it was applied), else now
        applied, self._rpdo_applied = self._rpdo_applied, None
        now = time.monotonic() if applied is None else applied
        with self._lock:  # the setpoint held at this SYNC: as received, applied
            held = bytes(self.node.get_data(p.SETPOINT, 1))
        advancing = now - self._last_wake < WAKE_GAP_S
        for pdo in self.node.tpdo.map.values():
            tt = pdo.trans_type
            if pdo.enabled and tt is not None and 1 <= tt <= 240 and n % tt == 0:
                if advancing:  # sampled once the twin's state is that of the SYNC's time
                    with self._lock:
                        self._tpdo_due.append((now, pdo, held))
                else:
                    self._transmit(pdo, held, now)

    def _after_wake(self, wall: float) -> None:
        """The twin's state now belongs to monotonic time ``wall``: the TPDOs of the
        SYNCs that came by then are sampled and sent."""
        self._last_wake = time.monotonic()
        self._send_due(wall)

    def _send_due(self, wall: float) -> None:
        with self._lock:
            due = [d for d in self._tpdo_due if d[0] <= wall]
            self._tpdo_due = [d for d in self._tpdo_due if d[0] > wall]
        for t, pdo, held in due:
            try:
                self._transmit(pdo, held, t)
            except Exception:
                log.exception("TPDO")

    def _transmit(self, pdo: Any, held: bytes | None = None, at: float | None = None) -> None:
        """Fill a TPDO from the object dictionary (read callbacks included) and send it;
        a mapped setpoint 0x6300:01 is ``held``, the one the node held at the SYNC the
        TPDO answers (not a later one received while the TPDO waited for the twin), a
        mapped time stamp 0x1013 dates the sample: the node's clock at that SYNC
        (``at``, monotonic; now for a TPDO of its event timer), and the actual value and
        pressure are the twin's at that instant (between the paced loop's rows, which
        run up to a block past it), not at the block's end."""
        with self._lock:
            for var in pdo.map:
                if held is not None and (var.index, var.subindex) == (p.SETPOINT, 1):
                    var.set_data(held)
                elif var.index == p.TIME_STAMP:
                    var.set_data(stamp_us(time.monotonic() if at is None else at))
                elif (var.index, var.subindex) == (p.ACTUAL, 1):  # sampled at the SYNC
                    var.set_data(var.od.encode_raw(self._read_actual(at)))
                elif (var.index, var.subindex) == (p.PRESSURE_ACTUAL, 1):
                    var.set_data(var.od.encode_raw(self._read_pressure(at)))
                else:
                    var.set_data(self.node.get_data(var.index, var.subindex))
        pdo.transmit()
        self.counters["tpdo"] += 1

    # ---- the twin ------------------------------------------------------------------------
    def _loop(self) -> None:
        """Real time: advance the twin (with ``own_clock``), follow its spool, react to its
        faults, send event-timer TPDOs; a silent twin mutes the node."""
        last = time.monotonic()
        tick = TICK_S if self.own_clock else SHARED_TICK_S
        while not self._halt.is_set():
            now = time.monotonic()
            dt = now - last
            if dt < tick:
                time.sleep(tick - dt)
                continue
            last = now
            try:
                if self.own_clock:
                    self.device.idle(min(dt, MAX_STEP_S))
                self.device.spool_position()  # DeviceFault when the twin does not answer
                if self.bus.muted:
                    self.bus.muted = False
                    log.warning("the twin answers again: the node speaks")
            except DeviceFault as e:
                if not self.bus.muted:
                    log.warning("the twin does not answer (%s): the node goes silent", e.reason)
                self.bus.muted = True
                time.sleep(0.01)
            except Exception:
                log.exception("twin step")
                time.sleep(0.01)
            self._check_faults()
            self._check_deadlines(now)
            self._check_life_guard(time.monotonic())
            self._send_due(now - WAKE_GAP_S)  # a twin that stopped advancing: sample now
            if self._pdo_dirty and self.operational:
                self._configure_pdos()
            self._event_timers(now)

    def _check_faults(self) -> None:
        for f in list(self.device.faults.active):
            if id(f) in self._known_faults:
                continue
            self._known_faults.add(id(f))
            code = p.EMCY_CODES.get(f.kind)
            if code is not None:
                self.fault(f"twin fault {f.kind}", code)
        alive = {id(f) for f in self.device.faults.active}
        self._known_faults &= alive

    def _check_deadlines(self, now: float) -> None:
        """CiA 301's RPDO deadline monitoring: an RPDO with an event timer that does not
        come again within it, while ACTIVE, is a fault (EMCY 0x8250). Armed by the first
        RPDO in ACTIVE."""
        if self.state is not p.State.ACTIVE:
            self._rpdo_seen.clear()
            return
        for pdo in self.node.rpdo.map.values():
            seen = self._rpdo_seen.get(pdo.cob_id)
            if not pdo.enabled or not pdo.event_timer or seen is None:
                continue
            if now - seen > pdo.event_timer / 1e3:
                self._rpdo_seen.pop(pdo.cob_id, None)
                self.fault(
                    f"RPDO 0x{pdo.cob_id:X}: none for {pdo.event_timer} ms", p.EMCY_RPDO_TIMEOUT
                )

    def _event_timers(self, now: float) -> None:
        if not self.operational:
            return
        for k, pdo in self.node.tpdo.map.items():
            if not pdo.enabled or pdo.trans_type not in (254, 255) or not pdo.event_timer:
                continue
            due = self._tpdo_timers.get(k, 0.0)
            if now >= due:
                self._tpdo_timers[k] = now + pdo.event_timer / 1e3
                self._transmit(pdo)

    def stats(self) -> dict[str, Any]:
        return {
            "node_id": self.id,
            "state": str(self.state),
            "nmt": self.node.nmt.state,
            "frames_sent": self.bus.sent,
            "late_setpoints": self.late["count"],
            "late_setpoint_max_ms": round(self.late["max_s"] * 1e3, 3),
            **self.counters,
        }


def _in_force(t: np.ndarray, u: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The value of the history ``u`` (each from its time ``t``; ``u[0]`` before the
    first) in force at each time of ``at``."""
    k = np.searchsorted(t, at, side="right") - 1
    held: np.ndarray = np.where(k >= 0, u[np.clip(k, 0, None)], u[0])
    return held
