"""What a person reads at 80 columns: every option explained, tables that keep ids whole."""

from __future__ import annotations

import argparse
import json
import os
import re
from pathlib import Path

import pytest
from conftest import bench

from bench.cli import build_parser


def _options_without_help(p: argparse.ArgumentParser, path: str):
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _options_without_help(sp, f"{path} {name}")
        elif a.option_strings and not isinstance(a, argparse._HelpAction) and not a.help:
            yield path, "/".join(a.option_strings)


def test_every_option_has_help():
    assert list(_options_without_help(build_parser(), "bench")) == []


#: one worker makes the module's run (one_run) once; spread over two workers, each made it
pytestmark = pytest.mark.xdist_group("screens")


@pytest.fixture(scope="module")
def one_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    r = bench(
        "run", "recipes/flow.yaml", "--json", "--out", out, "--serial", "SN-0001",
        "--operator", "ada",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    return out, json.loads(r.stdout)


def at(columns: int, *args) -> str:
    """The command's stdout in a pipe at ``$COLUMNS`` ``columns``."""
    r = bench(*args, env={**os.environ, "COLUMNS": str(columns)})
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


@pytest.mark.parametrize("columns", [80, 200])
def test_history_keeps_the_run_id_and_serial_whole(one_run, columns):
    out, doc = one_run
    for args in ((), ("--serial", "SN-0001")):
        lines = at(columns, "history", "--out", out, *args).splitlines()
        assert any(doc["run_id"] in x for x in lines)  # whole, on one line
        assert any("SN-0001" in x for x in lines) and any("ada" in x for x in lines)
        assert not any("…" in x for x in lines)
        assert all(len(x) <= columns for x in lines if str(out) not in x)


@pytest.mark.parametrize("columns", [80, 200])
def test_valves_keep_their_ids_whole(columns):
    from twin.valvefile import list_valves, load_valve

    text = at(columns, "valves")
    lines = text.splitlines()
    for p in list_valves():
        vid = load_valve(p).id
        assert any(re.search(rf"(^|[\s│]){re.escape(vid)}($|[\s│])", x) for x in lines), vid
    assert "…" not in text and len(lines) < 100


def test_rows_that_do_not_fit_become_records():
    from rich.console import Console

    from bench.tables import Col, fitted

    rows = [["20261220-140135-example-servo-40-2a3b", "SN-0001", "a long summary " * 4]]
    cols = ["run", "serial", Col("summary", wrap=True)]
    wide, narrow = Console(width=200, record=True), Console(width=40, record=True)
    wide.print(fitted(cols, rows, "Runs"), crop=False)
    narrow.print(fitted(cols, rows, "Runs"), crop=False)
    assert "┃ run" in wide.export_text()
    text = narrow.export_text()
    assert "run:" in text and rows[0][0] in text and "serial:  SN-0001" in text
    assert all(len(x) <= 40 for x in text.splitlines())


def closed_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_database_is_exit_4_not_bad_usage(one_run, tmp_path):
    out, _ = one_run
    url = f"postgresql://qa@127.0.0.1:{closed_port()}/bench"
    for args in (("history", "--out", out), ("db", "sync", "--out", out)):
        r = bench(*args, "--db", url, "--json")
        doc = json.loads(r.stdout)
        assert r.returncode == 4 and doc["exit_code"] == 4, r.stdout
        assert doc["status"] == "unreachable" and "unreachable" in doc["reason"]
    r = bench("history", "--out", out, "--db", "mysql://x/y", "--json")
    assert r.returncode == 2  # bad input stays bad usage
    # a run records locally and says in its result that the shared database was missed
    r = bench("run", "recipes/flow.yaml", "--json", "--out", tmp_path / "runs", "--db", url)
    doc = json.loads(r.stdout)
    assert r.returncode == 0 and doc["database"]["reached"] is False
    assert (
        "unreachable" in doc["database"]["reason"] and "bench db sync" in doc["database"]["reason"]
    )
    assert "database" not in one_run[1]  # the runs folder's own index: no such key


def test_data_files_count_steps_from_1_and_old_records_still_read(one_run, tmp_path):
    import shutil

    from bench.record import RunRecord

    _, doc = one_run
    d = Path(doc["record_dir"])
    assert sorted(p.name for p in (d / "data").glob("*.h5")) == ["01-flow-001.h5"]
    (a,) = RunRecord.open(d).acquisitions()
    assert (a.step, a.index) == (0, 0)  # the step's index, as results.json counts
    old = tmp_path / d.name  # a record written before: names from 0, run.json without the key
    shutil.copytree(d, old)
    (old / "data" / "01-flow-001.h5").rename(old / "data" / "00-flow-000.h5")
    meta = json.loads((old / "run.json").read_text())
    del meta["data_numbering"]
    (old / "run.json").write_text(json.dumps(meta))
    (a,) = RunRecord.open(old).acquisitions(step=0)
    assert (a.step, a.index, a.name) == (0, 0, "00-flow-000")


def test_export_and_characterize_write_under_the_runs_folder(one_run, tmp_path):
    out, doc = one_run
    r = bench("export", doc["run_id"], "--out", out, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (out / "export" / "checks.csv").is_file() and not (tmp_path / "export").exists()
    assert str(out / "export" / "checks.csv") in r.stdout.splitlines()  # said, on one line
    r = bench("twin", "characterize", "example-servo-40", "--out", tmp_path / "runs", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert list((tmp_path / "runs" / "characterize").glob("*.svg"))
    assert not (tmp_path / "characterize").exists()
