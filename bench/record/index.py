"""The index of runs: one row per run and one per check, for history, trends and exports
without opening every record. :class:`RunIndex` is the interface; :class:`SqliteIndex`
the embedded implementation (``<runs folder>/index.sqlite``, WAL, so a reader never
blocks a running bench) and :mod:`bench.record.db` a shop's PostgreSQL server behind the
same interface (``--db URL``). The run folder stays the truth: an index can always be
rebuilt from the records (``bench db sync``).
"""

from __future__ import annotations

import os
import socket
from pathlib import Path
from typing import Any, Protocol

from ..outcome import Outcome
from .format import INDEX

#: the columns of a run row, in order
RUN_COLUMNS = (
    "id",
    "started",
    "ended",
    "status",
    "reason",
    "valve",
    "serial",
    "operator",
    "device",
    "recipe",
    "recipe_sha256",
    "software",
    "summary",
    "pid",
    "host",
    "dir",
)
#: the columns of a check row, in order
CHECK_COLUMNS = (
    "run_id",
    "step",
    "procedure",
    "characteristic",
    "unit",
    "value",
    "min",
    "max",
    "nominal",
    "passed",
    "time",
    "serial",
    "valve",
    "device",
    "uncertainty",
    "decision",
    "rule",
)


def check_row(
    run_id: str,
    step: int,
    procedure: str,
    check: Any,
    params: dict[str, Any],
    *,
    time: float,
    serial: str,
    valve: str,
    device: str,
    bench: str,
) -> dict[str, Any]:
    """The index row of one check (a :class:`~bench.record.reader.CheckRecord`) of a
    run's step: its value with its expanded uncertainty (k = 2, None where not
    determined), limits, decision under its rule, and where and when it was measured."""
    from procedures import PROCEDURES

    proc = PROCEDURES.get(procedure)
    d = proc.describe(check.name, params) if proc else None
    return {
        "run_id": run_id,
        "step": step,
        "procedure": procedure,
        "characteristic": check.name,
        "unit": d.unit if d else "",
        "value": check.value,
        "min": check.min,
        "max": check.max,
        "nominal": check.nominal,
        "passed": int(check.passed),
        "time": time,
        "serial": serial,
        "valve": valve,
        "device": device,
        "uncertainty": check.uncertainty,
        "decision": check.decision,
        "rule": check.rule,
        "bench": bench,
    }


def alive(pid: int | None, host: str | None) -> bool:
    """Whether the process that wrote a 'running' record still runs (another host's run
    cannot be told, and counts as alive)."""
    if host != socket.gethostname():
        return True
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def shown_status(status: str, reason: str, pid: int | None, host: str | None) -> tuple[str, str]:
    """(status, reason) as a reader shows them: a ``running`` run whose process is gone
    is ``interrupted``."""
    if status == Outcome.RUNNING and not alive(pid, host):
        return Outcome.INTERRUPTED.value, reason or "the bench process ended without closing it"
    return status, reason


class RunIndex(Protocol):
    """What the bench needs of a run index (the embedded SQLite one, or a shop's
    database server). Every method raises :class:`~bench.events.StoreError` naming the
    index when it cannot be used."""

    def insert(self, **row: Any) -> None:
        """Add (or update) the row of a run (keys: :data:`RUN_COLUMNS` and ``bench``)."""

    def update(self, run_id: str, **row: Any) -> None:
        """Change columns of a run's row."""

    def add_checks(self, rows: list[dict[str, Any]]) -> None:
        """One row per check of a finished step (keys: :data:`CHECK_COLUMNS`)."""

    def rows(
        self,
        *,
        serial: str | None = None,
        valve: str | None = None,
        status: str | None = None,
        since: float | None = None,
        until: float | None = None,
        bench: str | None = None,
        limit: int | None = None,
        offset: int = 0,
    ) -> list[dict[str, Any]]:
        """The runs, newest first, filtered, a page of at most ``limit`` (0: all);
        status as shown (:func:`shown_status`)."""
        ...

    def checks(
        self,
        characteristic: str,
        *,
        valve: str | None = None,
        serial: str | None = None,
        procedure: str | None = None,
        bench: str | None = None,
        limit: int | None = None,
    ) -> list[dict[str, Any]]:
        """The recorded values of ``characteristic`` (the newest ``limit``), oldest
        first."""
        ...

    def close(self) -> None: ...


# the implementations (imported last: they build on the names above)
from .db.sqlite import SqliteIndex as SqliteIndex  # noqa: E402  (re-exported)


def open_index(root: Path, readonly: bool = False) -> SqliteIndex | None:
    """The index of the runs folder ``root``; for reading, None when there is none."""
    if readonly and not (root / INDEX).exists():
        return None
    return SqliteIndex(root, readonly=readonly)
