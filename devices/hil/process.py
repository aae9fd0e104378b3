"""Process-wide settings of a process that keeps time in its own threads: a served
twin's, and a bench run that paces its device itself (a fieldbus valve's setpoint
stream and SYNC; ``DeviceKind.paced_here``). Entry points only: library code never
changes process state. A module of its own: a server that speaks no CAN does not import
python-can (and the MF4 reader it loads, over a second) for them."""

from __future__ import annotations

import gc
import sys
from collections.abc import Iterator
from contextlib import contextmanager

#: whether an entry point made this process real-time (:func:`realtime_process`)
_active = False


@contextmanager
def realtime_process(switch_interval_s: float | None = 5e-4) -> Iterator[None]:
    """Process-wide settings for serving the twin in real time, for entry points (``bench
    twin serve``, tests that put both ends of a bus in one process, ``bench run`` on a
    kind that paces its device itself); library code never changes process state. The
    GIL is handed over every ``switch_interval_s`` (0.5 ms; None: as it is, 5 ms)
    instead of 5 ms, so the status thread is never held up behind the measurement stream
    for long; what exists now is never scanned by the collector again (shorter pauses),
    and :func:`before_timed_stream` collects and freezes again before each timed
    stream."""
    global _active
    previous, was = sys.getswitchinterval(), _active
    if switch_interval_s is not None:
        sys.setswitchinterval(switch_interval_s)
    gc.freeze()
    _active = True
    try:
        yield
    finally:
        _active = was
        gc.unfreeze()
        sys.setswitchinterval(previous)


def before_timed_stream() -> None:
    """A thread of this process is about to keep time (a fieldbus valve's setpoint
    stream and SYNC): in a process its entry point made real-time
    (:func:`realtime_process`), the garbage so far is collected and what is left frozen,
    so that no full collection falls inside the stream — on a bench run's heap, grown
    by the modules its device imported after the entry point froze it, a full
    collection took 87–175 ms and held the stream's SYNCs that long. Elsewhere it does
    nothing: library code asks, the entry point decides."""
    if _active:
        gc.collect()
        gc.freeze()
