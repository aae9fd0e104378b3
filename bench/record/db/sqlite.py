"""The embedded results database: an SQLite file, by default the runs folder's own
``index.sqlite`` (WAL, so a reader never blocks a running bench; nothing to install).

Opened for writing, an index of an older version is migrated on the spot (one
transaction; two processes opening it at once migrate it once). Opened for reading, it is
migrated too where the file can be written; on read-only media an old index is read as it
is, the columns it lacks shown empty.
"""

from __future__ import annotations

import sqlite3
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ...events import StoreError
from ..filters import RunFilter
from ..format import INDEX, why
from . import migrations
from .base import SchemaError, SqlIndex
from .url import DbUrl, default

#: how long a writer waits for another's transaction before giving up [s]
BUSY_TIMEOUT_S = 30.0


class SqliteIndex(SqlIndex):
    """The SQLite index ``<root>/index.sqlite`` (or the file ``url`` names).
    ``readonly``: for readers (history, show, the dashboard), also on read-only media.

    Raises :class:`StoreError` naming the file when it cannot be created, opened or read
    (a read-only folder, a file that is not an SQLite database)."""

    dialect = "sqlite"

    def __init__(self, root: Path, readonly: bool = False, url: DbUrl | None = None) -> None:
        self.url = url or default(root)
        assert self.url.path is not None
        self.path = self.url.path
        self._depth = 0
        if readonly:
            self.db = self._open_readonly()
            return
        folder = self.path.parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=folder):  # SQLite says "unable to open" only
                pass
        except OSError as e:
            what = "runs folder" if self.path.name == INDEX else "folder"
            raise StoreError(f"the {what} {folder} is not writable: {why(e)}") from e
        self.db = self._connect()
        self._migrate()

    def _connect(self) -> sqlite3.Connection:
        try:
            # opened where a run is prepared, used by its run thread (one at a time)
            db = sqlite3.connect(
                self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False
            )
            db.execute("PRAGMA journal_mode=WAL")
            return db
        except (OSError, sqlite3.Error) as e:
            raise StoreError(f"cannot use the run index {self.path}: {why(e)}") from e

    def _migrate(self) -> None:
        try:
            if self.version() != migrations.LATEST:
                self.upgrade()
        except SchemaError:
            self.db.close()
            raise

    def _open_readonly(self) -> sqlite3.Connection:
        last: Exception | None = None
        for query in ("mode=ro", "immutable=1"):
            try:
                db = sqlite3.connect(
                    f"{self.path.resolve().as_uri()}?{query}",
                    uri=True,
                    timeout=BUSY_TIMEOUT_S,
                    check_same_thread=False,
                )
                db.execute("SELECT count(*) FROM runs")
                self.db = db
                break
            except sqlite3.Error as e:
                last = e
        else:
            raise StoreError(f"cannot read the run index {self.path}: {why(last)}")
        current = self.version()
        if current > migrations.LATEST:
            raise SchemaError(self._newer(current))
        if current < migrations.LATEST:
            try:  # an older index: migrate it where the file can be written
                SqliteIndex(self.path.parent, url=self.url).close()
            except StoreError:
                self._compat(current)
        return self.db

    def _compat(self, current: int) -> None:
        """An old index on read-only media: temporary views in front of its tables show
        what it lacks as empty (the file is not touched): before version 2 the bench of
        every row and the tables of migration 2, before 3 the checks' uncertainty,
        decision and rule, before 4 the runs' repair order, stage and part and the
        orders' notes, before 5 the runs' valve model and customer and the checks' step
        name and limit wording."""
        has_checks = self._table_exists("checks")
        lacking = []  # what the checks table lacks, as select expressions
        run_lacking = []  # and the runs table
        if current < 2:
            run_lacking.append("'' AS bench")
            lacking.append("'' AS bench")
        if current < 3:
            lacking += ["NULL AS uncertainty", "'' AS decision", "'' AS rule"]
        if current < 4:
            run_lacking += ["'' AS repair_order", "'' AS stage", "'' AS part"]
        if current < 5:
            run_lacking += ["'' AS valve_model", "'' AS customer"]
            lacking += ["'' AS step_name", "'' AS limit_text"]
        if run_lacking:
            self.db.execute(
                f"CREATE TEMP VIEW runs AS SELECT *, {', '.join(run_lacking)} FROM main.runs"
            )
        if has_checks and lacking:
            self.db.execute(
                f"CREATE TEMP VIEW checks AS SELECT *, {', '.join(lacking)} FROM main.checks"
            )
        elif not has_checks:  # an index of 0.1 that never held a check: an empty one
            for statement in migrations.MIGRATIONS[0].statements("sqlite")[1:2]:
                self.db.execute(statement.replace("TABLE IF NOT EXISTS", "TEMP TABLE"))
            self.db.execute("ALTER TABLE temp.checks ADD COLUMN bench TEXT NOT NULL DEFAULT ''")
            for m in (migrations.MIGRATIONS[2], migrations.MIGRATIONS[4]):
                for statement in m.statements("sqlite"):
                    if statement.startswith("ALTER TABLE checks"):
                        self.db.execute(
                            statement.replace("ALTER TABLE checks", "ALTER TABLE temp.checks")
                        )
        for m in migrations.MIGRATIONS[1:4]:  # the tables of migrations 2 and 4, empty
            if current < m.version:
                for statement in m.statements("sqlite"):
                    if statement.startswith("CREATE TABLE"):
                        self.db.execute(statement.replace("CREATE TABLE", "CREATE TEMP TABLE", 1))

    # ---- SqlIndex ----------------------------------------------------------------------
    def _raw(self, sql: str, values: Sequence[Any]) -> Any:
        return self.db.execute(sql, list(values))

    def _raw_many(self, sql: str, rows: Sequence[Sequence[Any]]) -> None:
        self.db.executemany(sql, [list(r) for r in rows])

    @contextmanager
    def _begin(self) -> Iterator[None]:
        if self._depth:
            yield
            return
        self.db.execute("BEGIN IMMEDIATE")
        self._depth += 1
        try:
            yield
        except BaseException:
            self._depth -= 1
            self.db.execute("ROLLBACK")
            raise
        self._depth -= 1
        self.db.execute("COMMIT")

    def _driver_errors(self) -> tuple[type[Exception], ...]:
        return (sqlite3.Error,)

    def _error(self, e: Exception) -> StoreError:
        return StoreError(f"cannot use the run index {self.path}: {why(e)}")

    def _table_exists(self, name: str) -> bool:
        rows = self._query(
            "SELECT count(*) AS n FROM sqlite_schema WHERE type IN ('table', 'view') AND name = ?",
            [name],
        )
        if rows[0]["n"]:
            return True
        rows = self._query(
            "SELECT count(*) AS n FROM sqlite_temp_schema WHERE name = ?",
            [name],
        )
        return bool(rows[0]["n"])

    def checks(self, where: RunFilter) -> list[dict[str, Any]]:
        try:
            return super().checks(where)
        except StoreError as e:
            if "no such table" in str(e):  # an index from before the checks table
                return []
            raise

    def close(self) -> None:
        self.db.close()
