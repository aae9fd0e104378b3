"""What both of ``bench twin serve``'s servers share: serving until SIGTERM, SIGINT or
``--seconds``, and writing ``--stats`` however the server ended."""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path
from typing import Any

#: the signals that end a server gracefully (tasks stopped, outputs safe, sockets closed)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopSignals:
    """Inside ``with``: SIGTERM and SIGINT set :attr:`stop` (ending :meth:`wait`, or the
    twin console, which watches it) instead of ending the process; once :meth:`wait` or
    :meth:`release` has returned they are ignored (the server closes and writes its
    stats whatever arrives then); the previous handlers are back on exit."""

    def __init__(self) -> None:
        self.stop = threading.Event()
        self.ended_by = "seconds"
        self._previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        if not self.stop.is_set():
            self.ended_by = signal.Signals(signum).name
        self.stop.set()

    def __enter__(self) -> StopSignals:
        self._previous = {s: signal.signal(s, self._handler) for s in STOP_SIGNALS}
        return self

    def wait(self, seconds: float | None) -> str:
        """Block until a stop signal or ``seconds``; which one it was ("SIGTERM",
        "SIGINT", "seconds")."""
        t0 = time.monotonic()
        while not self.stop.is_set():
            left = None if seconds is None else seconds - (time.monotonic() - t0)
            if left is not None and left <= 0:
                break
            self.stop.wait(0.1 if left is None else min(0.1, left))
        return self.release(self.ended_by)

    def serve(self, ui: bool, view: Any, server: Any, title: str, seconds: float | None) -> str:
        """Serve until a stop signal, ``seconds`` or (with ``ui``) the twin console's
        end — the console on ``view`` and ``server``, titled ``title`` — and say which
        ended it ("SIGTERM", "SIGINT", "seconds", or the console's)."""
        try:
            if not ui:
                return self.wait(seconds)
            from ..ui.twin_console import TwinConsole

            console = TwinConsole(view, server, title=title, seconds=seconds, stop=self.stop)
            console.run()
            return self.release(console.ended_by)
        except KeyboardInterrupt:
            return self.release("SIGINT")

    def release(self, ended_by: str) -> str:
        """From now on the stop signals are ignored; what ended the server: the signal
        that came (its name), else ``ended_by``."""
        for s in STOP_SIGNALS:
            signal.signal(s, signal.SIG_IGN)
        if self.stop.is_set():
            return self.ended_by
        self.ended_by = ended_by
        return ended_by

    def __exit__(self, *exc: object) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)


def write_stats(path: str | None, ended_by: str, stats: dict[str, Any]) -> None:
    if path:
        Path(path).write_text(json.dumps({"ended_by": ended_by, **stats}, indent=1))
