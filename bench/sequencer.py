"""The sequencer: a state machine (transitions) that runs a recipe's steps on a device.

States and transitions are data (:data:`STATES`, :data:`TRANSITIONS`); ``bench validate
--graph`` prints them. Operator requests (pause, resume, abort, emergency stop) may come
from any thread: they set flags that the run thread acts on at its checkpoints, except
the emergency stop, which calls ``device.safe()`` at once from the caller's thread.

Every run ends through ``device.safe()`` before the record is closed.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid
from collections.abc import Sequence
from concurrent.futures import Executor
from typing import TYPE_CHECKING, Any

from transitions import Machine, MachineError

from devices.base import Collector, DeviceFault, Recording
from devices.protocols import Device
from procedures import PROCEDURES
from procedures.base import Action, Plan, Procedure
from procedures.uncertainty import StepUncertainty, step_uncertainty

from .conditions import measured
from .events import (
    AcquisitionDiscarded,
    AcquisitionDone,
    AcquisitionStarted,
    ChunkAcquired,
    Configured,
    Dispatcher,
    Event,
    InterlockTripped,
    Listener,
    OperatorRequest,
    RunFinished,
    RunStarted,
    StateChanged,
    StepDone,
    StepStarted,
    StoreError,
)
from .interlocks import Interlock, Interlocks
from .limits import GUARDED, Check, Limit
from .outcome import Outcome
from .recipe import Recipe, Step
from .results import RunResult, StepResult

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
TRANSITIONS: list[dict[str, Any]] = [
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


class _Abort(Exception):
    pass


def new_run_id(valve: str) -> str:
    return f"{time.strftime('%Y%m%d-%H%M%S')}-{valve}-{uuid.uuid4().hex[:4]}"


class Sequencer:
    """Runs ``recipe`` on ``device``, telling ``listeners`` everything."""

    if TYPE_CHECKING:  # the state and the triggers the state machine adds
        state: str

        def load(self) -> bool: ...
        def start(self) -> bool: ...
        def go(self) -> bool: ...
        def pause(self) -> bool: ...
        def resume(self) -> bool: ...
        def abort(self) -> bool: ...
        def make_safe(self) -> bool: ...
        def emergency(self) -> bool: ...
        def trip(self) -> bool: ...

    def __init__(
        self,
        recipe: Recipe,
        device: Device,
        listeners: Sequence[Listener] = (),
        run_id: str | None = None,
        meta: dict[str, Any] | None = None,
        uncertainty: bool = True,
        executor: Executor | None = None,
    ) -> None:
        """``uncertainty``: compute each step's U (a campaign that asks nothing of U
        leaves it out; every run a bench records has it); ``executor``: where its trials
        run (None: in this process; the caller's, which it shuts down)."""
        self.recipe = recipe
        self.with_uncertainty = uncertainty
        self.executor = executor
        self.device = device
        self.run_id = run_id or new_run_id(recipe.valve.id)
        self.meta = meta or {}
        self.bus = Dispatcher(list(listeners))
        self.result = RunResult(self.run_id, device=device.kind, valve=recipe.valve.id)
        self.plans: list[Plan] = recipe.plans()
        self._pause = threading.Event()
        self._resume = threading.Event()
        self._abort = threading.Event()
        self._estop = threading.Event()
        self.reason = ""
        self._current: tuple[Any, ...] | None = None
        self.interlocks = Interlocks(device, recipe.rig, recipe.valve.max_pressure_bar)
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
        self._emit(OperatorRequest, request="pause")

    def request_resume(self) -> None:
        self._pause.clear()
        self._resume.set()
        self._emit(OperatorRequest, request="resume")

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
                RunStarted,
                recipe=self.recipe.name,
                meta=self.meta,
                plans=[
                    self._plan_info(st, p)
                    for st, p in zip(self.recipe.steps, self.plans, strict=True)
                ],
                device=self.device.describe(),
            )
            self.start()
            self.interlocks.precheck()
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
            self._emit_safe(InterlockTripped, reason=str(e), error=type(e).__name__)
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
        self._emit_safe(RunFinished, result=self.result, device=self._describe())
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
        self._emit_safe(StateChanged, trigger=event.event.name)

    # ---- steps -------------------------------------------------------------------------
    def _plan_info(self, step: Step, plan: Plan) -> dict[str, Any]:
        """A step's plan for the record: procedure, duration, acquisitions, and the
        resolved parameters and supply it runs with."""
        return {
            "procedure": plan.procedure,
            "duration_s": plan.duration_s,
            "params": plan.params,
            "supply_pressure_bar": step.supply_pressure_bar,
            "actions": [{"label": a.label, "duration_s": a.duration_s} for a in plan.actions],
        }

    def _setpoints(self, step: Step, plan: Plan) -> dict[str, float | None]:
        """What the step asked of the rig: its supply; its tank pressure and oil
        temperature where all of its acquisitions ask one (None where they vary)."""
        rig = self.recipe.rig
        tanks = {
            a.tank_pressure_bar if a.tank_pressure_bar is not None else rig.tank_pressure_bar
            for a in plan.actions
        }
        return {
            "supply_pressure_bar": step.supply_pressure_bar,
            "tank_pressure_bar": tanks.pop() if len(tanks) == 1 else None,
            "oil_temp_c": rig.oil_temp_c,
        }

    def _run_step(self, index: int, step: Step, plan: Plan) -> None:
        proc = PROCEDURES[step.procedure]
        sr = StepResult(step.name, step.procedure, Outcome.RUNNING)
        self.result.steps.append(sr)
        self._emit(
            StepStarted,
            index=index,
            procedure=step.procedure,
            duration_s=plan.duration_s,
            actions=len(plan.actions),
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
        sr.conditions = measured(recs, self._setpoints(step, plan))
        clipped = self._clipped(proc, recs, plan)
        if clipped:
            sr.notes["range"] = clipped
            log.warning("run %s, step %d: %s", self.run_id, index, clipped)
        unc = self._uncertainty(index, proc, recs, plan, res.characteristics, res.method_u)
        sr.uncertainty, sr.budget, sr.trials = unc.expanded, unc.budget, unc.trials
        sr.coverage_factor, sr.interval = unc.coverage_factor, unc.interval
        sr.dof = {n: None if math.isinf(v) else v for n, v in unc.dof.items()}
        for name, correction in unc.corrections.items():  # a known bias, corrected
            value = res.characteristics.get(name)
            if value is not None:
                res.characteristics[name] = value + correction
                sr.notes[name] = _joined(
                    res.notes.get(name, ""),
                    f"corrected by {correction:+.4g} for the bias the record's noise gives "
                    f"it (read {value:.4g})",
                )
        for name, note in unc.notes.items():
            if name:
                sr.notes[name] = _joined(sr.notes.get(name, res.notes.get(name, "")), note)
        if unc.notes.get(""):
            sr.notes["uncertainty"] = unc.notes[""]
        sr.checks = [
            Check(
                name,
                res.characteristics.get(name),
                lim,
                _check_note(
                    res.notes.get(name, ""), lim, unc.expanded.get(name), unc.interval.get(name)
                ),
                unc.expanded.get(name),
                unc.interval.get(name),
                unc.coverage_factor.get(name),
            )
            for name, lim in step.limits.items()
        ]
        sr.status = Outcome.PASSED if all(c.passed for c in sr.checks) else Outcome.FAILED
        self._emit(StepDone, index=index, result=sr, curves=res.curves)

    def _clipped(self, proc: Procedure, recs: list[Recording], plan: Plan) -> str:
        """What the step's evaluation read at a transducer's range end (the readings a
        transducer clips: a value read from them, and its U, are not the valve's), or
        ''."""
        sensors = self.recipe.rig.sensors
        found = []
        for name in proc.channels_read(plan.params):
            s = sensors.get(name)
            if s is None:
                continue
            n = sum(s.at_range_end(r.data[name]) for r in recs if name in r.data)
            if n:
                found.append(f"{name} ({n} readings at {s.low:g} or {s.high:g} {s.unit})")
        if not found:
            return ""
        return (
            "readings at the range end of "
            + ", ".join(found)
            + ": a transducer may have clipped them; a wider range measures them"
        )

    def _uncertainty(
        self,
        index: int,
        proc: Procedure,
        recs: list[Recording],
        plan: Plan,
        values: dict[str, float | None],
        method: dict[str, float],
    ) -> StepUncertainty:
        """The step's uncertainties from its recordings and the rig's sensors (seeded by
        the step's index: the same record gives the same U); an analysis that fails is
        logged and leaves the values without U — the record is never lost over it."""
        rig = self.recipe.rig
        if not self.with_uncertainty:
            return StepUncertainty()
        try:
            return step_uncertainty(
                proc,
                recs,
                plan,
                self.recipe.info,
                values,
                rig.sensors,
                rig.command,
                seed=index,
                method=method,
                executor=self.executor,
            )
        except Exception:
            log.exception("run %s: the uncertainty of step %d failed", self.run_id, index)
            return StepUncertainty(notes={"": "uncertainty analysis failed"})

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
        want = (action.circuit, action.supply_pressure_bar, action.tank_pressure_bar)
        if self._current != want:
            self.device.configure(
                action.circuit, action.supply_pressure_bar, action.tank_pressure_bar
            )
            self._current = want
            self.interlocks.reconfigured()
            self._emit(
                Configured,
                circuit=str(action.circuit),
                supply_pressure_bar=action.supply_pressure_bar,
            )
        self._emit(
            AcquisitionStarted,
            step=step,
            index=index,
            label=action.label,
            duration_s=action.duration_s,
            sample_rate_hz=action.sample_rate_hz,
            circuit=str(action.circuit),
            supply_pressure_bar=action.supply_pressure_bar,
            waveform=action.waveform.describe(),
        )
        collect = Collector(action.waveform, action.sample_rate_hz)
        for chunk in self.device.acquire(
            action.waveform, action.sample_rate_hz, action.load, action.channels
        ):
            collect.add(chunk)
            # recorded first: the chunk in which an interlock trips shows what tripped it
            self._emit(ChunkAcquired, step=step, index=index, chunk=chunk)
            self.interlocks.check(chunk, action.supply_pressure_bar)
            if self._pause.is_set() or self._abort.is_set():
                self.device.stop()
        rec = collect.recording(
            self.device.describe(), str(action.circuit), action.supply_pressure_bar
        )
        if rec.complete:
            self._emit(AcquisitionDone, step=step, index=index, samples=len(rec))
            return rec
        if self._abort.is_set():
            raise _Abort
        if self._pause.is_set():
            self._emit(
                AcquisitionDiscarded,
                step=step,
                index=index,
                samples=len(rec),
                why="paused; repeated on resume",
            )
            self._current = None  # the rig is re-configured on resume
            return None
        raise DeviceFault(f"acquisition ended after {len(rec)} samples without a stop")

    # ---- events ------------------------------------------------------------------------
    def _emit(self, event: type[Event], **payload: Any) -> None:
        self.bus.emit(event(run_id=self.run_id, state=getattr(self, "state", "idle"), **payload))

    def _emit_safe(self, event: type[Event], **payload: Any) -> None:
        try:
            self._emit(event, **payload)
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


def _joined(a: str, b: str) -> str:
    return f"{a}; {b}" if a and b else a or b


def _check_note(
    note: str, limit: Limit, uncertainty: float | None, interval: tuple[float, float] | None
) -> str:
    """The check's note, and under a guarded rule where no U was determined, that no
    decision could be made (the check is undetermined, not a pass)."""
    if limit.rule in GUARDED and uncertainty is None and interval is None:
        extra = "no uncertainty determined: a guarded rule cannot decide (undetermined)"
        return f"{note}; {extra}" if note else extra
    return note
