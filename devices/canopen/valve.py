"""The bench's side of a CiA 408 valve: a ``canopen`` master on the valve's bus (NMT, SDO,
PDO mapping from its EDS, SYNC, heartbeat and emergency consumer) that checks the
valve's identity, maps the setpoint RPDO and the actual-value TPDO, drives the device
control state machine and checks every step, streams setpoints, and takes a snapshot of
every readable object (docs/canopen.md).

Time base: every SYNC the bench sends is timestamped when sent; the node samples its
actual value on that SYNC, so each TPDO is attributed to the SYNC before it (its
``sync_s``), not to when it arrived.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.yamlspec import Problem, SpecError

from ..base import DeviceFault, FaultCode
from . import profile as p
from .eds import load_eds
from .timebase import ValveClock, answered_sync

log = logging.getLogger(__name__)

#: how long a state change of the device may take to show in its status word [s]
STATE_TIMEOUT_S = 0.5
#: a heartbeat older than this many producer periods is a silent node
HEARTBEAT_MISSES = 3
#: the first heartbeat after connecting must come within [s]
FIRST_HEARTBEAT_S = 2.0
#: the setpoint stream's waveform clock advances by at most this many SYNC periods per
#: SYNC: after a pause of the bench's process the setpoint resumes where it was held and
#: catches up at 1.25 × the waveform's rate, rather than jumping to its present value (a
#: step the valve would answer with its step response, which a slow sweep's evaluation
#: reads as hysteresis). A ramp 25 % faster for the catch-up widens a lag-corrected loop
#: by 2·0.25·r·τ: 0.06 % of signal at 50 %/s and τ ≈ 2.5 ms (example-servo-40: 2ξ/ω_n
#: from f_−90 = 110 Hz, plus the DAQ's half sample)
CATCH_UP = 1.25
#: SYNCs without their TPDO kept for pairing (a node that skips answers loses its oldest)
MAX_UNANSWERED = 1000
#: objects the bench sets itself on open (heartbeat, modes; the PDOs, 0x1400–0x1BFF):
#: not the valve's parameters, so not in the diff either
CONFIGURED = {(p.HEARTBEAT, 0), (p.DEVICE_MODE, 0), (p.CONTROL_MODE, 0)}
CONFIGURED |= {(p.GUARD_TIME, 0), (p.LIFE_TIME_FACTOR, 0)}  # node guarding's
#: objects whose value is the device's process data, not a parameter (no diff)
LIVE = {
    (p.STATUS_WORD, 0),
    (p.ACTUAL, 1),
    (p.SETPOINT, 1),
    (p.CONTROL_WORD, 0),
    (p.ERROR_REGISTER, 0),
    (p.TIME_STAMP, 0),
    (p.PRESSURE_ACTUAL, 1),
}


@dataclass
class PressureCheck:
    """The valve's load pressure against the rig's transducers: per sample the valve's
    reading less the rig's p_A − p_B interpolated at the valve's time [bar], summed as
    they come (count, sum, sum of squares, largest magnitude)."""

    n: int = 0
    total: float = 0.0
    squares: float = 0.0
    largest: float = 0.0

    def add(self, diff: np.ndarray) -> None:
        d = diff[np.isfinite(diff)]
        if d.size:
            self.n += int(d.size)
            self.total += float(d.sum())
            self.squares += float((d * d).sum())
            self.largest = max(self.largest, float(np.abs(d).max()))

    def merge(self, other: PressureCheck) -> None:
        """Pool ``other``'s samples into these."""
        self.n += other.n
        self.total += other.total
        self.squares += other.squares
        self.largest = max(self.largest, other.largest)

    def summary(self) -> dict[str, Any]:
        """``n``, ``mean_bar`` (the valve's transducer's offset from the rig's), ``sd_bar``
        and ``max_abs_bar``."""
        mean = self.total / self.n
        var = max(0.0, self.squares / self.n - mean * mean)
        return {
            "n": self.n,
            "mean_bar": mean,
            "sd_bar": float(np.sqrt(var * self.n / max(1, self.n - 1))),
            "max_abs_bar": self.largest,
        }


