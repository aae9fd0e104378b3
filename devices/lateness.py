"""Lateness of the real-time twin: how late its loop woke (:class:`LatenessHistogram`)
and how late its samples became readable (:class:`SampleLateness`), in bounded memory."""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np

#: the lateness histogram's bins: 1 µs up to 10 ms, 100 µs from there to 10 s (later wakes
#: are counted in the last bin; their maximum is kept exactly)
LATE_FINE_S, LATE_FINE_BINS = 1e-6, 10_000
LATE_COARSE_S, LATE_BINS = 1e-4, 10_000 + 99_900


def _late_bin(late_s: np.ndarray) -> np.ndarray:
    fine = np.round(late_s / LATE_FINE_S).astype(np.int64)
    coarse = LATE_FINE_BINS + np.round((late_s - LATE_FINE_BINS * LATE_FINE_S) / LATE_COARSE_S)
    idx: np.ndarray = np.where(fine < LATE_FINE_BINS, fine, coarse.astype(np.int64))
    out: np.ndarray = np.minimum(idx, LATE_BINS - 1)
    return out


def _bin_late_s(idx: int) -> float:
    if idx < LATE_FINE_BINS:
        return idx * LATE_FINE_S
    return LATE_FINE_BINS * LATE_FINE_S + (idx - LATE_FINE_BINS) * LATE_COARSE_S


class LatenessHistogram:
    """Wake lateness over every acquisition of a device, in bounded memory: percentiles
    to the microsecond below 10 ms (to 0.1 ms above), the maximum and the overruns (wakes
    later than the period they were paced at) exact."""

    def __init__(self) -> None:
        self.counts = np.zeros(LATE_BINS, dtype=np.int64)
        self.max_s = 0.0
        self.overruns = 0
        self.sim_s = 0.0

    @property
    def wakes(self) -> int:
        return int(self.counts.sum())

    def add(self, late: list[float] | np.ndarray, period_s: float, sim_s: float = 0.0) -> None:
        a = np.asarray(late, dtype=float)
        self.sim_s += sim_s
        if not a.size:
            return
        self.counts += np.bincount(_late_bin(a), minlength=LATE_BINS)
        self.max_s = max(self.max_s, float(a.max()))
        self.overruns += int(np.sum(a > period_s))

    def percentile_s(self, q: float) -> float:
        """The lateness that ``q`` % of the wakes do not exceed (0 with no wakes)."""
        n = self.wakes
        if not n:
            return 0.0
        rank = max(1, math.ceil(q / 100.0 * n))
        binned = _bin_late_s(int(np.searchsorted(np.cumsum(self.counts), rank)))
        return min(binned, self.max_s)  # a bin's centre may lie above the latest wake

    def percentiles_ms(self) -> dict[str, float]:
        """Lateness p50, p99, p99.9 and max [ms]."""
        return {
            "p50_ms": self.percentile_s(50) * 1e3,
            "p99_ms": self.percentile_s(99) * 1e3,
            "p999_ms": self.percentile_s(99.9) * 1e3,
            "max_ms": self.max_s * 1e3,
        }

    def summary(self) -> dict[str, Any]:
        """wakes, lateness p50/p99/p99.9/max [ms], overruns and the simulated seconds."""
        return {
            "wakes": self.wakes,
            **self.percentiles_ms(),
            "overruns": self.overruns,
            "sim_s": self.sim_s,
        }


class SampleLateness:
    """How late the real-time twin's samples became readable, per sample.

    Definition: sample ``j`` of an acquisition at ``rate`` whose clock started at
    ``t0`` (monotonic seconds: the served task's start, its sample 0; else the start of
    the acquisition) is *due* at ``t0 + j/rate`` — when a DAQ would have converted it.
    It becomes *readable* when the consumer of its block has taken the block: the served
    device has pushed it into its tasks' buffers, where a waiting read returns it (the
    sample loop takes that time when the consumer asks for the next block). Lateness =
    readable − due [s]. A block is an overrun when its last sample is later than the
    loop's period (``max(1/rate, 1 ms)``: the loop fell a whole period behind).

    ``add`` is called by the sample loop's thread; the figures may be read from any
    other (they are folded into the histogram under a lock)."""

    #: blocks kept before their samples are binned (binning costs a pass over 110 000
    #: bins: about 2 s of blocks at once, not a pass a block)
    FOLD_BLOCKS = 2048

    def __init__(self) -> None:
        self.histogram = LatenessHistogram()
        self.samples = 0
        self.blocks = 0
        self.block_overruns = 0
        self.within_period = 0
        #: samples readable before they were due (a defect of the loop; never expected)
        self.early = 0
        #: per block not yet binned: (its first sample's lateness [s], samples, 1/rate)
        self._pending: list[tuple[float, int, float]] = []
        self._lock = threading.Lock()

    def add(self, j0: int, n: int, rate_hz: float, t0: float, ready: float) -> None:
        """Samples ``j0 … j0+n−1`` of a clock at ``rate_hz`` from ``t0`` became readable
        at ``ready`` (monotonic seconds). Plain arithmetic: the sample loop calls it for
        every block."""
        if n <= 0:
            return
        dt = 1.0 / rate_hz
        period = max(dt, 1e-3)
        first = ready - (t0 + j0 * dt)  # the block's most late sample
        last = first - (n - 1) * dt  # its least late one
        # lateness falls by dt a sample: those within the period are the last ones
        within = n if first <= period else max(0, n - math.ceil((first - period) / dt))
        early = 0 if last >= -1e-6 else min(n, n - 1 - math.floor((first + 1e-6) / dt))
        with self._lock:
            self.samples += n
            self.blocks += 1
            self.block_overruns += int(last > period)
            self.within_period += within
            self.early += early
            self._pending.append((first, n, dt))
            if len(self._pending) >= self.FOLD_BLOCKS:
                self._fold()

    def _fold(self) -> None:
        if not self._pending:
            return
        first, n, dt = (np.asarray(c) for c in zip(*self._pending, strict=True))
        starts = np.cumsum(n) - n
        k = np.arange(int(n.sum())) - np.repeat(starts, n)  # the sample's place in its block
        late = np.repeat(first, n) - k * np.repeat(dt, n)
        self.histogram.add(np.maximum(late, 0.0), math.inf)
        self._pending = []

    def summary(self) -> dict[str, Any]:
        """samples, lateness p50/p99/p99.9/max [ms], the share of samples within one
        period of the loop, blocks and block overruns."""
        with self._lock:
            self._fold()
            return {
                "samples": self.samples,
                **self.histogram.percentiles_ms(),
                "within_period": self.within_period / self.samples if self.samples else 0.0,
                "blocks": self.blocks,
                "block_overruns": self.block_overruns,
                "early": self.early,
            }
