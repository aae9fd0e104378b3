"""Run records (docs/architecture.md, "Run records"): a directory per run and an SQLite
index of runs.

```
runs/
  index.sqlite                      # WAL; one row per run
  <run_id>/
    recipe.yaml                     # the recipe as run
    run.json                        # metadata: valve, serial, operator, device, versions
    events.jsonl                    # appended and flushed as events happen
    data/NN-<procedure>-MMM.h5      # one HDF5 file per acquisition
    data/NN-<procedure>-MMM.partial # the acquisition in progress, streamed as acquired
    results.json  curves.json       # rewritten (atomically) after every step
    report.html                     # at the end
```

Data is written while it is acquired (at least every 0.25 s) to a ``.partial`` file: a
JSON header line, then rows of little-endian float64 (``t`` and every channel), appended
with plain file I/O (:func:`read_partial` reads it back). A completed acquisition becomes
a whole HDF5 file: built in memory, written to a temporary file, synced and renamed. So
after a crash (even ``kill -9``) every completed acquisition is a whole, readable file;
and the HDF5 library never writes to the disk itself, so a full or failing disk is an
ordinary ``OSError`` (the run faults to safe, :class:`StoreError`) — never a broken
HDF5 file or a crash of the library. HDF5 (h5py) because MATLAB, DIAdem, pandas and
xarray read it directly: every dataset carries its unit, ``t`` is a dimension scale, and
the file's attributes say which run, valve, serial, procedure and acquisition it holds.
"""

from __future__ import annotations

import io
import json
import logging
import os
import shutil
import socket
import sqlite3
import tempfile
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from devices.base import CHANNELS, UNITS

from .events import Event, StoreError
from .outcome import Outcome

