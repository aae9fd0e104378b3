"""Hardware in the loop: the twin served as a CiA 408 valve over CANopen (socketcand).

:class:`CanopenHilServer` writes the EDS generated from the valve file, puts a
:class:`~devices.hil.canopen_node.Cia408Node` on a real-time
:class:`~devices.twin.TwinDevice` and serves it on a
:class:`~devices.hil.socketcand.SocketcandServer` (channel ``can0``), so that any
``canopen`` master — the bench's own driver (:mod:`devices.canopen.driver`) — in another
process drives it. With a rig file, the same twin is also the rig's DAQ
(:class:`CanopenRigServer`). ``bench twin serve --protocol canopen`` is its command line.
"""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from core.signals import SignalRange
from twin.params import ValveParams

from ..canopen import profile as p
from ..faults import Fault
from ..rig import RigProfile
from ..twin import TwinDevice
from .canopen_node import Cia408Node, NodeBus
from .socketcand import SocketcandServer

log = logging.getLogger(__name__)

#: the twin's acquisition chunks while served [s]
SERVE_CHUNK_S = 0.002


def write_eds(identity: p.Identity, manufacturer: str, model: str, path: Path) -> Path:
    """The node's EDS at ``path`` (its folder made)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(p.eds_text(identity, manufacturer, model), encoding="utf-8")
    return path


class CanopenHilServer:
    """The twin of a valve (``params``, command ``signal``, ``identity`` and the
    ``manufacturer``/``model`` for its EDS) as CiA 408 node ``node_id`` on ``host:port``.
    ``device``: a twin another server (the rig's DAQ) shares and advances; None: the
    node has its own and advances it. :meth:`start` binds and returns the port."""

    def __init__(
        self,
        params: ValveParams,
        signal: SignalRange,
        identity: p.Identity,
        *,
        manufacturer: str,
        model: str,
        node_id: int = 1,
        host: str = "127.0.0.1",
        port: int = 0,
        allow_remote: bool = False,
        eds_path: Path | None = None,
        faults: Iterable[Fault] = (),
        device: TwinDevice | None = None,
        rig: RigProfile | None = None,
    ) -> None:
        if not 1 <= node_id <= 127:
            raise ValueError(f"node id {node_id}: a CANopen node id is 1 … 127")
        self._tmp = None if eds_path else tempfile.TemporaryDirectory(prefix="valvebench-eds-")
        where = eds_path or Path(self._tmp.name) / f"{identity.name}-node{node_id}.eds"  # type: ignore[union-attr]
        self.eds = write_eds(identity, manufacturer, model, where)
        self.identity = identity
        self.server = SocketcandServer(
            lambda msg: self.node.deliver(msg), host, port, allow_remote=allow_remote
        )
        self.shared = device is not None
        self.device = device or TwinDevice(
            params,
            rig or RigProfile(),
            signal=signal,
            pacing="realtime",
            chunk_s=SERVE_CHUNK_S,
            faults=faults,
            identity={"valve_id": identity.name},
        )
        import canopen

        od = canopen.import_od(str(self.eds), node_id)
        self.bus = NodeBus(self.server.send)
        self.node = Cia408Node(self.device, od, node_id, self.bus, own_clock=not self.shared)
        self.host = host
        self.started_at: float | None = None
        self.stopped_at: float | None = None

    @property
    def port(self) -> int:
        return self.server.port

    def start(self) -> int:
        """Listen, then boot the node (its boot-up reaches clients that are already there;
        later ones see its heartbeat); OSError if the address cannot be bound."""
        port = self.server.start()
        self.node.start()
        self.started_at, self.stopped_at = time.monotonic(), None
        return port

    def close(self) -> None:
        self.server.close()
        self.node.close()
        if self._tmp is not None:
            self._tmp.cleanup()
        if self.started_at is not None and self.stopped_at is None:
            self.stopped_at = time.monotonic()

    def stats(self) -> dict[str, Any]:
        end = self.stopped_at or time.monotonic()
        return {
            "protocol": "canopen",
            "wall_s": 0.0 if self.started_at is None else end - self.started_at,
            "node": self.node.stats(),
            "server": dict(self.server.counters),
            "clients_accepted": self.server.counters["clients_accepted"],
            "loop": self.device.lateness.summary(),
        }

    def console_view(self, pacing_of: Any = None) -> NodeConsoleView:
        """What the twin console (``--ui``) shows and changes of this node; ``pacing_of``:
        the DAQ server whose acquisitions' pacing it shows (with ``--rig``)."""
        return NodeConsoleView(self, pacing_of)

    def __enter__(self) -> CanopenHilServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class NodeConsoleView:
    """The served node as the twin console (:class:`bench.ui.twin_console.TwinConsole`)
    reads it: the twin ``device`` its commands change (parameters, faults — a twin fault
    the node maps to an emergency sends it), the frames the node sent, its device and NMT
    state, its fault, and :meth:`emergency` (an EMCY with any code, and FAULT)."""

    #: the console shows :attr:`state` as it is (not one of the CAN DAQ's states)
    states = None
    state_row = "node state"

    def __init__(self, hil: CanopenHilServer, pacing_of: Any = None) -> None:
        self.hil = hil
        self.device = hil.device
        self._pacing_of = pacing_of

    @property
    def frames_sent(self) -> int:
        return int(self.hil.bus.sent)

    @property
    def state(self) -> str:
        node = self.hil.node
        return f"{node.state}, NMT {str(node.node.nmt.state).lower()}"

    @property
    def faults(self) -> set[str]:
        node = self.hil.node
        return {f"node: {node.fault_reason}"} if node.fault_reason else set()

    @property
    def pacing(self) -> list[Any]:
        """The DAQ server's acquisitions' pacing (with ``--rig``), else none: the node's
        own clock has no acquisitions."""
        src = self._pacing_of
        if src is None:
            return []
        for name in ("daq", "rig"):  # the CAN DAQ's TwinDaq, the NI server's TwinRig
            served: Any = getattr(src, name, None)
            if hasattr(served, "pacing"):
                return list(served.pacing)
        return []

    def emergency(self, code: int) -> str:
        """An emergency ``code`` (0x1000 … 0xFFFF) sent now, the device to FAULT (reset
        by the control word's R); ValueError for a code outside that."""
        if not 0x1000 <= code <= 0xFFFF:
            raise ValueError(f"emergency code 0x{code:04X}: 0x1000 … 0xFFFF (CiA 301)")
        self.hil.node.fault("the twin console", code)
        return f"EMCY 0x{code:04X} sent, device FAULT"
