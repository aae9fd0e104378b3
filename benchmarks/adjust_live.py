"""Adjustment mode: the cost of a live reading and what the operator sees of it.

    python benchmarks/adjust_live.py [--json] [--valve ID] [--seconds S]

- ``evaluate_ms``: one period's evaluation (the flow procedure's, 500 samples), median of
  20; ``type_b_ms``: the transducers' part of U (the GUM's Type B inputs), once.
- on the embedded twin paced to the wall clock (null bias 1.2 %, moved to 0.2 % from
  another thread half-way): ``readings_per_s`` over the stream, ``follow_s`` the time
  from the move to the first reading within its U of the new null — on the twin's clock
  (``follow_device_s``) and the wall clock (``follow_wall_s``), and the readings' wall
  lateness behind the twin's clock relative to the first reading (``lag_wall_s``, max).
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time
from pathlib import Path

import numpy as np

from bench.adjust import AdjustSession, flow_step, windows_of
from bench.device_setup import make_device
from bench.recipe import load_recipe
from core.channels import Circuit
from devices.base import record
from devices.twin import TwinDevice
from procedures.null_adjust import Excitation, evaluate, type_b
from twin.catalogue import from_catalogue
from twin.truth import null_crossing_pct

ROOT = Path(__file__).resolve().parents[1]


def costs(valve: str) -> dict[str, float]:
    recipe = load_recipe(ROOT / "recipes" / "flow.yaml", valve, {})
    exc = Excitation()
    dev = TwinDevice(from_catalogue(valve).replace(null_bias_pct=1.2), recipe.rig)
    dev.open()
    dev.configure(Circuit.FLOW, exc.supply_bar)
    rec = record(dev, exc.waveform(3), exc.sample_rate_hz)
    rec.device = dev.describe()
    t0 = exc.approach_s + 0.3
    win = rec.where((rec.t >= t0) & (rec.t < t0 + exc.period_s))
    evaluate(win, exc, recipe.info)  # imports and caches
    times = []
    for _ in range(20):
        s = time.perf_counter()
        figs = evaluate(win, exc, recipe.info)
        times.append(time.perf_counter() - s)
    s = time.perf_counter()
    type_b(win, exc, recipe.info, figs, recipe.rig.sensors, recipe.rig.command)
    return {
        "evaluate_ms": float(np.median(times)) * 1e3,
        "type_b_ms": (time.perf_counter() - s) * 1e3,
    }


def live(valve: str, seconds: float) -> dict[str, float | None]:
    recipe = load_recipe(ROOT / "recipes" / "flow.yaml", valve, {"null_bias_pct": 1.2})
    dev = make_device(recipe, "twin", realtime=True)
    got: list[tuple[float, float, object]] = []
    session = AdjustSession(
        dev,
        recipe.info,
        Excitation(),
        windows_of(flow_step(recipe).limits),
        sensors=recipe.rig.sensors,
        on_reading=lambda r: got.append((time.monotonic(), dev.time_s, r)),
    )
    moved: list[tuple[float, float]] = []

    def technician() -> None:
        time.sleep(seconds / 2)
        moved.append((time.monotonic(), dev.time_s))
        dev.set_valve(dev.valve.replace(null_bias_pct=0.2))

    threading.Thread(target=technician, daemon=True).start()
    session.run(seconds)
    truth = null_crossing_pct(from_catalogue(valve).replace(null_bias_pct=0.2), 70.0)
    wall0, dev0 = moved[0]
    follow = [
        (w - wall0, d - dev0)
        for w, d, r in got
        if d > dev0 and abs(r.values["null_bias_pct"] - truth) <= r.u["null_bias_pct"]  # type: ignore[attr-defined]
    ]
    ts = [r.t for _, _, r in got]  # type: ignore[attr-defined]
    start_wall = got[0][0] - got[0][1]
    return {
        "readings": len(got),
        "readings_per_s": (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 else math.nan,
        "follow_device_s": follow[0][1] if follow else None,
        "follow_wall_s": follow[0][0] if follow else None,
        "lag_wall_s": max((w - start_wall) - d for w, d, _ in got),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--valve", default="example-servo-40")
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    doc = {"valve": args.valve, **costs(args.valve), **live(args.valve, args.seconds)}
    if args.json:
        print(json.dumps(doc))
    else:
        for k, v in doc.items():
            print(f"{k:>18}: {v:.4g}" if isinstance(v, float) else f"{k:>18}: {v}")


if __name__ == "__main__":
    main()
