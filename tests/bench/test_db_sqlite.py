"""The results database on SQLite, nothing installed: the runs folder's index migrated
from ValveBench 0.1, two benches in one database (one history, one trend), ``bench db
sync`` idempotent and whole after ``kill -9``, addresses and their masking."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from conftest import ROOT, bench
from dbruns import clone, run

from bench.record.db import mask, migrations, parse, resolve
from bench.record.db.url import UrlError

OLD_SCHEMA = """
CREATE TABLE runs (
    id TEXT PRIMARY KEY, started REAL, ended REAL, status TEXT, reason TEXT,
    valve TEXT, serial TEXT, operator TEXT, device TEXT, recipe TEXT, recipe_sha256 TEXT,
    software TEXT, summary TEXT, pid INTEGER, host TEXT, dir TEXT
);
CREATE TABLE checks (
    run_id TEXT, step INTEGER, procedure TEXT, characteristic TEXT, unit TEXT,
    value REAL, min REAL, max REAL, nominal REAL, passed INTEGER, time REAL,
    serial TEXT, valve TEXT, device TEXT,
    PRIMARY KEY (run_id, step, characteristic)
);
CREATE INDEX checks_by_name ON checks (characteristic, time);
"""


#: one worker makes the two benches' three runs (two_benches) once; spread over two
#: workers, each made it
pytestmark = pytest.mark.xdist_group("db_sqlite")


@pytest.fixture(scope="module")
def two_benches(tmp_path_factory):
    """Two benches (two runs folders, two names) writing one SQLite results database:
    SN-1 on bench A (worn, then repaired), SN-2 on bench B."""
    base = tmp_path_factory.mktemp("benches")
    db = f"sqlite:///{base / 'shop.sqlite'}"
    a, b = base / "bench-a", base / "bench-b"
    results = [
        run(a, db, "bench-A", "SN-1", twin={"stroke_time_ms": 80.0}),
        run(a, db, "bench-A", "SN-1"),
        run(b, db, "bench-B", "SN-2"),
    ]
    assert [r.status for r in results] == ["failed", "passed", "passed"]
    return base, db, [r.run_id for r in results]


def test_an_index_of_version_0_1_is_migrated_on_open_and_keeps_its_runs(tmp_path):
    path = tmp_path / "index.sqlite"
    old = sqlite3.connect(path)
    old.executescript(OLD_SCHEMA)
    old.execute(
        "INSERT INTO runs (id, started, status, reason, valve, serial, pid, host, dir) "
        "VALUES ('20260101-000000-old', 1.0, 'passed', '', 'v', 'SN-0', 1, 'elsewhere', '/x')"
    )
    old.commit()
    old.close()
    r = bench("history", "--out", tmp_path, "--json")  # a reader opens it
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["runs"]
    assert [(x["run_id"], x["bench"], x["status"]) for x in rows] == [
        ("20260101-000000-old", "", "passed")
    ]
    db = sqlite3.connect(path)
    versions = [v for (v,) in db.execute("SELECT version FROM schema_version ORDER BY 1")]
    assert versions == [m.version for m in migrations.MIGRATIONS]
    tables = {n for (n,) in db.execute("SELECT name FROM sqlite_schema WHERE type = 'table'")}
    assert {"runs", "checks", "benches", "campaigns", "live", "reports"} <= tables


def test_two_benches_one_history_and_one_trend(two_benches):
    base, db, ids = two_benches
    r = bench("history", "--db", db, "--json")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["runs"]
    assert [x["run_id"] for x in rows] == ids[::-1]  # newest first, both benches
    for x in rows:
        assert {"run_id", "bench", "started", "valve", "serial", "operator", "status"} <= set(x)
    assert [x["bench"] for x in rows] == ["bench-B", "bench-A", "bench-A"]
    only_b = json.loads(bench("history", "--db", db, "--bench", "bench-B", "--json").stdout)
    assert [x["run_id"] for x in only_b["runs"]] == [ids[2]]
    # each bench's own folder index holds its own runs only
    own = json.loads(bench("history", "--out", base / "bench-a", "--json").stdout)["runs"]
    assert {x["run_id"] for x in own} == set(ids[:2])
    trend = json.loads(bench("trend", "t90_ms_a100", "--db", db, "--json").stdout)
    assert [v["run_id"] for v in trend["values"]] == ids  # oldest first, across benches
    assert [v["bench"] for v in trend["values"]] == ["bench-A", "bench-A", "bench-B"]
    assert [v["passed"] for v in trend["values"]] == [False, True, True]
    assert all(v["max"] == 50 for v in trend["values"])  # with its limits
    # and each value with its expanded uncertainty and its decision under its rule
    for v in trend["values"]:
        assert 0 < v["uncertainty"] < 0.05 * v["value"], v
        assert (v["decision"], v["rule"]) == ("pass" if v["passed"] else "fail", "simple")
    sn1 = json.loads(bench("trend", "t90_ms_a100", "--db", db, "--serial", "SN-1", "--json").stdout)
    before, after = (v["value"] for v in sn1["values"])
    assert before > 50 > after  # the valve before and after repair


def test_show_and_export_find_a_run_through_the_database(two_benches, tmp_path):
    _base, db, ids = two_benches
    r = bench("show", ids[2][:20], "--db", db, "--bench", "bench-B", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["run_id"] == ids[2] and doc["bench"] == "bench-B"
    r = bench("show", ids[2], "--db", db, "--bench", "bench-A", "--json")
    assert r.returncode == 2 and "bench-A" in json.loads(r.stdout)["reason"]
    r = bench("export", ids[0], ids[2], "--db", db, "--format", "csv", "-o", tmp_path / "x")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "x" / "checks.csv").read_text().count("t90_ms_a100") == 2


def test_sync_is_idempotent_and_rebuilds_a_database_from_the_folders(two_benches, tmp_path):
    base, _, _ids = two_benches
    db = f"sqlite:///{tmp_path / 'rebuilt.sqlite'}"
    counts = []
    for _ in range(2):
        for folder in ("bench-a", "bench-b"):
            r = bench("db", "sync", "--out", base / folder, "--db", db, "--json")
            assert r.returncode == 0, r.stderr
            counts.append(json.loads(r.stdout))
    assert counts == [
        {"pushed": 2, "already": 0, "failed": 0},
        {"pushed": 1, "already": 0, "failed": 0},
        {"pushed": 0, "already": 2, "failed": 0},
        {"pushed": 0, "already": 1, "failed": 0},
    ]
    rebuilt = json.loads(bench("history", "--db", db, "--json").stdout)["runs"]
    shop = json.loads(bench("history", "--db", two_benches[1], "--json").stdout)["runs"]
    keys = ("run_id", "bench", "started", "ended", "status", "serial", "operator", "summary")
    assert [{k: x[k] for k in keys} for x in rebuilt] == [{k: x[k] for k in keys} for x in shop]
    # the bench's own index already has them all, as the bench wrote them while it ran
    r = bench("db", "sync", "--out", base / "bench-a", "--json")
    assert json.loads(r.stdout) == {"pushed": 0, "already": 2, "failed": 0}


def test_a_sync_killed_midway_leaves_whole_runs_and_the_next_one_completes(two_benches, tmp_path):
    base, _, ids = two_benches
    root = tmp_path / "runs"
    copies = clone(base / "bench-a" / ids[0], root, 300)
    db_path = tmp_path / "killed.sqlite"
    db = f"sqlite:///{db_path}"
    assert bench("db", "upgrade", "--db", db).returncode == 0
    p = subprocess.Popen(
        [sys.executable, "-m", "bench.cli", "db", "sync", "--out", root, "--db", db, "--json"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    con = sqlite3.connect(db_path, timeout=30)
    t0 = time.monotonic()
    while con.execute("SELECT count(*) FROM runs").fetchone()[0] < 20:
        assert p.poll() is None, "sync ended before it could be killed"
        assert time.monotonic() - t0 < 60
        time.sleep(0.005)
    p.send_signal(signal.SIGKILL)
    p.wait()
    n = con.execute("SELECT count(*) FROM runs").fetchone()[0]
    assert 20 <= n < len(copies)
    # every run that is there is whole: its row with all its checks
    partial = con.execute(
        "SELECT count(*) FROM runs r WHERE (SELECT count(*) FROM checks c "
        "WHERE c.run_id = r.id) != 1"
    ).fetchone()[0]
    assert partial == 0
    con.close()
    r = bench("db", "sync", "--out", root, "--db", db, "--json")
    assert json.loads(r.stdout) == {"pushed": len(copies) - n, "already": n, "failed": 0}
    r = bench("db", "sync", "--out", root, "--db", db, "--json")
    assert json.loads(r.stdout) == {"pushed": 0, "already": len(copies), "failed": 0}


def test_a_damaged_record_is_counted_failed_and_the_others_go_in(two_benches, tmp_path):
    base, _, ids = two_benches
    root = tmp_path / "runs"
    _good, bad = clone(base / "bench-b" / ids[2], root, 2)
    (root / bad / "run.json").write_text("{not json")
    r = bench("db", "sync", "--out", root, "--db", f"sqlite:///{tmp_path / 'x.sqlite'}", "--json")
    assert r.returncode == 1
    assert json.loads(r.stdout) == {"pushed": 1, "already": 0, "failed": 1}


@pytest.mark.parametrize(
    "url, kind, path",
    [
        ("sqlite:///runs/index.sqlite", "sqlite", "runs/index.sqlite"),
        ("sqlite:////var/lib/vb/shop.sqlite", "sqlite", "/var/lib/vb/shop.sqlite"),
        ("postgresql://qa:s3cr%40t@db.shop:5433/results", "postgresql", None),
        ("postgres://qa@db.shop/results?sslmode=require", "postgresql", None),
    ],
)
def test_addresses(url, kind, path):
    u = parse(url)
    assert u.kind == kind and (str(u.path) if u.path else None) == path
    assert "s3cr" not in u.masked and "s3cr" not in repr(u) and "s3cr" not in str(u)


def test_a_password_is_masked_wherever_an_address_is_shown(tmp_path, monkeypatch):
    assert mask("postgresql://qa:s3cret@h:5/db") == "postgresql://qa:***@h:5/db"
    assert mask("postgresql://h/db?password=s3cret&x=1") == "postgresql://h/db?password=***&x=1"
    monkeypatch.setenv("VALVEBENCH_DB", "sqlite:///from-env.sqlite")
    assert str(resolve(None, tmp_path).path) == "from-env.sqlite"
    monkeypatch.delenv("VALVEBENCH_DB")
    assert resolve(None, tmp_path).path == tmp_path / "index.sqlite"
    with pytest.raises(UrlError) as e:
        parse("mysql://qa:s3cret@h/db")
    assert "s3cret" not in str(e.value)
    r = bench("history", "--db", "mysql://qa:s3cret@h/db", "--json")
    assert r.returncode == 2 and "s3cret" not in r.stdout + r.stderr
    assert "qa:***@h" in json.loads(r.stdout)["reason"]


def test_a_sync_writes_the_uncertainty_into_rows_an_older_version_wrote(two_benches, tmp_path):
    """Rows from before the index held U and decisions (``bench db upgrade`` leaves them
    NULL and '') are rewritten from the records by the next sync; the others stay."""
    base, _, ids = two_benches
    path = tmp_path / "old.sqlite"
    db = f"sqlite:///{path}"
    r = bench("db", "sync", "--out", base / "bench-a", "--db", db, "--json")
    assert json.loads(r.stdout)["pushed"] == 2, r.stdout
    before = json.loads(bench("trend", "t90_ms_a100", "--db", db, "--json").stdout)["values"]
    with sqlite3.connect(path) as c:  # as migration 3 leaves an older version's rows
        c.execute(
            "UPDATE checks SET uncertainty = NULL, decision = '', rule = '' WHERE run_id = ?",
            [ids[0]],
        )
    stale = json.loads(bench("trend", "t90_ms_a100", "--db", db, "--json").stdout)["values"]
    assert stale[0]["uncertainty"] is None and stale[0]["decision"] == "fail"
    assert stale[0]["rule"] is None  # an older row: its verdict, the rule not recorded
    r = bench("db", "sync", "--out", base / "bench-a", "--db", db, "--json")
    assert json.loads(r.stdout) == {"pushed": 1, "already": 1, "failed": 0}
    after = json.loads(bench("trend", "t90_ms_a100", "--db", db, "--json").stdout)["values"]
    assert after == before


def test_an_older_index_on_read_only_media_reads_through_views(tmp_path):
    """An index of schema version 2 that cannot be migrated (on read-only media; the
    tests run as root, who can write anywhere, so the file is opened read-only here as a
    reader on such media opens it): temporary views show the checks' uncertainty,
    decision and rule as not recorded, every read works, and the file is not touched."""
    from bench.record.db.sqlite import SqliteIndex

    path = tmp_path / "index.sqlite"
    old = sqlite3.connect(path)
    old.execute(migrations.VERSION_TABLE.format(**migrations.TYPES["sqlite"]))
    for m in migrations.MIGRATIONS[:2]:
        for statement in m.statements("sqlite"):
            old.execute(statement)
        old.execute("INSERT INTO schema_version VALUES (?, ?, 0)", [m.version, m.description])
    old.execute(
        "INSERT INTO runs (id, started, status, reason, valve, serial, pid, host, dir, bench) "
        "VALUES ('20260101-000000-v2', 1.0, 'passed', '', 'v', 'SN-0', 1, 'elsewhere', '/x', 'A')"
    )
    old.execute(
        "INSERT INTO checks (run_id, step, procedure, characteristic, unit, value, max, "
        "passed, time, serial, valve, device, bench) VALUES ('20260101-000000-v2', 0, 'step', "
        "'t90_ms_a100', 'ms', 7.1, 10, 1, 1.0, 'SN-0', 'v', 'twin', 'A')"
    )
    old.commit()
    old.close()
    before = path.read_bytes()
    index = SqliteIndex.__new__(SqliteIndex)
    index.url, index.path, index._depth = parse(f"sqlite:///{path}"), path, 0
    index.db = sqlite3.connect(f"{path.as_uri()}?mode=ro", uri=True)
    index._compat(2)
    from bench.record.filters import RunFilter

    (row,) = index.checks(RunFilter(characteristic="t90_ms_a100"))
    assert (row["value"], row["uncertainty"], row["decision"], row["rule"]) == (7.1, None, "", "")
    assert [r["run_id"] for r in index.rows()] == ["20260101-000000-v2"]
    index.db.close()
    assert path.read_bytes() == before


@pytest.mark.parametrize(
    "url, secret, shown",
    [
        (
            "postgresql://qa:pa#ss?w0rd@127.0.0.1:1/vb",
            "pa#ss?w0rd",
            "postgresql://qa:***@127.0.0.1:1/vb",
        ),
        (
            "postgresql://qa:se@cr/et99@127.0.0.1:1/vb",
            "se@cr/et99",
            "postgresql://qa:***@127.0.0.1:1/vb",
        ),
    ],
)
def test_a_password_with_reserved_characters_is_masked_up_to_the_last_at(url, secret, shown):
    """Once ``#`` and ``?`` made the address unparsable and it was echoed in clear, and an
    ``@`` or ``/`` cut the mask short (``qa:***@cr/et99@…``)."""
    assert mask(url) == shown
    u = parse(url)
    assert u.password == secret and u.masked == shown
    r = bench("history", "--db", url, "--json")
    assert r.returncode == 4  # nothing listens on port 1: unreachable, retry (not bad usage)
    assert shown in json.loads(r.stdout)["reason"]
    for part in ("pa#ss", "w0rd", "cr/et99", "se@cr"):
        assert part not in r.stdout + r.stderr


def test_an_unparsable_address_never_shows_what_might_be_credentials():
    for url in ("postgresql://qa:pa#ss@h:x/db", "postgresql://qa:s3cr3t/db"):
        with pytest.raises(UrlError) as e:
            parse(url)
        assert "pa#ss" not in str(e.value) and "s3cr3t" not in str(e.value)


def test_an_address_without_password_is_accepted_for_libpq_to_complete():
    """The password belongs in ~/.pgpass or $PGPASSWORD (libpq reads them), not on the
    command line where ps shows it."""
    u = parse("postgresql://qa@db.shop:5433/results")
    assert u.password == "" and u.text == "postgresql://qa@db.shop:5433/results"


def test_an_explicit_sqlite_file_that_does_not_exist_is_exit_2(tmp_path, monkeypatch):
    """``--db sqlite:////nonexistent/dir/x.sqlite`` showed an empty history silently; the
    runs folder's own index not being there yet is still no runs."""
    missing = tmp_path / "nowhere" / "x.sqlite"
    r = bench("history", "--out", tmp_path / "runs", "--db", f"sqlite:///{missing}")
    assert r.returncode == 2 and "--db" in r.stderr and "does not exist" in r.stderr, r.stderr
    assert str(missing) in r.stderr
    monkeypatch.setenv("VALVEBENCH_DB", f"sqlite:///{missing}")
    r = bench("history", "--out", tmp_path / "runs", "--json")
    assert r.returncode == 2 and "$VALVEBENCH_DB" in json.loads(r.stdout)["reason"]
    monkeypatch.delenv("VALVEBENCH_DB")
    r = bench("history", "--out", tmp_path / "runs", "--json")
    assert r.returncode == 0 and json.loads(r.stdout) == {"runs": []}
    assert not missing.exists()