@dataclass
class Streams:
    """What one acquisition's setpoint and actual-value streams were: per SYNC its send
    time (``time.monotonic``) and the setpoint sent with it [counts]; per TPDO the SYNC
    time it answers, its arrival and the actual value [counts] and status word."""

    sync_s: list[float] = field(default_factory=list)
    setpoint: list[int] = field(default_factory=list)
    #: per setpoint: when its RPDO was sent (the valve applies it on arrival) and the
    #: waveform's time it is the value of (the stream's own clock) [s from the start]
    setpoint_s: list[float] = field(default_factory=list)
    waveform_s: list[float] = field(default_factory=list)
    tpdo_sync_s: list[float] = field(default_factory=list)
    tpdo_arrival_s: list[float] = field(default_factory=list)
    actual: list[int] = field(default_factory=list)
    status: list[int] = field(default_factory=list)
    #: per TPDO: the setpoint the valve held at its SYNC (0x6300:01 mapped into the
    #: TPDO) [counts]; empty when the valve cannot map it (``held_note`` says so)
    held: list[int] = field(default_factory=list)
    held_note: str = ""
    #: per TPDO: the time its values belong to [s from the start]: the valve's own time
    #: stamp (0x1013) on the stream's time base (:class:`ValveClock`) where the TPDO
    #: carries one, else the SYNC it answers
    tpdo_s: list[float] = field(default_factory=list)
    clock: ValveClock | None = None  # None: the TPDO carries no time stamp
    #: SYNCs whose answer never came (a TPDO answering a later one, by its setpoint)
    unanswered: int = 0
    #: the first TPDO not yet handed on with a chunk as a native sample
    native_from: int = 0
    #: the valve's own load pressure (0x6381:01, TPDO2) where it reports one: when [s
    #: from the start] and how much [bar]; and its comparison with the rig's p_A − p_B
    pressure_s: list[float] = field(default_factory=list)
    pressure_bar: list[float] = field(default_factory=list)
    pressure_diff: PressureCheck = field(default_factory=lambda: PressureCheck())

    def summary(self) -> dict[str, Any]:
        """Counts and the SYNC-to-TPDO round trip (p50, p99, max) [ms]."""
        rt = np.asarray(self.tpdo_arrival_s) - np.asarray(self.tpdo_sync_s)
        out: dict[str, Any] = {
            "syncs": len(self.sync_s),
            "tpdos": len(self.actual),
            "unanswered": self.unanswered,
        }
        out["time_base"] = (
            "the valve's time stamp 0x1013" if self.clock is not None else "the SYNC answered"
        )
        if self.clock is not None and self.tpdo_s:
            # how much later than its SYNC the valve dated each sample: the valve's (or the
            # served twin's) lateness, which the time stamp takes out of the record
            late = np.asarray(self.tpdo_s) - np.asarray(self.tpdo_sync_s[: len(self.tpdo_s)])
            out["valve_late_ms"] = {
                "p50": float(np.percentile(late, 50) * 1e3),
                "p99": float(np.percentile(late, 99) * 1e3),
                "max": float(late.max() * 1e3),
            }
            out["clock_offset_s"] = self.clock.offset_s
        if self.pressure_diff.n:
            # the valve's own pressure transducer checked against the rig's (p_A − p_B)
            out["valve_pressure_vs_rig"] = self.pressure_diff.summary()
        if self.setpoint_s:
            sent = np.asarray(self.setpoint_s)
            lag = sent - np.asarray(self.waveform_s)
            gaps = np.diff(sent)
            out["setpoint_stream"] = {
                # how far the stream's clock fell behind the DAQ's (a pause of the
                # bench's process), and the longest time between two setpoints
                "max_lag_ms": float(lag.max() * 1e3),
                "final_lag_ms": float(lag[-1] * 1e3),
                "max_gap_ms": float(gaps.max() * 1e3) if gaps.size else 0.0,
            }
        out["command_source"] = self.held_note or "the valve's setpoint 0x6300:01 per SYNC"
        if self.held and self.setpoint_s:
            out["held_vs_sent"] = self._held_vs_sent()
        if rt.size:
            out["sync_to_tpdo_ms"] = {
                "p50": float(np.percentile(rt, 50) * 1e3),
                "p99": float(np.percentile(rt, 99) * 1e3),
                "max": float(rt.max() * 1e3),
            }
        return out

    def _held_vs_sent(self) -> dict[str, Any]:
        """How the setpoint the valve reported held differs from the one sent, each held
        from its SYNC (reported) or its RPDO's send (sent): the largest difference [% of
        stroke] and, per SYNC, how long since the RPDO of the value reported was sent
        (its p50, p99, max; the setpoint's way into the valve plus up to a period) [ms]."""
        n = min(len(self.held), len(self.tpdo_sync_s))
        ts = np.asarray(self.tpdo_sync_s[:n])
        held = np.asarray(self.held[:n])
        sent_t = np.asarray(self.setpoint_s)
        sent = np.asarray(self.setpoint[: len(sent_t)])
        k = np.clip(np.searchsorted(sent_t, ts, side="right") - 1, 0, len(sent) - 1)
        diff = np.abs(held - sent[k]) / p.FULL_SCALE * 100.0
        # the newest RPDO sent by the SYNC whose value is the one reported
        age = []
        for j in range(n):
            m = k[j]
            while m > 0 and sent[m] != held[j] and ts[j] - sent_t[m] < 1.0:
                m -= 1
            if sent[m] == held[j]:
                age.append(ts[j] - sent_t[m])
        a = np.asarray(age) * 1e3
        out: dict[str, Any] = {"max_diff_pct": float(diff.max()) if n else 0.0}
        if a.size:
            out["age_ms"] = {
                "p50": float(np.percentile(a, 50)),
                "p99": float(np.percentile(a, 99)),
                "max": float(a.max()),
            }
        return out


