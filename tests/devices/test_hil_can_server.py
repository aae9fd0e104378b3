"""HiL over socketcand across processes (devices/hil): the twin served as the rig's CAN
DAQ, the bench's real driver in another process, a monitor on the same bus, every
procedure against the embedded twin, the server killed mid-run."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest
from servers import Starting, spawn

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"


# ---- HiL over socketcand, across processes ----------------------------------------------
def _can_run(recipe, port, out):
    """``bench run RECIPE --device can`` over socketcand to ``port``, JSON out."""
    return [
        sys.executable,
        "-m",
        "bench.cli",
        "run",
        str(recipe),
        "--device",
        "can",
        *_can_args(port),
        "--json",
        "--out",
        str(out),
    ]


def _can_args(port):
    return [
        "--can-interface",
        "socketcand",
        "--can-option",
        "host=127.0.0.1",
        "--can-option",
        f"port={port}",
        "--can-channel",
        "can0",
    ]


@pytest.mark.realtime
def test_hil_run_over_socketcand_with_a_monitor_on_the_same_bus(tmp_path):
    server, port = _serve(tmp_path, seconds=40)
    try:
        monitor = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "bench.cli",
                "can",
                "monitor",
                *_can_args(port),
                "--seconds",
                "8",
                "--json",
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        r = subprocess.run(
            _can_run(DATA / "can_flow.yaml", port, tmp_path),
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr[-3000:]
        doc = json.loads(r.stdout)
        assert doc["status"] == "passed" and doc["device"] == "can"
        mon = json.loads(monitor.communicate(timeout=30)[0])
        assert mon["frames"]["STATUS"] >= 100  # ≥ 10 Hz heartbeat, seen by a second client
        # the bench's own frames reach the other client too (it joined after MANIFOLD)
        assert mon["frames"]["MEAS_A"] > 1000 and mon["frames"].get("GEN_START", 0) >= 1
    finally:
        server.terminate()
        server.wait(10)


def test_serve_refuses_a_non_loopback_address_without_allow_remote():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.cli",
            "twin",
            "serve",
            "example-servo-40",
            "--host",
            "0.0.0.0",
            "--seconds",
            "1",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "--allow-remote" in r.stderr


def _serve(tmp_path, valve="example-servo-40", seconds=60):
    """``bench twin serve`` in its own process: (process, the port it bound)."""
    return _served(*spawn("twin", "serve", valve, "--seconds", str(seconds)), valve)


def _served(server, doc, valve="example-servo-40"):
    assert doc["valve"] == valve and doc["host"] == "127.0.0.1" and doc["channel"] == "can0"
    return server, doc["port"]


@pytest.mark.realtime
def test_every_procedure_in_hil_passes_and_agrees_with_the_embedded_twin(tmp_path):
    """The acceptance sequence, shortened (tests/data/hil_acceptance.yaml), (a) on the
    embedded twin and (b) through the bench's CAN driver over socketcand to a `bench twin
    serve` process: the static procedures stream at 1 kHz, step (10 kHz) and the sweep's
    points above 1 kHz are buffered and transferred in blocks. All six pass, and agree:
    t90 within 2 %, f_−3dB and f_−90 within 3 %, rated flow within 1 %, hysteresis within
    0.1 % absolute — the two runs differ by the sensor noise's draws and the int16 counts
    of the bus, not by their physics."""
    from bench.recipe import load_recipe
    from bench.runner import execute

    recipe = load_recipe(DATA / "hil_acceptance.yaml")
    # the server starts while the embedded twin runs (nothing is timed then)
    starting = Starting("twin", "serve", "example-servo-40", "--seconds", "240")
    try:
        a = execute(recipe, "twin", out=tmp_path / "a")
    except BaseException:
        starting.stop()
        raise
    server, port = _served(*starting())
    try:
        b = execute(
            recipe,
            "can",
            out=tmp_path / "b",
            device_options={
                "interface": "socketcand",
                "channel": "can0",
                "options": {"host": "127.0.0.1", "port": port},
            },
        )
    finally:
        server.terminate()
        server.wait(10)
    assert a.status == "passed", (a.reason, a.failed_checks)
    assert b.status == "passed", (b.reason, b.failed_checks)
    assert [s.procedure for s in b.steps] == [
        "flow",
        "pressure",
        "leakage",
        "step",
        "frequency",
        "threshold",
    ]
    ref = {s.procedure: s.characteristics for s in a.steps}
    got = {s.procedure: s.characteristics for s in b.steps}
    assert got["step"]["t90_ms_a100"] == pytest.approx(ref["step"]["t90_ms_a100"], rel=0.02)
    for key in ("f_minus3db_hz_a5", "f_minus90deg_hz_a5"):
        assert got["frequency"][key] == pytest.approx(ref["frequency"][key], rel=0.03)
    assert got["flow"]["rated_flow_pos_lpm"] == pytest.approx(
        ref["flow"]["rated_flow_pos_lpm"], rel=0.01
    )
    assert got["flow"]["hysteresis_pct"] == pytest.approx(ref["flow"]["hysteresis_pct"], abs=0.1)
    trace = Path(b.record_dir) / "bus.blf"
    frames = list(can.BLFReader(trace))  # the run's bus traffic, readable by CAN tools
    ids = {f.arbitration_id for f in frames}
    assert {0x191, 0x190, 0x180, 0x700, 0x030} <= ids  # blocks, stream, status, program
    device = json.loads((Path(b.record_dir) / "run.json").read_text())["device"]
    assert device["bus"]["interface"] == "socketcand" and device["bus"]["port"] == port
    # counted when the run ended; the safe state's frames and the close come after
    assert device["trace"].endswith("bus.blf") and 0 < device["trace_frames"] <= len(frames)
    assert device["clock_error_max_s"] < 1e-6  # hardware-timed: on the grid to the µs
    import h5py

    with h5py.File(Path(b.record_dir) / "data" / "04-step-001.h5") as f:  # buffered
        assert json.loads(f.attrs["not_sampled"]) == ["p_t", "tank_flow"]
        assert "not sampled" in f["p_t"].attrs["long_name"]
        assert np.isnan(f["p_t"][:]).all() and np.isfinite(f["spool"][:]).all()


@pytest.mark.realtime
def test_killing_the_server_mid_run_faults_to_safe_and_keeps_data(tmp_path):
    import os
    import signal

    import h5py

    server, port = _serve(tmp_path)
    bench = subprocess.Popen(
        _can_run(DATA / "can_kill.yaml", port, tmp_path),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60

        def step_started():
            for ev in tmp_path.glob("*/events.jsonl"):
                for line in ev.read_text().splitlines():
                    e = json.loads(line)
                    if e["kind"] == "acquisition_started" and e.get("step") == 1:
                        return True
            return False

        # kill while the second step acquires: the bench is only listening then, so only
        # the heartbeat can tell it the DAQ is gone
        while not step_started():
            assert bench.poll() is None, f"the bench ended early: {bench.communicate()}"
            assert time.monotonic() < deadline, "the second step did not start"
            time.sleep(0.01)
        time.sleep(0.15)
        os.kill(server.pid, signal.SIGKILL)
        out, err = bench.communicate(timeout=30)
    finally:
        if server.poll() is None:
            server.kill()
    assert bench.returncode == 3, err[-2000:]
    doc = json.loads(out)
    assert doc["status"] == "error"
    import re

    m = re.search(r"no status for (\d+) ms", doc["reason"])
    assert m, doc["reason"]
    # detected once the status is 100 ms old; checked every 20 ms, plus scheduling
    assert 100 <= int(m.group(1)) <= 160
    states = [
        json.loads(x)["state"]
        for x in (Path(doc["record_dir"]) / "events.jsonl").read_text().splitlines()
        if json.loads(x)["kind"] == "state"
    ]
    assert states[-2:] == ["safe", "fault"]
    done = list(Path(doc["record_dir"]).glob("data/*.h5"))
    assert done
    with h5py.File(done[0]) as f:
        assert f.attrs["complete"]


@pytest.mark.realtime
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_stop_signal_ends_the_can_server_gracefully_with_its_stats(
    sig, tmp_path, realtime_process
):
    """An acquisition through the bench's CAN driver (over socketcand, in this process:
    the whole run through ``bench run`` is the tests' above), then SIGTERM or SIGINT: the
    server exits 0 within 5 s and writes its stats (frames, clients, the loop's lateness,
    wall time)."""
    import signal

    from devices.base import Circuit, record
    from devices.can.driver import CanDaq
    from devices.waveforms import triangle

    stats = tmp_path / "stats.json"
    server, doc = spawn(
        "twin", "serve", "example-servo-40", "--seconds", "120", "--stats", str(stats)
    )
    try:
        dev = CanDaq("socketcand", "can0", {"host": "127.0.0.1", "port": doc["port"]})
        try:
            dev.open()
            dev.configure(Circuit.FLOW, 70)
            assert record(dev, triangle(0.5, 0.5), 1000.0).complete
        finally:
            dev.close()
        server.send_signal(getattr(signal, sig))
        assert server.wait(5) == 0
    finally:
        if server.poll() is None:
            server.kill()
            server.wait(10)
    s = json.loads(stats.read_text())
    assert s["ended_by"] == sig and s["protocol"] == "socketcand"
    assert s["frames_sent"] > 0 and s["frames_in"] > 0 and s["clients_accepted"] >= 1
    loop = s["loop"]
    assert loop["wakes"] > 0 and loop["overruns"] >= 0
    assert loop["max_ms"] >= loop["p99_ms"] >= loop["p50_ms"] >= 0
    assert s["acquisitions"] and 0 < s["wall_s"] < 120
