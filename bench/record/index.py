"""The index of runs: one row per run and one per check, for history, trends and exports
without opening every record. :class:`~bench.record.protocols.RunIndex` (reads) and
:class:`~bench.record.protocols.RunSink` (a run's writes) are the interfaces;
:class:`SqliteIndex` the embedded implementation (``<runs folder>/index.sqlite``, WAL, so
a reader never blocks a running bench) and :mod:`bench.record.db` a shop's PostgreSQL
server behind the same interfaces (``--db URL``). The run folder stays the truth: an index
can always be rebuilt from the records (``bench db sync``).

The rows' columns live in :mod:`.columns`, the interfaces in :mod:`.protocols`, the
filter in :mod:`.filters`; this module names them together for the record's users (the
implementations import none of it).
"""

from __future__ import annotations

from pathlib import Path

from .columns import CHECK_COLUMNS, RUN_COLUMNS, alive, check_row, shown_status
from .db.sqlite import SqliteIndex
from .filters import RunFilter
from .format import INDEX
from .protocols import ResultsDatabase, RunIndex, RunSink

__all__ = [
    "CHECK_COLUMNS",
    "RUN_COLUMNS",
    "ResultsDatabase",
    "RunFilter",
    "RunIndex",
    "RunSink",
    "SqliteIndex",
    "alive",
    "check_row",
    "open_index",
    "shown_status",
]


def open_index(root: Path, readonly: bool = False) -> SqliteIndex | None:
    """The index of the runs folder ``root``; for reading, None when there is none."""
    if readonly and not (root / INDEX).exists():
        return None
    return SqliteIndex(root, readonly=readonly)
