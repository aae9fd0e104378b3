"""A CiA 408 valve on a whole bench (docs/canopen.md): ``bench twin serve --protocol
canopen --rig rigs/canopen-example.yaml`` plays the valve on its CANopen bus and the NI
card from one twin; ``bench run --device canopen`` in another process. A short flow
run agrees with the embedded twin; an emergency mid-run faults the run safe and closes
its record."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT
from servers import HostSteal, spawn, stop

DATA = ROOT / "tests" / "data"
RIG = ROOT / "rigs" / "canopen-example.yaml"


def _serve(*extra: str):
    server, doc = spawn(
        "twin", "serve", "example-servo-40", "--protocol", "canopen", "--rig", str(RIG),
        "--seconds", "240", *extra,
    )  # fmt: skip
    assert doc["daq"]["kind"] == "nidaqmx" and doc["daq"]["port"] > 0
    return server, doc


def _rig(tmp_path: Path, doc: dict) -> Path:
    """The example rig file with the valve bus at the served node's port."""
    text = RIG.read_text().replace("port: 29540", f"port: {doc['port']}")
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    return path


def _run(tmp_path: Path, doc: dict, recipe: Path) -> tuple[int, dict]:
    out = tmp_path / "runs"
    r = subprocess.run(
        [sys.executable, "-m", "bench.cli", "run", str(recipe), "--device", "canopen",
         "--rig", str(_rig(tmp_path, doc)), "--nidaq-grpc", f"127.0.0.1:{doc['daq']['port']}",
         "--no-ui", "--json", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    return r.returncode, json.loads(r.stdout)


def _events(record_dir: str) -> list[dict]:
    lines = (Path(record_dir) / "events.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines]


def _values(result: dict) -> dict[str, float]:
    return {k: v for p in result["procedures"] for k, v in p["characteristics"].items()}


@pytest.mark.realtime
def test_a_short_flow_run_agrees_with_the_embedded_twin(tmp_path):
    """The flows agree: rated flow within 1 % and flow gain within 2 % (the two runs
    differ by the sensor noise's draws and the 10 ms setpoint stream's steps of 0.5 % of
    stroke, held, which average out over a sweep); null bias within 0.3 % of rated
    signal. Hysteresis within 1.5 % absolute: the recorded command is the setpoint on
    the bench's time base from the DAQ's start call, the twin's DAQ clock starts up to
    5 ms after it (its loop's idle step) and a setpoint reaches the twin 1–10 ms after it
    was sent on a loaded machine (SYNC→TPDO p99 13 ms, benchmarks/canopen_latency.py):
    up to 15 ms, which on a sweep of 50 %/s widens the loop by up to 1.5 %
    (docs/canopen.md, "Timing"). The record holds the valve's identity and both
    parameter snapshots, unchanged."""
    from bench.recipe import load_recipe
    from bench.runner import execute

    recipe = DATA / "canopen_flow.yaml"
    a = execute(load_recipe(recipe), "twin", out=tmp_path / "a")
    with HostSteal() as host:
        server, doc = _serve()
        try:
            code, b = _run(tmp_path, doc, recipe)
        finally:
            stop(server)
    assert code in (0, 1), b
    va = {k: v for st in a.steps for k, v in st.characteristics.items()}
    vb = _values(b)
    off = [
        (k, va[k], vb[k])
        for k, bound in (
            ("rated_flow_pos_lpm", 0.01 * abs(va["rated_flow_pos_lpm"])),
            ("rated_flow_neg_lpm", 0.01 * abs(va["rated_flow_neg_lpm"])),
            ("flow_gain_pos_lpm_per_pct", 0.02 * abs(va["flow_gain_pos_lpm_per_pct"])),
            ("flow_gain_neg_lpm_per_pct", 0.02 * abs(va["flow_gain_neg_lpm_per_pct"])),
            ("null_bias_pct", 0.3),
            ("hysteresis_pct", 1.5),
        )
        if abs(vb[k] - va[k]) > bound
    ]
    if off and host.frozen_ms >= 100.0:
        # the timing bound above assumes neither process stops for 100 ms; the host took
        # a CPU away for that long during the run (its steal counter), so the timed
        # figures cannot be judged here — a disagreement without such a freeze fails
        pytest.skip(f"the host froze a CPU for {host.frozen_ms:.0f} ms during the run: {off}")
    assert not off, (off, f"host steal at most {host.frozen_ms:.0f} ms at once")
    events = _events(b["record_dir"])
    started = next(e for e in events if e["kind"] == "run_started")
    assert started["device"]["canopen"]["identity"]["name"] == "example-servo-40"
    after = events[-1]["device"]["canopen"]
    assert after["parameters_before"]["0x1000:00"] & 0xFFFF == 408
    assert after["parameters_after"]["0x1018:02"] == after["parameters_before"]["0x1018:02"]
    assert after["parameter_changes"] == []


@pytest.mark.realtime
def test_an_emergency_mid_run_faults_the_run_safe_and_closes_the_record(tmp_path):
    """The twin's spool sticks 20 s into the served twin's clock (mid-run): the node
    sends EMCY 0x8611, the run ends in a device fault (exit 3) naming it, the rig is
    driven safe and the record is closed (its last event the run's end)."""
    server, doc = _serve("--fault", "spool_stuck@20")
    try:
        code, b = _run(tmp_path, doc, ROOT / "recipes" / "flow.yaml")
    finally:
        stop(server)
    assert code == 3, b
    assert "0x8611" in b["reason"], b["reason"]
    events = _events(b["record_dir"])
    assert events[-1]["kind"] == "run_finished"
    states = [e["state"] for e in events if e["kind"] == "state"]
    assert states[-2:] == ["safe", "fault"], states
    assert any(e["code"] == 0x8611 for e in events[-1]["device"]["canopen"]["emergencies"])


@pytest.mark.realtime
def test_a_part_whose_identity_differs_is_refused_before_anything_moves(tmp_path):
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
    server, doc = _serve()
    try:
        out = tmp_path / "runs"
        r = subprocess.run(
            [sys.executable, "-m", "bench.cli", "run", "--part", "EX40-1", "--parts", str(parts),
             "--device", "canopen", "--rig", str(_rig(tmp_path, doc)),
             "--nidaq-grpc", f"127.0.0.1:{doc['daq']['port']}", "--no-ui", "--json",
             "--out", str(out)],
            cwd=ROOT, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    finally:
        stop(server)
    assert r.returncode == 2, (r.stdout, r.stderr)
    (p,) = json.loads(r.stdout)["problems"]
    assert (p["file"], p["line"], p["key"]) == (str(parts), 6, "entries[0].canopen"), p
    assert "product code expected 0x12345678, read 0x" in p["message"], p
    assert "'EX40-1'" in p["message"] and "example-servo-40" in p["message"], p
    assert not list(out.rglob("*.h5")), "an acquisition was recorded"
