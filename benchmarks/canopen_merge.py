"""What joining a digital valve's answers onto the DAQ's samples costs the bench, per chunk
(docs/canopen.md, "Timing"): ``CanopenRig._spool`` — the monotone cubic (PCHIP) through
the valve's TPDOs around a chunk, evaluated at the chunk's DAQ instants — against the
straight lines (``np.interp``) it replaced, on a 50 ms chunk of the DAQ at ``--rate``
with the valve answering every ``--sync-ms`` (its answers jittered by ±0.3 ms, as the
served node's are). Both are in the acquisition's own thread: the figure is how much of
each chunk's 50 ms the join takes.

    python benchmarks/canopen_merge.py [--rate HZ] [--sync-ms MS] [--chunks N] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CHUNK_S = 0.05


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=10_000.0, help="the DAQ's rate [Hz]")
    ap.add_argument("--sync-ms", type=float, default=2.0)
    ap.add_argument("--chunks", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from devices.canopen.driver import CanopenRig

    rng = np.random.default_rng(1)
    period = args.sync_ms / 1e3
    total_s = args.chunks * CHUNK_S
    ta = np.arange(0.0, total_s + period, period) + rng.uniform(-3e-4, 3e-4, 1)
    ta = np.sort(ta + rng.uniform(-3e-4, 3e-4, ta.size))
    counts = [int(c) for c in 8192 * np.sin(2 * np.pi * 85.0 * ta)]
    per = round(CHUNK_S * args.rate)
    CanopenRig._spool(np.arange(per) / args.rate, ta, counts)  # scipy loaded, not timed
    timings: dict[str, list[float]] = {"pchip": [], "linear": []}
    y = np.asarray(counts, float)
    for k in range(args.chunks):
        t = (k * per + np.arange(per)) / args.rate
        t0 = time.perf_counter()
        CanopenRig._spool(t, ta, counts)
        t1 = time.perf_counter()
        lo, hi = np.searchsorted(ta, [t[0], t[-1]])
        np.interp(t, ta[max(0, lo - 3) : hi + 3], y[max(0, lo - 3) : hi + 3])
        t2 = time.perf_counter()
        timings["pchip"].append(t1 - t0)
        timings["linear"].append(t2 - t1)
    doc: dict[str, object] = {
        "rate_hz": args.rate,
        "sync_ms": args.sync_ms,
        "chunk_ms": CHUNK_S * 1e3,
        "chunks": args.chunks,
    }
    for name, xs in timings.items():
        a = np.asarray(xs) * 1e6
        doc[name] = {
            "p50_us": float(np.percentile(a, 50)),
            "p99_us": float(np.percentile(a, 99)),
            "share_of_chunk_pct": float(np.percentile(a, 50) / (CHUNK_S * 1e6) * 100),
        }
    doc["ratio_p50"] = float(
        np.percentile(timings["pchip"], 50) / np.percentile(timings["linear"], 50)
    )
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        for name in timings:
            d = doc[name]
            assert isinstance(d, dict)
            print(
                f"{name:7s} p50 {d['p50_us']:8.1f} µs  p99 {d['p99_us']:8.1f} µs  "
                f"({d['share_of_chunk_pct']:.2f} % of a {CHUNK_S * 1e3:.0f} ms chunk)"
            )
        print(f"ratio (p50): {doc['ratio_p50']:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
