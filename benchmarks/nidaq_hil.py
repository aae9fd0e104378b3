"""NI-DAQmx hardware in the loop: the bench's NI driver (real nidaqmx gRPC client) against
``bench twin serve --protocol nidaqmx`` in its own process on loopback.

    python benchmarks/nidaq_hil.py [--json] [--seconds 5] [--no-acceptance]
                                   [--realtime-priority] [--cpu N] [--lock-memory]

A fresh server for each phase (its ``--stats`` are the phase's own; the real-time
options go to it):

- ``read_p50_ms`` / ``read_p99_ms``: an on-demand ``read()`` of every wired channel (a
  task made, 8 AI channels added, one sample read, the task cleared: ~12 RPCs), 200 times;
- per rate (1 kHz and 20 kHz), a ``--seconds`` acquisition of every channel in 50 ms
  chunks:

  - ``served``: the server's own figure, its ``--stats`` ``lateness``
    (devices/lateness.py): sample j is due at the task's start + j/rate, readable once
    pushed into the task's buffer; p50/p99/p99.9/max [ms], ``within_period`` the share
    readable within one period of the loop (max(1/rate, 1 ms): at 1 kHz, every sample
    is its own block, so that is the single-point figure: answered within one sample
    period), the kernel (c or numba), and the loop's wake lateness;
  - ``pacing_p50_ms`` / ``_p99_ms`` / ``_max_ms``: as the client sees it, how late each
    50 ms chunk's last sample became readable against the wall clock of the sample
    clock (the first chunk sets the start; 0 = the chunks keep the clock's pace);
  - ``server_cpu_pct`` and ``client_cpu_pct`` of one core over the acquisition;
  - the machine while it ran: ``load_avg`` (1 min) before and after, ``steal_ms`` (CPU
    time the hypervisor took from this VM's CPUs, /proc/stat) and the cgroup's CPU
    throttling (``cpu.stat`` nr_throttled, throttled_ms; quota from ``cpu.max`` or
    ``cpu.cfs_quota_us``);
- ``acceptance_wall_s``: ``bench run tests/data/nidaq_acceptance.yaml --device nidaq``
  (every procedure, 35 s of acquisitions) against the served twin, and
  ``acceptance_acquisition_s``, the acquisitions' own duration.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "rigs" / "ni-example.yaml"
sys.path.insert(0, str(ROOT))

from devices.base import Circuit  # noqa: E402
from devices.nidaq.driver import NidaqDevice  # noqa: E402
from devices.rigfile import load_rig  # noqa: E402
from devices.waveforms import Sine  # noqa: E402


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def serve(stats: Path, extra: list[str]) -> tuple[subprocess.Popen, int]:
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench.cli",
            "twin",
            "serve",
            "example-servo-40",
            "--protocol",
            "nidaqmx",
            "--rig",
            str(RIG),
            "--port",
            "0",
            "--json",
            "--stats",
            str(stats),
            *extra,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    return server, json.loads(server.stdout.readline())["port"]


def stop(server: subprocess.Popen, stats: Path) -> dict:
    server.send_signal(signal.SIGTERM)
    server.wait(20)
    return json.loads(stats.read_text()) if stats.exists() else {}


def steal_ms() -> float:
    """CPU time stolen by the hypervisor from this machine's CPUs so far [ms]."""
    fields = Path("/proc/stat").read_text().splitlines()[0].split()
    return int(fields[8]) * 1e3 / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0


def cgroup_cpu() -> dict[str, object]:
    """The cgroup's CPU quota and throttling counters (v2 cpu.max/cpu.stat, else v1)."""
    out: dict[str, object] = {}
    for base in (Path("/sys/fs/cgroup"), Path("/sys/fs/cgroup/cpu")):
        stat = base / "cpu.stat"
        if not stat.exists() or "nr_throttled" not in stat.read_text():
            continue
        kv = dict(line.split() for line in stat.read_text().splitlines() if line.strip())
        out["nr_throttled"] = int(kv.get("nr_throttled", 0))
        usec = kv.get("throttled_usec")
        out["throttled_ms"] = int(usec) / 1e3 if usec else int(kv.get("throttled_time", 0)) / 1e6
        if (base / "cpu.max").exists():
            out["quota"] = (base / "cpu.max").read_text().strip()
        elif (base / "cpu.cfs_quota_us").exists():
            q = (base / "cpu.cfs_quota_us").read_text().strip()
            out["quota"] = f"{q} {(base / 'cpu.cfs_period_us').read_text().strip()}"
        break
    return out


def machine(before: dict, after: dict) -> dict[str, object]:
    d: dict[str, object] = {
        "load_avg": [before["load"], after["load"]],
        "steal_ms": after["steal"] - before["steal"],
    }
    b, a = before["cgroup"], after["cgroup"]
    if a:
        d["cgroup_quota"] = a.get("quota")
        d["cgroup_nr_throttled"] = int(a["nr_throttled"]) - int(b.get("nr_throttled", 0))  # type: ignore[call-overload]
        d["cgroup_throttled_ms"] = float(a["throttled_ms"]) - float(b.get("throttled_ms", 0))  # type: ignore[arg-type]
    return d


