"""Fast, direct tests of the record's parts that only the slow tests reached: the run
filter (every field, against a small SQLite index built here), the trend rows and plot,
and the record reader on a hand-made run folder, damaged in every way a disk or a
person damages it (one RecordError, never a traceback)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import pytest

from bench import trend
from bench.record import RecordError, RunFilter, RunIndex, RunRecord, RunSink, SqliteIndex
from bench.record.filters import FilterError, day
from bench.record.protocols import ResultsDatabase

DAY = 86_400.0
T0 = time.mktime(time.strptime("2026-03-02", "%Y-%m-%d")) + 10 * 3600  # 10:00 local


def run_row(i: int, **kw):
    row = {
        "id": f"run-{i}",
        "started": T0 + i * DAY,
        "ended": T0 + i * DAY + 60,
        "status": "passed",
        "reason": "",
        "valve": "servo-40",
        "serial": f"SN-{i}",
        "operator": "ann",
        "device": "twin",
        "recipe": "flow",
        "pid": 0,
        "host": "elsewhere",  # another host: a running run stays running
        "dir": "",
        "bench": "b1",
    }
    return {**row, **kw}


def check(i: int, name: str = "hysteresis_pct", **kw):
    row = {
        "run_id": f"run-{i}",
        "step": 0,
        "procedure": "flow",
        "characteristic": name,
        "unit": "%",
        "value": 0.2 + 0.1 * i,
        "min": None,
        "max": 1.0,
        "nominal": None,
        "passed": 1,
        "time": T0 + i * DAY + 30,
        "serial": f"SN-{i}",
        "valve": "servo-40",
        "device": "twin",
        "uncertainty": 0.03,
        "decision": "pass",
        "rule": "simple",
        "bench": "b1",
    }
    return {**row, **kw}


@pytest.fixture
def index(tmp_path):
    """Four runs on 2, 3, 4, 5 March: run-2 failed on bench b2 (valve other), run-3 still
    running; each run one hysteresis check, run-1 also a leakage one."""
    db = SqliteIndex(tmp_path)
    db.insert(**run_row(0))
    db.insert(**run_row(1))
    db.insert(**run_row(2, status="failed", bench="b2", valve="other"))
    db.insert(**run_row(3, status="running"))
    for i in range(4):
        over = {"bench": "b2", "valve": "other", "passed": 0, "decision": "fail"} if i == 2 else {}
        db.add_checks([check(i, **over)])
    db.add_checks([check(1, "leakage_lpm", procedure="leakage", step=1, unit="l/min")])
    yield db
    db.close()


def ids(rows):
    return sorted(r["run_id"] for r in rows)


def test_the_index_is_every_protocol_it_claims(index):
    assert isinstance(index, RunIndex) and isinstance(index, RunSink)
    assert isinstance(index, ResultsDatabase)


@pytest.mark.parametrize(
    "where, runs",
    [
        (RunFilter(), ["run-0", "run-1", "run-2", "run-3"]),
        (RunFilter(serial="SN-1"), ["run-1"]),
        (RunFilter(valve="other"), ["run-2"]),
        (RunFilter(status="failed"), ["run-2"]),
        (RunFilter(status="running"), ["run-3"]),
        (RunFilter(bench="b2"), ["run-2"]),
        (RunFilter(since=T0 + 2 * DAY - 3600), ["run-2", "run-3"]),
        (RunFilter(until=T0 + DAY + 1), ["run-0", "run-1"]),
        (RunFilter(procedure="leakage"), ["run-1"]),
        (RunFilter(characteristic="leakage_lpm"), ["run-1"]),
        (RunFilter(bench="b1", status="passed"), ["run-0", "run-1"]),
        (RunFilter(limit=2), ["run-2", "run-3"]),  # the newest page
        (RunFilter(limit=2, page=2), ["run-0", "run-1"]),
        (RunFilter(limit=0), ["run-0", "run-1", "run-2", "run-3"]),
    ],
)
def test_every_filter_field_selects_runs(index, where, runs):
    assert ids(index.rows(where)) == runs
    if not where.limit:
        assert index.count(where) == len(runs)


@pytest.mark.parametrize(
    "where, runs",
    [
        (RunFilter(characteristic="hysteresis_pct"), ["run-0", "run-1", "run-2", "run-3"]),
        (RunFilter(characteristic="hysteresis_pct", serial="SN-0"), ["run-0"]),
        (RunFilter(characteristic="hysteresis_pct", valve="other"), ["run-2"]),
        (RunFilter(characteristic="hysteresis_pct", bench="b2"), ["run-2"]),
        (RunFilter(characteristic="hysteresis_pct", status="failed"), ["run-2"]),
        (RunFilter(characteristic="hysteresis_pct", since=T0 + 3 * DAY), ["run-3"]),
        (RunFilter(characteristic="hysteresis_pct", until=T0 + DAY), ["run-0"]),
        (RunFilter(procedure="leakage"), ["run-1"]),
        (RunFilter(characteristic="hysteresis_pct", limit=1), ["run-3"]),  # the newest
    ],
)
def test_every_filter_field_selects_checks(index, where, runs):
    rows = index.checks(where)
    assert ids(rows) == runs
    assert [r["time"] for r in rows] == sorted(r["time"] for r in rows)  # oldest first


def test_a_filter_from_the_command_line_names_a_bad_option():
    args = argparse.Namespace(serial="SN-1", valve=None, since="2026-03-02", until="2026-03-03")
    f = RunFilter.from_args(args)
    assert (f.serial, f.since, f.until) == (
        "SN-1",
        day("2026-03-02", "x"),
        T0 - 10 * 3600 + 2 * DAY,
    )
    for bad in ("2026-13-01", "yesterday", "20260301", "2026-02-30"):
        with pytest.raises(FilterError, match=f"--since '{bad}': give a date as YYYY-MM-DD"):
            RunFilter.from_args(argparse.Namespace(since=bad))
    with pytest.raises(FilterError, match="--limit -1"):
        RunFilter.from_args(argparse.Namespace(limit=-1))


def test_a_filter_from_a_query_is_checked_and_reads_back():
    f = RunFilter.from_query({"serial": "SN-1", "since": "2026-03-02", "until": "", "page": "3"})
    assert (f.serial, f.until, f.page, f.limit, f.offset) == ("SN-1", None, 3, 50, 100)
    assert RunFilter.from_query(f.query()).replace(page=3) == f
    for query, message in (
        ({"since": "02.03.2026"}, "since '02.03.2026': give a date"),
        ({"status": "great"}, "status 'great': one of"),
        ({"page": "0"}, "page 0: within 1"),
        ({"page_size": "1000"}, "page_size 1000: within 1 … 100"),
        ({"serial": "x" * 101}, "serial: at most 100"),
        ({"valve": "a\nb"}, "valve: at most 100 printable"),
    ):
        with pytest.raises(FilterError, match=message):
            RunFilter.from_query(query)


# ---- trends -----------------------------------------------------------------------------
def test_trend_rows_carry_value_u_limits_and_decision():
    rows = [
        check(0),
        check(1, value=1.2, passed=0, decision="fail", max=1.1),
        check(2, uncertainty=None, decision="", rule="", passed=1),  # an older version's row
    ]
    t = trend.trend("hysteresis_pct", rows)
    assert (t.title, t.unit) == ("Hysteresis", "%")
    assert [r.value for r in t.rows] == [0.2, 1.2, pytest.approx(0.4)]
    assert [r.uncertainty for r in t.rows] == [0.03, 0.03, None]
    assert [r.max for r in t.rows] == [1.0, 1.1, 1.0]
    assert [(r.decision, r.rule, r.result) for r in t.rows] == [
        ("pass", "simple", "pass"),
        ("fail", "simple", "FAIL"),
        ("pass", None, "pass"),
    ]
    assert t.rows[1].limit == "≤ 1.1"
    assert t.rows[0].date == time.strftime("%Y-%m-%d %H:%M", time.localtime(T0 + 30))
    d = t.as_dict()["values"][1]
    assert {k: d[k] for k in ("run_id", "uncertainty", "decision", "rule")} == {
        "run_id": "run-1",
        "uncertainty": 0.03,
        "decision": "fail",
        "rule": "simple",
    }


def test_an_unknown_characteristic_lists_the_recorded_ones(index):
    with pytest.raises(trend.UnknownCharacteristic) as e:
        trend.load(index, RunFilter(characteristic="hysteresis"))
    assert "did you mean 'hysteresis_pct'?" in str(e.value)
    assert "recorded characteristics: hysteresis_pct, leakage_lpm" in str(e.value)
    # known, but nothing under the filter: an empty trend
    assert trend.load(index, RunFilter(characteristic="leakage_lpm", serial="SN-0")).rows == ()


def test_the_svg_plots_dates_error_bars_and_stepped_limits():
    rows = [check(0), check(1, max=1.1), check(2, max=1.1)]
    svg = trend.svg(trend.trend("hysteresis_pct", rows))
    assert "Trend of Hysteresis" in svg and "days since" not in svg
    assert "Mar" in svg or "03-0" in svg  # the axis speaks dates
    text = trend.terminal_plot(trend.trend("hysteresis_pct", rows)).plain
    assert "run 1 (2026-03-02) … run 3 (2026-03-04)" in text
    assert "x 0" not in text


# ---- the record reader ------------------------------------------------------------------
def make_run(folder: Path) -> Path:
    folder.mkdir(parents=True)
    meta = {"run_id": folder.name, "valve": "servo-40", "started": T0, "serial": "SN-9"}
    (folder / "run.json").write_text(json.dumps(meta), encoding="utf-8")
    results = {
        "status": "passed",
        "reason": "",
        "procedures": [
            {
                "name": "flow",
                "status": "passed",
                "characteristics": {"hysteresis_pct": 0.3},
                "checks": [
                    {
                        "name": "hysteresis_pct",
                        "value": 0.3,
                        "min": None,
                        "max": 1.0,
                        "nominal": None,
                        "passed": True,
                        "uncertainty": 0.03,
                        "decision": "pass",
                        "rule": "simple",
                    },
                ],
            }
        ],
    }
    (folder / "results.json").write_text(json.dumps(results), encoding="utf-8")
    return folder


def test_the_reader_reads_a_run_folder(tmp_path):
    r = RunRecord.open(make_run(tmp_path / "run-9"))
    assert (r.run_id, r.valve, r.serial, r.started) == ("run-9", "servo-40", "SN-9", T0)
    assert r.status == "passed" and r.completed
    ((step, c),) = r.checks
    assert (step.procedure, c.name, c.value, c.uncertainty, c.decision) == (
        "flow",
        "hysteresis_pct",
        0.3,
        0.03,
        "pass",
    )


DEEP = "[" * 100_000 + "]" * 100_000


@pytest.mark.parametrize(
    "file, content, problem",
    [
        ("results.json", b"\x89HDF\r\n\x1a\n\x00\xff\xfe", "not UTF-8"),
        ("run.json", b'{"run_id": "run-9", "valve": "serv', "is damaged"),
        ("run.json", b'{"run_id": "run-9", "valve": "v", "started": "abc"}', "'started'"),
        ("run.json", b'{"run_id": "run-9", "valve": "v", "started": true}', "'started'"),
        ("run.json", b'{"run_id": ["x"], "valve": "v", "started": 1}', "'run_id'"),
        ("run.json", b"[1, 2]", "a JSON object expected"),
        ("run.json", DEEP.encode(), "nested too deeply"),
        ("results.json", DEEP.encode(), "nested too deeply"),
        ("results.json", b'{"status": ["passed"]}', "unknown status"),
        ("results.json", b'{"procedures": {"a": 1}}', "not a list"),
        ("results.json", b'{"procedures": [{"name": "flow", "checks": [{}]}]}', "procedures[0]"),
        (
            "results.json",
            b'{"procedures": [{"name": "f", "characteristics": [1]}]}',
            "procedures[0]",
        ),
    ],
)
def test_a_damaged_record_is_one_record_error(tmp_path, file, content, problem):
    folder = make_run(tmp_path / "run-9")
    (folder / file).write_bytes(content)
    with pytest.raises(RecordError) as e:
        r = RunRecord.open(folder)
        r.as_dict()
    assert problem in str(e.value) and file in str(e.value)


def test_a_devices_own_samples_go_into_the_acquisition_file_and_back(tmp_path):
    """A digital valve's actual value at its own time stamps (Chunk.native) rides with
    the chunks into the acquisition's HDF5 file (group native/spool: t and value, its
    units) and comes back with the recording, each sample once, beside the channels the
    DAQ sampled; an acquisition without any has no such group and reads as before."""
    import h5py
    import numpy as np

    from bench.record.format import PartialStream
    from bench.record.reader import Acquisition
    from core.channels import CHANNELS, UNITS
    from devices.base import Chunk

    def chunk(j0: int, native: bool) -> Chunk:
        t = (j0 + np.arange(50)) / 1000.0
        data = {name: np.full(50, float(j0)) for name in CHANNELS}
        ta = np.arange(t[0], t[-1] + 1e-3, 0.002) + 3e-4  # the valve's, every 2 ms
        ta = ta[ta <= t[-1]]
        return Chunk(j0, t, data, native={"spool": (ta, -ta)} if native else {})

    for native in (True, False):
        target = tmp_path / f"01-frequency-00{int(native)}.h5"
        partial = target.with_name(target.name + ".partial")
        stream = PartialStream(partial, {"sample_rate_hz": 1000.0}, dict(UNITS))
        for j0 in (0, 50, 100):
            stream.add(chunk(j0, native))
        stream.finish(target, complete=True)
        rec = Acquisition(target, 0, 0, "frequency", True).recording()
        assert rec.t.size == 150 and set(CHANNELS) <= set(rec.data)
        if native:
            tn, vn = rec.native["spool"]
            assert np.all(np.diff(tn) > 0) and tn.size == 75  # three chunks of 25
            assert np.array_equal(vn, -tn)
            with h5py.File(target) as f:
                assert f["native/spool/value"].attrs["units"] == "rel"
                assert f["native/spool/t"].attrs["units"] == "s"
        else:
            assert rec.native == {}
            with h5py.File(target) as f:
                assert "native" not in f