class Cia408Valve:
    """The valve at ``node_id`` on the bus python-can opens with ``bus`` (``interface``,
    ``channel``, ``options`` …), its object dictionary from ``eds``; ``expect`` the
    recipe's valve file its identity must match. ``sync_period_s``: the setpoint stream's
    and the SYNC's period; ``heartbeat_ms``: the producer heartbeat asked of the node;
    ``part``: the identity the parts table states for the run's part
    (``bench.parts.Part.expected_identity``), checked too. ``guard_ms``: node guarding
    instead of the heartbeat (CiA 301) — the bench sends a guard request every
    ``guard_ms`` and the node's life time is ``guard_ms`` × ``life_time_factor``; no
    answer with the right toggle bit for that long is a silent valve."""

    def __init__(
        self,
        bus: Mapping[str, Any],
        node_id: int,
        eds: str | Path,
        expect: Any,
        *,
        sync_period_s: float = 0.002,
        heartbeat_ms: int = p.HEARTBEAT_MS,
        part: Mapping[str, Any] | None = None,
        guard_ms: int | None = None,
        life_time_factor: int = 3,
    ) -> None:
        self.bus_config = dict(bus)
        self.node_id = node_id
        self.eds = str(eds)
        self.expect = expect
        self.sync_period_s = sync_period_s
        self.heartbeat_ms = heartbeat_ms
        self.part = dict(part or {})
        self.guard_ms = guard_ms
        self.life_time_factor = life_time_factor
        self._guarding = False  # guard answers (not heartbeats) keep the valve alive
        self._guard_toggle: int | None = None  # the toggle bit the next answer must have
        self.guard_counts = {"answers": 0, "toggle_errors": 0}
        self.guard_max_gap_s = 0.0  # the longest time between two good guard answers
        self.network: Any = None
        self.node: Any = None
        self.identity: p.Identity | None = None
        self.emergencies: list[dict[str, Any]] = []
        self.snapshots: dict[str, dict[str, Any]] = {}
        self.streams = Streams()
        self._last_hb = 0.0
        self._status = 0
        self._lock = threading.Lock()
        self._streaming = threading.Event()
        self._stop_stream = threading.Event()
        self._stream_thread: threading.Thread | None = None
        self._setpoint = 0.0
        self.held_note = ""  # why the TPDO does not carry the held setpoint, if it does not
        self.stamped = False  # the actual-value TPDO carries the valve's time stamp
        self.stamps_setpoints = False  # the setpoint RPDO carries the bench's
        self.reports_pressure = False  # TPDO2 carries the valve's load pressure
        self._last_sync = 0.0
        # SYNCs sent whose TPDO has not come yet: when, and the setpoint sent with them
        self._syncs: deque[tuple[float, int, float]] = deque()
        self._setpoint_sent = 0.0  # when the last setpoint's RPDO was sent (monotonic)
        self._opened = False
        self._enabled = False  # the device was stepped up: safe() steps it down

    # ---- opening ---------------------------------------------------------------------------
    def open(self) -> None:
        """Read the EDS (SpecError: file, line, key), connect, wait for the heartbeat
        (DeviceFault no_answer), read and check the identity (SpecError naming the
        recipe's valve, before anything moves), map the PDOs, set the modes, go
        operational and step the device up to ACTIVE with the setpoint at null."""
        import canopen

        od = load_eds(self.eds, self.node_id)
        if self.guard_ms:  # before the bus: an EDS that cannot be guarded is the file's
            missing = [i for i in (p.GUARD_TIME, p.LIFE_TIME_FACTOR) if i not in od]
            if missing:
                raise SpecError(
                    [
                        Problem(
                            self.eds,
                            None,
                            f"[{i:04X}]",
                            "missing: node guarding (the rig file's valve_bus.guard_ms) "
                            "needs the guard time 0x100C and the life time factor 0x100D",
                        )
                        for i in missing
                    ]
                )
        kw = {k: v for k, v in self.bus_config.items() if k not in ("options", "trace")}
        kw.update(self.bus_config.get("options") or {})
        if kw.get("interface") == "socketcand":  # TCP_NODELAY: no frame waits for an ack
            kw.setdefault("tcp_tune", True)
        try:
            self.network = canopen.Network()
            self.network.connect(**kw)
        except Exception as e:
            raise DeviceFault(f"cannot open the valve's bus {kw}: {e}", code=FaultCode.BUS) from e
        self.node = canopen.RemoteNode(self.node_id, od)
        self.network.add_node(self.node)
        self.node.nmt.add_heartbeat_callback(self._on_heartbeat)
        self.network.subscribe(0x700 + self.node_id, self._on_guard_answer)
        self.node.emcy.add_callback(self._on_emcy)
        self._opened = True
        try:
            if self.guard_ms:  # a guard answer is as good a first sign as a heartbeat
                self.node.nmt.start_node_guarding(self.guard_ms / 1e3)
            self.node.nmt.wait_for_heartbeat(FIRST_HEARTBEAT_S)
        except Exception:
            self.close()
            raise DeviceFault(
                f"CANopen node {self.node_id} sends no heartbeat"
                + (" and no node-guarding answer" if self.guard_ms else "")
                + f" within {FIRST_HEARTBEAT_S:g} s",
                code=FaultCode.NO_ANSWER,
            ) from None
        try:
            self._check_identity()
            self.snapshots["before"] = self.snapshot()
            self._map_pdos()
            self._configure_guarding()
            self.node.sdo[p.DEVICE_MODE].raw = p.DEVICE_MODE_BUS
            self.node.sdo[p.CONTROL_MODE].raw = p.CONTROL_MODE_SPOOL_CLOSED
            self.node.nmt.state = "OPERATIONAL"
            self.enable()
        except canopen.SdoAbortedError as e:
            self.close()
            raise DeviceFault(f"the valve refused a setting: {e}", code=FaultCode.VALVE) from e
        except canopen.SdoCommunicationError as e:
            self.close()
            raise DeviceFault(
                f"the valve does not answer SDO: {e}", code=FaultCode.NO_ANSWER
            ) from e
        except BaseException:
            self.close()
            raise

    def _check_identity(self) -> None:
        sdo = self.node.sdo
        ident = p.Identity(
            vendor_id=int(sdo[p.IDENTITY][1].raw),
            product_code=int(sdo[p.IDENTITY][2].raw),
            revision=int(sdo[p.IDENTITY][3].raw) if 3 in sdo[p.IDENTITY] else 0,
            serial=int(sdo[p.IDENTITY][4].raw) if 4 in sdo[p.IDENTITY] else 0,
            name=str(sdo[p.DEVICE_NAME].raw)
            if p.DEVICE_NAME in self.node.object_dictionary
            else "",
        )
        device_type = int(sdo[p.DEVICE_TYPE].raw)
        self.identity = ident
        problems = []
        if device_type & 0xFFFF != p.PROFILE:
            problems.append(
                f"device type 0x{device_type:08X} is profile {device_type & 0xFFFF}, not CiA 408"
            )
        wrong = ident.mismatch(self.expect)
        if wrong:
            problems.append(wrong)
        found = []
        if problems:
            found.append(
                Problem(
                    str(self.expect.path),
                    None,
                    "valve",
                    f"the CANopen node {self.node_id} is not a {self.expect.id}: "
                    + "; ".join(problems),
                )
            )
        part = self.part_mismatch(ident)
        if part:
            found.append(part)
        if found:
            raise SpecError(found)
        log.info("valve identity %s", ident)

    def part_mismatch(self, ident: p.Identity) -> Problem | None:
        """Where the identity read differs from the parts table's for the run's part
        (at the table's file, line and key; expected vs read), or None."""
        wrong = [
            f"{label} expected 0x{int(self.part[k]):08X}, read 0x{getattr(ident, k):08X}"
            for k, label in (("vendor_id", "vendor id"), ("product_code", "product code"))
            if k in self.part and int(self.part[k]) != getattr(ident, k)
        ]
        if not wrong:
            return None
        return Problem(
            str(self.part.get("file", "parts table")),
            self.part.get("line"),
            str(self.part.get("key", "canopen")),
            f"the CANopen node {self.node_id} (device name {ident.name!r}) is not part "
            f"{self.part.get('part', '?')!r}: " + "; ".join(wrong),
        )

    def _map_pdos(self) -> None:
        """RPDO1: the setpoint 0x6300:01, applied on arrival; on every SYNC, TPDO1: the
        actual value 0x6301:01, the setpoint held 0x6300:01 and the valve's time stamp
        0x1013 (8 bytes), and TPDO2 the status word — where the EDS allows; a valve that
        cannot time-stamp or has no second TPDO gets TPDO1 with the actual value, the
        status word and (if mappable) the setpoint held, timed by the SYNC it answers.
        Then the producer heartbeat."""
        node = self.node
        node.sdo[p.HEARTBEAT].raw = self.heartbeat_ms
        node.nmt.state = "PRE-OPERATIONAL"
        node.rpdo.read()
        node.tpdo.read()
        rx = node.rpdo[1]
        rx.clear()
        rx.add_variable(p.SETPOINT, 1)
        # the bench's time stamp on each setpoint, where the valve takes one (CiA 301's
        # 0x1013 mapped into an RPDO: a time consumer): the valve can apply the setpoint
        # when it was sent rather than when its firmware got to the frame
        self.stamps_setpoints = self._mappable(p.TIME_STAMP, 0, writable=True)
        if self.stamps_setpoints:
            rx.add_variable(p.TIME_STAMP)
        rx.trans_type = 255
        rx.enabled = True
        held = self._mappable(p.SETPOINT, 1)
        self.stamped = (
            held and self._mappable(p.TIME_STAMP, 0) and p.TPDO2_MAP in node.object_dictionary
        )
        self.held_note = ""
        if not held:
            self.held_note = (
                f"the EDS {self.eds} does not let 0x6300:01 be mapped into a TPDO: the "
                "record's command is the setpoint sent"
            )
            log.warning("%s", self.held_note)
        elif not self.stamped:
            log.warning(
                "the EDS %s has no mappable time stamp 0x1013 or no TPDO2: the valve's "
                "samples are timed by the SYNC they answer",
                self.eds,
            )
        tx = node.tpdo[1]
        tx.clear()
        tx.add_variable(p.ACTUAL, 1)
        if self.stamped:
            tx.add_variable(p.SETPOINT, 1)
            tx.add_variable(p.TIME_STAMP)
            tx2 = node.tpdo[2]
            tx2.clear()
            tx2.add_variable(p.STATUS_WORD)
            self.reports_pressure = self._mappable(p.PRESSURE_ACTUAL, 1)
            if self.reports_pressure:  # the valve's own load pressure, per SYNC
                tx2.add_variable(p.PRESSURE_ACTUAL, 1)
            tx2.trans_type = 1
            tx2.enabled = True
            tx2.add_callback(self._on_status_pdo)
        else:
            tx.add_variable(p.STATUS_WORD)
            if held:  # the setpoint the valve holds, per SYNC
                tx.add_variable(p.SETPOINT, 1)
        tx.trans_type = 1
        tx.enabled = True
        node.rpdo.save()
        node.tpdo.save()
        tx.add_callback(self._on_tpdo)

    def _configure_guarding(self) -> None:
        """With ``guard_ms``: the guard time 0x100C and life time factor 0x100D written, the
        producer heartbeat 0x1017 off; from then on only guard answers with the right
        toggle bit keep the valve alive (the first one after this sets the toggle's
        phase: the node toggled on every request before)."""
        if not self.guard_ms:
            return
        sdo = self.node.sdo
        sdo[p.GUARD_TIME].raw = self.guard_ms
        sdo[p.LIFE_TIME_FACTOR].raw = self.life_time_factor
        sdo[p.HEARTBEAT].raw = 0
        with self._lock:
            self._guard_toggle = None
            self._guarding = True
            self._last_hb = time.monotonic()  # the SDO answers were signs of life
        log.info(
            "node guarding: every %d ms, life time factor %d",
            self.guard_ms,
            self.life_time_factor,
        )

    def _stop_guarding(self, answering: bool) -> None:
        """Life guarding off in the node (guard time 0, its heartbeat back) if it
        ``answering``, then no more guard requests; never raises."""
        if not self.guard_ms or self.node is None:
            return
        was, self._guarding = self._guarding, False
        try:
            if was and answering:
                self.node.sdo[p.GUARD_TIME].raw = 0
                self.node.sdo[p.HEARTBEAT].raw = self.heartbeat_ms
        except Exception as e:
            log.warning("ending node guarding: %s", e)
        try:
            self.node.nmt.stop_node_guarding()
        except Exception:
            log.debug("stop_node_guarding", exc_info=True)

    def _mappable(self, index: int, sub: int, writable: bool = False) -> bool:
        """Whether the EDS lets ``index:sub`` be mapped into a PDO (its PDOMapping=1;
        and written, for an RPDO)."""
        try:
            obj = self.node.object_dictionary[index]
            var = obj[sub] if hasattr(obj, "values") else obj
            return bool(var.pdo_mappable) and (not writable or bool(var.writable))
        except KeyError:
            return False

    # ---- the state machine -----------------------------------------------------------------
    @property
    def state(self) -> p.State:
        return p.state_of(self._status)

    def read_state(self) -> p.State:
        self._status = int(self.node.sdo[p.STATUS_WORD].raw)
        return self.state

    def command_state(self, state: p.State, control: int | None = None) -> None:
        """Write the control word for ``state`` and wait until the status word shows it
        (DeviceFault valve otherwise)."""
        word = p.STATE_BITS[state] if control is None else control
        self.node.sdo[p.CONTROL_WORD].raw = word
        t_end = time.monotonic() + STATE_TIMEOUT_S
        while self.read_state() is not state:
            if time.monotonic() > t_end:
                raise DeviceFault(
                    f"the valve does not go {state} (control word 0x{word:04X}, status word "
                    f"0x{self._status:04X}: {self.state})",
                    code=FaultCode.VALVE,
                )
            time.sleep(0.005)

    def enable(self) -> None:
        """DISABLED, HOLD, ACTIVE in turn (a FAULT is reset first), setpoint at null."""
        self.write_setpoint(0.0)
        self._enabled = True
        if self.read_state() is p.State.FAULT:
            self.command_state(p.State.DISABLED, p.BIT_R | p.BIT_D)
        for state in (p.State.DISABLED, p.State.HOLD, p.State.ACTIVE):
            self.command_state(state)

    def disable(self) -> None:
        """Setpoint null, HOLD, then DISABLED; never raises (logged)."""
        try:
            self.write_setpoint(0.0)
            self.node.sdo[p.CONTROL_WORD].raw = p.STATE_BITS[p.State.HOLD]
            self.node.sdo[p.CONTROL_WORD].raw = p.STATE_BITS[p.State.DISABLED]
        except Exception as e:
            log.warning("disabling the valve: %s", e)

    # ---- process data ------------------------------------------------------------------
    def write_setpoint(self, relative: float) -> None:
        """The setpoint RPDO (relative: ±1 is ±100 % of stroke), sent now."""
        with self._lock:
            self._setpoint = relative
            rx = self.node.rpdo[1]
            rx[0].raw = p.to_counts(relative)
            now = time.monotonic()
            if self.stamps_setpoints:
                rx[1].raw = int(now * 1e6) & 0xFFFFFFFF
            rx.transmit()
            self._setpoint_sent = now

    def sync(self, sending: Callable[[float], None] | None = None) -> float:
        """One SYNC; its send time (monotonic). The TPDOs answer the SYNCs in order (one
        TPDO1 per SYNC, transmission type 1), so each is paired with the oldest SYNC
        not answered yet — not with the latest one sent, which a late answer would
        make up to the node's lateness wrong — unless its setpoint held says it answers
        a later one (:func:`~devices.canopen.timebase.answered_sync`). ``sending(t)``
        is called with the send time before the SYNC goes out."""
        t = time.monotonic()
        self._last_sync = t
        with self._lock:
            self._syncs.append((t, p.to_counts(self._setpoint), self._setpoint_sent))
            while len(self._syncs) > MAX_UNANSWERED:
                self._syncs.popleft()
        if sending is not None:
            sending(t)
        self.network.sync.transmit()
        return t

    def new_stream(self) -> Streams:
        """The streams of the next :meth:`start_stream` (empty until it starts); the
        answers to the last stream's SYNCs are waited for (up to 0.2 s) and dropped."""
        self.stop_stream()
        t_end = time.monotonic() + 0.2
        while self._syncs and time.monotonic() < t_end:
            time.sleep(0.005)
        with self._lock:
            self._syncs.clear()
        self.streams = Streams(
            held_note=getattr(self, "held_note", ""),
            clock=ValveClock() if getattr(self, "stamped", False) else None,
        )
        return self.streams

    def start_stream(self, render: Any, t0: float | None = None) -> Streams:
        """Every ``sync_period_s`` from monotonic time ``t0`` (None: now; one in the past
        is caught up at once): the setpoint ``render(t)`` (t seconds from ``t0``) by
        RPDO, then a SYNC; recorded in :meth:`new_stream`'s streams.
        :meth:`stop_stream` ends it."""
        self._stop_stream.clear()
        t0 = time.monotonic() if t0 is None else t0

        period = self.sync_period_s

        def run() -> None:
            k = 0
            w = -period  # the stream's own clock: the waveform time last sent [s]
            while not self._stop_stream.is_set():
                due = t0 + k * period
                now = time.monotonic()
                if due > now:
                    time.sleep(due - now)
                try:
                    # the waveform's time advances by at most CATCH_UP periods a SYNC:
                    # after a pause the setpoint resumes where it stopped (held, never a
                    # jump) and catches up with the DAQ's clock at CATCH_UP × the rate
                    w = max(0.0, min(time.monotonic() - t0, w + CATCH_UP * period))
                    u = float(render(np.array([w]))[0])
                    self.write_setpoint(u)
                    t_sp = time.monotonic()

                    def sent(ts: float, u: float = u, t_sp: float = t_sp, w: float = w) -> None:
                        # recorded before the SYNC goes out: its answer may come first
                        self.streams.sync_s.append(ts - t0)
                        self.streams.setpoint.append(p.to_counts(u))
                        self.streams.setpoint_s.append(t_sp - t0)
                        self.streams.waveform_s.append(w)

                    self.sync(sent)
                except Exception as e:  # the bus gone: the heartbeat check reports it
                    log.warning("setpoint stream: %s", e)
                    return
                k = max(k + 1, int((time.monotonic() - t0) / period))

        self._stream_t0 = t0
        self._stream_thread = threading.Thread(target=run, daemon=True, name="cia408-stream")
        self._stream_thread.start()
        return self.streams

    def stop_stream(self) -> None:
        self._stop_stream.set()
        t = self._stream_thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=1)
        self._stream_thread = None

    def _on_tpdo(self, pdo: Any) -> None:
        """TPDO1: the actual value (and the setpoint held, the time stamp, the status
        word, as mapped), attributed to the SYNC it answers and dated."""
        got = {(v.index, v.subindex): int(v.raw) for v in pdo.map}
        actual = got[(p.ACTUAL, 1)]
        if (p.STATUS_WORD, 0) in got:
            self._status = got[(p.STATUS_WORD, 0)]
        s = self.streams
        t0 = getattr(self, "_stream_t0", 0.0)
        if self._stream_thread is not None:
            with self._lock:
                pair = answered_sync(self._syncs, got.get((p.SETPOINT, 1)))
            entry, dropped = pair if pair is not None else ((self._last_sync, 0, 0.0), 0)
            answers, _, sent = entry
            s.unanswered += dropped
            sync_s = answers - t0
            # the instant the valve's stamp is to be matched with: the SYNC's send; for a
            # valve that takes the bench's stamp on each setpoint, its setpoint's send,
            # which it dates its answer by (the bench's thread may pause between the two)
            ref_s = sent - t0 if self.stamps_setpoints and sent else sync_s
            s.tpdo_sync_s.append(sync_s)
            s.tpdo_arrival_s.append(time.monotonic() - t0)
            if (p.SETPOINT, 1) in got:  # the setpoint held at the SYNC
                s.held.append(got[(p.SETPOINT, 1)])
            stamp = got.get((p.TIME_STAMP, 0))
            if stamp is not None and s.clock is not None:
                s.tpdo_s.append(s.clock.add(stamp, ref_s))
            else:
                s.tpdo_s.append(sync_s)
            s.actual.append(actual)
            s.status.append(self._status)
        self._actual = actual

    def _on_status_pdo(self, pdo: Any) -> None:
        """TPDO2: the status word (and the valve's load pressure) on every SYNC, sent
        after TPDO1 of the same SYNC: the pressure is dated as that TPDO1."""
        got = {(v.index, v.subindex): int(v.raw) for v in pdo.map}
        self._status = got[(p.STATUS_WORD, 0)]
        counts = got.get((p.PRESSURE_ACTUAL, 1))
        s = self.streams
        if counts is not None and self._stream_thread is not None and s.tpdo_s:
            s.pressure_s.append(s.tpdo_s[-1])
            s.pressure_bar.append(counts * p.PRESSURE_UNIT_BAR)

    def actual(self) -> float:
        """The latest actual value (relative)."""
        return p.from_counts(getattr(self, "_actual", 0))

    # ---- health ----------------------------------------------------------------------------
    def _on_heartbeat(self, state: int) -> None:
        if not self._guarding:  # guarded: :meth:`_on_guard_answer` checks the toggle
            self._last_hb = time.monotonic()

    def _on_guard_answer(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """A frame on 0x700 + id while guarding: a guard answer, one byte, NMT state |
        toggle bit 0x80, which must alternate (canopen's NMT master masks the toggle
        out). An answer with the wrong toggle is a missed one: it does not count as a
        sign of life, and the next is expected to alternate from it. A frame without
        data is another master's guard request."""
        if not self._guarding or len(data) != 1:
            return
        toggle = data[0] & 0x80
        with self._lock:
            if self._guard_toggle is None or toggle == self._guard_toggle:
                now = time.monotonic()
                if self.guard_counts["answers"]:
                    self.guard_max_gap_s = max(self.guard_max_gap_s, now - self._last_hb)
                self._last_hb = now
                self.guard_counts["answers"] += 1
            else:
                self.guard_counts["toggle_errors"] += 1
                log.warning(
                    "node %d: guard answer 0x%02X with the wrong toggle bit",
                    self.node_id,
                    data[0],
                )
            self._guard_toggle = toggle ^ 0x80

    def _on_emcy(self, e: Any) -> None:
        entry = {"code": int(e.code), "register": int(e.register), "text": str(e)}
        entry["time"] = time.time()
        self.emergencies.append(entry)
        log.warning("EMCY from node %d: %s", self.node_id, e)

    def heartbeat_age_s(self) -> float:
        """Since the last sign of life: a heartbeat, or guarded, a guard answer with the
        right toggle bit [s]."""
        return time.monotonic() - self._last_hb if self._last_hb else float("inf")

    def silence_limit_s(self) -> float:
        """The longest silence that is not a silent valve: HEARTBEAT_MISSES producer
        periods, or guarded, the node's life time (guard time × life time factor) [s]."""
        if self._guarding and self.guard_ms:
            return self.guard_ms * self.life_time_factor / 1e3
        return HEARTBEAT_MISSES * self.heartbeat_ms / 1e3

    def answering(self) -> bool:
        """Whether the node still counts as answering (its silence within the limit and
        under 1 s): what closing writes to it only then."""
        return self.node is not None and self.heartbeat_age_s() < min(1.0, self.silence_limit_s())

    def problem(self) -> DeviceFault | None:
        """The valve's fault now, if any: silent (heartbeat missed for HEARTBEAT_MISSES
        periods; guarded: no guard answer with the right toggle for the node's life
        time, guard time × life time factor), an active emergency, or its status word in
        FAULT."""
        age = self.heartbeat_age_s()
        if self._guarding and self.guard_ms:
            if age > self.silence_limit_s():
                return DeviceFault(
                    f"CANopen node {self.node_id}: no node-guarding answer for "
                    f"{age * 1e3:.0f} ms (guard time {self.guard_ms} ms × life time factor "
                    f"{self.life_time_factor}; {self.guard_counts['toggle_errors']} answers "
                    "with the wrong toggle bit)",
                    code=FaultCode.NO_ANSWER,
                )
        elif age > HEARTBEAT_MISSES * self.heartbeat_ms / 1e3:
            return DeviceFault(
                f"CANopen node {self.node_id}: no heartbeat for {age * 1e3:.0f} ms "
                f"(producer {self.heartbeat_ms} ms)",
                code=FaultCode.NO_ANSWER,
            )
        active = [e for e in self.emergencies if e["code"] & 0xFF00]
        if self.node is not None and self.node.emcy.active:
            e = self.node.emcy.active[-1]
            return DeviceFault(
                f"CANopen node {self.node_id}: emergency 0x{e.code:04X} ({e.get_desc()})",
                code=FaultCode.VALVE,
            )
        if self.state is p.State.FAULT:
            return DeviceFault(
                f"CANopen node {self.node_id}: device state FAULT"
                + (f" (last emergency 0x{active[-1]['code']:04X})" if active else ""),
                code=FaultCode.VALVE,
            )
        return None

    # ---- parameters ------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """Every readable object of the EDS read by SDO: ``{"0x6322:01": value}``, an
        abort as ``{"abort": "0x06020000"}``."""
        import canopen

        out: dict[str, Any] = {}
        for obj in self.node.object_dictionary.values():
            members = list(obj.values()) if hasattr(obj, "values") else [obj]
            for var in members:
                if not getattr(var, "readable", True):
                    continue
                key = f"0x{var.index:04X}:{var.subindex:02X}"
                try:
                    v = self.node.sdo.upload(var.index, var.subindex)
                    value = var.decode_raw(v)
                    out[key] = value if isinstance(value, int | float | str) else v.hex()
                except canopen.SdoAbortedError as e:
                    out[key] = {"abort": f"0x{e.code:08X}"}
                except Exception as e:
                    out[key] = {"error": str(e)}
        return out

    @staticmethod
    def changes(before: Mapping[str, Any], after: Mapping[str, Any]) -> list[dict[str, Any]]:
        """The parameters whose value differs between two snapshots (process data —
        status, actual value, setpoint, control word, error register — and what the bench
        sets itself — heartbeat, modes, PDO configuration — excluded)."""
        out = []
        for key in sorted(set(before) | set(after)):
            index, sub = (int(x, 16) for x in key.split(":"))
            if (index, sub) in LIVE | CONFIGURED or 0x1400 <= index <= 0x1BFF:
                continue
            if before.get(key) != after.get(key):
                out.append({"object": key, "before": before.get(key), "after": after.get(key)})
        return out

    def describe(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "node_id": self.node_id,
            "eds": self.eds,
            "bus": {k: v for k, v in self.bus_config.items()},
            "sync_period_ms": self.sync_period_s * 1e3,
            "heartbeat_ms": self.heartbeat_ms,
            "state": str(self.state),
            **(
                {
                    "guard_ms": self.guard_ms,
                    "life_time_factor": self.life_time_factor,
                    "guarding": {
                        **self.guard_counts,
                        "max_gap_ms": round(self.guard_max_gap_s * 1e3, 1),
                    },
                }
                if self.guard_ms
                else {}
            ),
            "emergencies": list(self.emergencies),
        }
        if self.part:
            d["part_identity"] = dict(self.part)
        if self.identity is not None:
            i = self.identity
            d["identity"] = {
                "vendor_id": f"0x{i.vendor_id:08X}",
                "product_code": f"0x{i.product_code:08X}",
                "revision": f"0x{i.revision:08X}",
                "serial": i.serial,
                "name": i.name,
            }
        for k, v in self.snapshots.items():
            d[f"parameters_{k}"] = v
        if "before" in self.snapshots and "after" in self.snapshots:
            changes = self.changes(self.snapshots["before"], self.snapshots["after"])
            for c in changes:
                c["name"] = self._object_name(c["object"])
            d["parameter_changes"] = changes
        return d

    def _object_name(self, key: str) -> str:
        """The EDS's name of ``0xIIII:SS`` (the object's and the sub-object's, as the
        EDS has them), or "" when the dictionary does not hold it."""
        try:
            index, sub = (int(x, 16) for x in key.split(":"))
            obj = self.node.object_dictionary[index]
            if hasattr(obj, "values"):
                return f"{obj.name}: {obj[sub].name}"
            return str(obj.name)
        except Exception:
            return ""

    # ---- closing ---------------------------------------------------------------------------
    def safe(self) -> None:
        """Stream stopped, setpoint null, the device to HOLD then DISABLED; never raises."""
        try:
            self.stop_stream()
            if self._enabled and self.answering():
                self.disable()
        except Exception:
            log.exception("valve safe()")

    def snapshot_after(self) -> None:
        """The "after" snapshot, once (if the node answers and the "before" one exists);
        never raises."""
        try:
            if "after" in self.snapshots or "before" not in self.snapshots:
                return
            if self.answering():
                self.snapshots["after"] = self.snapshot()
        except Exception as e:
            log.warning("the after snapshot: %s", e)

    def close(self) -> None:
        """Safe, the after-snapshot (if not taken yet and the node answers),
        pre-operational, disconnect."""
        if not self._opened:
            return
        self.safe()
        self.snapshot_after()
        answering = self.answering()
        self._stop_guarding(answering)
        try:
            if answering:
                self.node.nmt.state = "PRE-OPERATIONAL"
        except Exception as e:
            log.warning("closing the valve: %s", e)
        try:
            self.network.disconnect()
        except Exception:
            log.debug("disconnect", exc_info=True)
        self._opened = False