def snapshot() -> dict:
    return {"load": os.getloadavg()[0], "steal": steal_ms(), "cgroup": cgroup_cpu()}


def paced(dev: NidaqDevice, server_pid: int, rate: float, seconds: float) -> dict[str, Any]:
    wave = Sine(0.2, 5.0, periods=round(5.0 * seconds))
    late, n = [], 0
    c0, s0, w0 = os.times(), cpu_s(server_pid), time.monotonic()
    for chunk in dev.acquire(wave, rate):
        now = time.monotonic()
        late.append(now - (chunk.index + len(chunk) - 1) / rate)
        n += len(chunk)
    wall = time.monotonic() - w0
    c1, s1 = os.times(), cpu_s(server_pid)
    lag = np.array(late) - min(late)  # against the start the earliest chunk implies
    return {
        "samples": n,
        "wall_s": wall,
        "pacing_p50_ms": float(np.percentile(lag, 50) * 1e3),
        "pacing_p99_ms": float(np.percentile(lag, 99) * 1e3),
        "pacing_max_ms": float(lag.max() * 1e3),
        "server_cpu_pct": 100 * (s1 - s0) / wall,
        "client_cpu_pct": 100 * ((c1.user - c0.user) + (c1.system - c0.system)) / wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--no-acceptance", action="store_true")
    ap.add_argument("--realtime-priority", action="store_true")
    ap.add_argument("--lock-memory", action="store_true")
    ap.add_argument("--cpu", type=int)
    a = ap.parse_args()
    extra = [
        *(["--realtime-priority"] if a.realtime_priority else []),
        *(["--lock-memory"] if a.lock_memory else []),
        *(["--cpu", str(a.cpu)] if a.cpu is not None else []),
    ]
    tmp = Path(os.environ.get("TMPDIR", "/tmp"))
    stats = tmp / f"nidaq_hil_stats_{os.getpid()}.json"
    result: dict[str, object] = {"server_options": extra}
    for phase in ("reads", 1000.0, 20_000.0):
        stats.unlink(missing_ok=True)
        server, port = serve(stats, extra)
        try:
            dev = NidaqDevice(load_rig(RIG), grpc_address=f"127.0.0.1:{port}")
            with dev:
                dev.configure(Circuit.FLOW, 70)
                if phase == "reads":
                    reads = []
                    for _ in range(200):
                        t0 = time.perf_counter()
                        dev.read()
                        reads.append(time.perf_counter() - t0)
                    result["read_p50_ms"] = float(np.percentile(reads, 50) * 1e3)
                    result["read_p99_ms"] = float(np.percentile(reads, 99) * 1e3)
                    continue
                before = snapshot()
                r = paced(dev, server.pid, float(phase), a.seconds)
                after = snapshot()
        finally:
            doc = stop(server, stats)
        if phase != "reads":
            r["served"] = {
                **doc.get("lateness", {}),
                "kernel": doc.get("kernel"),
                "wake_p99_ms": doc.get("loop", {}).get("p99_ms"),
                "wake_overruns": doc.get("loop", {}).get("overruns"),
            }
            r["machine"] = machine(before, after)
            result[f"rate_{phase:g}_hz"] = r
    stats.unlink(missing_ok=True)
    if not a.no_acceptance:
        from bench.recipe import load_recipe

        server, port = serve(stats, extra)
        try:
            recipe = ROOT / "tests" / "data" / "nidaq_acceptance.yaml"
            t0 = time.monotonic()
            r = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "bench.cli",
                    "run",
                    str(recipe),
                    "--device",
                    "nidaq",
                    "--rig",
                    str(RIG),
                    "--nidaq-grpc",
                    f"127.0.0.1:{port}",
                    "--json",
                    "--out",
                    str(tmp / "nidaq_hil_runs"),
                ],
                cwd=ROOT,
                capture_output=True,
                text=True,
            )
            result["acceptance_wall_s"] = time.monotonic() - t0
            result["acceptance_acquisition_s"] = load_recipe(recipe).duration_s
            result["acceptance_status"] = json.loads(r.stdout).get("status")
        finally:
            result["acceptance_served"] = stop(server, stats).get("lateness")
            stats.unlink(missing_ok=True)
    if a.json:
        print(json.dumps(result, indent=1))
        return
    _print(result, "")


def _print(d: dict, indent: str) -> None:
    for k, v in d.items():
        if isinstance(v, dict):
            print(f"{indent}{k}")
            _print(v, indent + "  ")
        elif isinstance(v, float):
            print(f"{indent}{k:26s} {v:10.3f}")
        else:
            print(f"{indent}{k:26s} {v}")


if __name__ == "__main__":
    main()
