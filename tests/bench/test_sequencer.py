"""The sequencer: states and transitions, pause/resume/abort/estop/fault, interlocks,
listeners — and the device ends safe every time."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from bench.device_setup import make_device
from bench.events import Event
from bench.recipe import load_recipe
from bench.record import RunStore
from bench.report import ReportWriter
from bench.sequencer import STATES, TRANSITIONS, Sequencer
from devices.faults import Fault

ROOT = Path(__file__).resolve().parents[2]
RECIPE = """\
recipe: 1
name: Sequencer test
valve: example-servo-40
rig: {supply_pressure_bar: 70}
steps:
  - procedure: flow
    ramp_time_s: 2
    limits: {hysteresis_pct: {max: 1.0}}
  - procedure: step
    amplitudes_pct: [25, 100]
    limits: {t90_ms_a100: {max: 20}}
"""


class Recorder:
    critical = False

    def __init__(self, script=None):
        self.events: list[Event] = []
        self.script = script or {}
        self.counts: dict[str, int] = {}

    def on_event(self, e: Event) -> None:
        self.events.append(e)
        n = self.counts[e.kind] = self.counts.get(e.kind, 0) + 1
        action = self.script.get((e.kind, n))
        if action:
            action(self.seq)

    def kinds(self):
        return [e.kind for e in self.events]

    def states(self):
        return [e.state for e in self.events if e.kind == "state"]


class SafeSpy:
    """Wraps a device, counting safe() calls and recording the state at the end."""

    def __init__(self, dev):
        self.dev = dev
        self.safe_calls = 0

    def __getattr__(self, name):
        return getattr(self.dev, name)

    def safe(self):
        self.safe_calls += 1
        self.dev.safe()


@pytest.fixture
def recipe(tmp_path):
    p = tmp_path / "seq.yaml"
    p.write_text(RECIPE)
    return load_recipe(p)


def run(recipe, tmp_path, script=None, device=None, store=True, extra=()):
    dev = SafeSpy(device or make_device(recipe))
    rec = Recorder(script)
    with dev.dev:
        stores = []
        if store:
            run_store = RunStore(tmp_path / "runs", recipe, {})
            stores = [run_store, ReportWriter(run_store)]
        listeners = [*stores, rec, *extra]
        seq = Sequencer(recipe, dev, listeners)
        rec.seq = seq
        result = seq.run()
    assert dev.safe_calls >= 1
    # every run ends safe (a device that stopped answering cannot confirm it)
    assert dev.dev.health().state in ("safe", "not_answering")
    return seq, result, rec


def test_states_are_data():
    names = {t["trigger"] for t in TRANSITIONS}
    assert {"pause", "resume", "abort", "emergency", "trip"} <= names
    assert set(STATES) >= {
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
    }


def test_a_clean_run_goes_ready_precheck_running_safe_done(recipe, tmp_path):
    _seq, result, rec = run(recipe, tmp_path)
    assert rec.states() == ["ready", "precheck", "running", "safe", "done"]
    assert result.status == "passed"
    assert [s.status for s in result.steps] == ["passed", "passed"]


def test_failed_check_ends_failed(recipe, tmp_path):
    recipe.steps[0].limits["hysteresis_pct"] = (
        recipe.steps[0].limits["hysteresis_pct"].__class__(max=0.01)
    )
    _, result, rec = run(recipe, tmp_path)
    assert result.status == "failed" and rec.states()[-1] == "failed"
    assert [c.name for c in result.failed_checks] == ["hysteresis_pct"]


def test_pause_repeats_the_acquisition_in_progress(recipe, tmp_path):
    def pause(seq):
        seq.request_pause()
        threading.Timer(0.05, seq.request_resume).start()

    seq, result, rec = run(recipe, tmp_path, {("chunk", 3): pause})
    assert "paused" in rec.states()
    assert rec.states()[-1] == "done"
    assert rec.kinds().count("acquisition_discarded") == 1
    assert result.status == "passed"
    data = sorted(p.name for p in (tmp_path / "runs" / seq.run_id / "data").iterdir())
    # the interrupted acquisition is kept, marked discarded; the repeat is the record's
    assert "01-flow-001.discarded.h5" in data and "01-flow-001.h5" in data


def test_pause_then_abort(recipe, tmp_path):
    def pause(seq):
        seq.request_pause()
        threading.Timer(0.05, seq.request_abort).start()

    _seq, result, rec = run(recipe, tmp_path, {("chunk", 2): pause})
    assert rec.states()[-3:] == ["aborting", "safe", "aborted"]
    assert result.status == "aborted"


@pytest.mark.parametrize("at", [("chunk", 5), ("step_done", 1), ("configured", 1)])
def test_abort_from_each_running_point(recipe, tmp_path, at):
    _, result, rec = run(recipe, tmp_path, {at: lambda seq: seq.request_abort("test abort")})
    assert result.status == "aborted" and result.reason == "test abort"
    assert rec.states()[-2:] == ["safe", "aborted"]


def test_emergency_stop_is_safe_at_once(recipe, tmp_path):
    seen = {}

    def estop(seq):
        seq.emergency_stop("operator e-stop")
        seen["state"] = seq.device.dev.health().state  # safe before the run reacts

    _, result, _rec = run(recipe, tmp_path, {("chunk", 4): estop})
    assert seen["state"] == "safe"
    assert result.status == "aborted" and "e-stop" in result.reason


@pytest.mark.parametrize(
    "fault, words",
    [
        (Fault("no_answer", at_s=0.6), "heartbeat stale"),
        (Fault("sensor_dropout", at_s=0.6, channel="p_a"), "sensor p_a reads"),
        (Fault("sensor_stuck", at_s=0.6, channel="flow"), "sensor flow is stuck"),
        (Fault("overpressure", at_s=0.6, value_bar=400), "above the valve's maximum"),
    ],
)
def test_faults_trip_to_safe(recipe, tmp_path, fault, words):
    recipe.faults = [fault]
    _, result, rec = run(recipe, tmp_path)
    assert result.status == "error"
    assert words in result.reason
    assert rec.states()[-2:] == ["safe", "fault"]
    assert "interlock" in rec.kinds()


def test_a_failing_listener_is_isolated(recipe, tmp_path):
    class Broken:
        critical = False

        def on_event(self, e):
            if e.kind == "chunk":
                raise RuntimeError("display died")

    _, result, _ = run(recipe, tmp_path, extra=[Broken()])
    assert result.status == "passed"


def test_a_failing_store_faults_the_run(recipe, tmp_path):
    class FullDisk:
        critical = True

        def on_event(self, e):
            if e.kind == "chunk":
                raise OSError("No space left on device")

    _, result, _rec = run(recipe, tmp_path, extra=[FullDisk()])
    assert result.status == "error" and "No space left" in result.reason


def test_completed_data_survives_an_abort(recipe, tmp_path):
    import h5py

    seq, _result, _rec = run(recipe, tmp_path, {("step_done", 1): lambda s: s.request_abort()})
    d = tmp_path / "runs" / seq.run_id
    with h5py.File(d / "data" / "01-flow-001.h5") as f:
        # a 2 s ramp's whole cycle and its 0.5 s approach and return, at 1 kHz
        assert f.attrs["complete"] and f["flow"].shape[0] == 5001
    import json

    res = json.loads((d / "results.json").read_text())
    assert res["status"] == "aborted" and res["procedures"][0]["status"] == "passed"
    assert (d / "report.html").exists()


def test_realtime_run_paces(recipe, tmp_path):
    recipe.steps = recipe.steps[1:]  # the step test: 0.5 s per amplitude
    dev = make_device(recipe, realtime=True)
    t0 = time.monotonic()
    _, result, _ = run(recipe, tmp_path, device=dev, store=False)
    assert result.status == "passed"
    assert time.monotonic() - t0 >= 1.0


def test_oil_temperature_out_of_range_stops_the_precheck(recipe, tmp_path):
    import dataclasses

    recipe.rig = dataclasses.replace(recipe.rig, oil_temp_c=85.0)
    _, result, rec = run(recipe, tmp_path)
    assert result.status == "error" and "oil temperature" in result.reason
    assert rec.states() == ["ready", "precheck", "safe", "fault"]
    assert rec.kinds().count("acquisition_started") == 0  # nothing moved


@pytest.mark.parametrize(("spool_range", "clipped"), [(1.0, True), (1.25, False)])
def test_a_reading_at_a_transducers_range_end_is_named(tmp_path, spool_range, clipped):
    """A full-stroke step read by a spool transducer whose range ends at the stroke hits
    the range end (the spool rests at 99.9 % of stroke, its noise reaches 100 %): the
    step says so, naming the channel; with the default headroom (±125 %) it does not."""
    p = tmp_path / "range.yaml"
    p.write_text(
        "recipe: 1\nname: range\nvalve: example-servo-40\n"
        f"rig: {{sensors: {{spool: {{low: {-spool_range}, high: {spool_range}}}}}}}\n"
        "steps:\n  - procedure: step\n    amplitudes_pct: [100]\n"
    )
    _, result, _ = run(load_recipe(p), tmp_path, store=False)
    note = result.steps[0].notes.get("range", "")
    assert ("spool (" in note and "range end" in note) is clipped, note
    assert result.steps[0].characteristics["t90_ms_a100"] > 0  # the value stays, noted


@pytest.mark.parametrize("procedure", ["flow", "pressure"])
def test_a_reading_at_zero_is_a_floor_not_a_clip(tmp_path, procedure):
    """The tank line at 0 bar (flow) and a blocked port vented to tank (pressure) read
    their transducers' zero end: the quantity's floor, not a clipped reading."""
    p = tmp_path / "floor.yaml"
    p.write_text(
        "recipe: 1\nname: floor\nvalve: example-servo-40\nrig: {supply_pressure_bar: 70}\n"
        f"steps:\n  - procedure: {procedure}\n    ramp_time_s: 2\n"
    )
    _, result, _ = run(load_recipe(p), tmp_path, store=False)
    assert "range" not in result.steps[0].notes, result.steps[0].notes
