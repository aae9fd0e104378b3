"""PDO timing of the twin's CiA 408 node over socketcand (docs/canopen.md, "Timing"):
``bench twin serve VALVE --protocol canopen`` in its own process, the ``canopen``
client here.

- SYNC → TPDO: the time from sending a SYNC to receiving the TPDO it triggers (the
  bus's round trip through both processes; the node samples the actual value then);
- setpoint → actual: RPDO steps of the setpoint (0 → +50 %, back to 0), SYNC every
  ``--sync-ms``; the time from sending the RPDO to the arrival of the first TPDO that
  shows the actual value past half the step; minus the same time of the embedded twin
  (its own spool dynamics, no bus): what the bus, the SYNC sampling (up to one period)
  and the real-time loops add.

``python benchmarks/canopen_latency.py [--valve V] [--n N] [--steps N] [--json]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def serve(valve: str) -> tuple[subprocess.Popen, dict]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.cli", "twin", "serve", valve, "--protocol", "canopen",
         "--port", "0", "--json"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    line = proc.stdout.readline() if proc.stdout else ""
    if not line:
        raise RuntimeError("bench twin serve --protocol canopen did not start")
    return proc, json.loads(line)


def twin_half_time_s(valve: str, step: float) -> float:
    """The embedded twin's time from a command step to the spool past half of it [s]."""
    from core.signals import SignalRange
    from devices.twin import TwinDevice
    from twin.catalogue import from_catalogue
    from twin.valvefile import load_valve

    vf = load_valve(valve)
    dev = TwinDevice(from_catalogue(valve), signal=SignalRange.from_dict(vf.signal))
    dev.open()
    dev.set_valve_setpoint(0.0)
    dev.idle(0.2)
    dev.set_valve_setpoint(step)
    dt, t = 1e-4, 0.0
    while dev.read().values["spool"] < step / 2 and t < 1.0:
        dev.idle(dt)
        t += dt
    dev.close()
    return t


def pct(x: list[float]) -> dict[str, float]:
    a = np.asarray(x) * 1e3
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--valve", default="example-servo-40")
    ap.add_argument("--n", type=int, default=1000, help="SYNCs for the round trip")
    ap.add_argument("--steps", type=int, default=20, help="setpoint steps")
    ap.add_argument("--sync-ms", type=float, default=1.0)
    ap.add_argument(
        "--no-tcp-tune", action="store_true", help="the client without TCP_NODELAY (Nagle on)"
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    import canopen

    from devices.canopen import profile as p

    proc, doc = serve(args.valve)
    try:
        net = canopen.Network()
        net.connect(
            interface="socketcand",
            host=doc["host"],
            port=doc["port"],
            channel="can0",
            tcp_tune=not args.no_tcp_tune,
        )
        node = canopen.RemoteNode(doc["node_id"], doc["eds"])
        net.add_node(node)
        node.nmt.wait_for_heartbeat(5)
        node.tpdo.read()
        node.rpdo.read()
        node.nmt.state = "OPERATIONAL"
        for word in (p.BIT_D, p.BIT_D | p.BIT_H, p.BIT_D | p.BIT_H | p.BIT_M):
            node.sdo[p.CONTROL_WORD].raw = word
        tx, rx = node.tpdo[1], node.rpdo[1]
        round_trip = []
        for _ in range(args.n):
            t0 = time.monotonic()
            net.sync.transmit()
            if tx.wait_for_reception(0.5):
                round_trip.append(time.monotonic() - t0)
            time.sleep(args.sync_ms / 1e3)
        step = 0.5
        half = []
        for k in range(2 * args.steps):
            target = step if k % 2 == 0 else 0.0
            start = int(tx[0].raw) / p.FULL_SCALE
            rx[0].raw = p.to_counts(target)
            t0 = time.monotonic()
            stamps = [v for v in rx.map if v.index == p.TIME_STAMP]
            for v in stamps:  # the master's stamp, as the bench's driver sends it
                v.raw = int(t0 * 1e6) & 0xFFFFFFFF
            rx.transmit()
            while time.monotonic() - t0 < 1.0:
                net.sync.transmit()
                if tx.wait_for_reception(0.5):
                    v = int(tx[0].raw) / p.FULL_SCALE
                    if abs(v - start) >= abs(target - start) / 2:
                        half.append(time.monotonic() - t0)  # the TPDO's arrival
                        break
                time.sleep(args.sync_ms / 1e3)
            time.sleep(0.1)
        net.disconnect()
    finally:
        proc.terminate()
        proc.wait(20)
    twin_s = twin_half_time_s(args.valve, step)
    result = {
        "valve": args.valve,
        "sync_ms": args.sync_ms,
        "tcp_tune": not args.no_tcp_tune,
        "sync_to_tpdo": pct(round_trip),
        "setpoint_to_half_step": pct(half),
        "twin_half_step_ms": twin_s * 1e3,
        "added_by_bus_p50_ms": float(np.percentile(half, 50) * 1e3 - twin_s * 1e3),
    }
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
