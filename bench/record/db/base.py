"""What the SQLite index and the PostgreSQL database share: every query, written once in
the SQL both speak (``?`` placeholders, turned into ``%s`` for psycopg; upserts as
``INSERT … ON CONFLICT … DO UPDATE``, SQLite ≥ 3.24 and PostgreSQL ≥ 9.5).

Every read is bounded (a page, a limit); every write of a whole run is one transaction,
keyed by the run id, so writing it again changes nothing and two benches writing at once
never lose or double a row.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from ...events import StoreError
from ...outcome import Outcome
from ..columns import (
    CERTIFICATE_COLUMNS,
    CHECK_COLUMNS,
    ORDER_COLUMNS,
    RUN_COLUMNS,
    shown_status,
)
from ..filters import EVERY, RunFilter
from . import migrations
from .url import DbUrl

log = logging.getLogger(__name__)

#: the largest page of runs any query returns
MAX_PAGE = 500
#: the most values of one characteristic a trend query returns (the newest ones)
MAX_TREND = 20_000
#: live rows older than this are removed when a new run starts publishing [s]
LIVE_KEEP_S = 86_400.0
#: the columns of a live row, in order
LIVE_COLUMNS = (
    "run_id",
    "bench",
    "recipe",
    "valve",
    "serial",
    "operator",
    "state",
    "status",
    "procedure",
    "step",
    "steps",
    "progress",
    "latest",
    "started",
    "event_time",
    "updated",
)
#: the sequencer's final state of a run by its outcome (a synced run's live row)
FINAL_STATE = {"passed": "done", "failed": "failed", "aborted": "aborted", "error": "fault"}
CAMPAIGN_COLUMNS = (
    "id",
    "bench",
    "name",
    "status",
    "members",
    "errors",
    "started",
    "wall_s",
    "recipe",
    "summary",
    "dir",
)
#: every column of a run row this version writes
ALL_RUN_COLUMNS = (*RUN_COLUMNS, "bench", *ORDER_COLUMNS, *CERTIFICATE_COLUMNS)
#: the columns of an order's note (a finding and/or replaced parts), in order
NOTE_COLUMNS = ("id", "repair_order", "bench", "time", "operator", "finding", "parts")
#: the most runs of repair orders the orders' list reads (the newest)
MAX_ORDER_RUNS = 5000
ALL_CHECK_COLUMNS = (*CHECK_COLUMNS, "bench")


class SchemaError(StoreError):
    """A database whose schema is not this program's: older (``bench db upgrade``) or
    newer (a newer ValveBench wrote it)."""


class Unreachable(StoreError):
    """The database server cannot be reached (or refuses the connection)."""


def _upsert(table: str, cols: Sequence[str], key: Sequence[str]) -> str:
    names = ", ".join(cols)
    marks = ", ".join("?" * len(cols))
    sets = [f"{c} = excluded.{c}" for c in cols if c not in key]
    action = f"DO UPDATE SET {', '.join(sets)}" if sets else "DO NOTHING"
    return f"INSERT INTO {table} ({names}) VALUES ({marks}) ON CONFLICT ({', '.join(key)}) {action}"


class SqlIndex:
    """A results database (:class:`~bench.record.index.RunIndex` and the reads of the
    dashboard and ``bench db sync``). Subclasses connect and say how to run SQL."""

    dialect = "sqlite"
    url: DbUrl
    #: whether run reports are kept in the database (a shared server: the office's
    #: dashboard may not reach a bench's disk); the runs folder's own index does not
    keeps_reports = False

    # ---- what subclasses provide -------------------------------------------------------
    def _raw(self, sql: str, values: Sequence[Any]) -> Any:
        """Execute one statement; returns the cursor (driver errors propagate)."""
        raise NotImplementedError

    def _raw_many(self, sql: str, rows: Sequence[Sequence[Any]]) -> None:
        raise NotImplementedError

    @contextmanager
    def _begin(self) -> Iterator[None]:
        """One transaction (committed on leaving, rolled back on an error)."""
        raise NotImplementedError
        yield  # pragma: no cover

    def _error(self, e: Exception) -> StoreError:
        """A driver error as the StoreError to raise (naming the masked address)."""
        raise NotImplementedError

    def _driver_errors(self) -> tuple[type[Exception], ...]:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    # ---- plumbing ----------------------------------------------------------------------
    def _execute(self, sql: str, values: Sequence[Any] = ()) -> Any:
        try:
            return self._raw(sql, values)
        except self._driver_errors() as e:
            raise self._error(e) from e

    def _executemany(self, sql: str, rows: Sequence[Sequence[Any]]) -> None:
        if not rows:
            return
        try:
            self._raw_many(sql, rows)
        except self._driver_errors() as e:
            raise self._error(e) from e

    def _query(self, sql: str, values: Sequence[Any] = ()) -> list[dict[str, Any]]:
        try:
            cur = self._raw(sql, values)
            names = [d[0] for d in cur.description]
            return [dict(zip(names, r, strict=True)) for r in cur.fetchall()]
        except self._driver_errors() as e:
            raise self._error(e) from e

    @contextmanager
    def transaction(self) -> Iterator[None]:
        """Statements inside run as one transaction; a driver error is a StoreError."""
        try:
            with self._begin():
                yield
        except self._driver_errors() as e:
            raise self._error(e) from e

    # ---- schema ------------------------------------------------------------------------
    def version(self) -> int:
        """The schema version of the database (0: none yet)."""
        if not self._table_exists("schema_version"):
            return 0  # new, or an index of ValveBench 0.1 (migration 1 is a no-op on it)
        rows = self._query("SELECT max(version) AS v FROM schema_version")
        return int(rows[0]["v"] or 0) if rows else 0

    def _table_exists(self, name: str) -> bool:
        raise NotImplementedError

    def _lock_schema(self) -> None:
        """Inside the upgrade's transaction: keep other upgrades out until it commits."""

    def upgrade(self) -> list[int]:
        """Apply the migrations the database lacks, in one transaction; the versions
        applied. SchemaError for a database newer than this program."""
        with self.transaction():
            self._lock_schema()
            self._raw(migrations.VERSION_TABLE.format(**migrations.TYPES[self.dialect]), ())
            current = self.version()
            if current > migrations.LATEST:
                raise SchemaError(self._newer(current))
            done = []
            for m in migrations.pending(current):
                for statement in m.statements(self.dialect):
                    self._raw(statement, ())
                self._raw(
                    "INSERT INTO schema_version (version, description, applied) VALUES (?, ?, ?)",
                    (m.version, m.description, time.time()),
                )
                done.append(m.version)
        for v in done:
            log.info("%s: applied schema migration %d", self.url.masked, v)
        return done

    def _newer(self, current: int) -> str:
        return (
            f"the results database {self.url.masked} has schema version {current}, newer "
            f"than this program's ({migrations.LATEST}): update ValveBench"
        )

    def check_schema(self) -> None:
        """SchemaError unless the database is at this program's version."""
        current = self.version()
        if current > migrations.LATEST:
            raise SchemaError(self._newer(current))
        if current < migrations.LATEST:
            raise SchemaError(
                f"the results database {self.url.masked} has schema version {current}; this "
                f"program needs {migrations.LATEST}: run `bench db upgrade --db URL` once"
            )

    # ---- the writer's side (RunIndex) --------------------------------------------------
    def insert(self, **row: Any) -> None:
        """Add (or update) the row of a run (keys: a subset of :data:`ALL_RUN_COLUMNS`)."""
        with self.transaction():
            self._raw(_upsert("runs", list(row), ["id"]), list(row.values()))
            if row.get("bench"):
                self._touch_bench(str(row["bench"]), row.get("host"), row.get("software"))

    def _touch_bench(self, name: str, host: Any, software: Any) -> None:
        now = time.time()
        self._raw(
            "INSERT INTO benches (name, host, software, first_seen, last_seen) "
            "VALUES (?, ?, ?, ?, ?) ON CONFLICT (name) DO UPDATE SET host = excluded.host, "
            "software = excluded.software, last_seen = excluded.last_seen",
            (name, host, software, now, now),
        )

    def update(self, run_id: str, **row: Any) -> None:
        sets = ", ".join(f"{k} = ?" for k in row)
        self._execute(f"UPDATE runs SET {sets} WHERE id = ?", [*row.values(), run_id])

    def add_checks(self, rows: list[dict[str, Any]]) -> None:
        if not rows:
            return
        cols = list(rows[0])
        with self.transaction():
            self._raw_many(
                _upsert("checks", cols, ["run_id", "step", "characteristic"]),
                [[r[c] for c in cols] for r in rows],
            )

    def put_run(
        self, row: dict[str, Any], checks: list[dict[str, Any]], report: str | None = None
    ) -> None:
        """A whole run — its row, every check, its report — in one transaction: after a
        crash it is either all there or not at all; written again, nothing changes."""
        checks = sorted(checks, key=lambda c: (c["step"], c["characteristic"]))
        with self.transaction():
            self._raw(_upsert("runs", list(row), ["id"]), list(row.values()))
            if row.get("bench"):
                self._touch_bench(str(row["bench"]), row.get("host"), row.get("software"))
            if checks:
                cols = list(checks[0])
                self._raw_many(
                    _upsert("checks", cols, ["run_id", "step", "characteristic"]),
                    [[c[k] for k in cols] for c in checks],
                )
            if report is not None and self.keeps_reports:
                self._raw(
                    _upsert("reports", ["run_id", "html", "written"], ["run_id"]),
                    (row["id"], report, time.time()),
                )
            if row.get("status") not in (None, Outcome.RUNNING):
                self._close_live(str(row["id"]), str(row["status"]))

    def _close_live(self, run_id: str, status: str) -> None:
        """A finished run's live row, if it still says running (the bench lost the
        database before its end, and ``bench db sync`` brought the run later): its
        outcome, touched now so the live page's stream shows it."""
        done = status in (Outcome.PASSED, Outcome.FAILED)
        self._raw(
            "UPDATE live SET status = ?, state = ?, progress = CASE WHEN ? THEN 1.0 "
            "ELSE progress END, updated = ? WHERE run_id = ? AND status = ?",
            [status, FINAL_STATE.get(status, status), done, time.time(), run_id, "running"],
        )

    def put_report(self, run_id: str, html: str) -> None:
        """A run's report (kept only where :attr:`keeps_reports`)."""
        if self.keeps_reports:
            self._execute(
                _upsert("reports", ["run_id", "html", "written"], ["run_id"]),
                (run_id, html, time.time()),
            )

    # ---- runs --------------------------------------------------------------------------
    @staticmethod
    def _where(f: RunFilter, table: str = "runs") -> tuple[str, list[Any]]:
        """The WHERE clause of ``f`` on the runs (``table="runs"``) or on the checks
        (``"checks"``: the time measured for the start, the run's status)."""
        where: list[str] = []
        values: list[Any] = []
        checks = table == "checks"
        for col in ("serial", "valve", "bench"):
            v = getattr(f, col)
            if v:
                where.append(f"{col} = ?")
                values.append(v)
        for col in ("procedure", "characteristic"):
            v = getattr(f, col)
            if v and checks:
                where.append(f"{col} = ?")
                values.append(v)
            elif v:  # runs with such a check
                where.append(f"id IN (SELECT run_id FROM checks WHERE {col} = ?)")
                values.append(v)
        started = "time" if checks else "started"
        if f.since is not None:
            where.append(f"{started} >= ?")
            values.append(f.since)
        if f.until is not None:
            where.append(f"{started} < ?")
            values.append(f.until)
        status = f.status
        of = "run_id IN (SELECT id FROM runs WHERE status {})" if checks else "status {}"
        if status in (Outcome.RUNNING, Outcome.INTERRUPTED):
            # a run whose process died is stored as running and shown as interrupted
            where.append(of.format("IN (?, ?)"))
            values += [Outcome.RUNNING.value, Outcome.INTERRUPTED.value]
        elif status:
            where.append(of.format("= ?"))
            values.append(status)
        return (f" WHERE {' AND '.join(where)}" if where else ""), values

    def rows(self, where: RunFilter = EVERY) -> list[dict[str, Any]]:
        """The runs, newest first, filtered: a page of ``where.limit`` (default
        :data:`MAX_PAGE`; 0: all of them, for the command line's history); status as
        shown (:func:`~bench.record.columns.shown_status`)."""
        clause, values = self._where(where)
        sql = f"SELECT * FROM runs{clause} ORDER BY started DESC, id"
        if where.limit != 0:
            size = MAX_PAGE if where.limit is None else where.limit
            sql += " LIMIT ? OFFSET ?"
            values += [size, (where.page - 1) * size]
        out = [self._shown(r) for r in self._query(sql, values)]
        return [r for r in out if where.status is None or r["status"] == where.status]

    def count(self, where: RunFilter = EVERY) -> int:
        """How many runs ``where`` selects, regardless of its page (a running/interrupted
        filter counts both)."""
        clause, values = self._where(where)
        return int(self._query(f"SELECT count(*) AS n FROM runs{clause}", values)[0]["n"])

    @staticmethod
    def _shown(r: dict[str, Any]) -> dict[str, Any]:
        r["status"], r["reason"] = shown_status(r["status"], r["reason"] or "", r["pid"], r["host"])
        r["run_id"] = r["id"]
        r.setdefault("bench", "")
        for col in (*ORDER_COLUMNS, *CERTIFICATE_COLUMNS):
            r[col] = r.get(col) or ""
        r["order"], r["stage"] = r["repair_order"] or None, r["stage"] or None
        return r

    def run(self, run_id: str) -> dict[str, Any] | None:
        """One run's row, or None."""
        rows = self._query("SELECT * FROM runs WHERE id = ?", [run_id])
        return self._shown(rows[0]) if rows else None

    def find(self, prefix: str, bench: str | None = None, limit: int = 2) -> list[dict[str, Any]]:
        """Runs whose id is ``prefix`` or starts with it (the exact one alone if there is
        one), at most ``limit``."""
        exact = self.run(prefix)
        if exact is not None and (not bench or exact["bench"] == bench):
            return [exact]
        where, values = "substr(id, 1, ?) = ?", [len(prefix), prefix]
        if bench:
            where += " AND bench = ?"
            values.append(bench)
        rows = self._query(
            f"SELECT * FROM runs WHERE {where} ORDER BY id LIMIT ?", [*values, max(1, limit)]
        )
        return [self._shown(r) for r in rows]

    def benches(self) -> list[dict[str, Any]]:
        """Every bench that recorded a run here, by name."""
        return self._query("SELECT * FROM benches ORDER BY name LIMIT ?", [MAX_PAGE])

    # ---- checks ------------------------------------------------------------------------
    def checks(self, where: RunFilter) -> list[dict[str, Any]]:
        """The check rows ``where`` selects (usually of one characteristic), oldest
        first: the newest ``where.limit`` (at most :data:`MAX_TREND`)."""
        clause, values = self._where(where, "checks")
        n = min(where.limit or MAX_TREND, MAX_TREND)
        rows = self._query(
            f"SELECT * FROM checks{clause} ORDER BY time DESC, run_id LIMIT ?", [*values, n]
        )
        rows.reverse()
        return rows

    def characteristics(self, limit: int = 500) -> list[str]:
        """The names of the recorded characteristics, sorted (at most ``limit``)."""
        rows = self._query(
            "SELECT DISTINCT characteristic FROM checks ORDER BY characteristic LIMIT ?",
            [min(limit, MAX_PAGE)],
        )
        return [str(r["characteristic"]) for r in rows]

    def run_checks(self, run_id: str) -> list[dict[str, Any]]:
        return self._query(
            "SELECT * FROM checks WHERE run_id = ? ORDER BY step, characteristic LIMIT ?",
            [run_id, 10_000],
        )

    # ---- repair orders -----------------------------------------------------------------
    def order_runs(self, order: str) -> list[dict[str, Any]]:
        """The runs recorded with the repair order ``order``, oldest first (status as
        shown), at most :data:`MAX_PAGE`."""
        rows = self._query(
            "SELECT * FROM runs WHERE repair_order = ? ORDER BY started, id LIMIT ?",
            [order, MAX_PAGE],
        )
        return [self._shown(r) for r in rows]

    def order_rows(self, limit: int = MAX_ORDER_RUNS) -> list[dict[str, Any]]:
        """The runs of every repair order (the newest ``limit``), newest first."""
        rows = self._query(
            "SELECT * FROM runs WHERE repair_order <> '' ORDER BY started DESC, id LIMIT ?",
            [min(limit, MAX_ORDER_RUNS)],
        )
        return [self._shown(r) for r in rows]

    def put_notes(self, order: str, notes: Sequence[dict[str, Any]]) -> None:
        """An order's notes (keys: :data:`NOTE_COLUMNS`, ``parts`` a list), upserted by
        their id in one transaction: written again, nothing changes."""
        rows = [
            [
                n["id"],
                order,
                n.get("bench") or "",
                float(n["time"]),
                n.get("operator") or "",
                n.get("finding") or "",
                json.dumps(list(n.get("parts") or [])),
            ]
            for n in notes
        ]
        if rows:
            with self.transaction():
                self._raw_many(_upsert("order_notes", NOTE_COLUMNS, ["id"]), rows)

    def order_notes(self, order: str) -> list[dict[str, Any]]:
        """An order's notes, oldest first (``parts`` a list), from every bench."""
        rows = self._query(
            "SELECT * FROM order_notes WHERE repair_order = ? ORDER BY time, id LIMIT ?",
            [order, 10_000],
        )
        for r in rows:
            try:
                parts = json.loads(r["parts"] or "[]")
            except ValueError:
                parts = []
            r["parts"] = [str(p) for p in parts] if isinstance(parts, list) else []
        return rows

    # ---- what sync compares ------------------------------------------------------------
    def sync_state(self, ids: Sequence[str]) -> dict[str, tuple[Any, ...]]:
        """For each of ``ids`` the database has: (status, ended, checks, report kept,
        bench, checks written by an older version — before the index held decisions, or
        step names and the limits' wording: a sync rewrites them —, repair order, stage)."""
        out: dict[str, tuple[Any, ...]] = {}
        for i in range(0, len(ids), 400):
            batch = list(ids[i : i + 400])
            marks = ", ".join("?" * len(batch))
            rows = self._query(
                "SELECT r.id, r.status, r.ended, r.bench, r.repair_order, r.stage, "
                "(SELECT count(*) FROM checks c WHERE c.run_id = r.id) AS n, "
                "(SELECT count(*) FROM reports p WHERE p.run_id = r.id) AS k, "
                "(SELECT count(*) FROM checks c WHERE c.run_id = r.id "
                "AND (c.decision = '' OR c.step_name = '')) AS d "
                f"FROM runs r WHERE r.id IN ({marks})",
                batch,
            )
            for r in rows:
                out[r["id"]] = (
                    r["status"],
                    r["ended"],
                    int(r["n"]),
                    bool(r["k"]),
                    r["bench"],
                    int(r["d"]),
                    r["repair_order"] or "",
                    r["stage"] or "",
                )
        return out

    # ---- live progress -----------------------------------------------------------------
    def publish_live(self, row: dict[str, Any]) -> None:
        """The progress of a run in progress (keys: :data:`LIVE_COLUMNS`)."""
        latest = row.get("latest")
        if latest is not None and not isinstance(latest, str):
            row = {**row, "latest": json.dumps(latest, allow_nan=False)}
        self._execute(_upsert("live", list(row), ["run_id"]), list(row.values()))

    def forget_live(self, older_than: float) -> None:
        self._execute("DELETE FROM live WHERE updated < ?", [older_than])

    def live(self, since: float = 0.0, limit: int = 100) -> list[dict[str, Any]]:
        """Live rows updated after ``since`` [epoch s], oldest change first."""
        rows = self._query(
            "SELECT * FROM live WHERE updated > ? ORDER BY updated LIMIT ?",
            [since, min(limit, MAX_PAGE)],
        )
        for r in rows:
            try:
                r["latest"] = json.loads(r["latest"]) if r["latest"] else {}
            except ValueError:
                r["latest"] = {}
        return rows

    def live_run(self, run_id: str) -> dict[str, Any] | None:
        """The live row of one run (None: it has none)."""
        rows = self._query("SELECT * FROM live WHERE run_id = ?", [run_id])
        if not rows:
            return None
        r = rows[0]
        try:
            r["latest"] = json.loads(r["latest"]) if r["latest"] else {}
        except ValueError:
            r["latest"] = {}
        return r

    # ---- campaigns ---------------------------------------------------------------------
    def put_campaign(self, row: dict[str, Any]) -> None:
        """A campaign's summary (keys: :data:`CAMPAIGN_COLUMNS`; ``summary`` a JSON
        text or a mapping)."""
        if not isinstance(row.get("summary"), str | None):
            row = {**row, "summary": json.dumps(row["summary"], allow_nan=False)}
        self._execute(_upsert("campaigns", list(row), ["id"]), list(row.values()))

    def campaigns(self, limit: int = 100, offset: int = 0) -> list[dict[str, Any]]:
        return self._query(
            "SELECT id, bench, name, status, members, errors, started, wall_s, recipe, dir "
            "FROM campaigns ORDER BY started DESC LIMIT ? OFFSET ?",
            [min(limit, MAX_PAGE), max(0, offset)],
        )

    def campaign(self, ident: str) -> dict[str, Any] | None:
        rows = self._query("SELECT * FROM campaigns WHERE id = ?", [ident])
        if not rows:
            return None
        r = rows[0]
        try:
            r["summary"] = json.loads(r["summary"]) if r["summary"] else {}
        except ValueError:
            r["summary"] = {}
        return r

    # ---- reports -----------------------------------------------------------------------
    def report(self, run_id: str) -> str | None:
        rows = self._query("SELECT html FROM reports WHERE run_id = ?", [run_id])
        return str(rows[0]["html"]) if rows and rows[0]["html"] is not None else None
