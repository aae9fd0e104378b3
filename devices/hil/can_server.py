"""Hardware in the loop: the twin served as the rig's CAN DAQ over socketcand.

:class:`HilServer` puts a real-time :class:`~devices.twin.TwinDevice` behind a
:class:`~devices.hil.twin_daq.TwinDaq` and a :class:`~devices.hil.socketcand.SocketcandServer`,
so that the bench's own CAN driver (:class:`~devices.can.driver.CanDaq`), in another
process, runs any recipe against the twin unchanged. ``bench twin serve`` is its
command line; the twin console (``--ui``) drives its ``daq``.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any

from core.signals import SignalRange
from twin.params import ValveParams

from ..rig import RigProfile
from ..twin import TwinDevice
from .socketcand import DEFAULT_PORT, SocketcandServer
from .twin_daq import TwinDaq

log = logging.getLogger(__name__)

#: the DAQ's acquisition chunks while served: 2 ms, so frames leave in small bursts
SERVE_CHUNK_S = 0.002


class HilServer:
    """The twin of ``valve`` (parameters, command ``signal``) as a CAN DAQ on
    ``host:port``. :meth:`start` binds and returns the port; :meth:`close` stops it."""

    def __init__(
        self,
        valve: ValveParams,
        signal: SignalRange,
        *,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        allow_remote: bool = False,
        rig: RigProfile | None = None,
        identity: dict[str, Any] | None = None,
    ) -> None:
        self.device = TwinDevice(
            valve,
            rig or RigProfile(),
            signal=signal,
            pacing="realtime",
            chunk_s=SERVE_CHUNK_S,
            identity=identity or {},
        )
        self.server = SocketcandServer(
            lambda msg: self.daq.handle(msg), host, port, allow_remote=allow_remote
        )
        self.daq = TwinDaq(self.device, self.server.send)
        self.host = host
        self.started_at: float | None = None
        self.stopped_at: float | None = None

    @property
    def port(self) -> int:
        return self.server.port

    def start(self) -> int:
        """Start the twin DAQ, then listen; OSError if the address cannot be bound (the
        twin is stopped again then)."""
        self.daq.start()
        try:
            port = self.server.start()
        except OSError:
            self.daq.close()
            raise
        self.started_at, self.stopped_at = time.monotonic(), None
        return port

    def close(self) -> None:
        self.server.close()
        self.daq.close()
        if self.started_at is not None and self.stopped_at is None:
            self.stopped_at = time.monotonic()

    def stats(self) -> dict[str, Any]:
        """Frames, clients, the real-time loop's lateness over all acquisitions (``loop``)
        and of each one, and the wall time served."""
        end = self.stopped_at or time.monotonic()
        return {
            "protocol": "socketcand",
            "wall_s": 0.0 if self.started_at is None else end - self.started_at,
            "frames_sent": self.daq.frames_sent,
            "frames_in": self.server.counters["frames_in"],
            "server": dict(self.server.counters),
            "clients": len(self.server.clients),
            "clients_accepted": self.server.counters["clients_accepted"],
            "loop": self.device.lateness.summary(),
            "acquisitions": [dataclasses.asdict(p) for p in self.daq.pacing],
        }

    def __enter__(self) -> HilServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
