"""Which clients are still connected: grpc's Python server tells an RPC its peer
(``ipv4:127.0.0.1:54321``) but not when that peer's connection ends, so the server's
TCP connections are read where the kernel lists them (Linux: /proc/net/tcp, tcp6).
A task belongs to the connection that created it and is cleared once that connection
has gone (a killed bench no longer keeps its task slots)."""

from __future__ import annotations

import logging
import re
from pathlib import Path

log = logging.getLogger(__name__)

TCP_TABLES = (Path("/proc/net/tcp"), Path("/proc/net/tcp6"))
ESTABLISHED = "01"


def peer_port(peer: str) -> int | None:
    """The client's TCP port of a grpc peer (``ipv4:127.0.0.1:5``, ``ipv6:[::1]:5``);
    None for any other transport (unix sockets, in-process)."""
    m = re.match(r"^ipv[46]:.*:(\d+)$", peer)
    return int(m.group(1)) if m else None


def can_tell() -> bool:
    """Whether this system lists its TCP connections where :func:`connected` reads."""
    return TCP_TABLES[0].exists()


def connected(server_port: int) -> set[int] | None:
    """The client ports of the connections established to ``server_port`` on this
    machine's side (None: the system does not tell)."""
    if not can_tell():
        return None
    ports: set[int] = set()
    for table in TCP_TABLES:
        try:
            lines = table.read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) < 4 or f[3] != ESTABLISHED:
                continue
            local, remote = f[1], f[2]
            if int(local.rsplit(":", 1)[1], 16) == server_port:
                ports.add(int(remote.rsplit(":", 1)[1], 16))
    return ports
