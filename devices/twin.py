"""TwinDevice: the embedded digital twin behind the :class:`~devices.base.Device` protocol.

The twin (:class:`twin.solver.Twin`) wrapped in a rig profile: supply and tank pressure,
oil temperature, sensors with their ranges, signals, noise and ADC resolution; the
command (and load-valve) outputs are DACs, each sample held for a sample period. Two
pacings: ``fast`` (as fast as the CPU allows) and ``realtime`` (wall-clock paced: wake
about every 1 ms, run the samples that are due, schedule on absolute times so simulated
time never drifts from wall time; lateness statistics after every acquisition).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from core.channels import CHANNELS, SENSED, Circuit
from core.sensors import SensorBank
from core.signals import SignalRange
from twin import model as m
from twin.model import BAR, LPM
from twin.params import ValveParams
from twin.solver import DEFAULT_STEP_S, Twin

from .base import (
    HEARTBEAT_LIMIT_S,
    BaseDevice,
    Chunk,
    DeviceFault,
    FaultCode,
    Health,
    Sample,
    supply_reached,
)
from .capabilities import TWIN
from .faults import Fault, FaultSchedule
from .lateness import LatenessHistogram, SampleLateness
from .rig import RigProfile
from .waveforms import Waveform, sample_count

if TYPE_CHECKING:
    from .registry import DeviceOptions, RunSetup

log = logging.getLogger(__name__)

PACINGS = ("fast", "realtime")
#: the highest sample rate of the rig's analogue DAQ the twin plays [Hz]
MAX_SAMPLE_RATE_HZ = TWIN.max_rate_hz
#: wall-clock period of the real-time loop [s]
WAKE_S = 1e-3
#: a real-time loop behind its clock (the process was not run for a while) produces the
#: samples then due in blocks of up to this much [s], not a wake's worth at a time
CATCH_UP_S = 0.05
#: an acquisition's block is computed this long before its last sample is due [s] and
#: handed on at that instant, never before: the inputs are known (the AO's samples, the
#: held outputs), so a sample is readable when due, not a block's processing later
LEAD_S = 0.5e-3
#: pressure settling: checked every 20 ms; settled when both chamber pressures change
#: slower than this fraction of the supply per second over three successive checks
SETTLE_CHECK_S = 0.02
SETTLE_RATE = 2e-3
SUPPLY_LOSS_TAU_S = 0.05


@dataclass
class PacingStats:
    """Real-time loop health over one acquisition: wake lateness [s] and overruns
    (wakes later than one period)."""

    wakes: int = 0
    p50_s: float = 0.0
    p99_s: float = 0.0
    max_s: float = 0.0
    overruns: int = 0
    sim_s: float = 0.0
    wall_s: float = 0.0

    @classmethod
    def from_lateness(
        cls, late: list[float], sim_s: float, wall_s: float, period_s: float
    ) -> PacingStats:
        if not late:
            return cls(sim_s=sim_s, wall_s=wall_s)
        a = np.asarray(late)
        return cls(
            len(a),
            float(np.percentile(a, 50)),
            float(np.percentile(a, 99)),
            float(a.max()),
            int(np.sum(a > period_s)),
            sim_s,
            wall_s,
        )


#: rows of the paced loop kept for a fieldbus node's sampling (:attr:`TwinDevice.recent`)
RECENT_ROWS = 4096


class TwinDevice(BaseDevice):
    """The embedded twin as a rig. ``valve``: twin parameters; ``signal``: the valve's
    command signal range; ``faults``: injected faults (see :mod:`devices.faults`)."""

    kind = "twin"
    capabilities = TWIN

    def __init__(
        self,
        valve: ValveParams,
        rig: RigProfile | None = None,
        *,
        signal: SignalRange | None = None,
        pacing: str = "fast",
        step_s: float = DEFAULT_STEP_S,
        faults: Iterable[Fault] = (),
        chunk_s: float = 0.05,
        identity: dict[str, Any] | None = None,
    ) -> None:
        if pacing not in PACINGS:
            raise ValueError(f"pacing {pacing!r} is not one of {PACINGS}")
        self.valve = valve
        self.rig = rig or RigProfile()
        self.signal = signal or SignalRange()
        self.pacing = pacing
        self.base_step_s = step_s
        self.chunk_s = chunk_s
        self.identity = identity or {}
        self.faults = FaultSchedule(faults)
        self.pacing_stats = PacingStats()
        #: the real-time loop's lateness over every acquisition since the device was made
        self.lateness = LatenessHistogram()
        #: how late the samples became readable to the consumer (real time only)
        self.served = SampleLateness()
        #: the monotonic time the next acquisition's sample 0 is due (a served task's
        #: start: its samples are paced on the task's clock); None: when it starts
        self.clock_origin: float | None = None
        # real time steps on the compiled C kernel where it builds (twin.ckernel)
        kernel = "auto" if pacing == "realtime" else "numba"
        self._twin = Twin(
            valve, Circuit.BLOCKED, self.rig.hydraulics, step_s=step_s, kernel=kernel, hold=True
        )
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._rng = np.random.default_rng(self.rig.seed) if self.rig.noise else None
        self._sensors = SensorBank([self.rig.sensors[name] for name in SENSED])
        self._open = False
        self._configured = False
        self._is_safe = True
        self._answering = True
        self._command = 0.0
        #: a digital valve's own setpoint (its fieldbus), relative; None: the spool follows
        #: the DAQ's command output (an analogue valve)
        self.valve_setpoint: float | None = None
        #: the digital valve's setpoint at monotonic wall times (an array of them), for a
        #: paced twin; None: ``valve_setpoint`` as it is at each wake
        self.valve_setpoint_at: Callable[[np.ndarray], np.ndarray] | None = None
        #: called after each wake of the sample loop with the monotonic wall time the
        #: twin's state now belongs to (a fieldbus node samples its actual value then)
        self.after_wake: Callable[[float], None] | None = None
        #: the paced sample loop's latest rows, for a fieldbus node that samples its
        #: values at its SYNCs' instants between them: monotonic wall times [s], spool
        #: (relative) and load pressure p_A − p_B [bar]; None until a paced block ran
        self.recent: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        #: how long after its samples are due the paced loop computes a block while a bus
        #: node feeds the twin its setpoints (``valve_setpoint_at``) [s]
        self.bus_holdback_s = 0.0
        self._supply_pa = 0.0
        self._supply_target_pa = 0.0
        self._twin_clock = 0.0
        self._tank_bar = float(self.rig.tank_pressure_bar)
        self.circuit: Circuit | None = None

    # ---- lifecycle ---------------------------------------------------------------------
    def open(self) -> None:
        with self._lock:
            self._twin.reset(0.0, 0.0, self._tank_bar * BAR)
            self._supply_pa = self._supply_target_pa = 0.0
            self._command = 0.0
            self._twin_clock = 0.0
            self._open = True
            self._is_safe = True
        log.info("twin device open (pacing %s)", self.pacing)

    def close(self) -> None:
        self.safe()
        self._open = False

    @property
    def time_s(self) -> float:
        """The device clock: simulated seconds since open."""
        return self._twin_clock

    # ---- protocol ----------------------------------------------------------------------
    def _set_tank(self, tank_pressure_bar: float | None) -> None:
        """The rig's back-pressure valve: the tank pressure of the step being configured
        (None: the rig profile's own)."""
        with self._lock:
            self._tank_bar = (
                float(self.rig.tank_pressure_bar)
                if tank_pressure_bar is None
                else tank_pressure_bar
            )

    def _configure(self, circuit: Circuit, supply_pressure_bar: float) -> None:
        """Switch the manifold, ramp the supply, and wait (in simulated time, paced in
        real time when so set) until both port pressures are steady."""
        with self._lock:
            self._twin.set_circuit(circuit)
            self.circuit = circuit
            self._supply_target_pa = supply_pressure_bar * BAR
            self._is_safe = False
        ramp_s = (
            abs(self._supply_target_pa - self._supply_pa) / BAR / self.rig.supply_ramp_bar_per_s
        )
        self._hold(ramp_s + SETTLE_CHECK_S)
        steady, prev, waited = 0, self._pressures(), 0.0
        while steady < 3:
            if waited > self.rig.settle_timeout_s:
                rate = np.max(np.abs(self._pressures() - prev)) / SETTLE_CHECK_S
                raise DeviceFault(
                    f"pressures did not settle within {self.rig.settle_timeout_s:g} s after "
                    f"configuring {circuit} at {supply_pressure_bar:g} bar (still moving "
                    f"{rate:.1f} bar/s)",
                    code=FaultCode.NOT_SETTLED,
                )
            self._hold(SETTLE_CHECK_S)
            waited += SETTLE_CHECK_S
            now = self._pressures()
            tol = max(SETTLE_RATE * supply_pressure_bar, 0.05) * SETTLE_CHECK_S
            steady = steady + 1 if np.max(np.abs(now - prev)) < tol else 0
            prev = now
        supply_bar = self._supply_pa / BAR
        if not supply_reached(supply_bar, supply_pressure_bar):
            raise DeviceFault(
                f"supply pressure {supply_bar:.1f} bar does not reach the "
                f"setpoint {supply_pressure_bar:g} bar",
                code=FaultCode.SUPPLY,
            )
        self._configured = True
        log.info(
            "configured %s at %g bar (settled after %.0f ms)",
            circuit,
            supply_pressure_bar,
            (ramp_s + waited) * 1e3,
        )

    def _acquire(
        self,
        waveform: Waveform,
        sample_rate_hz: float,
        load: Waveform | None,
        channels: tuple[str, ...] | None,
    ) -> Iterator[Chunk]:
        """Play ``waveform`` (and move the load valve along ``load``) and yield chunks of
        about ``chunk_s`` until it ends or :meth:`stop` is called (the chunk in progress
        is delivered first). Every channel is sampled, whatever ``channels`` asks."""
        self._stop.clear()
        self._is_safe = False
        dt_s = 1.0 / sample_rate_hz
        # a bus node's setpoints reach the twin when its thread gets to them, up to a few
        # ms late: the paced loop then computes each block that much after its samples
        # are due, so that every setpoint is in the history by then (bus_holdback_s)
        hold = self.bus_holdback_s if self.pacing == "realtime" and self.valve_setpoint_at else 0.0
        n_total = sample_count(waveform.duration_s, sample_rate_hz)
        per_chunk = max(1, round(self.chunk_s * sample_rate_hz))
        late: list[float] = []
        origin, self.clock_origin = self.clock_origin, None
        wall0 = time.monotonic() if origin is None else origin
        paced = self.pacing == "realtime"
        j = 0
        while j < n_total and not self._stop.is_set():
            size = per_chunk
            if paced:  # behind the clock (the process was not run): catch up in one block
                behind = math.floor((time.monotonic() - hold - wall0) * sample_rate_hz) + 1 - j
                size = min(max(size, behind), max(per_chunk, round(CATCH_UP_S * sample_rate_hz)))
            jb = min(n_total, j + size)
            t = np.arange(j, jb) * dt_s
            rows = self._samples(
                jb - j,
                dt_s,
                waveform.render,
                j,
                late,
                wall0,
                load=load.render if load else None,
                lead_s=LEAD_S if paced else 0.0,
                holdback_s=hold,
            )
            data = self._channels(rows, waveform.render(t))
            if paced:  # computed ahead: handed on once its last sample is due
                wait = wall0 + (j + len(rows) - 1) * dt_s - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            yield Chunk(j, t[: len(rows)], data)
            if paced:  # the consumer has taken the block (SampleLateness)
                self.served.add(j, len(rows), sample_rate_hz, wall0, time.monotonic())
            j += len(rows)
        # a wake is an overrun when it is later than the loop's period: the samples of
        # one wake (1 ms of them, or one sample at rates below 1 kHz)
        wake_period_s = max(1, round(WAKE_S / dt_s)) * dt_s
        self.pacing_stats = PacingStats.from_lateness(
            late, j * dt_s, time.monotonic() - wall0, wake_period_s
        )
        self.lateness.add(late, wake_period_s, j * dt_s)
        if self._stop.is_set():
            log.info("acquisition stopped after %d of %d samples", j, n_total)

    def read(self) -> Sample:
        self._check_usable()
        with self._lock:
            row = self._snapshot()[None, :]
            data = self._channels(row, np.array([self._command]))
        return Sample(time.time(), {k: float(v[0]) for k, v in data.items()})

    def stop(self) -> None:
        self._stop.set()

    def safe(self) -> None:
        """Command to zero (20 ms ramp), supply vented, manifold isolated — simulated at
        once, never paced, never raising."""
        try:
            self._stop.set()
            if not self._answering:
                log.warning(
                    "safe(): the device is not answering; its own fail-safe must hold the valve"
                )
                self._is_safe = True
                return
            if self._is_safe or not self._open:
                return
            with self._lock:
                u0 = self._command
                n = max(1, round(0.02 / self._twin.step_s))
                self._twin.advance(
                    np.linspace(u0, 0.0, n),
                    self._supply_pa,
                    self._tank_bar * BAR,
                    decim=n,
                )
                self._command = 0.0
                self._supply_target_pa = 0.0
                vent = max(1, round(0.05 / self._twin.step_s))
                ps = self._supply_pa * np.exp(-np.arange(1, vent + 1) * self._twin.step_s / 0.01)
                self._twin.advance(np.zeros(vent), ps, self._tank_bar * BAR, decim=vent)
                self._supply_pa = 0.0
                self._twin.set_circuit(Circuit.BLOCKED)
                self.circuit = None
                self._configured = False
                self._is_safe = True
            log.info("twin device safe: command 0, supply vented, manifold isolated")
        except Exception:  # safe() must never raise
            log.exception("safe(): unexpected error; device state may be inconsistent")
            self._is_safe = True

    def health(self) -> Health:
        """Heartbeat age 0, in either pacing: the embedded twin answers whenever it is
        asked, so the wall clock since its last data is the time its caller took (a busy
        host, a slow listener), not a silent rig; its real-time lateness is in
        ``pacing_stats``. A ``no_answer`` fault is what makes it silent."""
        if not self._answering:
            return Health(0.0, ("no_answer",), "not_answering")
        state = "safe" if self._is_safe else ("configured" if self._configured else "open")
        return Health(0.0, (), state)

    @property
    def kernel(self) -> str:
        """The kernel the twin steps with: "c" (the FMU's C model) or "numba"."""
        return self._twin.backend

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "pacing": self.pacing,
            "step_s": self.base_step_s,
            "max_sample_rate_hz": MAX_SAMPLE_RATE_HZ,
            "valve": self.valve.as_dict(),
            "signal": {"kind": self.signal.kind, "min": self.signal.min, "max": self.signal.max},
            "rig": {
                "supply_pressure_bar": self.rig.supply_pressure_bar,
                "tank_pressure_bar": self._tank_bar,
                "oil_temp_c": self.rig.oil_temp_c,
                "noise": self.rig.noise,
                "seed": self.rig.seed,
                "meter_lag_ms": self.rig.hydraulics.meter_lag_ms,
            },
            "faults": [f.__dict__ for f in self.faults.faults],
            "units": {"command_signal": self.signal.unit},
            **self.identity,
        }

    # ---- a DAQ's view (HiL server) -------------------------------------------------------
    def hold_command(self, u: float) -> None:
        """The command held outside acquisitions (a DAQ's setpoint output), relative."""
        with self._lock:
            self._command = float(np.clip(u, -1.0, 1.0))

    def retarget(
        self, circuit: Circuit, supply_pressure_bar: float, tank_pressure_bar: float | None
    ) -> None:
        """Switch the manifold and set the supply's (and tank's) target at once, without
        waiting for the pressures to settle: a DAQ's outputs changed while it streams
        (the supply ramps toward the target in the samples that follow)."""
        self._set_tank(tank_pressure_bar)
        with self._lock:
            self._twin.set_circuit(circuit)
            self.circuit = circuit
            self._supply_target_pa = max(0.0, supply_pressure_bar) * BAR
            self._is_safe = False

    def spool_position(self) -> float:
        """The spool now as the valve's own position transducer has it (relative, no rig
        sensor: a digital valve's actual value); DeviceFault when the twin is closed or
        does not answer."""
        self._check_usable()
        with self._lock:
            return float(self._twin.S[m.Y])

    def load_pressure_bar(self) -> float:
        """The load pressure p_A − p_B now as the valve's own transducer has it [bar] (a
        digital valve with pressure feedback reports it); DeviceFault as
        :meth:`spool_position`."""
        self._check_usable()
        with self._lock:
            return float(self._twin.S[m.PA] - self._twin.S[m.PB]) / BAR

    def set_valve_setpoint(self, u: float | None) -> None:
        """A digital valve's setpoint from its own bus (relative; None: back to the DAQ's
        command output). Not under the device's lock, which the sample loop holds while
        it computes a block: a bus node that waited for it would handle the frames
        after this one (the SYNC that dates the setpoint) a block late; one attribute
        is written, and the loop reads it once per block."""
        self.valve_setpoint = None if u is None else float(np.clip(u, -1.0, 1.0))

    def idle(self, duration_s: float, wake: threading.Event | None = None) -> None:
        """Let ``duration_s`` pass with the held command and supply (paced if real time);
        ``wake`` set ends a paced idle at once (the twin stays at the last step it ran)."""
        self._check_usable()
        self._hold(duration_s, wake)

    # ---- live changes (HiL console, tests) ---------------------------------------------
    def set_valve(self, valve: ValveParams) -> None:
        """Change the twin's parameters live (a worn or mis-adjusted valve)."""
        with self._lock:
            self.valve = valve
            self._twin.set_valve(valve)
            self._apply_spool_faults()

    def inject(self, fault: Fault) -> None:
        """Add a fault live; its ``at_s`` counts from now on the device clock (0: now)."""
        with self._lock:
            self.faults.faults.append(
                Fault(fault.kind, self._twin_clock + fault.at_s, fault.channel, fault.value_bar)
            )
            self._trigger_due()

    def clear_faults(self, kind: str | None = None) -> list[Fault]:
        """Repair live: remove the faults of ``kind`` (all when None); the spool moves
        again, sensors read again, a silent twin answers again. The removed faults."""
        with self._lock:
            gone = self.faults.clear(kind)
            if any(f.kind == "spool_stuck" for f in gone):
                self._twin.set_valve(self.valve)  # the velocity limit comes back
                self._apply_spool_faults()
            if any(f.kind == "no_answer" for f in gone):
                self._answering = True
        for f in gone:
            log.warning("fault cleared at %.3f s: %s", self._twin_clock, f.kind)
        return gone

    # ---- internals ---------------------------------------------------------------------
    def _check_usable(self) -> None:
        if not self._open:
            raise DeviceFault("device is not open", code=FaultCode.CLOSED)
        if not self._answering:
            raise DeviceFault(
                f"no data from the twin for more than "
                f"{HEARTBEAT_LIMIT_S * 1e3:.0f} ms (heartbeat stale)",
                code=FaultCode.NO_ANSWER,
            )

    def _pressures(self) -> np.ndarray:
        pressures: np.ndarray = np.array([self._twin.S[m.PA], self._twin.S[m.PB]]) / BAR
        return pressures

    def _snapshot(self) -> np.ndarray:
        S = self._twin.S
        return np.array(
            [
                S[m.Y],
                S[m.V],
                S[m.PA],
                S[m.PB],
                S[m.QM],
                S[m.QT],
                math.nan,
                S[m.QTI],
                S[m.UE],
                self._supply_pa,
            ]
        )

    def _hold(self, duration_s: float, wake: threading.Event | None = None) -> None:
        n = max(1, round(duration_s / SETTLE_CHECK_S * 10))
        dt = duration_s / n
        self._samples(
            n,
            dt,
            lambda t: np.full_like(np.asarray(t, float), self._command),
            1,
            [],
            time.monotonic(),
            stoppable=False,
            wake=wake,
        )

    def _supply_profile(self, n: int, dt: float) -> np.ndarray:
        """Supply pressure at the ends of the next n steps: ramp-rate limited toward the
        target, exponential decay after a supply loss."""
        k = np.arange(1, n + 1) * dt
        p0 = self._supply_pa
        if self.faults.has("supply_loss"):
            decayed: np.ndarray = p0 * np.exp(-k / SUPPLY_LOSS_TAU_S)
            return decayed
        target = self._supply_target_pa
        over = self.faults.of("overpressure")
        if over and over[-1].value_bar is not None:
            target = over[-1].value_bar * BAR
        step = self.rig.supply_ramp_bar_per_s * BAR * k
        ramped: np.ndarray = p0 + np.sign(target - p0) * np.minimum(np.abs(target - p0), step)
        return ramped

    def _samples(
        self,
        n: int,
        dt_s: float,
        command: Callable[[np.ndarray], np.ndarray],
        j0: int,
        late: list[float],
        wall0: float,
        stoppable: bool = True,
        load: Callable[[np.ndarray], np.ndarray] | None = None,
        wake: threading.Event | None = None,
        lead_s: float = 0.0,
        holdback_s: float = 0.0,
    ) -> np.ndarray:
        """Rows (twin outputs and the supply) for samples j0 … j0+n−1 of dt_s each; sample
        0 is the present state. The outputs are DACs: sample j's command (and load
        opening), ``command(j·dt_s)``, is put out at j·dt_s and held until the next — a
        zero-order hold, exact: the twin steps in equal steps of at most its base step
        that divide the sample period, holding each step's command from its start (the
        kernel's hold mode). Paced in real time if so set: sample j is due at
        ``wall0 + j·dt_s`` (absolute, so no drift), and a wake's samples are computed
        ``lead_s`` before the last of them is due. Faults trigger at their times;
        stop() ends the block early."""
        sub = max(1, math.ceil(dt_s / self.base_step_s - 1e-9))
        step = dt_s / sub
        rows = []
        if j0 == 0:
            rows.append(self._snapshot())
            n -= 1
            j0 = 1
        paced = self.pacing == "realtime"
        per_wake = max(1, round(WAKE_S / dt_s)) if paced else n
        done = 0
        while done < n:
            if stoppable and self._stop.is_set():
                break
            count = min(per_wake, n - done)
            fault_at = self.faults.next_time(self._twin_clock)
            if fault_at is not None:
                count = max(1, min(count, math.ceil((fault_at - self._twin_clock) / dt_s)))
            if paced:
                due = wall0 + (j0 + done + count - 1) * dt_s - lead_s + holdback_s
                now = time.monotonic()
                if due > now:
                    if wake is None:
                        time.sleep(due - now)
                    elif wake.wait(due - now):
                        break  # woken: the rest is not run
                    now = time.monotonic()
                late.append(max(0.0, now - due))
                # behind the clock: every sample due by now in one call of the kernel,
                # not a wake's worth at a time (up to the next fault)
                behind = math.floor((now - holdback_s - wall0) / dt_s) + 1 - (j0 + done)
                if behind > count and fault_at is None:
                    count = min(behind, n - done)
            # the samples held over this block: j0 − 1 + done … (their rows come one later)
            t_held = (j0 - 1 + done + np.arange(count)) * dt_s
            with self._lock:
                self._twin.step_s = step
                vs = self.valve_setpoint
                if vs is None:  # the DAC's samples, each held over its sub-steps
                    u = np.repeat(np.clip(command(t_held), -1.0, 1.0), sub)
                elif paced and self.valve_setpoint_at is not None:
                    # a digital valve: the spool follows its bus, each fine step the
                    # bus's setpoint over that step by the wall clock (its mean: a late
                    # loop still meets each setpoint when it arrived, not when it woke)
                    g0 = wall0 + (j0 - 1 + done) * dt_s
                    wall = g0 + np.arange(count * sub) * step
                    u = np.clip(self.valve_setpoint_at(wall), -1.0, 1.0)
                else:  # a digital valve: the spool follows its bus, not the AO
                    u = np.full(count * sub, min(1.0, max(-1.0, vs)))
                ps = self._supply_profile(count * sub, step)
                gain, offset = self.rig.command.error  # the AO's own systematic error
                out = self._twin.advance(
                    u * (1.0 + gain) + offset if gain or offset else u,
                    ps,
                    self._tank_bar * BAR,
                    decim=sub,
                    load=None if load is None else np.repeat(load(t_held), sub),
                )
                # the DAC's output from the block's last instant on (held until changed)
                self._command = float(np.clip(command(t_held[-1:] + dt_s), -1.0, 1.0)[0])
                self._supply_pa = float(ps[-1])
                self._twin_clock += count * dt_s
                rows.append(np.column_stack([out, ps[sub - 1 :: sub]]))
                self._trigger_due()
            if paced and self.after_wake is not None:
                self._keep_recent(wall0 + (j0 + done + np.arange(count)) * dt_s, out)
            hook = self.after_wake
            if hook is not None:  # the wall time of the block's last row
                hook(wall0 + (j0 + done + count - 1) * dt_s if paced else time.monotonic())
            done += count
            if not self._answering:
                break
        if not self._answering:
            if paced:
                time.sleep(HEARTBEAT_LIMIT_S)
            raise DeviceFault(
                f"no data from the twin for more than "
                f"{HEARTBEAT_LIMIT_S * 1e3:.0f} ms (heartbeat stale)",
                code=FaultCode.NO_ANSWER,
            )
        return (
            np.vstack([r if r.ndim == 2 else r[None, :] for r in rows])
            if rows
            else (np.empty((0, m.NOUT + 1)))
        )

    def _keep_recent(self, wall: np.ndarray, out: np.ndarray) -> None:
        """The block's rows (at monotonic times ``wall``) after the previous block's, at
        most :data:`RECENT_ROWS` of them: what a node samples between (:attr:`recent`)."""
        y = out[:, m.OUT_COLUMNS.index("y")]
        dp = (out[:, m.OUT_COLUMNS.index("p_a")] - out[:, m.OUT_COLUMNS.index("p_b")]) / BAR
        old = self.recent
        if old is not None and old[0].size and wall.size and old[0][-1] < wall[0]:
            wall, y, dp = (
                np.concatenate([a, b])[-RECENT_ROWS:]
                for a, b in zip(old, (wall, y, dp), strict=True)
            )
        self.recent = (wall, y, dp)

    def _trigger_due(self) -> None:
        for f in self.faults.due(self._twin_clock):
            log.warning(
                "fault injected at %.3f s: %s%s",
                self._twin_clock,
                f.kind,
                f" on {f.channel}" if f.channel else "",
            )
            if f.kind == "sensor_stuck" and f.channel:
                row = self._channels(self._snapshot()[None, :], np.array([self._command]))
                self.faults.stuck_values[f.channel] = float(row[f.channel][0])
            elif f.kind == "no_answer":
                self._answering = False
            elif f.kind == "spool_stuck":
                self._apply_spool_faults()

    def _apply_spool_faults(self) -> None:
        if self.faults.has("spool_stuck"):
            self._twin.P[m.VMAX] = 0.0
            self._twin.S[m.V] = 0.0

    def _channels(self, rows: np.ndarray, command: np.ndarray) -> dict[str, np.ndarray]:
        """Twin outputs → what the rig's sensors report, in engineering units."""
        n = rows.shape[0]
        command = command[:n]
        leak = self.circuit is Circuit.LEAKAGE
        true = np.empty((len(SENSED), n))
        true[0] = rows[:, 0]
        true[1] = rows[:, 4] / LPM
        true[2] = rows[:, 2] / BAR
        true[3] = rows[:, 3] / BAR
        true[4] = rows[:, m.NOUT] / BAR
        true[5] = self._tank_bar
        true[6] = rows[:, 5] / LPM if leak else 0.0
        true[7] = self.rig.oil_temp_c + self.rig.oil_temp_drift_c_per_min * self._twin_clock / 60
        measured = self._sensors.measure(true, self._rng)
        data = {
            "command": command.copy(),
            "command_signal": np.asarray(self.signal.from_relative(command)),
        }
        dropped = {f.channel for f in self.faults.of("sensor_dropout")}
        for i, name in enumerate(SENSED):
            if name in self.faults.stuck_values:
                data[name] = np.full(n, self.faults.stuck_values[name])
            elif name in dropped:
                data[name] = np.full(n, float(self.rig.sensors[name].read(0.0)))
            else:
                data[name] = measured[i]
        return {k: data[k] for k in CHANNELS}


def catalogue_params(setup: RunSetup) -> ValveParams:
    """The catalogue twin of the run's valve with its ``twin:`` block (and ``--twin-set``)
    applied."""
    from twin.catalogue import from_catalogue

    params = from_catalogue(setup.valve)
    return params.replace(**setup.twin_overrides) if setup.twin_overrides else params


def build(setup: RunSetup, options: DeviceOptions) -> TwinDevice:
    """The twin of a run (:data:`devices.registry.KINDS`): the catalogue twin of its valve,
    or ``options.twin``; paced to the wall clock with ``options.realtime``."""
    return TwinDevice(
        options.twin or catalogue_params(setup),
        setup.rig,
        signal=SignalRange.from_dict(setup.valve.signal),
        pacing="realtime" if options.realtime else "fast",
        faults=setup.faults,
        identity={"valve_id": setup.valve.id},
    )
