"""``bench twin serve --latency-test``: the sample loop at 1 kHz and 20 kHz without a
client, its figures, and the opt-in real-time settings that say so when not permitted."""

from __future__ import annotations

import json
import os

import pytest
from conftest import _in_process, bench

from devices.hil import latency


@pytest.mark.realtime
def test_the_latency_self_test_reports_each_rate_as_json():
    r = bench("twin", "serve", "example-servo-40", "--latency-test", "--seconds", "0.3", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["valve"] == "example-servo-40" and doc["seconds_per_rate"] == 0.3
    assert doc["realtime"] == {} and doc["not_permitted"] == []
    assert [x["rate_hz"] for x in doc["rates"]] == [1000.0, 20000.0]
    assert doc["kernel"] in ("c", "numba")
    for x in doc["rates"]:
        for late in (x["lateness_ms"], x["sample_lateness_ms"]):
            assert set(late) == {"p50", "p99", "p999", "max"}
            assert late["max"] >= late["p999"] >= late["p99"] >= late["p50"] >= 0
        assert x["period_ms"] == pytest.approx(1.0)  # the loop wakes every 1 ms at both
        # the loop wakes once a millisecond, or fewer times when it catches up in blocks
        assert 0 < x["wakes"] <= 301 and x["samples"] == round(0.3 * x["rate_hz"]) + 1
        assert 0 <= x["overruns"] <= x["wakes"]
        assert x["wakes_within_period"] == pytest.approx(1 - x["overruns"] / x["wakes"])
        assert 0 <= x["within_period"] <= 1
        # a block is readable only after its last sample is due: a sample at 20 kHz
        # waits for the others of its 1 ms block (the first by 0.95 ms), so its
        # lateness is at least its distance to the block's end — half a block at p50
        if x["rate_hz"] == 20000.0:
            assert x["sample_lateness_ms"]["p50"] >= 0.4
        assert x["sim_s"] == pytest.approx(0.3, abs=2e-3) and x["wall_s"] >= 0.29


@pytest.mark.realtime
def test_a_realtime_setting_not_permitted_says_so_in_one_line_and_the_run_goes_on(monkeypatch):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    done, messages = latency.apply_realtime(priority=True)
    assert done == {"realtime_priority": False}
    (message,) = messages
    assert message.startswith("--realtime-priority: SCHED_FIFO not permitted")
    assert "Operation not permitted" in message and "\n" not in message
    # and through the command line (in this process, so the refusal holds): the
    # message, then the self-test still runs
    r = _in_process(
        [
            *("twin", "serve", "example-servo-40", "--latency-test", "--seconds", "0.05"),
            *("--realtime-priority", "--json"),
        ]
    )
    assert r.returncode == 0, r.stderr
    assert "--realtime-priority: SCHED_FIFO not permitted" in r.stderr
    doc = json.loads(r.stdout)
    assert doc["realtime"] == {"realtime_priority": False}
    assert doc["not_permitted"] == [message]
    assert doc["rates"]


def test_a_cpu_that_does_not_exist_is_refused_in_one_line():
    done, messages = latency.apply_realtime(cpu=4096)
    assert done == {"cpu": False} and len(messages) == 1
    assert messages[0].startswith("--cpu 4096: not permitted here")
