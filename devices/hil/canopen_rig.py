"""``bench twin serve VALVE --protocol canopen --rig FILE``: the rig's DAQ served from the
same twin as the CiA 408 node — the CAN DAQ over its own socketcand server (the rig's
DBC and CANopen share COB-IDs: ESTOP and NMT are both 0x000, so they are two buses), or
the NI-DAQmx device on NI's gRPC device API. The DAQ server advances the twin; the
node follows it (``own_clock`` off)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from core.signals import SignalRange
from twin.params import ValveParams

from ..faults import Fault
from ..registry import rig_kind
from ..rigfile import RigFile


def rig_server(
    rig: RigFile,
    params: ValveParams,
    signal: SignalRange,
    valve: Any,
    args: Any,
    faults: Iterable[Fault] = (),
) -> Any:
    """The DAQ's HiL server for ``rig`` (not started): its ``device`` is the twin the
    node shares; ``start()`` returns its port (any free one)."""
    kind = rig_kind(rig.daq_kind)
    identity = {"valve_id": valve.id}
    if kind.wired:
        from .nidaq.server import NidaqHilServer

        return NidaqHilServer(
            params,
            signal,
            rig,
            host=args.host,
            port=args.daq_port or 0,
            allow_remote=args.allow_remote,
            faults=faults,
            identity=identity,
        )
    from .can_server import HilServer

    hil = HilServer(
        params,
        signal,
        host=args.host,
        port=args.daq_port or 0,
        allow_remote=args.allow_remote,
        rig=rig.profile(),
        identity=identity,
    )
    hil.device.faults.faults.extend(faults)
    return hil
