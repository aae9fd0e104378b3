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


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """End a server as Ctrl-C would (SIGTERM), and kill it if it does not end in time."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)
