"""Live progress of a run, published to the results database for the dashboard's
``/live`` page: one row per run in the ``live`` table (bench, recipe, valve, serial,
state, the step's procedure, progress 0…1, the latest value of every channel), updated
at most every :data:`PUBLISH_S` while samples come in and at once when the state, the
step or the outcome changes. A non-critical listener: if it fails, the run goes on.

The row is written by the run's :class:`~.remote.Remote` worker thread, so the sequencer
never waits for the database; a queued update not yet written is replaced by the next.
``event_time`` is the time of the newest event the row holds, ``updated`` when the bench
handed it over: the dashboard's latency is measured from ``event_time``.
"""

from __future__ import annotations

import logging
import math
import socket
import time
from pathlib import Path
from typing import Any

from ...events import (
    AcquisitionDone,
    AcquisitionStarted,
    ChunkAcquired,
    Handlers,
    RunFinished,
    RunStarted,
    StateChanged,
    StepDone,
    StepStarted,
    handles,
)
from ..protocols import ResultsDatabase
from .base import LIVE_KEEP_S
from .remote import Remote

log = logging.getLogger(__name__)

#: a run's outcome by the sequencer's final state (as :data:`bench.sequencer.STATUS`)
FINAL = {"done": "passed", "failed": "failed", "aborted": "aborted", "fault": "error"}
#: the shortest time between two progress rows while samples come in [s]
PUBLISH_S = 0.2


class LivePublisher(Handlers):
    """Publishes the progress of one run to the results database through ``remote``;
    at the end also the run's report (``report.html`` in ``folder``), to a database that
    keeps reports."""

    critical = False

    def __init__(
        self, remote: Remote, bench: str, valve: str = "", folder: Path | None = None
    ) -> None:
        self.remote = remote
        self.bench = bench
        self.valve = valve
        self.folder = folder
        self.row: dict[str, Any] = {}
        self.total_s = 0.0
        self.done_s = 0.0  # acquisition time of the completed acquisitions
        self.acq_s = 0.0  # of the one in progress
        self.acq_t = 0.0
        self.published = 0.0

    def _publish(self, event_time: float, force: bool = False) -> None:
        t = time.time()
        if not force and t - self.published < PUBLISH_S:
            return
        self.published = t
        if self.total_s > 0:
            progress = min(1.0, (self.done_s + min(self.acq_t, self.acq_s)) / self.total_s)
            self.row["progress"] = round(progress, 4)
        row = {**self.row, "event_time": event_time, "updated": t}
        self.remote.submit(lambda db: db.publish_live(row), key="live")

    @handles(RunStarted)
    def _started(self, e: RunStarted) -> None:
        self.total_s = sum(float(p.get("duration_s") or 0) for p in e.plans)
        meta = e.meta or {}
        self.row = {
            "run_id": e.run_id,
            "bench": self.bench or socket.gethostname(),
            "recipe": e.recipe,
            "valve": self.valve,
            "serial": str(meta.get("serial") or ""),
            "operator": str(meta.get("operator") or ""),
            "state": e.state,
            "status": "running",
            "procedure": "",
            "step": 0,
            "steps": len(e.plans),
            "progress": 0.0,
            "latest": {},
            "started": e.time,
        }
        self.remote.submit(lambda db: db.forget_live(time.time() - LIVE_KEEP_S))
        self._publish(e.time, force=True)

    @handles(StateChanged)
    def _state(self, e: StateChanged) -> None:
        if self.row:
            self.row["state"] = e.state
            status = FINAL.get(e.state)
            if status is not None:  # the outcome is known now, not when the report is made
                self.row["status"] = status
                if status in ("passed", "failed"):
                    self.row["progress"] = 1.0
                    self.total_s = 0.0
            self._publish(e.time, force=True)

    @handles(StepStarted)
    def _step(self, e: StepStarted) -> None:
        if self.row:
            self.row.update(procedure=e.procedure, step=e.index + 1)
            self._publish(e.time, force=True)

    @handles(AcquisitionStarted)
    def _acquisition(self, e: AcquisitionStarted) -> None:
        self.acq_s, self.acq_t = float(e.duration_s), 0.0

    @handles(ChunkAcquired)
    def _chunk(self, e: ChunkAcquired) -> None:
        if not self.row or len(e.chunk) == 0:
            return
        self.acq_t = float(e.chunk.t[-1])
        now = time.time()
        if now - self.published < PUBLISH_S:
            return
        latest = {}
        for name, values in e.chunk.data.items():
            if name in e.chunk.absent or len(values) == 0:
                continue
            v = float(values[-1])
            if math.isfinite(v):
                latest[name] = round(v, 6)
        self.row["latest"] = latest
        self._publish(e.time)

    @handles(AcquisitionDone)
    def _acquisition_done(self, e: AcquisitionDone) -> None:
        self.done_s += self.acq_s
        self.acq_s = self.acq_t = 0.0

    @handles(StepDone)
    def _step_done(self, e: StepDone) -> None:
        if self.row:
            self._publish(e.time, force=True)

    @handles(RunFinished)
    def _finished(self, e: RunFinished) -> None:
        if not self.row:
            return
        self.row.update(state=e.state, status=str(e.result.status))
        if str(e.result.status) in ("passed", "failed"):
            self.row["progress"] = 1.0
            self.total_s = 0.0
        self._publish(e.time, force=True)
        report = self.folder / "report.html" if self.folder is not None else None
        if report is not None and report.exists():
            run_id = e.run_id

            def push(db: ResultsDatabase) -> None:
                if db.keeps_reports:
                    db.put_report(run_id, report.read_text(encoding="utf-8"))

            self.remote.submit(push)
