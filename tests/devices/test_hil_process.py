"""The process-wide settings of a process that keeps time in its own threads
(devices/hil/process.py): what the entry point sets, and what library code may ask."""

from __future__ import annotations

import gc
import sys

from devices.hil.process import before_timed_stream, realtime_process


def test_a_timed_stream_freezes_the_heap_only_in_a_real_time_process():
    """Library code asks before a timed stream starts; only where the entry point made the
    process real-time are the garbage collected and the heap frozen (no full collection
    inside the stream) — elsewhere the process is as it was. Leaving the context undoes
    all of it (the GIL's switch interval, the frozen heap)."""
    before = gc.get_freeze_count()
    interval = sys.getswitchinterval()
    before_timed_stream()
    assert gc.get_freeze_count() == before  # not asked for by the entry point
    with realtime_process():
        assert sys.getswitchinterval() == 5e-4
        frozen = gc.get_freeze_count()
        made = [[i] for i in range(1000)]  # created after the entry point's freeze
        before_timed_stream()
        assert gc.get_freeze_count() >= frozen + len(made)
    assert gc.get_freeze_count() == 0 and sys.getswitchinterval() == interval
    before_timed_stream()
    assert gc.get_freeze_count() == 0
