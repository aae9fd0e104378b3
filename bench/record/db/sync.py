"""``bench db sync``: the runs of a runs folder into the results database, from the run
folders (the truth), read through :class:`~bench.record.reader.RunRecord`.

Idempotent by run id: a run the database already holds as it is (same outcome, end time,
number of checks, report; checks with their uncertainty and decision) is counted
``already`` and not written; any other is written whole — its row, every check, its
report — in one transaction per run (an upsert keyed by the run id and, for checks, by
run, step and characteristic). So a sync killed at any
point (even ``kill -9``) leaves every run either whole in the database or not there, and
the next sync brings the rest; two benches syncing at once never double or lose a row.
Campaign summaries (``campaigns/<id>/summary.json``) and repair orders' notes
(``orders/<order>.json``, each note upserted by its id) go along.
"""

from __future__ import annotations

import json
import logging
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...events import StoreError
from ...outcome import Outcome
from ..columns import certificate_columns, check_row, order_columns
from ..format import EVENTS, REPORT, RUN_JSON
from ..protocols import SyncTarget
from ..reader import RecordError, RunRecord
from .base import Unreachable

log = logging.getLogger(__name__)


@dataclass
class SyncResult:
    """Runs written (``pushed``), found as they are (``already``), that could not be
    read or written (``failed``, each with why), and campaign summaries written."""

    pushed: int = 0
    already: int = 0
    failed: int = 0
    problems: list[str] = field(default_factory=list)
    campaigns: int = 0
    notes: int = 0

    def as_dict(self) -> dict[str, int]:
        """The ``bench db sync --json`` document."""
        return {"pushed": self.pushed, "already": self.already, "failed": self.failed}


def step_times(folder: Path) -> dict[int, float]:
    """When each step was evaluated [epoch s], from ``events.jsonl`` (damaged lines
    skipped)."""
    out: dict[int, float] = {}
    try:
        with open(folder / EVENTS, encoding="utf-8") as f:
            for line in f:
                if '"step_done"' not in line:
                    continue
                try:
                    e = json.loads(line)
                    out[int(e["index"])] = float(e["time"])
                except (ValueError, KeyError, TypeError):
                    continue
    except OSError:
        pass
    return out


