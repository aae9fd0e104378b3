"""A CiA 408 valve on a whole bench (docs/canopen.md): ``bench twin serve --protocol
canopen --rig rigs/canopen-example.yaml`` plays the valve on its CANopen bus and the NI
card from one twin; ``bench run --device canopen`` in another process. Every procedure
agrees with the embedded twin (or with what the bus's SYNC grid predicts of it); an
emergency mid-run faults the run safe and closes its record; a part whose identity
differs is refused before anything moves."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import ROOT
from servers import HostSteal, Starting, spawn, stop

DATA = ROOT / "tests" / "data"
RIG = ROOT / "rigs" / "canopen-example.yaml"


_SERVE = (
    "twin", "serve", "example-servo-40", "--protocol", "canopen", "--rig", str(RIG),
)  # fmt: skip


def _check(doc: dict) -> None:
    assert doc["daq"]["kind"] == "nidaqmx" and doc["daq"]["port"] > 0


def _serve(*extra: str):
    server, doc = spawn(*_SERVE, "--seconds", "240", *extra)
    _check(doc)
    return server, doc


def _rig(tmp_path: Path, doc: dict, sync_ms: float | None = None) -> Path:
    """The example rig file with the valve bus at the served node's port (and SYNC every
    ``sync_ms``)."""
    text = RIG.read_text().replace("port: 29540", f"port: {doc['port']}")
    if sync_ms is not None:
        text, n = re.subn(r"(?m)^  sync_period_ms: [0-9.]+", f"  sync_period_ms: {sync_ms:g}", text)
        assert n == 1, "the example rig states its SYNC period once"
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    return path


def _run(tmp_path: Path, doc: dict, recipe: Path, rig: Path | None = None) -> tuple[int, dict]:
    out = tmp_path / "runs"
    r = subprocess.run(
        [sys.executable, "-m", "bench.cli", "run", str(recipe), "--device", "canopen",
         "--rig", str(rig or _rig(tmp_path, doc)),
         "--nidaq-grpc", f"127.0.0.1:{doc['daq']['port']}", "--no-ui", "--json", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    return r.returncode, json.loads(r.stdout)


def _events(record_dir: str) -> list[dict]:
    lines = (Path(record_dir) / "events.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines]


#: the setpoint stream's and SYNC's period of the agreement test's rig [s]: the driver's
#: default (devices/canopen/driver.py); a 10 ms SYNC samples the
#: spool at 100 Hz, below the 110 Hz the frequency response is to find (docstring below)
SYNC_S = 0.002
#: how far the valve's samples may be off the DAQ's on the bench's time base [s]
#: (docstring below): half the NI start call the DAQ's start is the midpoint of (calls of
#: 1.2–3.4 ms measured) and the SYNC's way's spread the stamp's envelope leaves (0.5 ms)
TIMING_S = 0.0022
#: a stop of either process this long [ms] (the host's steal, the bench's setpoint
#: stream's longest gap, the valve's worst lateness behind its SYNC, both in the record)
#: breaks the timed bounds' premise: a timed disagreement then skips, naming it
STOPPED_MS = 100.0


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """One served session for the module's runs that leave the node as they found it
    (a refused identity, the agreement run): a function that returns (listening line,
    the rig file at its port with SYNC every ``SYNC_S``). The server starts in the
    background (servers.Starting) while a test computes what it needs before the node
    (the embedded twin's run: nothing is timed then)."""
    starting = Starting(*_SERVE, "--seconds", "600")
    folder = tmp_path_factory.mktemp("served")

    def session() -> tuple[dict, Path]:
        _, doc = starting()
        _check(doc)
        return doc, _rig(folder, doc, sync_ms=SYNC_S * 1e3)

    try:
        yield session
    finally:
        starting.stop()


@pytest.mark.realtime
def test_every_procedure_on_a_canopen_valve_agrees_with_the_embedded_twin(served, tmp_path):
    """Every procedure (tests/data/nidaq_acceptance.yaml: flow, pressure, leakage, step,
    frequency, threshold, flow_load, null_shift) through ``bench run --device canopen``
    against the served valve and NI card (rigs/canopen-example.yaml at the served port,
    SYNC every 2 ms), and on the embedded twin with rigs/canopen-example.yaml (it has no
    valve bus: its sensors are the rig file's, the SYNC period is the bus's only). The bounds:

    - untimed (flow at rated drop and its exponent at settled points, the null shift's
      limit): as the NI agreement test (tests/devices/test_nidaq.py), asserted always;
    - the flows of the sweep: rated flow within 1 % and flow gain within 2 %, null bias
      within 0.3 % of rated signal (the short flow run's bounds this test replaces:
      the runs differ by the noise's draws and the setpoint stream's held steps, which
      average out over a sweep); hysteresis within 2 × rate × 2.2 ms absolute — the
      recorded command is the setpoint the valve held, dated by its own time stamp
      (0x1013) on the bench's time base, whose offset from the DAQ's samples is at most
      half the DAQ's start call plus the spread of the SYNC's way (TIMING_S;
      docs/canopen.md, "Timing"): each direction's curve moves by up to rate × 2.2 ms,
      ±100 % in 3 s is 67 %/s, 0.29 %; pressure null bias within 0.3 %: the same
      offset moves the two directions' crossings on its ±10 % in 2 s (10 %/s) apart by
      0.04 %, and their mean, the null bias, by less; leakage at null within 2 % (the
      NI test's bound; the 2 ms stair's steps are 0.2 % of signal on its 100 %/s ramp);
    - step: t90 within 1 % (the NI test's bound: noise draws) and 0.2 ms of the
      embedded twin's: the edge is where the valve took the step (the recorded
      command's), known to one DAQ sample (0.1 ms at 10 kHz), and the spool is the
      valve's actual value at its answers, 2 ms apart, joined by a monotone cubic
      (devices/canopen/driver.py, ``_spool``), which follows the 7 ms rise to 0.17 ms
      at the 90 % crossing where the answers either side of it are at most 1.25 × their
      median spacing apart (a step whose crossing falls in a wider gap is left out:
      procedures/step.py, ``GAP_FACTOR``). The setpoint's transport delay drops out: the
      edge and the spool are both the valve's, on its own clock;
    - frequency: f_−3dB and f_−90 within 2.5 % of the embedded twin's: 1 % for the
      noise draws (the NI test's bound) and 1.5 % for what the evaluation's correction
      does not model. A valve that holds each setpoint for a SYNC period and reports
      its spool every SYNC reads its response plus the alias of its answer to the
      staircase's images (procedures/staircase.py, ``alias_share``: 4.9 % of the
      reading at 106 Hz, 34 % at 195 Hz on 2 ms; uncorrected, the 8-point grid turns
      that into −7/+8 % on f_−3dB, −5/+12 % on f_−90, ``alias_bounds``). The
      evaluation replays that bias through a second-order fit and divides it out
      (tests/procedures/test_staircase.py: to 1e-3 on a second-order valve); the twin's
      input-side play, which the fit does not model, lowers its answer to the stairs:
      a served run's staircases replayed through the twin's own spool and through its
      linear second order gave 0.16 against 0.25 dB of bias at 106 Hz and 1.2 against
      0.9° — 0.09 dB, 1.1 % on f_−3dB by the curve's slope there, and 0.3°, 0.5 % on
      f_−90. The phasors are fitted through the valve's own samples where it held the
      sine (a pause of the bench's setpoint stream and the spool's settling after it
      left out, ``undisturbed``). Read −0.7 … +0.5 % off the embedded twin's in eight
      runs (−1.0 … −2.5 % on f_−90 before the served node took its setpoints within
      its fine steps). A sine whose stream was disturbed at three quarters of its
      samples or more is not measured, nor a figure that needs it: that skips, naming
      it, as an unmeasured t90. At a 10 ms SYNC the spool is sampled at 100 Hz, below
      the 110 Hz of f_−90: not measurable there;
    - threshold: as the NI test judges it, by the recipe's limit (every check passes);
      against the embedded twin printed, not judged (docs/canopen.md, "Not done yet").
      Its windows start where the valve took each increment and end where its command
      moves on, on the valve's own samples (six or seven in a window, where the DAQ has
      27: each change scatters 2.2 × as much): read 0.065–0.105 % in seven runs against
      the embedded twin's 0.115 % and the twin's true 0.10 % (its hard play).

    A host that takes a CPU away for 100 ms or more during the served run (HostSteal),
    or a process that stops that long by the record (the bench's setpoint stream's
    longest gap, the valve's worst lateness behind its SYNC: a collector's pause, a
    stalled thread), breaks the timed bounds' premise: a timed disagreement then skips
    naming it; without such a stop it fails. The record holds the valve's
    identity and both parameter snapshots, unchanged."""
    from bench.recipe import load_recipe
    from bench.rigs import with_rig
    from bench.runner import execute
    from devices.rigfile import load_rig
    from twin.catalogue import from_catalogue

    recipe = DATA / "nidaq_acceptance.yaml"
    a = execute(with_rig(load_recipe(recipe), load_rig(RIG)), "twin", out=tmp_path / "a")
    assert a.status == "passed", (a.reason, a.failed_checks)
    doc, rig = served()
    with HostSteal() as host:
        code, b = _run(tmp_path, doc, recipe, rig=rig)
    frozen = host.frozen_ms
    assert code in (0, 1), b
    ref = {s.procedure: s.characteristics for s in a.steps}
    got = {p["name"]: p["characteristics"] for p in b["procedures"]}
    assert list(got) == list(ref) == [
        "flow", "pressure", "leakage", "step", "frequency", "threshold", "flow_load",
        "null_shift",
    ]  # fmt: skip
    # untimed: settled points, as the NI test
    assert got["flow_load"]["flow_at_rated_dp_lpm_a100"] == pytest.approx(
        ref["flow_load"]["flow_at_rated_dp_lpm_a100"], rel=0.005
    )
    # the exponent of the same settled flows over a pressure ratio of about 2: 0.5 % in
    # flow is log(1.005)/log(2) = 0.007 in the exponent
    assert got["flow_load"]["flow_exponent_a100"] == pytest.approx(
        ref["flow_load"]["flow_exponent_a100"], abs=0.01
    )
    assert abs(got["null_shift"]["null_shift_pct"]) <= 1.0  # the recipe's limit
    # timed
    play = float(from_catalogue("example-servo-40").threshold_pct)
    # the flow sweep's rate [% of signal per s]: ±100 % per ramp_time_s
    steps = yaml.safe_load(recipe.read_text())["steps"]
    (flow,) = (st for st in steps if st["procedure"] == "flow")
    sweep = 200 / flow["ramp_time_s"]
    rows = [  # (procedure, characteristic, embedded or predicted, low, high)
        *(
            ("flow", k, ref["flow"][k], rel * abs(ref["flow"][k]))
            for k, rel in (
                ("rated_flow_pos_lpm", 0.01),
                ("rated_flow_neg_lpm", 0.01),
                ("flow_gain_pos_lpm_per_pct", 0.02),
                ("flow_gain_neg_lpm_per_pct", 0.02),
            )
        ),
        ("flow", "null_bias_pct", ref["flow"]["null_bias_pct"], 0.3),
        ("flow", "hysteresis_pct", ref["flow"]["hysteresis_pct"], 2 * sweep * TIMING_S),
        ("pressure", "null_bias_pct", ref["pressure"]["null_bias_pct"], 0.3),
        ("leakage", "leakage_null_lpm", ref["leakage"]["leakage_null_lpm"],
         0.02 * ref["leakage"]["leakage_null_lpm"]),
    ]  # fmt: skip
    bounds = [(p, k, v, v - d, v + d) for p, k, v, d in rows]
    t90 = ref["step"]["t90_ms_a100"]
    bounds.append(("step", "t90_ms_a100", t90, 0.99 * t90 - 0.2, 1.01 * t90 + 0.2))
    for key in ("f_minus3db_hz_a5", "f_minus90deg_hz_a5"):  # noise and play (docstring)
        f = ref["frequency"][key]
        bounds.append(("frequency", key, f, 0.975 * f, 1.025 * f))

    table = [(p, k, ref[p].get(k), got[p].get(k), low, high) for p, k, _, low, high in bounds]
    off = [row for row in table if row[3] is None or not row[4] <= row[3] <= row[5]]
    print("\n".join(f"{p}.{k}: embedded {e}, served {s}, bound [{lo}, {hi}]"
                    for p, k, e, s, lo, hi in table))  # fmt: skip
    # measured, not judged (docstring)
    th = ("threshold", "threshold_pct")
    print(f"threshold.threshold_pct (not judged): embedded {ref[th[0]][th[1]]}, "
          f"served {got[th[0]][th[1]]}, the twin's true threshold {play}")  # fmt: skip
    events = _events(b["record_dir"])
    # what the bench recorded of the valve's streams: its own setpoint stream's longest
    # gap (a pause of the bench's process) and the valve's worst lateness behind its SYNC
    streams = events[-1]["device"]["canopen"].get("streams") or {}
    stopped = max(streams.get("setpoint_max_gap_ms", 0.0), streams.get("valve_late_max_ms", 0.0))
    if off and max(frozen, stopped) >= STOPPED_MS:
        # the timed bounds assume neither process stops for 100 ms: the host took a CPU
        # away that long (its steal counter), or the record shows a process that did
        pytest.skip(
            f"a process stopped for {max(frozen, stopped):.0f} ms during the run (host "
            f"steal {frozen:.0f} ms, the record's streams {streams}): {off}"
        )
    # a step the bench left out because the valve's answers had a gap at its crossing
    # (procedures/step.py, GAP_FACTOR: about one crossing in eight on this 2 ms SYNC
    # stream), on both steps out of null: t90 is not measured on this run, and says
    # why; likewise a sine the setpoint stream was disturbed on (procedures/staircase.py)
    notes = {p["name"]: p.get("notes") or {} for p in b["procedures"]}
    unmeasured = [
        row for row in off
        if row[3] is None and any(
            why in notes.get(row[0], {}).get(row[1], "")
            for why in ("median spacing", "held the sine undisturbed at")
        )
    ]  # fmt: skip
    if off and unmeasured == off:
        pytest.skip(f"not measured on this run: {[notes[r[0]][r[1]] for r in unmeasured]}")
    assert not off, (off, f"host steal at most {frozen:.0f} ms at once", streams)
    # and every check of the recipe passed, as on the NI card (threshold, null shift)
    failed = [
        (p["name"], c) for p in b["procedures"] for c in p.get("checks", []) if not c.get("passed")
    ]
    assert code == 0 and not failed, failed
    started = next(e for e in events if e["kind"] == "run_started")
    assert started["device"]["canopen"]["identity"]["name"] == "example-servo-40"
    after = events[-1]["device"]["canopen"]
    assert after["parameters_before"]["0x1000:00"] & 0xFFFF == 408
    assert after["parameters_after"]["0x1018:02"] == after["parameters_before"]["0x1018:02"]
    assert after["parameter_changes"] == []


#: when the served twin's spool sticks [s of its clock, from its start]: the bench's run
#: acquires from about 4 s on (its start, the valve's identity and snapshot, the supply
#: settled) for the 41 s of recipes/flow.yaml's sweep; the test checks it was acquiring
STUCK_AT_S = 10


@pytest.mark.realtime
def test_an_emergency_mid_run_faults_the_run_safe_and_closes_the_record(tmp_path):
    """The twin's spool sticks ``STUCK_AT_S`` into the served twin's clock, while the
    run acquires: the node sends EMCY 0x8611, the run ends in a device fault (exit 3)
    naming it, the rig is driven safe and the record is closed (its last event the
    run's end)."""
    server, doc = _serve("--fault", f"spool_stuck@{STUCK_AT_S}")
    try:
        code, b = _run(tmp_path, doc, ROOT / "recipes" / "flow.yaml")
    finally:
        stop(server)
    assert code == 3, b
    assert "0x8611" in b["reason"], b["reason"]
    events = _events(b["record_dir"])
    kinds = [e["kind"] for e in events]
    # mid-run: the sweep's acquisition started and did not end
    assert "acquisition_started" in kinds and "acquisition_done" not in kinds, kinds
    assert events[-1]["kind"] == "run_finished"
    states = [e["state"] for e in events if e["kind"] == "state"]
    assert states[-2:] == ["safe", "fault"], states
    assert any(e["code"] == 0x8611 for e in events[-1]["device"]["canopen"]["emergencies"])


@pytest.mark.realtime
def test_a_part_whose_identity_differs_is_refused_before_anything_moves(served, tmp_path):
    """``bench run --part CODE --device canopen``: the parts table's entry states a
    product code the served valve does not report — exit 2 at the table's file, line and
    key, naming expected vs read, before the DAQ is opened or the valve enabled (no
    acquisition recorded)."""
    parts = tmp_path / "parts.yaml"
    parts.write_text(
        "parts: 1\nentries:\n  - glob: 'EX40*'\n    valve: example-servo-40\n"
        f"    recipe: {DATA / 'canopen_flow.yaml'}\n"
        "    canopen: {product_code: 0x12345678}\n"
    )
    doc, rig = served()
    out = tmp_path / "runs"
    r = subprocess.run(
        [sys.executable, "-m", "bench.cli", "run", "--part", "EX40-1", "--parts", str(parts),
         "--device", "canopen", "--rig", str(rig),
         "--nidaq-grpc", f"127.0.0.1:{doc['daq']['port']}", "--no-ui", "--json",
         "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 2, (r.stdout, r.stderr)
    (p,) = json.loads(r.stdout)["problems"]
    assert (p["file"], p["line"], p["key"]) == (str(parts), 6, "entries[0].canopen"), p
    assert "product code expected 0x12345678, read 0x" in p["message"], p
    assert "'EX40-1'" in p["message"] and "example-servo-40" in p["message"], p
    assert not list(out.rglob("*.h5")), "an acquisition was recorded"
