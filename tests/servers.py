"""Servers the tests start as a user would, in their own process: each binds port 0 and
says in its ``--json`` listening line which port it got (no bind-close-reuse of a "free"
port, which two parallel test workers can both be handed)."""

from __future__ import annotations

import json
import select
import subprocess
import sys
from typing import Any

from conftest import ROOT


def spawn(*args: str, timeout: float = 60.0, stderr: Any = subprocess.DEVNULL) -> tuple:
    """``bench *args --port 0 --json`` in a fresh process: (process, its listening line as
    a dict). Fails with the server's output if it ends or stays silent for ``timeout``."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.cli", *args, "--port", "0", "--json"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=stderr,
        text=True,
    )
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    line = proc.stdout.readline() if ready else ""
    if not line:
        proc.kill()
        out, err = proc.communicate(timeout=10)
        raise AssertionError(f"bench {' '.join(args)} did not listen: {out}{err or ''}")
    doc = json.loads(line)
    assert doc["listening"] and doc["port"] > 0, doc
    return proc, doc


class Starting:
    """:func:`spawn` in a thread: the server's start (seconds of imports) overlaps what
    the test computes meanwhile — only where nothing is timed then (an embedded twin's
    reference run). Call it for (process, listening line): it waits for the start, and
    raises what :func:`spawn` raised. :meth:`stop` ends a server that started."""

    def __init__(self, *args: str, timeout: float = 60.0) -> None:
        import threading

        self._got: list[Any] = []
        self._thread = threading.Thread(target=self._start, args=(args, timeout), daemon=True)
        self._thread.start()

    def _start(self, args: tuple[str, ...], timeout: float) -> None:
        try:
            self._got.append(spawn(*args, timeout=timeout))
        except BaseException as e:  # handed to the caller
            self._got.append(e)

    def __call__(self) -> tuple:
        self._thread.join(timeout=180)
        assert self._got, "the server neither listened nor failed in 180 s"
        if isinstance(self._got[0], BaseException):
            raise self._got[0]
        return self._got[0]

    def stop(self) -> None:
        self._thread.join(timeout=180)
        if self._got and not isinstance(self._got[0], BaseException):
            stop(self._got[0][0])


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """End a server as Ctrl-C would (SIGTERM), and kill it if it does not end in time."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)


class HostSteal:
    """Watches the host's CPU steal (``/proc/stat``, per CPU, 10 ms ticks) while a timed
    test runs, from a thread that reads it every 5 ms: ``frozen_ms`` the longest time the
    hypervisor took one virtual CPU away in one read (benchmarks/host_stalls.py measures
    the same). On a VM that throttles its virtual CPUs in 100 ms periods, such a freeze
    stops whatever runs there — a served twin's loop, the bench's receiver — for longer
    than a real-time budget; a test that compares timed figures then cannot judge them.
    ``frozen_ms`` 0 where /proc/stat has no steal column (not Linux)."""

    def __init__(self) -> None:
        import threading

        self.frozen_ms = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)

    @staticmethod
    def _steal() -> list[int]:
        try:
            with open("/proc/stat") as f:
                rows = [s.split() for s in f if s.startswith("cpu") and s[3].isdigit()]
            return [int(r[8]) for r in rows]
        except (OSError, IndexError, ValueError):
            return []

    def _watch(self) -> None:
        prev = self._steal()
        while not self._stop.wait(0.005):
            cur = self._steal()
            if len(cur) == len(prev):
                grew = [c - p for c, p in zip(cur, prev, strict=True)]
                self.frozen_ms = max([self.frozen_ms, *(10.0 * g for g in grew)])
            prev = cur

    def __enter__(self) -> HostSteal:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)


def canopen_master(doc: dict[str, Any]) -> tuple[Any, Any]:
    """A ``canopen`` network on the bus a served CiA 408 node's listening line ``doc``
    names, and the node from the EDS it names, once its heartbeat came: (network, node)."""
    import canopen

    net = canopen.Network()
    net.connect(interface="socketcand", host=doc["host"], port=doc["port"], channel="can0")
    node = canopen.RemoteNode(doc["node_id"], doc["eds"])
    net.add_node(node)
    node.nmt.wait_for_heartbeat(5)
    return net, node
