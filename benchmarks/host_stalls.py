"""The host's own stalls, against the 100 ms heartbeat: how often this machine stops
running a process at all, whatever the process does.

    python benchmarks/host_stalls.py [--json] [--seconds S]

A loop that sleeps 5 ms and reads the kernel's per-CPU steal time (``/proc/stat``, the
time the hypervisor ran something else on a virtual CPU, in 10 ms ticks): ``stalls`` the
wake-ups more than 40 ms late (``stall_max_ms`` the worst), ``steal_jumps`` the reads in
which one CPU's steal grew by 30 ms or more (``steal_ms`` their sum). On a VM whose
virtual CPUs the host throttles in 100 ms periods, each jump is one CPU frozen for 100 ms —
whatever runs there (the served twin's heartbeat, the bench's CAN receiver) misses the
100 ms limit whatever its own code does. Linux only.
"""

from __future__ import annotations

import argparse
import json
import time


def _steal() -> list[int]:
    """Each CPU's steal time [ticks of 10 ms]."""
    with open("/proc/stat") as f:
        rows = [line.split() for line in f if line.startswith("cpu") and line[3].isdigit()]
    return [int(r[8]) for r in rows]


def measure(seconds: float) -> dict[str, float]:
    prev, last, t0 = _steal(), time.monotonic(), time.monotonic()
    stalls, stall_max, jumps, steal = 0, 0.0, 0, 0
    while time.monotonic() - t0 < seconds:
        time.sleep(0.005)
        now, cur = time.monotonic(), _steal()
        late = now - last
        stall_max = max(stall_max, late)
        stalls += late > 0.04
        grew = [c - p for c, p in zip(cur, prev, strict=True)]
        jumps += sum(g >= 3 for g in grew)
        steal += sum(g for g in grew if g >= 3)
        prev, last = cur, now
    return {
        "seconds": seconds,
        "stalls": stalls,
        "stall_max_ms": stall_max * 1e3,
        "steal_jumps": jumps,
        "steal_ms": steal * 10.0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    doc = measure(args.seconds)
    if args.json:
        print(json.dumps(doc))
    else:
        for k, v in doc.items():
            print(f"{k:>14}: {v:g}")


if __name__ == "__main__":
    main()
