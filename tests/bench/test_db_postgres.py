"""The results database on a real PostgreSQL server (``$VALVEBENCH_TEST_PG``, or a
throw-away cluster of the test's own; skipped, saying why, without PostgreSQL): schema
upgrades, two benches in one database, the server stopped during a run, ``bench db
sync`` after ``kill -9`` and from two benches at once, and the password nowhere."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest
from conftest import ROOT, bench, need
from dbruns import SHORT, clone, run
from dbserver import shared_server, start_cluster

psycopg = pytest.importorskip("psycopg")
# one worker runs them all (pyproject: --dist loadgroup): some stop and restart the
# shared server, which would cut another test's connections in the middle of its work
pytestmark = [pytest.mark.postgres, pytest.mark.xdist_group("postgres")]

from bench.record.db import migrations  # noqa: E402


@pytest.fixture(scope="module")
def server():
    try:
        return shared_server()
    except RuntimeError as e:
        need(
            "postgres",
            False,
            f"no PostgreSQL server: {e} (set $VALVEBENCH_TEST_PG, or install postgresql)",
        )


@pytest.fixture
def pg(server):
    """A new database on the server, upgraded to the schema."""
    url = server.create_db()
    r = bench("db", "upgrade", "--db", url, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    return url


def count(url: str, sql: str) -> int:
    with psycopg.connect(url) as c:
        return int(c.execute(sql).fetchone()[0])


def test_upgrade_creates_the_schema_once_and_a_program_refuses_an_older_one(server):
    url = server.create_db()
    r = bench("history", "--db", url, "--json")
    assert r.returncode == 2
    reason = json.loads(r.stdout)["reason"]
    assert "bench db upgrade" in reason and "schema version 0" in reason
    assert server.password not in r.stdout + r.stderr and ":***@" in reason
    results: list[list[int]] = []

    def upgrade():  # two at once: one applies the migrations, the other finds them
        from pathlib import Path

        from bench.record.db import open_database

        db = open_database(url, Path("."), check=False)
        results.append(db.upgrade())
        db.close()

    threads = [threading.Thread(target=upgrade) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(results) == [[], [m.version for m in migrations.MIGRATIONS]]
    r = bench("db", "upgrade", "--db", url, "--json")
    doc = json.loads(r.stdout)
    assert doc["applied"] == [] and doc["version"] == migrations.LATEST
    assert server.password not in r.stdout
    assert json.loads(bench("history", "--db", url, "--json").stdout) == {"runs": []}


def test_two_benches_and_one_postgresql_one_history_one_trend(server, pg, tmp_path):
    a, b = tmp_path / "bench-a", tmp_path / "bench-b"
    ids = [
        run(a, pg, "bench-A", "SN-1", twin={"stroke_time_ms": 80.0}).run_id,
        run(b, pg, "bench-B", "SN-1").run_id,
        run(b, pg, "bench-B", "SN-2").run_id,
    ]
    rows = json.loads(bench("history", "--db", pg, "--json").stdout)["runs"]
    assert [(x["run_id"], x["bench"], x["operator"]) for x in rows] == [
        (ids[2], "bench-B", "ada"),
        (ids[1], "bench-B", "ada"),
        (ids[0], "bench-A", "ada"),
    ]
    assert [x["status"] for x in rows] == ["passed", "passed", "failed"]
    trend = json.loads(
        bench("trend", "t90_ms_a100", "--db", pg, "--serial", "SN-1", "--json").stdout
    )
    assert [(v["run_id"], v["bench"], v["passed"]) for v in trend["values"]] == [
        (ids[0], "bench-A", False),
        (ids[1], "bench-B", True),
    ]
    only_a = json.loads(bench("history", "--db", pg, "--bench", "bench-A", "--json").stdout)
    assert [x["run_id"] for x in only_a["runs"]] == [ids[0]]
    assert count(pg, "SELECT count(*) FROM benches") == 2
    assert count(pg, "SELECT count(*) FROM reports") == 3  # the office sees the reports
    # what the bench wrote while it ran is what a sync would write: nothing to push
    for folder in (a, b):
        r = bench("db", "sync", "--out", folder, "--db", pg, "--json")
        assert json.loads(r.stdout)["pushed"] == 0, r.stdout
    # the password is in no file of the records
    for path in tmp_path.rglob("*"):
        if path.is_file() and path.suffix != ".sqlite":
            assert server.password.encode() not in path.read_bytes(), path


@pytest.fixture
def restartable(server):
    """A server this test may stop and start: the shared one when we can restart it,
    else a throw-away cluster of its own."""
    if server.can_restart:
        yield server
        return
    own = start_cluster({"fsync": "off"})
    try:
        yield own
    finally:
        own.remove()


@pytest.mark.realtime
def test_postgres_stopped_during_a_run(restartable, tmp_path):
    """The run completes and is recorded locally (its own exit code, one line saying the
    database is unreachable); after the restart ``bench db sync`` brings it in once."""
    url = restartable.create_db()
    assert bench("db", "upgrade", "--db", url).returncode == 0
    out = tmp_path / "runs"
    p = subprocess.Popen(
        [
            *(sys.executable, "-m", "bench.cli", "run", SHORT, "--realtime", "--no-ui"),
            *("--json", "--out", out, "--db", url, "--bench", "bench-A", "--serial", "SN-7"),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        t0 = time.monotonic()
        while count(url, "SELECT count(*) FROM live WHERE progress > 0") == 0:
            assert p.poll() is None, p.communicate()
            assert time.monotonic() - t0 < 60
            time.sleep(0.05)
        restartable.stop()
        stdout, stderr = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
        restartable.start()
    assert p.returncode == 0, stderr
    result = json.loads(stdout)
    assert result["status"] == "passed"
    lines = [line for line in stderr.splitlines() if "unreachable" in line]
    assert len(lines) == 1, stderr
    assert "the run is recorded locally" in lines[0] and "bench db sync" in lines[0]
    assert ":***@127.0.0.1" in lines[0] and restartable.password not in stderr + stdout
    # locally: the run folder and its index have it whole
    local = json.loads(bench("history", "--out", out, "--json").stdout)["runs"]
    assert [(x["run_id"], x["status"]) for x in local] == [(result["run_id"], "passed")]
    assert count(url, "SELECT count(*) FROM runs WHERE status = 'passed'") == 0
    assert count(url, "SELECT count(*) FROM live WHERE status = 'running'") == 1  # stuck
    r = bench("db", "sync", "--out", out, "--db", url, "--json")
    assert json.loads(r.stdout) == {"pushed": 1, "already": 0, "failed": 0}, r.stderr
    # the live page no longer shows it running
    assert count(url, "SELECT count(*) FROM live WHERE status = 'passed' AND progress = 1") == 1
    r = bench("db", "sync", "--out", out, "--db", url, "--json")
    assert json.loads(r.stdout) == {"pushed": 0, "already": 1, "failed": 0}
    rows = json.loads(bench("history", "--db", url, "--json").stdout)["runs"]
    assert [(x["run_id"], x["status"], x["bench"]) for x in rows] == [
        (result["run_id"], "passed", "bench-A")
    ]
    assert count(url, "SELECT count(*) FROM checks") == 1


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    """One real record to copy."""
    out = tmp_path_factory.mktemp("one")
    return out / run(out).run_id


def test_a_sync_killed_midway_leaves_whole_runs_and_the_next_one_completes(pg, record, tmp_path):
    root = tmp_path / "runs"
    copies = clone(record, root, 300)
    p = subprocess.Popen(
        [sys.executable, "-m", "bench.cli", "db", "sync", "--out", root, "--db", pg],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    t0 = time.monotonic()
    while count(pg, "SELECT count(*) FROM runs") < 20:
        assert p.poll() is None, "sync ended before it could be killed"
        assert time.monotonic() - t0 < 60
        time.sleep(0.005)
    p.send_signal(signal.SIGKILL)
    p.wait()
    n = count(pg, "SELECT count(*) FROM runs")
    assert 20 <= n < len(copies)
    whole = (
        "SELECT count(*) FROM runs r "
        "WHERE (SELECT count(*) FROM checks c WHERE c.run_id = r.id) = 1 "
        "AND (SELECT count(*) FROM reports p WHERE p.run_id = r.id) = 1"
    )
    assert count(pg, whole) == n  # every run there is whole: row, checks, report
    r = bench("db", "sync", "--out", root, "--db", pg, "--json")
    assert json.loads(r.stdout) == {"pushed": len(copies) - n, "already": n, "failed": 0}
    r = bench("db", "sync", "--out", root, "--db", pg, "--json")
    assert json.loads(r.stdout) == {"pushed": 0, "already": len(copies), "failed": 0}
    assert count(pg, "SELECT count(*) FROM checks") == len(copies)


def test_two_benches_syncing_at_once_never_double_or_lose_a_row(pg, record, tmp_path):
    """Two processes push at once: 100 runs each of their own and the same 60 runs (a
    folder both can see), interleaved; every run is there once, whole."""
    a, b = tmp_path / "a", tmp_path / "b"
    mine_a = clone(record, a, 100, "a")
    mine_b = clone(record, b, 100, "b")
    shared = clone(record, a, 60, "s")
    for run_id in shared:
        shutil.copytree(a / run_id, b / run_id)
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "bench.cli", "db", "sync", "--out", d, "--db", pg, "--json"],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for d in (a, b)
    ]
    docs = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=180)
        assert p.returncode == 0, stderr
        docs.append(json.loads(stdout))
    total = len(mine_a) + len(mine_b) + len(shared)
    assert all(d["failed"] == 0 for d in docs)
    assert sum(d["pushed"] + d["already"] for d in docs) == total + len(shared)
    assert count(pg, "SELECT count(*) FROM runs") == total
    assert count(pg, "SELECT count(DISTINCT run_id) FROM checks") == total
    assert count(pg, "SELECT count(*) FROM checks") == total
    for d in (a, b):
        r = bench("db", "sync", "--out", d, "--db", pg, "--json")
        assert json.loads(r.stdout)["pushed"] == 0


def test_the_dashboard_answers_at_once_after_the_server_restarts(restartable, tmp_path):
    """Its pooled connections die with the server: the first requests after a restart
    reconnect instead of answering 503."""
    from starlette.testclient import TestClient

    from bench.record.db import parse
    from bench.web.app import create_app

    url = restartable.create_db()
    assert bench("db", "upgrade", "--db", url).returncode == 0
    with TestClient(create_app(parse(url), [tmp_path])) as c:
        for route in ("/", "/api/runs", "/live", "/api/live"):
            assert c.get(route).status_code == 200, route
        restartable.restart()
        for route in ("/", "/api/runs", "/live", "/api/live", "/", "/api/runs"):
            assert c.get(route).status_code == 200, route


def test_a_synced_run_ends_its_live_row(pg):
    """``put_run`` of a finished run (what ``bench db sync`` writes) ends a live row that
    still says running; a run still running keeps its row."""
    from pathlib import Path

    from bench.record.db import open_database

    db = open_database(pg, Path("."))
    for run_id in ("r-done", "r-going"):
        db.publish_live(
            {
                "run_id": run_id,
                "state": "running",
                "status": "running",
                "progress": 0.4,
                "latest": {},
                "updated": 1.0,
            }
        )
    db.put_run({"id": "r-done", "started": 1.0, "status": "aborted"}, [])
    db.put_run({"id": "r-going", "started": 1.0, "status": "running"}, [])
    rows = {r["run_id"]: r for r in db.live(0)}
    assert (rows["r-done"]["status"], rows["r-done"]["state"]) == ("aborted", "aborted")
    assert rows["r-done"]["progress"] == 0.4 and rows["r-done"]["updated"] > 1.0
    assert rows["r-going"]["status"] == "running" and rows["r-going"]["updated"] == 1.0
    db.close()


def test_an_order_across_two_benches_on_postgresql(pg, tmp_path):
    """As found on bench A (slow: fails), as left on bench B (passes), a note made on
    bench A: the order, read from the server alone, holds both runs with their checks as
    each run's results.json has them, and the note; a sync afterwards writes nothing."""
    a, b = tmp_path / "bench-a", tmp_path / "bench-b"
    found = run(
        a, pg, "bench-A", "SN-7", twin={"stroke_time_ms": 80.0},
        extra_meta={"order": "RO-PG-1", "stage": "as-found"}, customer="Hydraulik Nord",
    )  # fmt: skip
    left = run(
        b, pg, "bench-B", "SN-7", extra_meta={"order": "RO-PG-1", "stage": "as-left"},
        customer="Hydraulik Nord",
    )  # fmt: skip
    r = bench(
        "order", "note", "RO-PG-1", "--finding", "pilot stage sluggish", "--part", "PLT-9",
        "--out", a, "--db", pg, "--bench", "bench-A", "--json",
    )  # fmt: skip
    assert r.returncode == 0 and json.loads(r.stdout)["database"]["reached"], r.stdout
    office = tmp_path / "office"
    r = bench("report", "--order", "RO-PG-1", "--db", pg, "--out", office, "--json")
    assert r.returncode == 0, r.stdout
    doc = json.loads(r.stdout)
    assert doc["runs"] == [
        {"run_id": found.run_id, "stage": "as-found", "status": "failed"},
        {"run_id": left.run_id, "stage": "as-left", "status": "passed"},
    ]
    assert (doc["findings"], doc["parts"]) == (["pilot stage sluggish"], ["PLT-9"])

    def results(folder, run_id):
        d = json.loads((folder / run_id / "results.json").read_text())
        return {c["name"]: c for p in d["procedures"] for c in p["checks"]}

    fa, lb = results(a, found.run_id), results(b, left.run_id)
    assert {c["characteristic"] for c in doc["changes"]} == set(fa)
    for c in doc["changes"]:
        name = c["characteristic"]
        assert c["as_found"]["value"] == fa[name]["value"]  # float64 both ways: exact
        assert c["as_left"]["value"] == lb[name]["value"]
        assert c["as_found"]["uncertainty"] == fa[name]["uncertainty"]
        assert c["as_left"]["decision"] == lb[name]["decision"]
        assert c["change"] == pytest.approx(lb[name]["value"] - fa[name]["value"], rel=1e-12)
    assert server_free(doc, pg)
    assert count(pg, "SELECT count(*) FROM order_notes") == 1
    # the certificate from the server (rows the benches wrote as they ran) is the one
    # the two run folders and bench A's orders file give: model, customer, step names,
    # the limits' wording
    from bench.orders import OrderRun, _report, certificate, load_order_db, read_order
    from bench.record import RunRecord
    from bench.record.db import open_database

    folders = _report(
        "RO-PG-1",
        [OrderRun.of_record(RunRecord.open(a / found.run_id)),
         OrderRun.of_record(RunRecord.open(b / left.run_id))],
        read_order(a, "RO-PG-1")["notes"],
        "",
    )  # fmt: skip
    db = open_database(pg, office, readonly=True)
    assert db is not None
    try:
        from_db = load_order_db(db, "RO-PG-1")
    finally:
        db.close()
    assert from_db.found is not None and from_db.found.customer == "Hydraulik Nord"
    assert from_db.found.valve_model != from_db.found.valve
    assert certificate(from_db) == certificate(folders)
    for folder in (a, b):
        r = bench("db", "sync", "--out", folder, "--db", pg, "--json")
        assert json.loads(r.stdout)["pushed"] == 0, r.stdout
    assert count(pg, "SELECT count(*) FROM order_notes") == 1  # the sync's upsert: once


