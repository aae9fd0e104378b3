"""The results database's schema as numbered migrations, the same on SQLite and
PostgreSQL. ``bench db upgrade`` applies the missing ones to a server; the runs folder's
own SQLite index is migrated when it is opened (an index written by an older version
keeps working). A database is never edited by hand: its version is the highest row of
``schema_version``, and a program refuses a database newer than itself.

Types are written once for both: ``{real}`` (a float64: epoch seconds, measured values —
SQLite's REAL, PostgreSQL's DOUBLE PRECISION, never its 4-byte REAL), ``{int}`` (64-bit).
"""

from __future__ import annotations

from dataclasses import dataclass

TYPES = {
    "sqlite": {"real": "REAL", "int": "INTEGER"},
    "postgresql": {"real": "DOUBLE PRECISION", "int": "BIGINT"},
}


@dataclass(frozen=True)
class Migration:
    version: int
    description: str
    sql: str

    def statements(self, dialect: str) -> list[str]:
        """The migration's statements for ``dialect`` (``sqlite`` or ``postgresql``)."""
        text = self.sql.format(**TYPES[dialect])
        return [s.strip() for s in text.split(";") if s.strip()]


MIGRATIONS: tuple[Migration, ...] = (
    Migration(
        1,
        "runs and checks (the index of ValveBench 0.1)",
        """
        CREATE TABLE IF NOT EXISTS runs (
            id TEXT PRIMARY KEY, started {real}, ended {real}, status TEXT, reason TEXT,
            valve TEXT, serial TEXT, operator TEXT, device TEXT, recipe TEXT,
            recipe_sha256 TEXT, software TEXT, summary TEXT, pid {int}, host TEXT, dir TEXT
        );
        CREATE TABLE IF NOT EXISTS checks (
            run_id TEXT, step {int}, procedure TEXT, characteristic TEXT, unit TEXT,
            value {real}, min {real}, max {real}, nominal {real}, passed {int}, time {real},
            serial TEXT, valve TEXT, device TEXT,
            PRIMARY KEY (run_id, step, characteristic)
        );
        CREATE INDEX IF NOT EXISTS checks_by_name ON checks (characteristic, time)
        """,
    ),
    Migration(
        2,
        "benches: the bench of every run and check; campaign summaries; live progress; reports",
        """
        ALTER TABLE runs ADD COLUMN bench TEXT NOT NULL DEFAULT '';
        ALTER TABLE checks ADD COLUMN bench TEXT NOT NULL DEFAULT '';
        CREATE INDEX runs_by_started ON runs (started);
        CREATE INDEX runs_by_bench ON runs (bench, started);
        CREATE INDEX runs_by_serial ON runs (serial, started);
        CREATE INDEX runs_by_valve ON runs (valve, started);
        CREATE INDEX checks_by_run ON checks (run_id);
        CREATE TABLE benches (
            name TEXT PRIMARY KEY, host TEXT, software TEXT, first_seen {real},
            last_seen {real}
        );
        CREATE TABLE campaigns (
            id TEXT PRIMARY KEY, bench TEXT NOT NULL DEFAULT '', name TEXT, status TEXT,
            members {int}, errors {int}, started {real}, wall_s {real}, recipe TEXT,
            summary TEXT, dir TEXT
        );
        CREATE INDEX campaigns_by_started ON campaigns (started);
        CREATE TABLE live (
            run_id TEXT PRIMARY KEY, bench TEXT NOT NULL DEFAULT '', recipe TEXT,
            valve TEXT, serial TEXT, operator TEXT, state TEXT, status TEXT,
            procedure TEXT, step {int}, steps {int}, progress {real}, latest TEXT,
            started {real}, event_time {real}, updated {real}
        );
        CREATE INDEX live_by_updated ON live (updated);
        CREATE TABLE reports (run_id TEXT PRIMARY KEY, html TEXT, written {real})
        """,
    ),
    Migration(
        3,
        "each check's expanded uncertainty (k = 2), its decision and the decision rule",
        """
        ALTER TABLE checks ADD COLUMN uncertainty {real};
        ALTER TABLE checks ADD COLUMN decision TEXT NOT NULL DEFAULT '';
        ALTER TABLE checks ADD COLUMN rule TEXT NOT NULL DEFAULT ''
        """,
    ),
    Migration(
        4,
        "repair orders: each run's order, stage and part number; the orders' findings and parts",
        """
        ALTER TABLE runs ADD COLUMN repair_order TEXT NOT NULL DEFAULT '';
        ALTER TABLE runs ADD COLUMN stage TEXT NOT NULL DEFAULT '';
        ALTER TABLE runs ADD COLUMN part TEXT NOT NULL DEFAULT '';
        CREATE INDEX runs_by_order ON runs (repair_order, started);
        CREATE TABLE order_notes (
            id TEXT PRIMARY KEY, repair_order TEXT NOT NULL, bench TEXT NOT NULL DEFAULT '',
            time {real}, operator TEXT NOT NULL DEFAULT '', finding TEXT NOT NULL DEFAULT '',
            parts TEXT NOT NULL DEFAULT '[]'
        );
        CREATE INDEX order_notes_by_order ON order_notes (repair_order, time)
        """,
    ),
    Migration(
        5,
        "what an order's certificate states: each run's valve model and customer; each "
        "check's step name and its limit as the recipe words it",
        """
        ALTER TABLE runs ADD COLUMN valve_model TEXT NOT NULL DEFAULT '';
        ALTER TABLE runs ADD COLUMN customer TEXT NOT NULL DEFAULT '';
        ALTER TABLE checks ADD COLUMN step_name TEXT NOT NULL DEFAULT '';
        ALTER TABLE checks ADD COLUMN limit_text TEXT NOT NULL DEFAULT ''
        """,
    ),
)
#: the schema version this program writes and reads
LATEST = MIGRATIONS[-1].version

VERSION_TABLE = (
    "CREATE TABLE IF NOT EXISTS schema_version "
    "(version INTEGER PRIMARY KEY, description TEXT, applied {real})"
)


def pending(current: int) -> list[Migration]:
    """The migrations a database at version ``current`` lacks, in order."""
    return [m for m in MIGRATIONS if m.version > current]
