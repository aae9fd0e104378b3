"""The results database behind :mod:`bench.record.protocols`: the runs folder's
own SQLite index (the default) or a shop's PostgreSQL server, one schema on both
(:mod:`.migrations`), addressed by a URL (:mod:`.url`, ``--db`` / ``$VALVEBENCH_DB``).

Plain SQL (sqlite3 and psycopg 3, no ORM): the schema is small, its migrations are SQL a
DBA can read and apply with psql, the queries are the common subset both servers speak,
and the bench's every command starts without importing a toolkit.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from .base import SchemaError, SqlIndex, Unreachable
from .sqlite import SqliteIndex
from .url import ENV, DbUrl, UrlError, mask, parse, resolve

if TYPE_CHECKING:
    from ..protocols import ResultsDatabase

__all__ = [
    "ENV",
    "DbUrl",
    "SchemaError",
    "SqlIndex",
    "SqliteIndex",
    "Unreachable",
    "UrlError",
    "mask",
    "open_database",
    "parse",
    "resolve",
]


def open_database(
    url: DbUrl | str | None,
    root: Path,
    *,
    readonly: bool = False,
    check: bool = True,
    statement_timeout_ms: int | None = None,
) -> ResultsDatabase | None:
    """The results database ``url`` names (default: ``root``'s ``index.sqlite``); for
    reading, None when it is an SQLite file that does not exist. ``check``: refuse a server
    whose schema is not this program's (SQLite files are migrated instead). StoreError
    (masked address) when it cannot be used."""
    u = url if isinstance(url, DbUrl) else resolve(url, root)
    if u.is_postgres:
        from .postgres import PostgresIndex

        return PostgresIndex(u, check=check, statement_timeout_ms=statement_timeout_ms)
    assert u.path is not None
    if readonly and not u.path.exists():
        return None
    return SqliteIndex(u.path.parent, readonly=readonly, url=u)
