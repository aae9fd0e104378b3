"""Exports for QA systems and spreadsheets: one row per check across runs, and the
curves of every acquisition (``bench export``).

Checks: run id, date, serial, valve, operator, device, procedure, characteristic, unit,
nominal, lower, upper, measured, passed — several runs make one table. Curves: each
completed acquisition's samples with their units (time in s first). CSV: ``checks.csv``
and ``curves/<run id>/<acquisition>.csv`` in a folder, every sample; xlsx (openpyxl): a
``checks`` sheet and one sheet per procedure holding its acquisitions one after another,
marked by an ``acquisition`` column, each thinned evenly to at most 2 000 rows.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from procedures import PROCEDURES

CHECK_COLUMNS = (
    "run_id",
    "date",
    "serial",
    "valve",
    "operator",
    "device",
    "procedure",
    "characteristic",
    "title",
    "unit",
    "nominal",
    "lower",
    "upper",
    "measured",
    "passed",
)
#: an xlsx sheet holds at most this many rows (Excel's limit, less the header)
XLSX_ROWS = 1_048_575
#: each acquisition's curve in a workbook: at most this many rows, evenly thinned (a
#: spreadsheet plots and reads them; every sample is in the CSV export and the HDF5 file)
XLSX_CURVE_ROWS = 2000


def check_rows(run_dirs: Sequence[Path]) -> list[dict[str, Any]]:
    """One row per check of every run, in the order given."""
    out = []
    for d in run_dirs:
        meta = json.loads((d / "run.json").read_text())
        results = (
            json.loads((d / "results.json").read_text()) if (d / "results.json").exists() else {}
        )
        date = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(meta["started"]))
        for step in results.get("procedures", []):
            proc = PROCEDURES.get(step["name"])
            for c in step["checks"]:
                desc = proc.describe(c["name"]) if proc else None
                out.append(
                    {
                        "run_id": meta["run_id"],
                        "date": date,
                        "serial": meta.get("serial") or "",
                        "valve": meta["valve"],
                        "operator": meta.get("operator") or "",
                        "device": meta["device"].get("kind", ""),
                        "procedure": step["name"],
                        "characteristic": c["name"],
                        "title": desc.title if desc else "",
                        "unit": desc.unit if desc else "",
                        "nominal": c.get("nominal"),
                        "lower": c.get("min"),
                        "upper": c.get("max"),
                        "measured": c.get("value"),
                        "passed": bool(c["passed"]),
                    }
                )
    return out


def acquisitions(run_dir: Path) -> Iterator[tuple[str, str, dict[str, str], dict[str, np.ndarray]]]:
    """(name, procedure, units, columns) of every completed acquisition of a run."""
    for path in sorted((run_dir / "data").glob("*.h5")):
        if path.name.endswith((".incomplete.h5", ".discarded.h5")):
            continue
        with h5py.File(path, "r") as f:
            names = ["t", *(k for k in f if k != "t")]
            cols = {k: f[k][()] for k in names}
            units = {k: str(f[k].attrs.get("units", "")) for k in names}
            proc = str(f.attrs.get("procedure", ""))
        yield path.stem, proc, units, cols


def write_csv(run_dirs: Sequence[Path], folder: Path) -> list[Path]:
    """``checks.csv`` and the curves as CSV files under ``folder``; the files written."""
    folder.mkdir(parents=True, exist_ok=True)
    written = [folder / "checks.csv"]
    with open(written[0], "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=CHECK_COLUMNS)
        w.writeheader()
        for row in check_rows(run_dirs):
            w.writerow({k: "" if v is None else v for k, v in row.items()})
    for d in run_dirs:
        for name, _proc, units, cols in acquisitions(d):
            path = folder / "curves" / d.name / f"{name}.csv"
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "w", newline="", encoding="utf-8") as f:
                w = csv.writer(f)
                w.writerow([f"{k} [{units[k]}]" if units[k] else k for k in cols])
                w.writerows(np.column_stack(list(cols.values())).tolist())
            written.append(path)
    return written


def write_xlsx(run_dirs: Sequence[Path], path: Path) -> Path:
    """A workbook: ``checks`` and one sheet per procedure with its curves."""
    from openpyxl import Workbook

    wb = Workbook(write_only=True)
    ws = wb.create_sheet("checks")
    ws.append(list(CHECK_COLUMNS))
    for row in check_rows(run_dirs):
        ws.append([row[k] for k in CHECK_COLUMNS])
    sheets: dict[str, Any] = {}
    used: dict[str, int] = {}
    for d in run_dirs:
        for name, proc, units, cols in acquisitions(d):
            key = proc or "curves"
            if key not in sheets:
                sheets[key] = wb.create_sheet(key[:31])
                sheets[key].append(
                    [
                        "run_id",
                        "acquisition",
                        *(f"{k} [{units[k]}]" if units[k] else k for k in cols),
                    ]
                )
                used[key] = 1
            data = np.column_stack(list(cols.values()))
            room = min(XLSX_CURVE_ROWS, XLSX_ROWS - used[key])
            if room <= 0:
                continue
            stride = max(1, -(-data.shape[0] // room))
            for r in data[::stride].tolist():
                sheets[key].append([d.name, name, *r])
            used[key] += len(data[::stride])
    path.parent.mkdir(parents=True, exist_ok=True)
    wb.save(path)
    return path
