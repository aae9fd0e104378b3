"""Exports for QA systems and spreadsheets: one row per check across runs, and the
curves of every acquisition (``bench export``).

Checks: run id, bench, date, serial, valve, operator, device, procedure,
characteristic, unit, nominal, lower, upper, measured, U, passed, decision, rule —
several runs make one table. Curves: each completed acquisition's samples with their
units (time in s first). CSV: the checks file (the date as ``YYYY-MM-DD HH:MM:SS``,
local time) and ``<curves>/<run id>/<acquisition>.csv``, every sample.

xlsx (openpyxl): a ``checks`` sheet (the date a real date-time cell, local time, shown
``yyyy-mm-dd hh:mm:ss``), one sheet per procedure holding its acquisitions one after
another (columns run_id, bench, acquisition, sample — the sample's index in the
acquisition — then the curve) and a ``samples`` sheet saying, per acquisition, how many
samples it has, how many rows the workbook holds and which (``every 12th sample of
24001``, or ``every sample``). A curve is thinned evenly to at most 2 000 rows unless
``all_samples`` (``bench export --all-samples``; still within a sheet's 1 048 575
rows). Every sheet has its header row frozen and an autofilter. Runs are read through
:class:`~bench.record.RunRecord`.
"""

from __future__ import annotations

import csv
import datetime as dt
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from procedures import PROCEDURES

from .record import RunRecord

CHECK_COLUMNS = (
    "run_id",
    "bench",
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
    "uncertainty",
    "passed",
    "decision",
    "rule",
)
#: an xlsx sheet holds at most this many rows (Excel's limit, less the header)
XLSX_ROWS = 1_048_575
#: each acquisition's curve in a workbook: at most this many rows, evenly thinned (a
#: spreadsheet plots and reads them; every sample is in the CSV export and the HDF5 file)
XLSX_CURVE_ROWS = 2000
#: how a workbook shows a date-time cell
DATE_FORMAT = "yyyy-mm-dd hh:mm:ss"


def check_rows(records: Sequence[RunRecord]) -> list[dict[str, Any]]:
    """One row per check of every run, in the order given; ``date`` the run's start as a
    local, naive datetime to the second."""
    out = []
    for r in records:
        date = dt.datetime.fromtimestamp(int(r.started))
        for step, c in r.checks:
            proc = PROCEDURES.get(step.procedure)
            desc = proc.describe(c.name, step.params) if proc else None
            out.append(
                {
                    "run_id": r.run_id,
                    "bench": r.bench,
                    "date": date,
                    "serial": r.serial,
                    "valve": r.valve,
                    "operator": r.operator,
                    "device": r.device_kind,
                    "procedure": step.procedure,
                    "characteristic": c.name,
                    "title": desc.title if desc else "",
                    "unit": desc.unit if desc else "",
                    "nominal": c.nominal,
                    "lower": c.min,
                    "upper": c.max,
                    "measured": c.value,
                    "uncertainty": c.uncertainty,
                    "passed": c.passed,
                    "decision": c.decision,
                    "rule": c.rule,
                }
            )
    return out


def acquisitions(
    record: RunRecord,
) -> Iterator[tuple[str, str, dict[str, str], dict[str, np.ndarray]]]:
    """(name, procedure, units, columns) of every completed acquisition of a run."""
    for a in record.acquisitions():
        cols, units, attrs = a.read()
        yield a.name, str(attrs.get("procedure", a.procedure)), units, cols


def write_csv(records: Sequence[RunRecord], checks: Path, curves: Path) -> list[Path]:
    """The checks as the CSV file ``checks`` and every acquisition's curve as a CSV file
    under ``curves/<run id>/``; the files written."""
    checks.parent.mkdir(parents=True, exist_ok=True)
    written = [checks]
    with open(checks, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=CHECK_COLUMNS)
        w.writeheader()
        for row in check_rows(records):
            row["date"] = row["date"].strftime("%Y-%m-%d %H:%M:%S")
            w.writerow({k: "" if v is None else v for k, v in row.items()})
    for r in records:
        for name, _proc, units, cols in acquisitions(r):
            path = curves / r.run_id / f"{name}.csv"
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "w", newline="", encoding="utf-8") as f:
                rows = csv.writer(f)
                rows.writerow([f"{k} [{units[k]}]" if units[k] else k for k in cols])
                rows.writerows(np.column_stack(list(cols.values())).tolist())
            written.append(path)
    return written


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def thinning(stride: int, samples: int) -> str:
    """What rows of a curve of ``samples`` a workbook holds: ``every 12th sample of
    24001`` (``every sample`` when not thinned)."""
    return "every sample" if stride <= 1 else f"every {_ordinal(stride)} sample of {samples}"


def write_xlsx(records: Sequence[RunRecord], path: Path, all_samples: bool = False) -> Path:
    """A workbook: ``checks``, one sheet per procedure with its curves (each thinned
    evenly to :data:`XLSX_CURVE_ROWS` rows unless ``all_samples``) and ``samples`` saying
    what each curve's rows are; every sheet with its header frozen and an autofilter."""
    from openpyxl import Workbook

    wb = Workbook()
    ws = wb.active
    ws.title = "checks"
    ws.append(list(CHECK_COLUMNS))
    for row in check_rows(records):
        ws.append([row[k] for k in CHECK_COLUMNS])
        ws.cell(ws.max_row, CHECK_COLUMNS.index("date") + 1).number_format = DATE_FORMAT
    notes: list[tuple[Any, ...]] = [
        ("run_id", "bench", "acquisition", "sheet", "samples", "rows", "stride", "rows are")
    ]
    sheets: dict[str, Any] = {}
    used: dict[str, int] = {}
    limit = XLSX_ROWS if all_samples else XLSX_CURVE_ROWS
    for r in records:
        for name, proc, units, cols in acquisitions(r):
            key = (proc or "curves")[:31]
            if key not in sheets:
                sheets[key] = wb.create_sheet(key)
                sheets[key].append(
                    [
                        "run_id",
                        "bench",
                        "acquisition",
                        "sample",
                        *(f"{k} [{units[k]}]" if units[k] else k for k in cols),
                    ]
                )
                used[key] = 1
            data = np.column_stack(list(cols.values()))
            n = data.shape[0]
            room = min(limit, XLSX_ROWS - used[key])
            if room <= 0:
                notes.append((r.run_id, r.bench, name, key, n, 0, 0, "left out: the sheet is full"))
                continue
            stride = max(1, -(-n // room))
            index = range(0, n, stride)
            for i, row in zip(index, data[::stride].tolist(), strict=True):
                sheets[key].append([r.run_id, r.bench, name, i, *row])
            used[key] += len(index)
            notes.append((r.run_id, r.bench, name, key, n, len(index), stride, thinning(stride, n)))
    info = wb.create_sheet("samples")
    for note in notes:
        info.append(list(note))
    for sheet in wb.worksheets:
        sheet.freeze_panes = "A2"
        sheet.auto_filter.ref = sheet.dimensions
    path.parent.mkdir(parents=True, exist_ok=True)
    wb.save(path)
    return path
