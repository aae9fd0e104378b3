"""The served NI twin keeps its task's clock: samples due at the task's start + j/rate,
never readable before, their lateness in ``--stats``; and the server under the twin
console (``--ui``) ends gracefully on SIGTERM and SIGINT, with its stats.

Clients are nidaqmx over gRPC, as rig software uses it. No speed is asserted: lateness
figures depend on the machine (benchmarks/nidaq_hil.py measures them)."""

from __future__ import annotations

import json
import os
import pty
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import grpc
import nidaqmx
import numpy as np
import pytest
from conftest import ROOT
from nidaqmx.constants import AcquisitionType
from nidaqmx.stream_readers import AnalogMultiChannelReader
from nidaqmx.stream_writers import AnalogMultiChannelWriter

from core.signals import SignalRange
from devices.hil.nidaq.server import NidaqHilServer
from devices.rigfile import load_rig
from twin.catalogue import from_catalogue

RIG = ROOT / "rigs" / "ni-example.yaml"


def _options(address: str, name: str) -> nidaqmx.GrpcSessionOptions:
    return nidaqmx.GrpcSessionOptions(grpc.insecure_channel(address), name)


def _acquire(address: str, n: int, rate: float) -> tuple[float, float]:
    """A finite AO task clocking an AI task, n samples at ``rate``, read in 50 ms reads;
    (monotonic time just before the AO's start, just after the last read returned)."""
    with (
        nidaqmx.Task("ao", grpc_options=_options(address, "ao")) as ao,
        nidaqmx.Task("ai", grpc_options=_options(address, "ai")) as ai,
    ):
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.FINITE, samps_per_chan=n)
        AnalogMultiChannelWriter(ao.out_stream).write_many_sample(np.zeros((1, n)))
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0:1")
        ai.timing.cfg_samp_clk_timing(rate, source="/Dev1/ao/SampleClock", samps_per_chan=n)
        reader = AnalogMultiChannelReader(ai.in_stream)
        ai.start()
        t0 = time.monotonic()
        ao.start()
        step = max(1, round(0.05 * rate))
        buf = np.empty((2, step))
        got = 0
        while got < n:
            k = min(step, n - got)
            got += reader.read_many_sample(buf[:, :k], k, timeout=10)
        return t0, time.monotonic()


@pytest.mark.realtime
@pytest.mark.parametrize("rate", [1000.0, 20000.0])
def test_served_samples_are_paced_on_the_tasks_clock_and_never_early(rate, realtime_process):
    srv = NidaqHilServer(from_catalogue("example-servo-40"), SignalRange(), load_rig(RIG))
    port = srv.start()
    try:
        n = round(0.4 * rate)
        t0, t1 = _acquire(f"127.0.0.1:{port}", n, rate)
        s = srv.stats()
    finally:
        srv.close()
    # the last sample is due (n−1)/rate after the task's start: a read that returned it
    # sooner would have had samples before the task's clock made them (the 1e-4 s: the
    # client took t0 just before StartTask, so the server's start is later, not sooner)
    assert t1 - t0 >= (n - 1) / rate - 1e-4
    late = s["lateness"]
    assert late["samples"] == s["samples_served"] == n
    assert late["early"] == 0  # no sample readable before it was due
    assert late["max_ms"] >= late["p999_ms"] >= late["p99_ms"] >= late["p50_ms"] >= 0
    # readable at the latest when the client had it, and due no sooner than the task
    # started (after t0): no sample's lateness exceeds t1 − t0 (the maximum is kept
    # exactly; 1 µs for the float arithmetic)
    assert late["max_ms"] * 1e-3 <= (t1 - t0) + 1e-6
    assert 0 <= late["within_period"] <= 1 and late["blocks"] >= 1
    assert s["kernel"] in ("c", "numba")


def _serve_ui(stats: Path, *extra: str) -> tuple[subprocess.Popen, int, int]:
    """``bench twin serve … --ui`` on a pseudo-terminal, as an operator runs it: (process,
    the terminal's master side, the port from its --json line)."""
    master, slave = pty.openpty()
    env = {**os.environ, "TERM": "xterm-256color", "COLUMNS": "120", "LINES": "40"}
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "bench.cli", "twin", "serve", "example-servo-40", *extra),
            *("--port", "0", "--json", "--ui", "--stats", str(stats)),
        ],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        cwd=ROOT,
        env=env,
        start_new_session=True,
    )
    os.close(slave)
    seen, deadline = b"", time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        m = re.search(rb'\{"listening": true[^}]*"port": (\d+)[^}]*\}', seen)
        if m:
            return proc, master, int(m.group(1))
        if select.select([master], [], [], 0.2)[0]:
            seen += os.read(master, 65536)
    proc.kill()
    raise AssertionError(f"the console did not listen: {seen[-2000:]!r}")


def _end(proc: subprocess.Popen, master: int, timeout: float = 30.0) -> int | None:
    """Wait for the process to end, draining its terminal; its exit code (None: it did
    not end in time)."""
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        if select.select([master], [], [], 0.2)[0]:
            try:
                os.read(master, 65536)
            except OSError:  # the terminal's other side has closed
                time.sleep(0.1)
    return proc.poll()


@pytest.mark.realtime
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_the_ni_server_under_its_console_ends_on_a_stop_signal_with_its_stats(sig, tmp_path):
    stats = tmp_path / "stats.json"
    proc, master, port = _serve_ui(stats, "--protocol", "nidaqmx", "--rig", str(RIG))
    try:
        _acquire(f"127.0.0.1:{port}", 200, 1000.0)
        proc.send_signal(sig)
        code = _end(proc, master)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        os.close(master)
    assert code == 0
    s = json.loads(stats.read_text())
    assert s["ended_by"] == sig.name and s["protocol"] == "nidaqmx"
    assert s["samples_served"] == 200 and s["lateness"]["samples"] == 200
    assert s["rpcs"]["ReadAnalogF64"] >= 1 and s["loop"]["wakes"] > 0


@pytest.mark.realtime
def test_the_can_server_under_its_console_ends_on_sigterm_with_its_stats(tmp_path):
    stats = tmp_path / "stats.json"
    proc, master, _ = _serve_ui(stats)
    try:
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        code = _end(proc, master)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        os.close(master)
    assert code == 0
    s = json.loads(stats.read_text())
    assert s["ended_by"] == "SIGTERM" and s["protocol"] == "socketcand"
