"""The HiL servers' latency self-test and their opt-in real-time process settings.

:func:`latency_test` runs the twin's real-time sample loop — the one the served NI device
produces its samples with: 1 ms blocks on the compiled kernel, computed 0.5 ms ahead and
handed on when due — at each rate without a client, and reports what a HiL buyer compares:

- the served samples' lateness (:class:`devices.lateness.SampleLateness`): sample j is
  due at ``t0 + j/rate`` by the acquisition's clock and readable once its block has been
  handed on (here to a consumer that only counts it; the served figure in ``--stats``
  includes the server turning it into signals and into the task's buffer);
  p50/p99/p99.9/max and the share of samples readable within one period of the loop
  (``max(1/rate, 1 ms)``; at 1 kHz that is one sample period);
- the loop's wake lateness (how late it woke for the samples then due: one at 1 kHz,
  twenty at 20 kHz) and its overruns (wakes later than one period, 1 ms);
- the kernel the twin stepped with (``c``: the FMU's C model; ``numba``).

:func:`apply_realtime` sets SCHED_FIFO, mlockall and the CPU affinity on request; each
that is not permitted comes back as a one-line message and the caller carries on.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import time
from typing import Any

from core.signals import SignalRange
from twin.params import ValveParams

from ..lateness import LatenessHistogram, SampleLateness
from ..rig import RigProfile
from ..twin import WAKE_S, TwinDevice
from ..waveforms import Hold
from .nidaq.status import SERVE_CHUNK_S

#: the rates of the self-test [Hz]
RATES_HZ = (1000.0, 20000.0)
#: SCHED_FIFO priority asked for by --realtime-priority (of 1 … 99; above most kernel
#: threads' defaults of 50 would starve them)
FIFO_PRIORITY = 40
MCL_CURRENT, MCL_FUTURE = 1, 2
PERCENTILES = ("p50", "p99", "p999", "max")


def latency_test(
    valve: ValveParams,
    signal: SignalRange | None = None,
    *,
    seconds: float = 3.0,
    rates_hz: tuple[float, ...] = RATES_HZ,
    chunk_s: float = SERVE_CHUNK_S,
) -> dict[str, Any]:
    """The sample loop at each of ``rates_hz`` for ``seconds``, no client: per rate the
    samples' lateness, the wakes' lateness [ms] and overruns, the share of samples within
    one period, wall and simulated seconds; and the kernel."""
    device = TwinDevice(valve, RigProfile(), signal=signal, pacing="realtime", chunk_s=chunk_s)
    device.open()
    results = []
    try:
        for rate in rates_hz:
            device.lateness = LatenessHistogram()
            device.served = SampleLateness()
            samples = 0
            t0 = time.monotonic()
            device.clock_origin = t0
            for chunk in device._acquire(Hold(0.0, seconds), rate, None, None):
                samples += len(chunk.t)
            wall = time.monotonic() - t0
            period_s = max(1, round(WAKE_S * rate)) / rate
            s = device.lateness.summary()
            served = device.served.summary()
            results.append(
                {
                    "rate_hz": rate,
                    "period_ms": period_s * 1e3,
                    "samples": samples,
                    "sample_lateness_ms": {k: served[f"{k}_ms"] for k in PERCENTILES},
                    "within_period": served["within_period"],
                    "wakes": s["wakes"],
                    "lateness_ms": {k: s[f"{k}_ms"] for k in PERCENTILES},
                    "overruns": s["overruns"],
                    "wakes_within_period": 1.0 - s["overruns"] / s["wakes"] if s["wakes"] else 0.0,
                    "sim_s": s["sim_s"],
                    "wall_s": wall,
                }
            )
    finally:
        device.close()
    return {"seconds_per_rate": seconds, "kernel": device.kernel, "rates": results}


def apply_realtime(
    *, priority: bool = False, lock_memory: bool = False, cpu: int | None = None
) -> tuple[dict[str, Any], list[str]]:
    """The real-time settings asked for, for this process and the threads it starts from
    now on: ({setting: what was set, or False}, one message per setting not permitted)."""
    done: dict[str, Any] = {}
    messages: list[str] = []
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            done["cpu"] = cpu
        except (OSError, ValueError) as e:
            done["cpu"] = False
            messages.append(f"--cpu {cpu}: not permitted here ({_why(e)}); running on any CPU")
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
            done["realtime_priority"] = f"SCHED_FIFO {FIFO_PRIORITY}"
        except (OSError, AttributeError) as e:
            done["realtime_priority"] = False
            messages.append(
                f"--realtime-priority: SCHED_FIFO not permitted ({_why(e)}; needs "
                "CAP_SYS_NICE or an rtprio limit); running at normal priority"
            )
    if lock_memory:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                errno = ctypes.get_errno()
                raise OSError(errno, os.strerror(errno))
            done["lock_memory"] = True
        except (OSError, AttributeError) as e:
            done["lock_memory"] = False
            messages.append(
                f"--lock-memory: mlockall not permitted ({_why(e)}; needs CAP_IPC_LOCK or a "
                "memlock limit); memory may be paged"
            )
    return done, messages


def _why(e: BaseException) -> str:
    if isinstance(e, OSError) and e.strerror:
        return e.strerror
    return str(e) or type(e).__name__
