"""FMU speed: steps per second of the exported FMU's binary against the numba kernel.

    python benchmarks/fmu_speed.py [--json] [--valve ID] [--fmi 2|3] [--seconds S]

The FMU runs in ``fmu_driver`` (twin/fmu/tools/fmu_driver.c: C, dlopen, no Python in the
process), the numba kernel in this process, both pinned to the same core, on the
scenario of benchmarks/twin_speed.py (a ±100 % 2 Hz sine, flow circuit, 70 bar), for
``--seconds`` of simulated time at 100 µs; throughput is CPU time (best of 3), so what
the other processes of a shared machine take is not counted against either.

- ``fmu_steps_per_s``: one doStep per 100 µs step, the command set before it and the
  five outputs read after (a HiL loop); ``numba_steps_per_s``: ``Twin.advance`` over the
  same samples, a row of outputs every step. ``ratio`` = the first over the second
  (goal ≥ 3).
- ``fmu_steps_per_s_long_dostep``: the same simulated time in one doStep at a constant
  command; ``numba_steps_per_s_long``: one ``advance`` at that command, no outputs kept;
  ``ratio_long``.
- ``dostep_worst_us``, ``dostep_p999_us``, ``dostep_p50_us``: wall-clock time of one
  100 µs doStep with its set and get, over all runs — the figure for a 100 µs real-time
  budget (the worst includes whatever preempted the process; on a real-time target it
  is the p99.9 that the FMU itself costs).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from core.channels import Circuit
from devices.rig import default_sensors
from twin.catalogue import from_catalogue
from twin.fmu import export_valve
from twin.fmu.driver import build_driver, run_driver, unpack_binary
from twin.solver import Twin

STEP = 100e-6
RUNS = 3


def numba_steps_per_s(valve, seconds: float) -> tuple[float, float]:
    """(steps/s with outputs every step on the sine, steps/s of one run at constant
    command), CPU time, best of RUNS."""
    tw = Twin(valve, Circuit.FLOW, step_s=STEP)
    tw.reset(0.0, 70e5)
    n = round(seconds / STEP)
    u = np.sin(2 * np.pi * 2.0 * (np.arange(n) + 1) * STEP)
    const = np.full(n, 0.5)
    tw.advance(u[:1000], 70e5)  # compiled and warm
    best, best_long = np.inf, np.inf
    for _ in range(RUNS):
        t0 = time.thread_time()
        tw.advance(u, 70e5, decim=1)
        best = min(best, time.thread_time() - t0)
        t0 = time.thread_time()
        tw.advance(const, 70e5, decim=n)
        best_long = min(best_long, time.thread_time() - t0)
    return n / best, n / best_long


def fmu_figures(fmu: Path, seconds: float, work: Path) -> dict:
    """The driver's figures, best of RUNS for throughput, worst of all for the step time."""
    driver = build_driver(work / "fmu_driver")
    binary = unpack_binary(fmu, work)
    runs = [run_driver(driver, binary, "bench", seconds, STEP * 1e6) for _ in range(RUNS)]
    return {
        "fmu_steps_per_s": max(r["steps_per_s"] for r in runs),
        "fmu_steps_per_s_long_dostep": max(r["steps_per_s_long_dostep"] for r in runs),
        "dostep_worst_us": max(r["dostep_worst_us"] for r in runs),
        "dostep_p999_us": max(r["dostep_p999_us"] for r in runs),
        "dostep_p50_us": min(r["dostep_p50_us"] for r in runs),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--valve", default="example-servo-40")
    ap.add_argument("--fmi", type=int, choices=(2, 3), default=2)
    ap.add_argument(
        "--seconds",
        type=float,
        default=20.0,
        help="simulated time per run (at most 100: the long doStep is one call)",
    )
    a = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):  # one core, the same for both (the driver inherits it)
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    valve = from_catalogue(a.valve)
    with tempfile.TemporaryDirectory(prefix="fmu-speed-") as tmp:
        work = Path(tmp)
        fmu = work / f"{a.valve}.fmu"
        export_valve(a.valve, fmu, sensors=default_sensors(), fmi=a.fmi)
        result = {"valve": a.valve, "fmi": f"{a.fmi}.0", "step_us": STEP * 1e6}
        result |= fmu_figures(fmu, a.seconds, work)
    numba, numba_long = numba_steps_per_s(valve, a.seconds)
    result |= {
        "numba_steps_per_s": numba,
        "numba_steps_per_s_long": numba_long,
        "ratio": result["fmu_steps_per_s"] / numba,
        "ratio_long": result["fmu_steps_per_s_long_dostep"] / numba_long,
        "realtime_factor_at_100us": result["fmu_steps_per_s"] * STEP,
    }
    if a.json:
        print(json.dumps(result, indent=1))
    else:
        for k, v in result.items():
            print(f"{k:30s} {v:,.3f}" if isinstance(v, float) else f"{k:30s} {v}")


if __name__ == "__main__":
    main()
