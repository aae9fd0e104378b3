"""``bench twin serve VALVE --protocol canopen [--rig FILE] [--node-id N]``: the twin as a
CiA 408 valve over CANopen (socketcand, channel can0), and with a rig file the rig's DAQ
from the same twin (devices/hil/canopen_server.py, docs/canopen.md)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from .common import EXIT_OK, UsageError, err


def serve_canopen(args: argparse.Namespace, vf: Any, params: Any) -> int:
    """Serve until Ctrl-C (or ``--seconds``); ``--json`` prints one line once listening
    (protocol, host, port, node id, the EDS's path, and the DAQ's server with ``--rig``);
    ``--ui`` runs the twin console on the node; ``--stats`` writes the node's counters
    and loop health at exit."""
    from core.signals import SignalRange
    from devices.canopen.profile import Identity
    from devices.hil.canopen_server import CanopenHilServer
    from devices.hil.process import realtime_process
    from devices.rigfile import load_rig, rig_path

    check_args(args)
    node_id = 1 if args.node_id is None else args.node_id
    faults = parse_faults(args.fault)
    path = rig_path(args.rig)
    rig = load_rig(path) if path else None
    signal = SignalRange.from_dict(vf.signal)
    identity = Identity.of(vf, serial=args.serial_number)
    daq: Any = None
    try:
        if rig is not None:
            from devices.hil.canopen_rig import rig_server

            daq = rig_server(rig, params, signal, vf, args, faults)
        hil = CanopenHilServer(
            params,
            signal,
            identity,
            manufacturer=vf.manufacturer,
            model=vf.model,
            node_id=node_id,
            host=args.host,
            port=args.port,
            allow_remote=args.allow_remote,
            eds_path=Path(args.eds) if args.eds else None,
            faults=faults,
            device=daq.device if daq is not None else None,
        )
    except ValueError as e:  # a non-loopback address without --allow-remote
        raise UsageError(str(e)) from None
    from .serving import StopSignals, write_stats

    ended_by = "seconds"
    with realtime_process(), StopSignals() as signals:
        try:
            daq_port = daq.start() if daq is not None else None
            port = hil.start()
        except OSError as e:
            if daq is not None:
                daq.close()
            raise UsageError(str(e)) from None
        doc: dict[str, Any] = {
            "listening": True,
            "protocol": "canopen",
            "host": args.host,
            "port": port,
            "node_id": node_id,
            "eds": str(hil.eds),
            "channel": "can0",
            "valve": vf.id,
        }
        if daq is not None:
            assert rig is not None
            doc["daq"] = {"kind": rig.daq_kind, "host": args.host, "port": daq_port}
        if args.json:
            sys.stdout.write(json.dumps(doc) + "\n")
            sys.stdout.flush()
        else:
            also = f"; the rig's DAQ ({rig.daq_kind}) on port {daq_port}" if rig else ""
            err.print(
                f"twin of {vf.id} serving CiA 408 node {node_id} (CANopen over socketcand) on "
                f"{args.host}:{port}, channel can0, EDS {hil.eds}{also} — "
                f"{'ctrl+q' if args.ui else 'Ctrl-C'} to stop",
                soft_wrap=True,
            )
        try:
            ended_by = signals.serve(
                args.ui,
                hil.console_view(daq),
                hil.server,
                f"twin console — {vf.id} as CiA 408 node {node_id} on {args.host}:{port}",
                args.seconds,
            )
        finally:
            try:
                hil.close()
                if daq is not None:
                    daq.close()
            finally:
                stats = hil.stats()
                if daq is not None:
                    stats["daq"] = daq.stats()
                write_stats(args.stats, ended_by, stats)
    return EXIT_OK


def check_args(args: argparse.Namespace) -> None:
    """UsageError for a bad CANopen option, before the twin is loaded."""
    node_id = 1 if args.node_id is None else args.node_id
    if not 1 <= node_id <= 127:
        raise UsageError(f"--node-id {node_id}: a CANopen node id is 1 … 127")
    if not 0 <= args.serial_number <= 0xFFFFFFFF:
        raise UsageError(f"--serial-number {args.serial_number}: 0 … 4294967295 (UNSIGNED32)")
    if args.daq_port is not None and not 0 <= args.daq_port <= 65535:
        raise UsageError(f"--daq-port {args.daq_port}: must be within 0 .. 65535")
    if args.daq_port is not None and not args.rig:
        raise UsageError("--daq-port: the DAQ is served with --rig FILE only")
    parse_faults(args.fault)


def parse_faults(specs: list[str] | None) -> list[Any]:
    """``--fault KIND@SECONDS`` or ``KIND:CHANNEL@SECONDS`` (seconds on the twin's clock
    from the start) → faults; UsageError naming the bad one."""
    from devices.faults import Fault

    out = []
    for spec in specs or []:
        what, at, when = spec.partition("@")
        kind, _, channel = what.partition(":")
        try:
            at_s = float(when) if at else 0.0
            if not (math.isfinite(at_s) and 0 <= at_s <= 1e6):
                raise ValueError(f"{when!r}: seconds are a finite number 0 … 1e6")
            out.append(Fault.from_dict({"kind": kind, "at_s": at_s, "channel": channel or None}))
        except (ValueError, TypeError) as e:
            raise UsageError(f"--fault {spec}: {e}") from None
    return out