def test_an_index_of_version_3_on_read_only_media_shows_no_orders(tmp_path):
    """Before schema version 4 runs had no repair order: through the views they have
    none ('' stored, None shown) and the orders' notes are an empty table."""
    from bench.record.db.sqlite import SqliteIndex

    path = tmp_path / "index.sqlite"
    old = sqlite3.connect(path)
    old.execute(migrations.VERSION_TABLE.format(**migrations.TYPES["sqlite"]))
    for m in migrations.MIGRATIONS[:3]:
        for statement in m.statements("sqlite"):
            old.execute(statement)
        old.execute("INSERT INTO schema_version VALUES (?, ?, 0)", [m.version, m.description])
    old.execute(
        "INSERT INTO runs (id, started, status, reason, valve, serial, pid, host, dir, bench) "
        "VALUES ('20260101-000000-v3', 1.0, 'passed', '', 'v', 'SN-0', 1, 'elsewhere', '/x', 'A')"
    )
    old.commit()
    old.close()
    before = path.read_bytes()
    index = SqliteIndex.__new__(SqliteIndex)
    index.url, index.path, index._depth = parse(f"sqlite:///{path}"), path, 0
    index.db = sqlite3.connect(f"{path.as_uri()}?mode=ro", uri=True)
    index._compat(3)
    (row,) = index.rows()
    assert (row["order"], row["stage"], row["repair_order"]) == (None, None, "")
    assert index.order_runs("RO-1") == [] and index.order_notes("RO-1") == []
    assert index.order_rows() == []
    index.db.close()
    assert path.read_bytes() == before
    migrated = SqliteIndex(tmp_path)  # writable: migrated on open, the run kept
    assert migrated.version() == migrations.LATEST
    assert [r["order"] for r in migrated.rows()] == [None]
    migrated.close()


