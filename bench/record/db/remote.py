"""The shop's results database as a running bench sees it: best effort, never in the way
of the run.

The run folder and the runs folder's own SQLite index are written first, as before (the
run store is critical: if *they* fail, the run faults). Writes to a shared database are
queued and done by one worker thread, so a slow or vanished server never blocks the
sequencer; the first failure is logged once —
"the results database is unreachable: <masked url> (…); the run is recorded locally —
`bench db sync` pushes it later" — and the rest of the run's writes to it are dropped
(``bench db sync`` pushes the whole run from its folder, in one transaction).
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ...events import StoreError
from ..protocols import ResultsDatabase, RunSink
from .url import DbUrl

log = logging.getLogger(__name__)

#: what is appended to the one line that says the database could not be used
LOCALLY = "the run is recorded locally — `bench db sync` pushes it later"
#: how long the end of a run waits for the queued writes [s]
DRAIN_S = 15.0

Job = Callable[[ResultsDatabase], None]


class Remote:
    """One run's connection to the results database ``url``, owned by a worker thread.
    :meth:`submit` queues a write (a newer write with the same ``key`` replaces one still
    queued: progress rows); :meth:`close` waits for the queue, at most ``drain_s``."""

    def __init__(self, url: DbUrl, root: Path, drain_s: float = DRAIN_S) -> None:
        self.url = url
        self.root = root
        self.drain_s = drain_s
        self.failed = False
        self.reason = ""
        self.written = 0
        self._jobs: queue.Queue[str | None] = queue.Queue()
        self._pending: dict[str, Job] = {}
        self._lock = threading.Lock()
        self._seq = 0
        self._db: ResultsDatabase | None = None
        self._thread = threading.Thread(target=self._work, name="results-db", daemon=True)
        self._thread.start()

    def submit(self, job: Job, key: str | None = None) -> None:
        if self.failed:
            return
        with self._lock:
            if key is not None and key in self._pending:
                self._pending[key] = job  # still queued: the newer one replaces it
                return
            if key is None:
                self._seq += 1
                key = f"#{self._seq}"
            self._pending[key] = job
        self._jobs.put(key)

    def _work(self) -> None:
        while True:
            key = self._jobs.get()
            if key is None:
                break
            with self._lock:
                job = self._pending.pop(key, None)
            if job is None or self.failed:
                continue
            try:
                if self._db is None:
                    from . import open_database

                    db = open_database(self.url, self.root)
                    assert db is not None
                    self._db = db
                job(self._db)
                self.written += 1
            except StoreError as e:
                self._fail(str(e))
            except Exception as e:  # a bug must not take the run down: said once, too
                log.exception("writing to the results database %s", self.url.masked)
                self._fail(f"cannot use the results database {self.url.masked}: {e}")
        if self._db is not None:
            try:
                self._db.close()
            except Exception:
                pass

    def _fail(self, reason: str) -> None:
        if not self.failed:
            self.failed = True
            self.reason = reason
            log.warning("%s; %s", reason, LOCALLY)

    def status(self) -> dict[str, Any]:
        """Whether the run's rows reached the database (after :meth:`close`): ``url``
        (masked), ``reached``, and ``reason`` when not."""
        doc: dict[str, Any] = {"url": self.url.masked, "reached": not self.failed}
        if self.failed:
            doc["reason"] = f"{self.reason}; {LOCALLY}"
        return doc

    def close(self) -> None:
        """Wait for the queued writes (at most ``drain_s``), then stop the worker."""
        self._jobs.put(None)
        self._thread.join(self.drain_s)
        if self._thread.is_alive() and not self.failed:
            self.failed = True
            self.reason = (
                f"the results database did not answer in {self.drain_s:.0f} s: {self.url.masked}"
            )
            log.warning(
                "the results database did not answer in %.0f s: %s; %s",
                self.drain_s,
                self.url.masked,
                LOCALLY,
            )


class MirrorIndex:
    """The runs folder's own index (written first; its errors are the run's) and, best
    effort, the shop's results database (:class:`Remote`): a
    :class:`~bench.record.protocols.RunSink` (readers open the database itself)."""

    def __init__(self, local: RunSink, remote: Remote) -> None:
        self.local = local
        self.remote = remote

    def insert(self, **row: Any) -> None:
        self.local.insert(**row)
        self.remote.submit(lambda db: db.insert(**row))

    def update(self, run_id: str, **row: Any) -> None:
        self.local.update(run_id, **row)
        self.remote.submit(lambda db: db.update(run_id, **row))

    def add_checks(self, rows: list[dict[str, Any]]) -> None:
        self.local.add_checks(rows)
        self.remote.submit(lambda db: db.add_checks(rows))

    def close(self) -> None:
        self.local.close()


def push_campaign(url: DbUrl, root: Path, folder: Path, bench: str | None = None) -> bool:
    """A finished campaign's summary into the results database, best effort (one line
    if it cannot be written: the campaign is recorded locally, ``bench db sync`` pushes
    it later); whether it was written."""
    import socket

    from . import open_database
    from .sync import campaign_row

    row = campaign_row(folder, bench or socket.gethostname())
    if row is None:
        return False
    try:
        db = open_database(url, root)
        assert db is not None
        try:
            db.put_campaign(row)
        finally:
            db.close()
    except StoreError as e:
        log.warning("%s; %s", e, LOCALLY.replace("run", "campaign"))
        return False
    return True
