"""The run record's format: its files, strict JSON, atomic writes, the ``.partial`` stream
of an acquisition in progress and the HDF5 file of a completed one.

```
runs/
  index.sqlite                      # the run index (bench.record.index)
  <run_id>/
    recipe.yaml                     # the recipe as run
    valve/<valve id>.yaml           # the valve file as run (a user's own valve too)
    run.json                        # metadata: valve, serial, operator, device, plans
    events.jsonl                    # appended and flushed as events happen
    data/NN-<procedure>-MMM.h5      # one HDF5 file per acquisition (step NN, its MMMth)
    data/NN-<procedure>-MMM.partial # the acquisition in progress, streamed as acquired
    results.json  curves.json       # rewritten (atomically) after every step
    report.html                     # at the end (derived: `bench report` remakes it)
```

Data is written while it is acquired (at least every 0.25 s) to a ``.partial`` file: a
JSON header line, then rows of little-endian float64 (``t`` and every channel), appended
with plain file I/O (:func:`read_partial` reads it back). A completed acquisition becomes
a whole HDF5 file: built in memory, written to a temporary file, synced and renamed. So
after a crash (even ``kill -9``) every completed acquisition is a whole, readable file;
and the HDF5 library never writes to the disk itself, so a full or failing disk is an
ordinary ``OSError`` — never a broken HDF5 file or a crash of the library. HDF5 (h5py)
because MATLAB, DIAdem, pandas and xarray read it directly: every dataset carries its
unit, ``t`` is a dimension scale, and the file's attributes say which run, valve,
serial, procedure and acquisition it holds.
"""

from __future__ import annotations

import io
import json
import os
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from core.channels import CHANNELS

RUN_JSON = "run.json"
RESULTS_JSON = "results.json"
CURVES_JSON = "curves.json"
EVENTS = "events.jsonl"
RECIPE = "recipe.yaml"
VALVE_DIR = "valve"
DATA_DIR = "data"
REPORT = "report.html"
INDEX = "index.sqlite"
#: suffixes of acquisitions that did not complete (kept, never evaluated)
INCOMPLETE = (".incomplete.h5", ".discarded.h5")
#: run.json's key saying the data files count steps and acquisitions from 1 (``01-flow-001``,
#: as the console and the report number steps); records without it count from 0
#: (``00-flow-000``); the HDF5 attributes ``step`` and ``acquisition`` count from 0 in both
DATA_NUMBERING = "data_numbering"
#: the columns of an acquisition, in file order
COLUMNS = ("t", *CHANNELS)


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
    as_dict = getattr(o, "as_dict", None)
    if callable(as_dict):
        return as_dict()
    if hasattr(o, "value"):
        return o.value
    if hasattr(o, "__dict__"):
        return o.__dict__
    return str(o)


def dumps(obj: Any, indent: int | None = None) -> str:
    """Strict JSON (NaN and infinity refused: pass the object through :func:`strict`)."""
    return json.dumps(obj, default=_json_default, allow_nan=False, indent=indent)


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


def why(e: BaseException | None) -> str:
    """An OS or library error in a few words (its strerror, else its message)."""
    if e is None:
        return "unknown error"
    return getattr(e, "strerror", None) or str(e) or type(e).__name__


# ---- the acquisition in progress ------------------------------------------------------
#: buffered chunks are written out at least this often [s wall time]
FLUSH_S = 0.25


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


class PartialStream:
    """One acquisition being recorded: chunks streamed to its ``.partial`` file as they
    come (at least every FLUSH_S), then turned into a whole HDF5 file by :meth:`finish`.
    Every OSError names the file."""

    def __init__(self, partial: Path, attrs: dict[str, Any], units: dict[str, str]) -> None:
        self.partial = partial
        self.attrs = attrs
        self.units = units
        self.columns = list(COLUMNS)
        self.n = 0
        self.buf: list[Any] = []
        self.absent: set[str] = set()  # channels the device did not sample
        # the device's own samples (Chunk.native): held until the file is finished (a
        # digital valve's 500 a second; the partial stream keeps the DAQ's rows only)
        self.native: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        self.flushed = time.monotonic()
        # the header first, into a file of another name moved into place: a partial
        # file, even an empty one, always says what it is (a process killed between
        # creating the file and writing its header had left one empty); the open file
        # is the moved one, which the rows are appended to
        header = (dumps(strict({"columns": self.columns, **attrs})) + "\n").encode()
        fresh = partial.with_name(partial.name + ".new")
        self.file: BinaryIO = open(fresh, "wb")
        try:
            self.file.write(header)
            self.file.flush()
            os.replace(fresh, partial)
        except OSError as e:
            self.file.close()
            fresh.unlink(missing_ok=True)
            raise OSError(e.errno, e.strerror, str(partial)) from e

    def add(self, chunk: Any) -> None:
        self.buf.append(chunk)
        self.absent |= getattr(chunk, "absent", frozenset())
        for name, samples in getattr(chunk, "native", {}).items():
            self.native.setdefault(name, []).append(samples)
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
        from devices.base import join_native

        native = join_native(self.native)
        write_bytes_atomic(target, hdf5_image(cols, self.units, strict(attrs), native))
        self.partial.unlink(missing_ok=True)

    def close(self) -> None:
        if not self.file.closed:
            self.file.close()


# ---- completed acquisitions -----------------------------------------------------------
def hdf5_image(
    columns: dict[str, np.ndarray],
    units: dict[str, str],
    attrs: dict[str, Any],
    native: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> memoryview:
    """One acquisition as the bytes of an HDF5 file, built in memory.

    ``t`` [s] is a dimension scale and every channel is attached to it; each dataset
    has a ``units`` attribute; ``attrs`` go on the file (run id, serial, valve,
    procedure, acquisition, sample rate, recipe hash...); a channel the DAQ did not
    sample (``attrs["not_sampled"]``, all NaN) says so in its ``long_name``. ``native``:
    a device's own samples of a channel at its own instants (a digital valve's actual
    value at its time stamps), in the group ``native/<channel>`` as ``t`` [s, on the
    acquisition's time base] and ``value``, beside the channel it was interpolated into."""
    buf = io.BytesIO()
    import h5py  # loads with the first curve, not with the index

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
        for name, (tn, vn) in (native or {}).items():
            g = f.create_group(f"native/{name}")
            g.attrs["long_name"] = f"{name}: the device's own samples, at its own instants"
            g.create_dataset("t", data=np.asarray(tn, float), dtype="f8").attrs["units"] = "s"
            g.create_dataset("value", data=np.asarray(vn, float), dtype="f8").attrs["units"] = (
                units.get(name, "")
            )
    return buf.getbuffer()