def test_an_index_of_version_4_on_read_only_media_gives_the_thinner_certificate(tmp_path):
    """Before schema version 5 the rows had no valve model, customer, step name or limit
    wording: through the views the order still reads, its step named by its procedure,
    its valve by its catalogue id, its limit as min … max."""
    from bench.orders import load_order_db
    from bench.record.db.sqlite import SqliteIndex

    path = tmp_path / "index.sqlite"
    old = sqlite3.connect(path)
    old.execute(migrations.VERSION_TABLE.format(**migrations.TYPES["sqlite"]))
    for m in migrations.MIGRATIONS[:4]:
        for statement in m.statements("sqlite"):
            old.execute(statement)
        old.execute("INSERT INTO schema_version VALUES (?, ?, 0)", [m.version, m.description])
    old.execute(
        "INSERT INTO runs (id, started, status, reason, valve, serial, pid, host, dir, bench, "
        "repair_order, stage) VALUES ('20260101-000000-v4', 1.0, 'passed', '', 'v', 'SN-0', "
        "1, 'elsewhere', '/x', 'A', 'RO-1', 'as-found')"
    )
    old.execute(
        "INSERT INTO checks (run_id, step, procedure, characteristic, unit, value, min, max, "
        "passed, time, serial, valve, device, bench, decision, rule) VALUES "
        "('20260101-000000-v4', 0, 'flow', 'null_bias_pct', '%', 0.2, -1.0, 1.0, 1, 1.0, "
        "'SN-0', 'v', 'twin', 'A', 'pass', 'simple')"
    )
    old.commit()
    old.close()
    before = path.read_bytes()
    index = SqliteIndex.__new__(SqliteIndex)
    index.url, index.path, index._depth = parse(f"sqlite:///{path}"), path, 0
    index.db = sqlite3.connect(f"{path.as_uri()}?mode=ro", uri=True)
    index._compat(4)
    rep = load_order_db(index, "RO-1")
    (row,) = rep.rows
    assert (row.step, row.limit) == ("flow", "-1 … 1")
    assert rep.found is not None and (rep.found.valve_model, rep.found.customer) == ("v", "")
    index.db.close()
    assert path.read_bytes() == before
