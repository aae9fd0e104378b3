"""``bench twin serve`` in its own process for the HiL benchmarks: a free loopback port,
started, waited for, and stopped with Ctrl-C (so it writes its ``--stats``)."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def served_twin(valve: str, *extra: str, timeout_s: float = 20.0) -> Iterator[int]:
    """The twin of ``valve`` served over socketcand on 127.0.0.1; yields its port."""
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "bench.cli", "twin", "serve", valve, "--port", str(port), *extra],
        cwd=ROOT,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                if time.monotonic() > deadline or server.poll() is not None:
                    raise RuntimeError(f"bench twin serve {valve} did not start") from None
                time.sleep(0.1)
        yield port
    finally:
        server.send_signal(signal.SIGINT)
        server.wait(20)
