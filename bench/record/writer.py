"""Writing a run record (:mod:`bench.record.format`) as the run happens: the run store is
the sequencer's critical listener — if it cannot write, the run faults to safe.
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
import sqlite3
from pathlib import Path
from typing import Any, TextIO

from core.channels import UNITS

from ..events import (
    AcquisitionDiscarded,
    AcquisitionDone,
    AcquisitionStarted,
    ChunkAcquired,
    Event,
    Handlers,
    RunFinished,
    RunStarted,
    StepDone,
    StoreError,
    handles,
)
from ..outcome import Outcome
from .columns import certificate_columns, check_row, order_columns
from .format import (
    DATA_DIR,
    DATA_NUMBERING,
    EVENTS,
    RECIPE,
    RUN_JSON,
    VALVE_DIR,
    PartialStream,
    dumps,
    runs_dir,
    software_version,
    strict,
    why,
    write_atomic,
)
from .index import SqliteIndex
from .protocols import RunSink
from .reader import CheckRecord

log = logging.getLogger(__name__)

#: space set aside at the start of a run and given back when the disk fills, so the
#: record can still be closed (results, events, the index row)
RESERVE_BYTES = 2 * 1024 * 1024


class RunStore(Handlers):
    """The run record, as a critical listener: if it cannot write, the run faults.

    :meth:`open` (before anything moves) creates the run folder and the index row
    check; a failure there is a :class:`StoreError` the caller reports as invalid
    setup. After that, every write failure raises StoreError (the sequencer faults to
    safe); closing the record afterwards does what the disk still allows, using the
    space reserved at the start."""

    critical = True

    def __init__(
        self,
        root: str | Path | None,
        recipe: Any,
        meta: dict[str, Any],
        index: RunSink | None = None,
    ) -> None:
        self.root = runs_dir(root)
        self.recipe = recipe
        self.meta = meta
        self.dir: Path | None = None
        self.index: RunSink | None = index
        self._own_index = index is None
        self._events: TextIO | None = None
        self._open: PartialStream | None = None
        self._results: list[dict[str, Any]] = []
        self._curves: dict[str, Any] = {}
        self._reserve: Path | None = None
        self._units: dict[str, str] = dict(UNITS)
        self._device_kind = ""
        self._meta: dict[str, Any] = {}  # run.json as written at the start
        self.run_id = ""
        #: whether the record was closed whole (set at the end of the run)
        self.complete = False

    @property
    def bench(self) -> str:
        """The bench this run is recorded on (``--bench``, default the host name)."""
        return str(self.meta.get("bench") or socket.gethostname())

    @property
    def folder(self) -> Path:
        """The run folder (StoreError before :meth:`open`)."""
        if self.dir is None:
            raise StoreError("the run record is not open")
        return self.dir

    def open(self, run_id: str) -> None:
        """Create the run folder and open the index; StoreError (naming the path) if the
        runs folder cannot be written or the index is unusable."""
        self.run_id = run_id
        self.dir = self.root / run_id
        if self.index is None:
            self.index = SqliteIndex(self.root)
        try:
            (self.dir / DATA_DIR).mkdir(parents=True, exist_ok=False)
        except OSError as e:
            self._close_index()
            raise StoreError(f"cannot create the run folder {self.dir}: {why(e)}") from e
        try:
            reserve = self.dir / ".reserve"
            with open(reserve, "wb") as f:
                f.write(b"\0" * RESERVE_BYTES)
            self._reserve = reserve
        except OSError as e:
            shutil.rmtree(self.dir, ignore_errors=True)  # nothing of this run is left
            self._close_index()
            raise StoreError(
                f"no room for a run record in {self.root}: {why(e)} "
                f"({shutil.disk_usage(self.root).free:,} bytes free)"
            ) from e

    def discard(self) -> None:
        """Remove the record opened for a run that never started (its device could not
        be opened): the folder holds nothing but the reserved space, and no index row
        names it."""
        self._release_reserve()
        if self.dir is not None and not self._meta:
            shutil.rmtree(self.dir, ignore_errors=True)
            log.info("run %s did not start: its empty record %s removed", self.run_id, self.dir)
        self._close_index()

    def _close_index(self) -> None:
        if self.index is not None and self._own_index:
            self.index.close()

    def _release_reserve(self) -> None:
        if self._reserve is not None:
            self._reserve.unlink(missing_ok=True)
            self._reserve = None

    # ---- listener ----------------------------------------------------------------------
    def on_event(self, event: Event) -> None:
        try:
            if not isinstance(event, ChunkAcquired):
                self._log_event(event)
            super().on_event(event)
        except OSError as e:
            self._release_reserve()  # room to close the record
            where = getattr(e, "filename", None) or self.dir
            raise StoreError(f"cannot write the run record ({where}): {why(e)}") from e

    @handles(RunStarted)
    def _started(self, e: RunStarted) -> None:
        if self.dir is None:
            self.open(e.run_id)
        folder = self.folder
        (folder / RECIPE).write_text(self.recipe.text, encoding="utf-8")
        self._keep_valve_file(folder)
        meta = {
            "run_id": e.run_id,
            "recipe": self.recipe.name,
            "recipe_path": str(self.recipe.path),
            "recipe_sha256": self.recipe.sha256,
            "valve": self.recipe.valve.id,
            "valve_path": str(self.recipe.valve.path),
            "valve_sha256": self.recipe.valve.text_hash,
            "software": software_version(),
            "started": e.time,
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "device": e.device,
            "valve_model": f"{self.recipe.valve.manufacturer} {self.recipe.valve.model}",
            "valve_figures": self.recipe.valve.figures,
            "plans": e.plans,
            DATA_NUMBERING: 1,  # data/01-flow-001.h5: steps and acquisitions from 1
            **self.meta,
        }
        self._meta = meta
        self._write_meta()
        self._units = {**UNITS, **e.device.get("units", {})}
        self._device_kind = e.device.get("kind", "")
        self._events = open(folder / EVENTS, "a", encoding="utf-8")
        self._log_event(e)
        assert self.index is not None
        self.index.insert(
            id=e.run_id,
            started=e.time,
            ended=None,
            status=Outcome.RUNNING.value,
            reason="",
            valve=self.recipe.valve.id,
            serial=self.meta.get("serial", ""),
            operator=self.meta.get("operator", ""),
            device=self._device_kind,
            recipe=self.recipe.name,
            recipe_sha256=self.recipe.sha256,
            software=software_version(),
            summary="",
            pid=os.getpid(),
            host=socket.gethostname(),
            dir=str(folder.resolve()),
            bench=self.bench,
            **order_columns(self.meta),
            **certificate_columns(meta),
        )

    def _keep_valve_file(self, folder: Path) -> None:
        """The valve file as run goes into the record (``valve/<id>.yaml``): a fit or a
        report reads the valve the run measured, also when it was a user's own file."""
        valve = self.recipe.valve
        target = folder / VALVE_DIR / f"{valve.id}.yaml"
        target.parent.mkdir(exist_ok=True)
        try:
            data = Path(valve.path).read_bytes()
        except OSError as e:  # the file went since the recipe was loaded
            log.warning("run %s: the valve file %s is gone: %s", self.run_id, valve.path, why(e))
            return
        target.write_bytes(data)

    def _write_meta(self) -> None:
        write_atomic(self.folder / RUN_JSON, dumps(strict(self._meta)))

    @handles(AcquisitionStarted)
    def _acquisition_started(self, e: AcquisitionStarted) -> None:
        proc = self.recipe.steps[e.step].procedure
        # counted from 1, as the console and the report number the steps (older records,
        # without DATA_NUMBERING in run.json, count from 0: the reader reads both)
        stem = f"{e.step + 1:02d}-{proc}-{e.index + 1:03d}"
        name, k = stem, 1
        data = self.folder / DATA_DIR
        while any((data / f"{name}{sfx}").exists() for sfx in (".h5", ".partial")):
            name, k = f"{stem}-repeat{k}", k + 1
        attrs = {
            "run_id": self.run_id,
            "serial": self.meta.get("serial", ""),
            "operator": self.meta.get("operator", ""),
            "valve": self.recipe.valve.id,
            "recipe": self.recipe.name,
            "recipe_sha256": self.recipe.sha256,
            "procedure": proc,
            "step": e.step,
            "acquisition": e.index,
            "start_time": e.time,
            "waveform": e.waveform,
            "label": e.label,
            "circuit": e.circuit,
            "sample_rate_hz": e.sample_rate_hz,
            "supply_pressure_bar": e.supply_pressure_bar,
            "duration_s": e.duration_s,
        }
        self._open = PartialStream(data / f"{name}.partial", attrs, self._units)

    @handles(ChunkAcquired)
    def _chunk(self, e: ChunkAcquired) -> None:
        if self._open is not None:
            self._open.add(e.chunk)

    def _close_open(self, final_suffix: str, complete: bool) -> None:
        o = self._open
        if o is None:
            return
        self._open = None
        target = o.partial.with_name(o.partial.name.removesuffix(".partial") + final_suffix)
        try:
            o.finish(target, complete)
        finally:
            o.close()

    @handles(AcquisitionDone)
    def _acquisition_done(self, e: AcquisitionDone) -> None:
        self._close_open(".h5", True)

    @handles(AcquisitionDiscarded)
    def _acquisition_discarded(self, e: AcquisitionDiscarded) -> None:
        self._close_open(".discarded.h5", False)

    @handles(StepDone)
    def _step_done(self, e: StepDone) -> None:
        result = e.result.as_dict()
        self._results.append(result)
        self._curves[str(e.index)] = e.curves
        self._write_results(status=Outcome.RUNNING)
        if self.index:
            self.index.add_checks(self._check_rows(e.index, result, e.time))

    def _check_rows(self, step: int, result: dict[str, Any], when: float) -> list[dict[str, Any]]:
        params = self.recipe.steps[step].params if step < len(self.recipe.steps) else {}
        return [
            check_row(
                self.run_id,
                step,
                result["name"],
                CheckRecord.from_dict(c),
                params,
                step_name=str(result.get("step") or result["name"]),
                time=when,
                serial=self.meta.get("serial", ""),
                valve=self.recipe.valve.id,
                device=self._device_kind,
                bench=self.bench,
            )
            for c in result["checks"]
        ]

    @handles(RunFinished)
    def _finished(self, e: RunFinished) -> None:
        """Close what is open, as far as the disk allows: each part on its own, so a
        failure of one (logged, then raised as the first) does not keep the others."""
        result = e.result.as_dict()
        failures: list[BaseException] = []

        def attempt(what: str, fn: Any, *args: Any) -> None:
            try:
                fn(*args)
            except (OSError, StoreError, sqlite3.Error) as x:
                self._release_reserve()
                log.error("run %s: could not %s: %s", self.run_id, what, why(x))
                failures.append(x)

        attempt("save the acquisition in progress", self._close_open, ".incomplete.h5", False)
        if e.device and self._meta:
            # the device as it ended: counters, the resolved bus configuration, its trace
            self._meta["device"] = e.device
            attempt("update run.json", self._write_meta)
        attempt("write results.json", self._write_results, result["status"], result)
        if self.index:
            total = len(e.result.checks)
            failed = len(e.result.failed_checks)
            index = self.index
            attempt(
                "update the run index",
                lambda: index.update(
                    self.run_id,
                    ended=e.time,
                    status=result["status"],
                    reason=result["reason"],
                    summary=f"{total - failed}/{total} checks passed" if total else "no checks",
                ),
            )
        if self._events:
            attempt("close events.jsonl", self._events.close)
            self._events = None
        self._release_reserve()
        self._close_index()
        self.complete = not failures
        if failures:
            x = failures[0]
            raise StoreError(f"the run record in {self.dir} is incomplete: {why(x)}") from x

    # ---- files -------------------------------------------------------------------------
    def _log_event(self, e: Event) -> None:
        if self._events is None:
            return
        self._events.write(dumps(strict(e.record())) + "\n")
        self._events.flush()

    def _write_results(self, status: str, result: dict[str, Any] | None = None) -> None:
        doc = result or {"run_id": self.run_id, "status": status, "procedures": self._results}
        write_atomic(self.folder / "results.json", dumps(strict(doc), indent=1))
        write_atomic(self.folder / "curves.json", dumps(strict(self._curves)))