def server_free(doc: dict, url: str) -> bool:
    """The password is not in the document (its source is the masked address)."""
    from bench.record.db import mask

    return doc["source"] == mask(url) and ":***@" in doc["source"]


def test_a_server_at_schema_3_is_refused_then_upgraded_keeping_its_runs(server):
    """A server of an older version: refused by this program until `bench db upgrade`,
    which applies migrations 4 and 5 alone; its runs are kept, without an order."""
    url = server.create_db()
    with psycopg.connect(url, autocommit=True) as c:
        c.execute(migrations.VERSION_TABLE.format(**migrations.TYPES["postgresql"]))
        for m in migrations.MIGRATIONS[:3]:
            for statement in m.statements("postgresql"):
                c.execute(statement)
            c.execute("INSERT INTO schema_version VALUES (%s, %s, 0)", [m.version, m.description])
        c.execute(
            "INSERT INTO runs (id, started, status, reason, valve, serial, pid, host, dir, "
            "bench) VALUES ('20260101-000000-v3', 1.0, 'passed', '', 'v', 'SN-0', 1, "
            "'elsewhere', '/x', 'A')"
        )
    r = bench("history", "--db", url, "--json")
    assert r.returncode == 2 and "schema version 3" in json.loads(r.stdout)["reason"]
    r = bench("db", "upgrade", "--db", url, "--json")
    assert json.loads(r.stdout)["applied"] == [4, 5], r.stdout
    (row,) = json.loads(bench("history", "--db", url, "--json").stdout)["runs"]
    assert (row["run_id"], row["order"], row["stage"]) == ("20260101-000000-v3", None, None)
    assert count(url, "SELECT count(*) FROM order_notes") == 0
