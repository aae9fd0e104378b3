"""What callers use of a results database, as protocols (runtime-checkable, one per
capability): :class:`RunIndex` the reads every reader needs (history, trends, finding a
run), :class:`RunSink` the writes of a run as it happens (the run store), and the
capabilities some databases have and some wrappers lack — :class:`ReportStore`,
:class:`LiveFeed`, :class:`CampaignStore`, :class:`OrderStore`, :class:`SyncTarget`,
:class:`Migratable`.
:class:`ResultsDatabase` is all of them: what :func:`bench.record.db.open_database`
returns (the SQLite index, a PostgreSQL server).

Every method raises :class:`~bench.events.StoreError` naming the (masked) database when
it cannot be used.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from .filters import RunFilter

if TYPE_CHECKING:
    from .db.url import DbUrl


@runtime_checkable
class Closable(Protocol):
    def close(self) -> None:
        """Release the connection."""


@runtime_checkable
class RunSink(Closable, Protocol):
    """What the run store writes as a run happens."""

    def insert(self, **row: Any) -> None:
        """Add (or update) the row of a run (keys: ``RUN_COLUMNS`` and ``bench``)."""

    def update(self, run_id: str, **row: Any) -> None:
        """Change columns of a run's row."""

    def add_checks(self, rows: list[dict[str, Any]]) -> None:
        """One row per check of a finished step (keys: ``CHECK_COLUMNS`` and ``bench``)."""


@runtime_checkable
class RunIndex(Closable, Protocol):
    """What readers use: runs and checks, filtered (:class:`RunFilter`)."""

    url: DbUrl

    def rows(self, where: RunFilter = ...) -> list[dict[str, Any]]:
        """The runs, newest first, filtered, one page (``where.limit``; 0: all); status
        as shown (a running run whose process is gone: interrupted)."""
        ...

    def count(self, where: RunFilter = ...) -> int:
        """How many runs ``where`` selects (regardless of its page)."""
        ...

    def run(self, run_id: str) -> dict[str, Any] | None:
        """One run's row, or None."""
        ...

    def find(self, prefix: str, bench: str | None = None, limit: int = 2) -> list[dict[str, Any]]:
        """Runs whose id is ``prefix`` or starts with it."""
        ...

    def checks(self, where: RunFilter) -> list[dict[str, Any]]:
        """The check rows ``where`` selects (the newest ``where.limit``), oldest first."""
        ...

    def run_checks(self, run_id: str) -> list[dict[str, Any]]:
        """The check rows of one run, by step and characteristic."""
        ...

    def characteristics(self, limit: int = 500) -> list[str]:
        """The names of the recorded characteristics, sorted."""
        ...

    def benches(self) -> list[dict[str, Any]]:
        """Every bench that recorded a run, by name."""
        ...


@runtime_checkable
class ReportStore(Protocol):
    """Run reports kept in the database (where :attr:`keeps_reports`)."""

    keeps_reports: bool

    def report(self, run_id: str) -> str | None: ...

    def put_report(self, run_id: str, html: str) -> None: ...


@runtime_checkable
class LiveFeed(Protocol):
    """The progress of runs in progress."""

    def publish_live(self, row: dict[str, Any]) -> None: ...

    def forget_live(self, older_than: float) -> None: ...

    def live(self, since: float = 0.0, limit: int = 100) -> list[dict[str, Any]]: ...

    def live_run(self, run_id: str) -> dict[str, Any] | None: ...


@runtime_checkable
class CampaignStore(Protocol):
    """Campaign summaries."""

    def put_campaign(self, row: dict[str, Any]) -> None: ...

    def campaigns(self, limit: int = 100, offset: int = 0) -> list[dict[str, Any]]: ...

    def campaign(self, ident: str) -> dict[str, Any] | None: ...


@runtime_checkable
class OrderStore(Protocol):
    """Repair orders: their runs (by the runs' ``repair_order``) and notes."""

    def order_runs(self, order: str) -> list[dict[str, Any]]: ...

    def order_rows(self, limit: int = ...) -> list[dict[str, Any]]: ...

    def put_notes(self, order: str, notes: Sequence[dict[str, Any]]) -> None: ...

    def order_notes(self, order: str) -> list[dict[str, Any]]: ...


@runtime_checkable
class OrderIndex(RunIndex, OrderStore, Protocol):
    """What reads a repair order: its runs, their checks, its notes."""


@runtime_checkable
class SyncTarget(Protocol):
    """What ``bench db sync`` compares and writes, a whole run at a time."""

    keeps_reports: bool

    def sync_state(self, ids: Sequence[str]) -> dict[str, tuple[Any, ...]]: ...

    def put_run(
        self, row: dict[str, Any], checks: list[dict[str, Any]], report: str | None = None
    ) -> None: ...

    def put_campaign(self, row: dict[str, Any]) -> None: ...

    def put_notes(self, order: str, notes: Sequence[dict[str, Any]]) -> None: ...


@runtime_checkable
class Migratable(Protocol):
    """A schema of numbered migrations."""

    def version(self) -> int: ...

    def upgrade(self) -> list[int]: ...

    def check_schema(self) -> None: ...


@runtime_checkable
class ResultsDatabase(
    RunIndex,
    RunSink,
    ReportStore,
    LiveFeed,
    CampaignStore,
    OrderStore,
    SyncTarget,
    Migratable,
    Protocol,
):
    """A whole results database (the SQLite index, a PostgreSQL server)."""
