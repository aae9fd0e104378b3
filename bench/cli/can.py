"""``bench can monitor``: live frames decoded with the rig's DBC."""

from __future__ import annotations

import argparse
from typing import Any

from rich.table import Table

from .common import (
    EXIT_OK,
    UsageError,
    add_can_args,
    add_json,
    can_options,
    emit_json,
    err,
    out,
    parse_sets,
)


def cmd_can_monitor(args: argparse.Namespace) -> int:
    import time as _t
    from collections import Counter

    import can
    from rich.live import Live

    from devices.can.bus import bus_kwargs
    from devices.can.protocol import decode

    opts = can_options(args)
    kw = bus_kwargs(opts["interface"], opts["channel"], opts["options"])
    bus = can.Bus(**kw)
    counts: Counter[str] = Counter()
    latest: dict[str, dict[str, Any]] = {}
    t0 = _t.monotonic()

    def table() -> Table:
        dt = max(_t.monotonic() - t0, 1e-9)
        t = Table(title=f"CAN monitor — {kw}")
        for c in ("message", "frames", "per s", "latest"):
            t.add_column(c)
        for name in sorted(counts):
            sig = latest.get(name, {})
            text = "  ".join(
                f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in sig.items()
            )
            t.add_row(name, str(counts[name]), f"{counts[name] / dt:.0f}", text)
        return t

    try:
        with Live(table(), console=err if args.json else out, refresh_per_second=4) as live:
            while args.seconds is None or _t.monotonic() - t0 < args.seconds:
                msg = bus.recv(timeout=0.1)
                if msg is None:
                    continue
                try:
                    name, sig = decode(msg)
                except Exception:
                    name, sig = (f"unknown 0x{msg.arbitration_id:X}", {})
                counts[name] += 1
                latest[name] = sig
                if counts.total() % 200 == 0:
                    live.update(table())
            live.update(table())
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    if args.json:
        emit_json({"seconds": _t.monotonic() - t0, "frames": dict(counts)})
    return EXIT_OK


def cmd_can_adjust(args: argparse.Namespace) -> int:
    """The served twin's adjust channel: one TWIN_ADJUST frame per ``KEY=VALUE``, every
    one checked before any is sent (exit 2)."""
    import can

    from devices.can.bus import bus_kwargs
    from devices.can.protocol import adjust_frame

    frames = []
    for key, value in parse_sets(args.settings, "bench can adjust").items():
        try:
            frames.append((key, value, adjust_frame(key, value)))
        except ValueError as e:
            raise UsageError(f"bench can adjust {key}={value!r}: {e}") from None
    opts = can_options(args)
    bus = can.Bus(**bus_kwargs(opts["interface"], opts["channel"], opts["options"]))
    try:
        for _, _, frame in frames:
            bus.send(frame)
    finally:
        bus.shutdown()
    sent = {k: v for k, v, _ in frames}
    if args.json:
        emit_json({"sent": sent})
    else:
        out.print("sent " + ", ".join(f"{k} = {v:g}" for k, v in sent.items()))
    return EXIT_OK


def register(sub: Any) -> None:
    cn = sub.add_parser("can", help="CAN tools")
    csub = cn.add_subparsers(dest="can_command", required=True)
    mon = csub.add_parser("monitor", help="decode live frames with the rig's DBC")
    add_can_args(mon)
    mon.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C)")
    add_json(mon)
    mon.set_defaults(func=cmd_can_monitor)
    adj = csub.add_parser(
        "adjust",
        help="set parameters of the served twin live over its adjust channel (TWIN_ADJUST, "
        "HiL only), e.g. null_bias_pct=0.2",
    )
    adj.add_argument("settings", nargs="+", metavar="KEY=VALUE")
    add_can_args(adj)
    add_json(adj)
    adj.set_defaults(func=cmd_can_adjust)