def record_rows(record: RunRecord, bench: str = "") -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The database rows of a run record: its run row and one row per check, as the
    bench writes them while it runs. ``bench``: for records that predate ``--bench``."""
    meta = record.meta
    results = record.results or {}
    status, reason = record.status.value, record.reason
    bench = str(meta.get("bench") or bench or meta.get("host") or "")
    checks = record.checks
    failed = sum(1 for _, c in checks if not c.passed)
    ended = _ended(record) if status != Outcome.RUNNING else None
    row: dict[str, Any] = {
        "id": record.run_id,
        "started": record.started,
        "ended": ended,
        "status": status,
        "reason": reason,
        "valve": record.valve,
        "serial": record.serial,
        "operator": record.operator,
        "device": record.device_kind,
        "recipe": meta.get("recipe"),
        "recipe_sha256": meta.get("recipe_sha256"),
        "software": meta.get("software"),
        "summary": (
            (f"{len(checks) - failed}/{len(checks)} checks passed" if checks else "no checks")
            if results.get("status") not in (None, Outcome.RUNNING)
            else ""
        ),
        "pid": meta.get("pid"),
        "host": meta.get("host"),
        "dir": str(record.path.resolve()),
        "bench": bench,
        **order_columns(meta),
        **certificate_columns(meta),
    }
    times = step_times(record.path)
    rows = [
        check_row(
            record.run_id,
            step.index,
            step.procedure,
            c,
            step.params,
            step_name=step.name,
            time=times.get(step.index, ended or record.started),
            serial=record.serial,
            valve=record.valve,
            device=record.device_kind,
            bench=bench,
        )
        for step, c in checks
    ]
    return row, rows


def _ended(record: RunRecord) -> float | None:
    """When the run ended: its ``run_finished`` event (the last line of the log)."""
    try:
        with open(record.path / EVENTS, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - 65536))
            tail = f.read().decode("utf-8", "replace").splitlines()
    except OSError:
        return None
    for line in reversed(tail):
        if '"run_finished"' in line:
            try:
                return float(json.loads(line)["time"])
            except (ValueError, KeyError, TypeError):
                return None
    return None


def run_folders(root: Path) -> list[Path]:
    """The run folders of a runs folder, oldest first (by name: a run id starts with its
    date and time)."""
    if not root.is_dir():
        return []
    return sorted(d for d in root.iterdir() if d.is_dir() and (d / RUN_JSON).exists())


def sync(root: Path, db: SyncTarget, bench: str = "") -> SyncResult:
    """Push the runs of ``root`` that ``db`` lacks (or holds otherwise); see the module.
    A database that becomes unreachable midway ends the sync (StoreError): what was
    written is whole, the next sync goes on from there."""
    result = SyncResult()
    folders = run_folders(root)
    state = db.sync_state([d.name for d in folders])
    default_bench = bench or socket.gethostname()
    for folder in folders:
        try:
            record = RunRecord.open(folder)
            row, checks = record_rows(record, default_bench)
        except RecordError as e:
            result.failed += 1
            result.problems.append(str(e))
            log.warning("not synced: %s", e)
            continue
        report_path = folder / REPORT
        keep_report = db.keeps_reports and report_path.exists()
        have = state.get(row["id"])
        want = (row["status"], row["ended"], len(checks))
        same_order = have is not None and have[6:] == (row["repair_order"], row["stage"])
        if (
            have is not None
            and have[:3] == want
            and not have[5]
            and same_order
            and (have[3] or not keep_report)
        ):
            result.already += 1
            continue
        try:
            report = report_path.read_text(encoding="utf-8") if keep_report else None
        except OSError as e:
            report = None
            log.warning("run %s: its report is not readable: %s", row["id"], e)
        try:
            db.put_run(row, checks, report)
        except Unreachable:
            raise
        except StoreError as e:
            result.failed += 1
            result.problems.append(f"{row['id']}: {e}")
            log.warning("not synced: %s: %s", row["id"], e)
            continue
        result.pushed += 1
    result.campaigns = sync_campaigns(root, db, default_bench)
    result.notes = sync_orders(root, db, default_bench)
    return result


def sync_orders(root: Path, db: SyncTarget, bench: str) -> int:
    """The notes of every order file under ``root/orders`` (upserted by their id: a note
    already there is written again unchanged); how many notes. A file that cannot be
    read is logged and skipped."""
    from ...orders import OrderError, note_id, read_order

    folder = root / "orders"
    if not folder.is_dir():
        return 0
    n = 0
    for path in sorted(folder.glob("*.json")):
        order = path.stem
        try:
            notes = read_order(root, order)["notes"]
        except OrderError as e:
            log.warning("order notes not synced: %s", e)
            continue
        rows = [
            {**note, "id": note_id(order, note), "bench": note.get("bench") or bench}
            for note in notes
            if isinstance(note, dict) and isinstance(note.get("time"), int | float)
        ]
        try:
            db.put_notes(order, rows)
        except Unreachable:
            raise
        except StoreError as e:
            log.warning("order %s: notes not synced: %s", order, e)
            continue
        n += len(rows)
    return n


def sync_campaigns(root: Path, db: SyncTarget, bench: str) -> int:
    """Every campaign summary under ``root/campaigns`` (upserted; cheap)."""
    n = 0
    folder = root / "campaigns"
    if not folder.is_dir():
        return 0
    for d in sorted(folder.iterdir()):
        row = campaign_row(d, bench)
        if row is None:
            continue
        try:
            db.put_campaign(row)
            n += 1
        except Unreachable:
            raise
        except StoreError as e:
            log.warning("campaign %s not synced: %s", d.name, e)
    return n


def campaign_row(folder: Path, bench: str) -> dict[str, Any] | None:
    """A campaign record's row (None: no summary yet, or not readable)."""
    try:
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        meta = json.loads((folder / "campaign.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or not isinstance(meta, dict):
        return None
    return {
        "id": str(summary.get("campaign_id") or folder.name),
        "bench": str(meta.get("bench") or bench),
        "name": str(summary.get("name") or meta.get("name") or ""),
        "status": str(summary.get("status") or ""),
        "members": int(summary.get("members") or 0),
        "errors": int(summary.get("errors") or 0),
        "started": float(meta.get("started") or meta.get("updated") or folder.stat().st_mtime),
        "wall_s": float(summary.get("wall_s") or 0.0),
        "recipe": str(meta.get("recipe") or ""),
        "summary": summary,
        "dir": str(folder.resolve()),
    }
