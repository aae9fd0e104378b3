"""Process-wide settings of a served twin's process (entry points only: library code
never changes process state). A module of its own: a server that speaks no CAN does
not import python-can (and the MF4 reader it loads, over a second) for them."""

from __future__ import annotations

import gc
import sys
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def realtime_process() -> Iterator[None]:
    """Process-wide settings for serving the twin in real time, for entry points (``bench
    twin serve``, tests that put both ends of a bus in one process); library code never
    changes process state. The GIL is handed over every 0.5 ms instead of 5 ms, so the
    status thread is never held up behind the measurement stream for long, and what
    exists now is never scanned by the collector again (shorter pauses)."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(5e-4)
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
        sys.setswitchinterval(previous)