log = logging.getLogger(__name__)

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY, started REAL, ended REAL, status TEXT, reason TEXT,
    valve TEXT, serial TEXT, operator TEXT, device TEXT, recipe TEXT, recipe_sha256 TEXT,
    software TEXT, summary TEXT, pid INTEGER, host TEXT, dir TEXT
);
CREATE TABLE IF NOT EXISTS checks (
    run_id TEXT, step INTEGER, procedure TEXT, characteristic TEXT, unit TEXT,
    value REAL, min REAL, max REAL, nominal REAL, passed INTEGER, time REAL,
    serial TEXT, valve TEXT, device TEXT,
    PRIMARY KEY (run_id, step, characteristic)
);
CREATE INDEX IF NOT EXISTS checks_by_name ON checks (characteristic, time);
"""


def software_version() -> str:
    try:
        return version("valvebench")
    except PackageNotFoundError:
        return "unknown"


def runs_dir(out: str | Path | None = None) -> Path:
    """``--out``, else ``$BENCH_RUNS``, else ``./runs``."""
    return Path(out or os.environ.get("BENCH_RUNS") or "runs")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if hasattr(o, "value"):
        return o.value
    if hasattr(o, "__dict__"):
        return o.__dict__
    return str(o)


def dumps(obj: Any) -> str:
    return json.dumps(obj, default=_json_default, allow_nan=False)


def strict(obj: Any) -> Any:
    """NaN/inf → None, recursively, so JSON stays standard."""
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        return [strict(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict(obj.tolist())
    return obj


def write_atomic(path: Path, text: str) -> None:
    """``text`` (UTF-8) to ``path``, whole or not at all (:func:`write_bytes_atomic`)."""
    write_bytes_atomic(path, text.encode("utf-8"))


class Index:
    """The SQLite index of runs (WAL, so a reader never blocks a running bench).

    Raises :class:`StoreError` naming the file when it cannot be created, opened or read
    (a read-only folder, a file that is not an SQLite database)."""

    def __init__(self, root: Path, readonly: bool = False) -> None:
        self.path = root / "index.sqlite"
        if readonly:
            self.db = self._open_readonly()
            return
        try:
            root.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=root):  # SQLite says "unable to open" only
                pass
        except OSError as e:
            raise StoreError(f"the runs folder {root} is not writable: {_why(e)}") from e
        try:
            # opened where a run is prepared, used by its run thread (one at a time)
            self.db = sqlite3.connect(
                self.path, timeout=10, isolation_level=None, check_same_thread=False
            )
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.executescript(SCHEMA)
        except (OSError, sqlite3.Error) as e:
            raise StoreError(f"cannot use the run index {self.path}: {_why(e)}") from e

    def _open_readonly(self) -> sqlite3.Connection:
        """For reading only (history, show): also on read-only media."""
        last: Exception | None = None
        for query in ("mode=ro", "immutable=1"):
            try:
                db = sqlite3.connect(
                    f"{self.path.resolve().as_uri()}?{query}", uri=True, timeout=10
                )
                db.execute("SELECT count(*) FROM runs")
                return db
            except sqlite3.Error as e:
                last = e
        raise StoreError(f"cannot read the run index {self.path}: {_why(last)}")

    def _execute(self, sql: str, values: list[Any] | tuple = ()) -> sqlite3.Cursor:
        try:
            return self.db.execute(sql, values)
        except sqlite3.Error as e:
            raise StoreError(f"cannot use the run index {self.path}: {_why(e)}") from e

    def insert(self, **row: Any) -> None:
        cols = ", ".join(row)
        self._execute(
            f"INSERT OR REPLACE INTO runs ({cols}) VALUES ({', '.join('?' * len(row))})",
            list(row.values()),
        )

    def update(self, run_id: str, **row: Any) -> None:
        sets = ", ".join(f"{k} = ?" for k in row)
        self._execute(f"UPDATE runs SET {sets} WHERE id = ?", [*row.values(), run_id])

    def add_checks(self, rows: list[dict[str, Any]]) -> None:
        """One row per check of a finished step (docs/architecture.md §9)."""
        if not rows:
            return
        cols = list(rows[0])
        try:
            self.db.executemany(
                f"INSERT OR REPLACE INTO checks ({', '.join(cols)}) "
                f"VALUES ({', '.join('?' * len(cols))})",
                [[r[c] for c in cols] for r in rows],
            )
        except sqlite3.Error as e:
            raise StoreError(f"cannot use the run index {self.path}: {_why(e)}") from e

    def _query(self, sql: str, values: list[Any]) -> list[dict[str, Any]]:
        cur = self._execute(sql, values)
        names = [d[0] for d in cur.description]
        return [dict(zip(names, r, strict=True)) for r in cur.fetchall()]

    def checks(
        self,
        characteristic: str,
        *,
        valve: str | None = None,
        serial: str | None = None,
        procedure: str | None = None,
    ) -> list[dict[str, Any]]:
        """Every recorded value of ``characteristic``, oldest first, optionally of one
        valve type, one serial, one procedure."""
        where, values = ["characteristic = ?"], [characteristic]
        for col, v in (("valve", valve), ("serial", serial), ("procedure", procedure)):
            if v:
                where.append(f"{col} = ?")
                values.append(v)
        try:
            return self._query(
                f"SELECT * FROM checks WHERE {' AND '.join(where)} ORDER BY time", values
            )
        except StoreError as e:
            if "no such table" in str(e):  # an index from before the checks table
                return []
            raise

    def rows(
        self,
        *,
        serial: str | None = None,
        valve: str | None = None,
        status: str | None = None,
        since: float | None = None,
        until: float | None = None,
    ) -> list[dict[str, Any]]:
        """The runs, newest first, filtered by serial, valve, status (as shown: a dead
        process's run is ``interrupted``) and start time [epoch s]."""
        where, values = [], []
        for col, v in (("serial", serial), ("valve", valve)):
            if v:
                where.append(f"{col} = ?")
                values.append(v)
        if since is not None:
            where.append("started >= ?")
            values.append(since)
        if until is not None:
            where.append("started < ?")
            values.append(until)
        clause = f" WHERE {' AND '.join(where)}" if where else ""
        out = self._query(f"SELECT * FROM runs{clause} ORDER BY started DESC", values)
        for r in out:
            if r["status"] == Outcome.RUNNING and not alive(r["pid"], r["host"]):
                r["status"] = Outcome.INTERRUPTED.value
                r["reason"] = r["reason"] or "the bench process ended without closing the run"
        return [r for r in out if status is None or r["status"] == status]

    def get(self, run_id: str) -> dict[str, Any] | None:
        for r in self.rows():
            if r["id"] == run_id or r["id"].startswith(run_id):
                return r
        return None

    def close(self) -> None:
        self.db.close()


def _why(e: BaseException) -> str:
    return getattr(e, "strerror", None) or str(e) or type(e).__name__


def alive(pid: int | None, host: str | None) -> bool:
    """Whether the process that wrote a 'running' row still runs (another host's run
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


#: buffered chunks are written out at least this often [s wall time]
FLUSH_S = 0.25
#: space set aside at the start of a run and given back when the disk fills, so the
#: record can still be closed (results, events, the index row)
RESERVE_BYTES = 2 * 1024 * 1024


def write_bytes_atomic(path: Path, data: bytes | memoryview) -> None:
    """``data`` to ``path`` through a synced temporary file and a rename: the file is
    either whole or absent. OSError (a full disk) leaves no temporary file behind."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def read_partial(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(header, columns) of a ``.partial`` acquisition stream: the rows written so far
    (a row cut short by a crash is dropped), memory-mapped rather than read."""
    with open(path, "rb") as f:
        line = f.readline()
        size = f.seek(0, os.SEEK_END)
    header = json.loads(line)
    names = header["columns"]
    rows = (size - len(line)) // (8 * len(names))
    if rows == 0:
        return header, {n: np.empty(0) for n in names}
    table = np.memmap(path, dtype="<f8", mode="r", offset=len(line), shape=(rows, len(names)))
    return header, {n: table[:, i] for i, n in enumerate(names)}


def hdf5_image(
    columns: dict[str, np.ndarray], units: dict[str, str], attrs: dict[str, Any]
) -> memoryview:
    """One acquisition as the bytes of an HDF5 file, built in memory.

    ``t`` [s] is a dimension scale and every channel is attached to it; each dataset
    has a ``units`` attribute; ``attrs`` go on the file (run id, serial, valve,
    procedure, acquisition, sample rate, recipe hash...); a channel the DAQ did not
    sample (``attrs["not_sampled"]``, all NaN) says so in its ``long_name``."""
    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        for key, value in attrs.items():
            if value is not None:
                f.attrs[key] = value if not isinstance(value, dict | list) else dumps(value)
        t = f.create_dataset("t", data=columns["t"], dtype="f8")
        t.attrs["units"] = "s"
        t.attrs["long_name"] = "time since the start of the acquisition"
        t.make_scale("t")
        for name, values in columns.items():
            if name == "t":
                continue
            ds = f.create_dataset(name, data=values, dtype="f8")
            ds.attrs["units"] = units.get(name, "")
            if name in attrs.get("not_sampled", ()):
                ds.attrs["long_name"] = f"{name}: not sampled in this acquisition (NaN)"
            ds.dims[0].attach_scale(t)
    return buf.getbuffer()


class _Acquisition:
    """One acquisition being recorded: chunks streamed to its ``.partial`` file as they
    come (at least every FLUSH_S), then turned into a whole HDF5 file."""

    def __init__(self, partial: Path, attrs: dict[str, Any]) -> None:
        self.partial = partial
        self.attrs = attrs
        self.columns = ["t", *CHANNELS]
        self.units: dict[str, str] = {}
        self.n = 0
        self.buf: list[Any] = []
        self.absent: set[str] = set()  # channels the device did not sample
        self.flushed = time.monotonic()
        self.file = open(partial, "wb")
        try:  # the header first, so that even an empty partial says what it is
            self.file.write((dumps(strict({"columns": self.columns, **attrs})) + "\n").encode())
            self.file.flush()
        except OSError as e:
            self.file.close()
            raise OSError(e.errno, e.strerror, str(partial)) from e

    def add(self, chunk: Any) -> None:
        self.buf.append(chunk)
        self.absent |= getattr(chunk, "absent", frozenset())
        if time.monotonic() - self.flushed >= FLUSH_S:
            self.write()

    def write(self) -> None:
        """Append the buffered chunks to the partial file (plain I/O, flushed)."""
        self.flushed = time.monotonic()
        if not self.buf:
            return
        rows = np.column_stack(
            [
                np.concatenate([c.t if n == "t" else c.data[n] for c in self.buf])
                for n in self.columns
            ]
        )
        try:
            self.file.write(rows.astype("<f8").tobytes())
            self.file.flush()
        except OSError as e:
            raise OSError(e.errno, e.strerror, str(self.partial)) from e
        self.n += rows.shape[0]
        self.buf.clear()

    def finish(self, target: Path, complete: bool) -> None:
        """Write the whole acquisition to ``target`` as HDF5; the partial file goes."""
        self.write()
        self.close()
        _, cols = read_partial(self.partial)
        attrs = {**self.attrs, "complete": complete, "samples": int(cols["t"].size)}
        if self.absent:
            attrs["not_sampled"] = sorted(self.absent)
        write_bytes_atomic(target, hdf5_image(cols, self.units, strict(attrs)))
        self.partial.unlink(missing_ok=True)

    def close(self) -> None:
        if not self.file.closed:
            self.file.close()


class RunStore:
    """The run record, as a critical listener: if it cannot write, the run faults.

    :meth:`open` (before anything moves) creates the run folder and the index row
    check; a failure there is a :class:`StoreError` the caller reports as invalid
    setup. After that, every write failure raises StoreError (the sequencer faults to
    safe); closing the record afterwards does what the disk still allows, using the
    space reserved at the start."""

    critical = True

    def __init__(self, root: str | Path | None, recipe: Any, meta: dict[str, Any]) -> None:
        self.root = runs_dir(root)
        self.recipe = recipe
        self.meta = meta
        self.dir: Path | None = None
        self.index: Index | None = None
        self._events = None
        self._open: _Acquisition | None = None
        self._results: list[dict[str, Any]] = []
        self._curves: dict[str, Any] = {}
        self._reserve: Path | None = None
        self._units: dict[str, str] = dict(UNITS)
        self._device_kind = ""
        self._meta: dict[str, Any] = {}  # run.json as written at the start
        self.run_id = ""

    def open(self, run_id: str) -> None:
        """Create the run folder and open the index; StoreError (naming the path) if the
        runs folder cannot be written or the index is unusable."""
        self.run_id = run_id
        self.dir = self.root / run_id
        self.index = Index(self.root)
        try:
            (self.dir / "data").mkdir(parents=True, exist_ok=False)
        except OSError as e:
            self.index.close()
            raise StoreError(f"cannot create the run folder {self.dir}: {_why(e)}") from e
        try:
            reserve = self.dir / ".reserve"
            with open(reserve, "wb") as f:
                f.write(b"\0" * RESERVE_BYTES)
            self._reserve = reserve
        except OSError as e:
            shutil.rmtree(self.dir, ignore_errors=True)  # nothing of this run is left
            self.index.close()
            raise StoreError(
                f"no room for a run record in {self.root}: {_why(e)} "
                f"({shutil.disk_usage(self.root).free:,} bytes free)"
            ) from e

    def _release_reserve(self) -> None:
        if self._reserve is not None:
            self._reserve.unlink(missing_ok=True)
            self._reserve = None

    # ---- listener ----------------------------------------------------------------------
    def on_event(self, event: Event) -> None:
        try:
            if event.kind != "chunk":
                self._log_event(event)
            handler = getattr(self, f"_on_{event.kind}", None)
            if handler:
                handler(event)
        except OSError as e:
            self._release_reserve()  # room to close the record
            where = getattr(e, "filename", None) or self.dir
            raise StoreError(f"cannot write the run record ({where}): {_why(e)}") from e

    def _on_run_started(self, e: Event) -> None:
        if self.dir is None:
            self.open(e.run_id)
        (self.dir / "recipe.yaml").write_text(self.recipe.text, encoding="utf-8")
        meta = {
            "run_id": e.run_id,
            "recipe": self.recipe.name,
            "recipe_path": str(self.recipe.path),
            "recipe_sha256": self.recipe.sha256,
            "valve": self.recipe.valve.id,
            "software": software_version(),
            "started": e.time,
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "device": e.data["device"],
            "valve_model": f"{self.recipe.valve.manufacturer} {self.recipe.valve.model}",
            "valve_figures": self.recipe.valve.figures,
            "plans": e.data["plans"],
            **self.meta,
        }
        self._meta = meta
        self._write_meta()
        self._units = {**UNITS, **e.data["device"].get("units", {})}
        self._device_kind = e.data["device"].get("kind", "")
        self._events = open(self.dir / "events.jsonl", "a", encoding="utf-8")
        self._log_event(e)
        self.index.insert(
            id=e.run_id,
            started=e.time,
            ended=None,
            status=Outcome.RUNNING.value,
            reason="",
            valve=self.recipe.valve.id,
            serial=self.meta.get("serial", ""),
            operator=self.meta.get("operator", ""),
            device=e.data["device"].get("kind", ""),
            recipe=self.recipe.name,
            recipe_sha256=self.recipe.sha256,
            software=software_version(),
            summary="",
            pid=os.getpid(),
            host=socket.gethostname(),
            dir=str(self.dir.resolve()),
        )

    def _write_meta(self) -> None:
        write_atomic(self.dir / "run.json", dumps(strict(self._meta)))

    def _on_acquisition_started(self, e: Event) -> None:
        d = e.data
        proc = self.recipe.steps[d["step"]].procedure
        stem = f"{d['step']:02d}-{proc}-{d['index']:03d}"
        name, k = stem, 1
        data = self.dir / "data"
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
            "step": d["step"],
            "acquisition": d["index"],
            "start_time": e.time,
            "waveform": d["waveform"],
            **{k: d[k] for k in ("label", "circuit", "sample_rate_hz", "supply_pressure_bar")},
            "duration_s": d["duration_s"],
        }
        self._open = _Acquisition(data / f"{name}.partial", attrs)
        self._open.units = self._units

    def _on_chunk(self, e: Event) -> None:
        if self._open is not None:
            self._open.add(e.data["chunk"])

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

    def _on_acquisition_done(self, e: Event) -> None:
        self._close_open(".h5", True)

    def _on_acquisition_discarded(self, e: Event) -> None:
        self._close_open(".discarded.h5", False)

    def _on_step_done(self, e: Event) -> None:
        result = e.data["result"]
        self._results.append(result)
        self._curves[str(e.data["index"])] = e.data["curves"]
        self._write_results(status=Outcome.RUNNING)
        if self.index:
            self.index.add_checks(self._check_rows(e.data["index"], result, e.time))

    def _check_rows(self, step: int, result: dict[str, Any], when: float) -> list[dict[str, Any]]:
        from procedures import PROCEDURES

        proc = PROCEDURES.get(result["name"])
        params = self.recipe.steps[step].params if step < len(self.recipe.steps) else {}
        rows = []
        for c in result["checks"]:
            d = proc.describe(c["name"], params) if proc else None
            rows.append(
                {
                    "run_id": self.run_id,
                    "step": step,
                    "procedure": result["name"],
                    "characteristic": c["name"],
                    "unit": d.unit if d else "",
                    "value": c["value"],
                    "min": c["min"],
                    "max": c["max"],
                    "nominal": c.get("nominal"),
                    "passed": int(c["passed"]),
                    "time": when,
                    "serial": self.meta.get("serial", ""),
                    "valve": self.recipe.valve.id,
                    "device": self._device_kind,
                }
            )
        return rows

    def _on_run_finished(self, e: Event) -> None:
        """Close what is open, as far as the disk allows: each part on its own, so a
        failure of one (logged, then raised as the first) does not keep the others."""
        result = e.data["result"]
        failures: list[BaseException] = []

        def attempt(what: str, fn: Any, *args: Any) -> None:
            try:
                fn(*args)
            except (OSError, StoreError, sqlite3.Error) as x:
                self._release_reserve()
                log.error("run %s: could not %s: %s", self.run_id, what, _why(x))
                failures.append(x)

        attempt("save the acquisition in progress", self._close_open, ".incomplete.h5", False)
        if e.data.get("device") and self._meta:
            # the device as it ended: counters, the resolved bus configuration, its trace
            self._meta["device"] = e.data["device"]
            attempt("update run.json", self._write_meta)
        attempt("write results.json", self._write_results, result["status"], result)
        if self.index:
            failed = sum(1 for s in result["procedures"] for c in s["checks"] if not c["passed"])
            total = sum(len(s["checks"]) for s in result["procedures"])
            attempt(
                "update the run index",
                lambda: self.index.update(
                    self.run_id,
                    ended=e.time,
                    status=result["status"],
                    reason=result["reason"],
                    summary=f"{total - failed}/{total} checks passed",
                ),
            )
        if not failures:
            try:
                from .report import write_report

                write_report(self.dir)
            except Exception:  # the report is derived; the record itself is complete
                log.exception("could not write the report for %s", self.run_id)
        if self._events:
            attempt("close events.jsonl", self._events.close)
            self._events = None
        self._release_reserve()
        if self.index:
            self.index.close()
        if failures:
            x = failures[0]
            raise StoreError(f"the run record in {self.dir} is incomplete: {_why(x)}") from x

    # ---- files -------------------------------------------------------------------------
    def _log_event(self, e: Event) -> None:
        if self._events is None:
            return
        data = {k: v for k, v in e.data.items() if k not in ("curves", "chunk")}
        self._events.write(
            dumps(strict({"time": e.time, "kind": e.kind, "state": e.state, **data})) + "\n"
        )
        self._events.flush()

    def _write_results(self, status: str, result: dict[str, Any] | None = None) -> None:
        doc = result or {"run_id": self.run_id, "status": status, "procedures": self._results}
        write_atomic(
            self.dir / "results.json", json.dumps(strict(doc), indent=1, default=_json_default)
        )
        write_atomic(self.dir / "curves.json", dumps(strict(self._curves)))
