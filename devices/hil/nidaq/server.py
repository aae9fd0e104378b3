"""The grpc server of the twin as an NI device: loopback unless allowed, bounded;
``start()`` returns the port."""

from __future__ import annotations

import errno
import logging
import socket
import threading
import time
from collections.abc import Iterable
from concurrent import futures
from dataclasses import asdict
from typing import Any

import grpc

from core.net import is_loopback
from core.signals import SignalRange
from twin.params import ValveParams

from ...faults import Fault
from ...registry import KINDS
from ...rigfile import RigFile
from ...twin import TwinDevice
from . import peers
from .device import ServedDevice
from .rig import TwinRig
from .servicer import NidaqServicer, _bind
from .status import MAX_MESSAGE_BYTES, REAP_S, SERVE_CHUNK_S, WORKERS

log = logging.getLogger(__name__)


# ---- the server ---------------------------------------------------------------------------------
def _probe_bind(host: str, port: int) -> None:
    """Bind ``host:port`` with a plain socket and let it go: an OSError naming the address
    if it cannot be bound (a port in use), before gRPC tries — gRPC's C core would print
    its own ``add_port.cc`` line to stderr beside ours. Port 0 (any free one) binds."""
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as e:
        raise OSError(f"cannot listen on {host}:{port}: {e.strerror}") from None
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as gRPC binds
        try:
            probe.bind(address)
        except OSError as e:
            why = "the port is in use" if e.errno == errno.EADDRINUSE else e.strerror
            raise OSError(f"cannot listen on {host}:{port}: {why}") from None


class NidaqHilServer:
    """The twin of ``valve`` (parameters, command ``signal``) as an NI-DAQmx device named
    by ``rig`` (a nidaqmx rig file), on NI's gRPC device API at ``host:port``.
    :meth:`start` binds and returns the port; :meth:`close` stops it."""

    def __init__(
        self,
        valve: ValveParams,
        signal: SignalRange,
        rig: RigFile,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        allow_remote: bool = False,
        faults: Iterable[Fault] = (),
        identity: dict[str, Any] | None = None,
        overrides: dict[str, Any] | None = None,
    ) -> None:
        need = KINDS["nidaq"].rig_kind
        if rig.daq_kind != need:
            raise ValueError(f"{rig.path}: daq.kind is {rig.daq_kind}; the server needs {need}")
        if not allow_remote and not is_loopback(host):
            raise ValueError(
                f"{host} is not a loopback address: the twin's NI device serves this "
                "machine only, unless --allow-remote"
            )
        self.host, self.requested_port = host, port
        self.rig_file = rig
        self.device = TwinDevice(
            valve,
            rig.profile(overrides),
            signal=signal,
            pacing="realtime",
            chunk_s=SERVE_CHUNK_S,
            faults=faults,
            identity=identity or {},
        )
        self.rig = TwinRig(self.device, rig)
        self.servicer = NidaqServicer(self.rig, ServedDevice(rig.device))
        self.port = 0
        self.started_at: float | None = None
        self.stopped_at: float | None = None
        self._server: grpc.Server | None = None
        self._reaper: threading.Thread | None = None
        self._reaping = threading.Event()
        #: for the twin console: the clients (gRPC does not tell; the tasks alive)
        self.counters = self.servicer.counters

    @property
    def clients(self) -> list[str]:
        return list(self.servicer.tasks)

    def start(self) -> int:
        """Start the twin, then listen; OSError if the address cannot be bound."""
        self.rig.start()
        server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=WORKERS, thread_name_prefix="nidaq-rpc"),
            maximum_concurrent_rpcs=4 * WORKERS,
            options=[
                ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
                ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
                ("grpc.so_reuseport", 0),
            ],
        )
        _bind(self.servicer, server)
        host = f"[{self.host}]" if ":" in self.host else self.host
        try:
            _probe_bind(self.host, self.requested_port)
        except OSError:
            self.rig.close()
            raise
        try:
            port = server.add_insecure_port(f"{host}:{self.requested_port}")
        except RuntimeError as e:
            self.rig.close()
            raise OSError(f"cannot listen on {self.host}:{self.requested_port}: {e}") from None
        if port == 0:
            self.rig.close()
            raise OSError(f"cannot listen on {self.host}:{self.requested_port}")
        server.start()
        self._server, self.port = server, int(port)
        self.started_at, self.stopped_at = time.monotonic(), None
        self._reaping.clear()
        if peers.can_tell():
            self._reaper = threading.Thread(
                target=self._reap, daemon=True, name="nidaq-task-reaper"
            )
            self._reaper.start()
        else:
            log.info("this system does not list TCP connections: tasks outlive their clients")
        log.info("twin NI-DAQmx device %s on %s:%d", self.rig_file.device, self.host, port)
        return int(port)

    def _reap(self) -> None:
        """Every ``REAP_S``: clear the tasks of clients whose connection has gone."""
        while not self._reaping.wait(REAP_S):
            try:
                ports = peers.connected(self.port)
                if ports is not None:
                    self.servicer.reap(ports)
            except Exception:  # the reaper must never die
                log.exception("task reaper")

    def close(self) -> None:
        self._reaping.set()
        if self._reaper is not None:
            self._reaper.join(timeout=2)
            self._reaper = None
        if self._server is not None:
            self._server.stop(grace=0.5).wait(2)
            self._server = None
            self.stopped_at = time.monotonic()
        self.rig.close()

    def stats(self) -> dict[str, Any]:
        """RPCs answered (by method), errors (by DAQmx code), samples served, the real-time
        loop's wake lateness over all acquisitions (``loop``) and of the last 100 of them,
        the served samples' lateness (``lateness``: readable − due by the task's clock,
        :class:`devices.lateness.SampleLateness`), the twin's kernel (c or numba), and the
        wall time served."""
        end = self.stopped_at or time.monotonic()
        return {
            "protocol": "nidaqmx",
            "wall_s": 0.0 if self.started_at is None else end - self.started_at,
            "rpcs": dict(sorted(self.servicer.calls.items())),
            "rpcs_total": sum(self.servicer.calls.values()),
            "errors": self.servicer.counters["errors"],
            "errors_by_code": dict(sorted(self.servicer.error_codes.items())),
            "samples_served": self.rig.frames_sent,
            "loop": self.device.lateness.summary(),
            "lateness": self.device.served.summary(),
            "kernel": self.device.kernel,
            "acquisitions": [asdict(p) for p in self.rig.pacing],
        }

    def __enter__(self) -> NidaqHilServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
