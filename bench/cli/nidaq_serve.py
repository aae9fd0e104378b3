"""``bench twin serve VALVE --protocol nidaqmx --rig FILE``: the twin as an NI-DAQmx device
on NI's gRPC device API (devices/hil/nidaq, docs/nidaq.md)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from .common import EXIT_OK, UsageError, err


def serve_nidaqmx(args: argparse.Namespace, vf: Any, params: Any) -> int:
    """Serve until Ctrl-C (or ``--seconds``); ``--json`` prints one line once listening,
    ``--ui`` runs the twin console, ``--stats`` writes the RPCs and loop health at exit."""
    from core.signals import SignalRange
    from core.yamlspec import Problem, SpecError
    from devices.hil.nidaq.server import NidaqHilServer
    from devices.hil.process import realtime_process
    from devices.registry import kind
    from devices.rigfile import load_rig, rig_path

    path = rig_path(args.rig)
    if not path:
        raise UsageError("--protocol nidaqmx needs a rig file: --rig FILE (or $BENCH_RIG)")
    rig = load_rig(path)
    need = kind("nidaq").rig_kind
    if rig.daq_kind != need:
        raise SpecError(
            [
                Problem(
                    rig.path, None, "daq.kind", f"{rig.daq_kind}: --protocol nidaqmx needs {need}"
                )
            ]
        )
    try:
        hil = NidaqHilServer(
            params,
            SignalRange.from_dict(vf.signal),
            rig,
            host=args.host,
            port=args.port,
            allow_remote=args.allow_remote,
            identity={"valve_id": vf.id},
        )
    except ValueError as e:  # a non-loopback address without --allow-remote
        raise UsageError(str(e)) from None
    from .serving import StopSignals, write_stats

    ended_by = "seconds"
    with realtime_process(), StopSignals() as signals:
        try:
            port = hil.start()
        except OSError as e:
            raise UsageError(str(e)) from None
        if args.json:
            doc = {
                "listening": True,
                "protocol": "nidaqmx",
                "host": args.host,
                "port": port,
                "valve": vf.id,
                "device": rig.device,
            }
            sys.stdout.write(json.dumps(doc) + "\n")
            sys.stdout.flush()
        else:
            err.print(
                f"twin of {vf.id} serving NI-DAQmx device {rig.device} (gRPC) on "
                f"{args.host}:{port}, wired as {rig.path} — "
                f"{'ctrl+q' if args.ui else 'Ctrl-C'} to stop",
                soft_wrap=True,
            )
        try:
            ended_by = signals.serve(
                args.ui,
                hil.rig,
                hil,
                f"twin console — {vf.id} as {rig.device} on {args.host}:{port}",
                args.seconds,
            )
        finally:
            try:
                hil.close()  # tasks stopped, outputs safe, sockets closed
            finally:
                write_stats(args.stats, ended_by, hil.stats())
    return EXIT_OK
