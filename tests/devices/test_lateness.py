"""The served samples' lateness (devices/lateness.py) against its definition: sample j
due at t0 + j/rate, readable when its block was handed on."""

from __future__ import annotations

import numpy as np
import pytest

from devices.lateness import SampleLateness


def test_each_sample_is_late_by_readable_minus_its_due_time():
    s = SampleLateness()
    # a 1 ms block at 20 kHz (samples 20 … 39, due 1.00 … 1.95 ms after t0 = 5 s),
    # handed on 0.32 ms after its last sample was due
    t0, rate = 5.0, 20_000.0
    s.add(20, 20, rate, t0, t0 + 39 / rate + 3.2e-4)
    expected = 3.2e-4 + (39 - np.arange(20, 40)) / rate  # 0.32 ms … 1.27 ms
    d = s.summary()
    assert d["samples"] == 20 and d["blocks"] == 1 and d["early"] == 0
    # percentiles to the histogram's microsecond bins (nearest-rank: the 10th of 20)
    assert d["p50_ms"] == pytest.approx(np.sort(expected)[9] * 1e3, abs=1e-3)
    assert d["max_ms"] == pytest.approx(expected.max() * 1e3, abs=1e-9)
    # within one period of the loop (1 ms at 20 kHz): those late by ≤ 1 ms
    assert d["within_period"] == pytest.approx(np.mean(expected <= 1e-3))
    assert d["block_overruns"] == 0  # its last sample was 0.32 ms late, under a period


def test_a_block_whose_last_sample_is_a_period_late_is_an_overrun_and_early_is_counted():
    s = SampleLateness()
    s.add(0, 1, 1000.0, 0.0, 0.0015)  # single point at 1 kHz: 1.5 ms > one period (1 ms)
    s.add(1, 1, 1000.0, 0.0, 0.0012)  # sample 1 due at 1 ms: 0.2 ms late
    s.add(2, 1, 1000.0, 0.0, 0.0015)  # sample 2 due at 2 ms: readable 0.5 ms early
    d = s.summary()
    assert d["block_overruns"] == 1 and d["early"] == 1
    assert d["within_period"] == pytest.approx(2 / 3)
    assert d["max_ms"] == pytest.approx(1.5)


def test_more_samples_than_one_fold_give_the_figures_of_all_of_them():
    s = SampleLateness()
    rng = np.random.default_rng(1)
    rate, n, blocks = 1e6, 1000, 70  # 70 000 samples: past the buffer's fold (65 536)
    expected = []
    for b in range(blocks):
        j0 = b * n
        extra = rng.uniform(0.0, 3e-3)
        ready = (j0 + n - 1) / rate + extra
        s.add(j0, n, rate, 0.0, ready)
        expected.append(ready - (j0 + np.arange(n)) / rate)
    late = np.concatenate(expected)
    d = s.summary()
    assert d["samples"] == late.size and d["blocks"] == blocks
    for q, key in ((50, "p50_ms"), (99, "p99_ms"), (99.9, "p999_ms")):
        want = np.percentile(late, q, method="inverted_cdf") * 1e3
        assert d[key] == pytest.approx(want, abs=1e-3)  # the bins are 1 µs wide
    assert d["max_ms"] == pytest.approx(late.max() * 1e3, abs=1e-9)


def test_the_blocks_arithmetic_counts_as_the_per_sample_definition_does():
    """``add`` counts within-period and early samples without an array a block; against
    the definition sample by sample, over random blocks (early, on time and late)."""
    rng = np.random.default_rng(0)
    for _ in range(500):
        n = int(rng.integers(1, 60))
        rate = float(rng.choice([500.0, 1000.0, 20000.0, 1e5]))
        j0, t0 = int(rng.integers(0, 1000)), float(rng.uniform(0, 10))
        ready = t0 + (j0 + n - 1) / rate + float(rng.uniform(-3e-3, 5e-3))
        s = SampleLateness()
        s.add(j0, n, rate, t0, ready)
        late = ready - (t0 + (j0 + np.arange(n)) / rate)
        period = max(1 / rate, 1e-3)
        if np.min(np.abs(late - period)) < 1e-12 or np.min(np.abs(late + 1e-6)) < 1e-12:
            continue  # a sample exactly on a boundary: either rounding is right
        assert s.within_period == np.count_nonzero(late <= period)
        assert s.early == np.count_nonzero(late < -1e-6)
        assert s.summary()["max_ms"] == pytest.approx(max(late.max(), 0) * 1e3, abs=1e-9)
