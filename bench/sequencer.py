"""The sequencer: a state machine (transitions) that runs a recipe's steps on a device.

States and transitions are data (:data:`STATES`, :data:`TRANSITIONS`); ``bench validate
--graph`` prints them. Operator requests (pause, resume, abort, emergency stop) may come
from any thread: they set flags that the run thread acts on at its checkpoints, except
the emergency stop, which calls ``device.safe()`` at once from the caller's thread.

Every run ends through ``device.safe()`` before the record is closed.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from transitions import Machine, MachineError

from devices.base import HEARTBEAT_LIMIT_S, Chunk, Collector, Device, DeviceFault
from procedures import PROCEDURES
from procedures.base import Action, Plan

from .events import Dispatcher, Event, Listener, StoreError
from .limits import Check
from .outcome import Outcome
from .recipe import Recipe, Step

log = logging.getLogger(__name__)

STATES = [
    "idle",
    "ready",
    "precheck",
    "running",
    "paused",
    "aborting",
    "safe",
    "done",
    "failed",
    "aborted",
    "fault",
]
ACTIVE = ["ready", "precheck", "running", "paused", "aborting"]
TRANSITIONS = [
    {"trigger": "load", "source": "idle", "dest": "ready"},
    {"trigger": "start", "source": "ready", "dest": "precheck"},
    {"trigger": "go", "source": "precheck", "dest": "running"},
    {"trigger": "pause", "source": "running", "dest": "paused"},
    {"trigger": "resume", "source": "paused", "dest": "running"},
    {"trigger": "abort", "source": ["precheck", "running", "paused"], "dest": "aborting"},
    {"trigger": "make_safe", "source": ACTIVE, "dest": "safe"},
    {"trigger": "emergency", "source": ACTIVE, "dest": "safe"},
    {"trigger": "trip", "source": ACTIVE, "dest": "safe"},
    {"trigger": "close_done", "source": "safe", "dest": "done"},
    {"trigger": "close_failed", "source": "safe", "dest": "failed"},
    {"trigger": "close_aborted", "source": "safe", "dest": "aborted"},
    {"trigger": "close_fault", "source": "safe", "dest": "fault"},
]
#: the outcome of a run by the sequencer's final state
STATUS = {
    "done": Outcome.PASSED,
    "failed": Outcome.FAILED,
    "aborted": Outcome.ABORTED,
    "fault": Outcome.ERROR,
}
#: a reading this far beyond a sensor's range (fraction of span) means a broken sensor
RANGE_MARGIN = 0.005
#: a chunk whose median supply is below this share of the setpoint: the supply is lost
#: (a rig's supply droops a few % under full flow; a pump trip takes it to zero)
SUPPLY_LOW_FRACTION = 0.8
#: channels a DAQ may sample slower than the chunks (a CAN DAQ sends oil temperature in
#: its 50 Hz status): exempt from the stuck-sensor check
SLOW_CHANNELS = {"oil_temp"}


class Interlock(Exception):
    """A rig interlock tripped; the reason is for the operator."""


class _Abort(Exception):
    pass


@dataclass
class StepResult:
    name: str
    procedure: str
    status: Outcome = Outcome.PENDING
    characteristics: dict[str, float | None] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)
    checks: list[Check] = field(default_factory=list)
    curves: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.procedure,
            "step": self.name,
            "status": self.status,
            "characteristics": self.characteristics,
            "notes": self.notes,
            "checks": [c.as_dict() for c in self.checks],
        }


@dataclass
class RunResult:
    run_id: str
    status: Outcome = Outcome.RUNNING
    state: str = "idle"
    reason: str = ""
    record_dir: str = ""
    device: str = ""
    valve: str = ""
    steps: list[StepResult] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "status": self.status,
            "reason": self.reason,
            "record_dir": self.record_dir,
            "device": self.device,
            "valve": self.valve,
            "procedures": [s.as_dict() for s in self.steps],
        }

    @property
    def failed_checks(self) -> list[Check]:
        return [c for s in self.steps for c in s.checks if not c.passed]


def new_run_id(valve: str) -> str:
    return f"{time.strftime('%Y%m%d-%H%M%S')}-{valve}-{uuid.uuid4().hex[:4]}"


class Sequencer:
    """Runs ``recipe`` on ``device``, telling ``listeners`` everything."""

    def __init__(
        self,
        recipe: Recipe,
        device: Device,
        listeners: list[Listener] = (),
        run_id: str | None = None,
        meta: dict[str, Any] | None = None,
    ) -> None:
        self.recipe = recipe
        self.device = device
        self.run_id = run_id or new_run_id(recipe.valve.id)
        self.meta = meta or {}
        self.bus = Dispatcher(list(listeners))
        self.result = RunResult(
            self.run_id, device=getattr(device, "kind", "?"), valve=recipe.valve.id
        )
        self.plans: list[Plan] = recipe.plans()
        self._pause = threading.Event()
        self._resume = threading.Event()
        self._abort = threading.Event()
        self._estop = threading.Event()
        self.reason = ""
        self._current: tuple[Any, float] | None = None
        self._stuck: dict[str, int] = {}
        self._varied: set[str] = set()
        sensors = recipe.rig.sensors
        self._sensor_names = list(sensors)
        span = np.array([s.high - s.low for s in sensors.values()])
        self._sensor_lo = np.array([s.low for s in sensors.values()]) - RANGE_MARGIN * span
        self._sensor_hi = np.array([s.high for s in sensors.values()]) + RANGE_MARGIN * span
        # noise-free (simulated) or slowly sampled channels may legitimately hold a value
        self._watch_stuck = np.array(
            [
                recipe.rig.noise and s.noise_rms > 0 and name not in SLOW_CHANNELS
                for name, s in sensors.items()
            ]
        )
        self.machine = Machine(
            model=self,
            states=STATES,
            transitions=TRANSITIONS,
            initial="idle",
            queued=True,
            send_event=True,
            auto_transitions=False,
            after_state_change="_state_changed",
        )
        self.load()

    # ---- operator requests (any thread) ------------------------------------------------
    def request_pause(self) -> None:
        self._resume.clear()
        self._pause.set()
        self.device.stop()
        self._emit("operator", {"request": "pause"})

    def request_resume(self) -> None:
        self._pause.clear()
        self._resume.set()
        self._emit("operator", {"request": "resume"})

    def request_abort(self, reason: str = "aborted by the operator") -> None:
        if not self._abort.is_set():
            self.reason = self.reason or reason
        self._abort.set()
        self._resume.set()
        self.device.stop()

    def emergency_stop(self, reason: str = "emergency stop") -> None:
        """Safe state at once, from the calling thread; the run then ends as aborted.
        The abort is flagged first (microseconds before the safe state): the acquisition
        that safe() cuts short must find it, or it would read as a device fault."""
        self.reason = reason
        self._estop.set()
        self._abort.set()
        self._resume.set()
        self.device.safe()
        self.device.stop()

    # ---- the run -----------------------------------------------------------------------
    def run(self) -> RunResult:
        """Run every step; returns with the device safe and the record closed."""
        final = "close_fault"
        try:
            self._emit(
                "run_started",
                {
                    "recipe": self.recipe.name,
                    "meta": self.meta,
                    "plans": [self._plan_info(p) for p in self.plans],
                    "device": self.device.describe(),
                },
            )
            self.start()
            self._precheck()
            self.go()
            for i, step in enumerate(self.recipe.steps):
                self._run_step(i, step, self.plans[i])
            self.make_safe()
            passed = all(s.status == Outcome.PASSED for s in self.result.steps)
            final = "close_done" if passed else "close_failed"
        except _Abort:
            self._to_safe("emergency" if self._estop.is_set() else "abort")
            final = "close_aborted"
        except KeyboardInterrupt:
            self.device.safe()
            self.reason = self.reason or "interrupted (Ctrl-C)"
            self._to_safe("emergency")
            final = "close_aborted"
        except (DeviceFault, Interlock, StoreError) as e:
            self.reason = str(e)
            log.error("run %s faulted: %s", self.run_id, e)
            self._emit_safe("interlock", {"reason": str(e), "type": type(e).__name__})
            self._to_safe("trip")
        except Exception as e:  # a defect: still safe first, record what happened
            self.reason = f"internal error: {type(e).__name__}: {e}"
            log.exception("run %s crashed", self.run_id)
            self._to_safe("trip")
        finally:
            self.device.safe()
        getattr(self, final)()
        self.result.state = self.state
        self.result.status = STATUS[self.state]
        self.result.reason = self.reason
        self._emit_safe(
            "run_finished", {"result": self.result.as_dict(), "device": self._describe()}
        )
        return self.result

    def _describe(self) -> dict[str, Any]:
        """The device as it ended the run (counters, the bus as opened, its trace)."""
        try:
            return self.device.describe()
        except Exception as e:  # a description is not worth losing the record over
            log.warning("run %s: the device cannot describe itself: %s", self.run_id, e)
            return {}

    def _to_safe(self, trigger: str) -> None:
        if self.state in ("precheck", "running", "paused") and trigger == "abort":
            self.abort()
        if self.state != "safe":
            try:
                getattr(self, "make_safe" if trigger == "abort" else trigger)()
            except MachineError:
                self.device.safe()

    def on_enter_safe(self, event: Any) -> None:
        self.device.safe()

    def _state_changed(self, event: Any) -> None:
        self._emit_safe("state", {"state": self.state, "trigger": event.event.name})

    # ---- steps -------------------------------------------------------------------------
    def _plan_info(self, plan: Plan) -> dict[str, Any]:
        return {
            "procedure": plan.procedure,
            "duration_s": plan.duration_s,
            "actions": [{"label": a.label, "duration_s": a.duration_s} for a in plan.actions],
        }

    def _precheck(self) -> None:
        h = self.device.health()
        if not h.ok:
            raise DeviceFault(f"precheck: device reports {', '.join(h.faults)}")
        s = self.device.read()
        lo, hi = self.recipe.rig.oil_temp_range_c
        if not lo <= s["oil_temp"] <= hi:
            raise Interlock(
                f"precheck: oil temperature {s['oil_temp']:.1f} °C outside {lo:g} … {hi:g} °C"
            )

    def _run_step(self, index: int, step: Step, plan: Plan) -> None:
        proc = PROCEDURES[step.procedure]
        sr = StepResult(step.name, step.procedure, Outcome.RUNNING)
        self.result.steps.append(sr)
        self._emit(
            "step_started",
            {
                "index": index,
                "procedure": step.procedure,
                "duration_s": plan.duration_s,
                "actions": len(plan.actions),
            },
        )
        recs = []
        for j, action in enumerate(plan.actions):
            while True:
                self._checkpoint()
                rec = self._acquire(index, j, action)
                if rec is not None:
                    break
            recs.append(rec)
        res = proc.evaluate(recs, plan, self.recipe.info)
        sr.characteristics, sr.notes, sr.curves = res.characteristics, res.notes, res.curves
        sr.checks = [
            Check(name, res.characteristics.get(name), lim, res.notes.get(name, ""))
            for name, lim in step.limits.items()
        ]
        sr.status = Outcome.PASSED if all(c.passed for c in sr.checks) else Outcome.FAILED
        self._emit("step_done", {"index": index, "result": sr.as_dict(), "curves": res.curves})

    def _checkpoint(self) -> None:
        if self._abort.is_set():
            raise _Abort
        if self._pause.is_set():
            self.pause()
            self._resume.wait()
            if self._abort.is_set():
                raise _Abort
            self.resume()

    def _acquire(self, step: int, index: int, action: Action):
        want = (action.circuit, action.supply_pressure_bar)
        if self._current != want:
            self.device.configure(action.circuit, action.supply_pressure_bar)
            self._current = want
            self._varied.clear()
            self._emit(
                "configured",
                {"circuit": str(action.circuit), "supply_pressure_bar": action.supply_pressure_bar},
            )
        self._emit(
            "acquisition_started",
            {
                "step": step,
                "index": index,
                "label": action.label,
                "duration_s": action.duration_s,
                "sample_rate_hz": action.sample_rate_hz,
                "circuit": str(action.circuit),
                "supply_pressure_bar": action.supply_pressure_bar,
                "waveform": action.waveform.describe(),
            },
        )
        collect = Collector(action.waveform, action.sample_rate_hz)
        for chunk in self.device.acquire(
            action.waveform, action.sample_rate_hz, action.load, action.channels
        ):
            collect.add(chunk)
            # recorded first: the chunk in which an interlock trips shows what tripped it
            self._emit("chunk", {"step": step, "index": index, "chunk": chunk})
            self._interlocks(chunk, action)
            if self._pause.is_set() or self._abort.is_set():
                self.device.stop()
        rec = collect.recording(
            self.device.describe(), str(action.circuit), action.supply_pressure_bar
        )
        if rec.complete:
            self._emit("acquisition_done", {"step": step, "index": index, "samples": len(rec)})
            return rec
        if self._abort.is_set():
            raise _Abort
        if self._pause.is_set():
            self._emit(
                "acquisition_discarded",
                {
                    "step": step,
                    "index": index,
                    "samples": len(rec),
                    "why": "paused; repeated on resume",
                },
            )
            self._current = None  # the rig is re-configured on resume
            return None
        raise DeviceFault(f"acquisition ended after {len(rec)} samples without a stop")

    # ---- interlocks --------------------------------------------------------------------
    def _interlocks(self, chunk: Chunk, action: Action) -> None:
        """Trip on device faults, a stale heartbeat, overpressure, a supply that has
        collapsed, oil temperature and broken or stuck sensors. Every comparison is
        written so that a NaN reading trips it (``not x <= limit``)."""
        h = self.device.health()
        if h.faults:
            raise DeviceFault(f"device reports {', '.join(h.faults)}")
        if h.heartbeat_age_s > HEARTBEAT_LIMIT_S:
            raise DeviceFault(f"device heartbeat stale ({h.heartbeat_age_s * 1e3:.0f} ms)")
        if not len(chunk):
            return
        p_max = float(np.max(chunk["p_p"]))
        limit = self.recipe.valve.max_pressure_bar
        if not p_max <= limit:
            raise Interlock(f"supply {p_max:.1f} bar above the valve's maximum {limit:g} bar")
        p_med = float(np.median(chunk["p_p"]))
        setpoint = action.supply_pressure_bar
        if not p_med >= SUPPLY_LOW_FRACTION * setpoint:
            raise Interlock(
                f"supply lost: {p_med:.1f} bar, below {SUPPLY_LOW_FRACTION:.0%} of the "
                f"{setpoint:g} bar setpoint (pump or supply valve)"
            )
        lo, hi = self.recipe.rig.oil_temp_range_c
        t = float(np.mean(chunk["oil_temp"]))
        if not lo <= t <= hi:
            raise Interlock(f"oil temperature {t:.1f} °C outside {lo:g} … {hi:g} °C")
        names = self._sensor_names
        x = np.vstack([chunk[n] for n in names])  # one pass over every sensor's samples
        lo_x, hi_x = x.min(axis=1), x.max(axis=1)
        sampled = np.array([n not in chunk.absent for n in names])
        broken = ~((lo_x >= self._sensor_lo) & (hi_x <= self._sensor_hi)) & sampled
        if broken.any():
            i = int(np.flatnonzero(broken)[0])
            sensor = self.recipe.rig.sensors[names[i]]
            bad = float(lo_x[i] if not lo_x[i] >= sensor.low else hi_x[i])
            raise Interlock(
                f"sensor {names[i]} reads {bad:.4g} {sensor.unit}, outside its "
                f"range {sensor.low:g} … {sensor.high:g} (broken wire?)"
            )
        if x.shape[1] < 2:
            return
        held = (hi_x - lo_x) == 0.0
        for i in np.flatnonzero(self._watch_stuck & sampled):
            name = names[i]
            if held[i]:
                self._stuck[name] = self._stuck.get(name, 0) + 1
                if name in self._varied and self._stuck[name] >= 2:
                    sensor = self.recipe.rig.sensors[name]
                    raise Interlock(f"sensor {name} is stuck at {x[i, 0]:.4g} {sensor.unit}")
            else:
                self._stuck[name] = 0
                self._varied.add(name)

    # ---- events ------------------------------------------------------------------------
    def _emit(self, kind: str, data: dict[str, Any]) -> None:
        self.bus.emit(Event(kind, self.run_id, getattr(self, "state", "idle"), data))

    def _emit_safe(self, kind: str, data: dict[str, Any]) -> None:
        try:
            self._emit(kind, data)
        except StoreError as e:
            log.error("run %s: %s", self.run_id, e)
            self.reason = self.reason or str(e)


def graph() -> str:
    """The state machine as text: one line per transition."""
    lines = [f"states: {', '.join(STATES)}"]
    for t in TRANSITIONS:
        src = t["source"] if isinstance(t["source"], str) else " | ".join(t["source"])
        lines.append(f"  {src:50s} --{t['trigger']}--> {t['dest']}")
    return "\n".join(lines)
