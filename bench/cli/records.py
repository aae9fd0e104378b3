"""``bench history``, ``bench show``, ``bench report``: the run records."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from rich.table import Table

from ..outcome import Outcome
from .common import EXIT_OK, UsageError, add_json, add_out, emit_json, out

COLOURS = {Outcome.PASSED: "green", Outcome.FAILED: "red"}


def index_rows(root: Path) -> list[dict[str, Any]]:
    """The index's rows, newest first (none when the folder has no index)."""
    from ..store import Index

    if not (root / "index.sqlite").exists():
        return []
    index = Index(root, readonly=True)
    try:
        return index.rows()
    finally:
        index.close()


def run_dir(args: argparse.Namespace) -> tuple[Path, dict[str, Any] | None]:
    """The folder of ``args.run`` (a run id, its start, or a run folder) and its index
    row (looked up in the folder's own runs folder when given a path)."""
    from ..store import runs_dir

    p = Path(args.run)
    if p.is_dir() and (p / "run.json").exists():
        run_id = p.name
        rows = index_rows(p.resolve().parent)
        return p, next((r for r in rows if r["id"] == run_id), None)
    root = runs_dir(args.out)
    rows = index_rows(root)
    row = next((r for r in rows if r["id"] == args.run), None) or next(
        (r for r in rows if r["id"].startswith(args.run)), None
    )
    if row is None:
        raise UsageError(f"no run {args.run!r} in {root}")
    return Path(row["dir"]), row


def run_status(meta: dict[str, Any], results: dict[str, Any], row: dict[str, Any] | None):
    """(status, reason) of a run: the index's view when there is one (it knows a
    process that died), else the record's own, with a 'running' record whose process is
    gone shown as interrupted."""
    from ..store import alive

    if row is not None:
        return row["status"], row.get("reason") or ""
    status = results.get("status", Outcome.RUNNING)
    reason = results.get("reason", "") or ""
    if status == Outcome.RUNNING and not alive(meta.get("pid"), meta.get("host")):
        return Outcome.INTERRUPTED, reason or "the bench process ended without closing the run"
    return status, reason


def read_json(path: Path, default: Any) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return default
    except (OSError, ValueError) as e:
        raise UsageError(f"cannot read {path}: {e}") from None


def cmd_history(args: argparse.Namespace) -> int:
    from ..store import runs_dir

    root = runs_dir(args.out)
    rows = index_rows(root)
    if args.json:
        emit_json({"runs": rows})
        return EXIT_OK
    t = Table(title=f"Runs in {root}")
    for c in ("run", "started", "status", "valve", "serial", "operator", "device", "summary"):
        t.add_column(c, overflow="fold")
    t.add_column("reason", overflow="fold")
    for r in rows:
        colour = COLOURS.get(r["status"], "yellow")
        t.add_row(
            r["id"],
            time.strftime("%Y-%m-%d %H:%M", time.localtime(r["started"])),
            f"[{colour}]{r['status']}[/]",
            r["valve"],
            r["serial"] or "",
            r["operator"] or "",
            r["device"],
            r["summary"] or "",
            r["reason"] or "",
        )
    out.print(t)
    return EXIT_OK


def cmd_show(args: argparse.Namespace) -> int:
    path, row = run_dir(args)
    meta = read_json(path / "run.json", None)
    if meta is None:
        raise UsageError(f"{path} holds no run record (run.json is missing)")
    results = read_json(path / "results.json", {})
    data = sorted(p.name for p in (path / "data").glob("*.h5"))
    status, reason = run_status(meta, results, row)
    doc = {
        "run_id": meta["run_id"],
        "status": status,
        "reason": reason,
        "record_dir": str(path),
        "valve": meta["valve"],
        "serial": meta.get("serial"),
        "operator": meta.get("operator"),
        "device": meta["device"].get("kind"),
        "recipe": meta["recipe"],
        "acquisitions": data,
        "procedures": results.get("procedures", []),
    }
    if args.json:
        emit_json(doc)
        return EXIT_OK
    from ..console import checks_table

    out.print(f"[bold]{doc['run_id']}[/]  {status}  {doc['reason'] or ''}")
    out.print(
        f"valve {doc['valve']}  serial {doc['serial'] or '—'}  operator "
        f"{doc['operator'] or '—'}  device {doc['device']}  recipe {doc['recipe']}"
    )
    out.print(f"{len(data)} acquisitions in {path / 'data'}")
    if doc["procedures"]:
        out.print(checks_table(doc))
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    from ..report import write_pdf, write_report

    path, _ = run_dir(args)
    if not (path / "run.json").exists():
        raise UsageError(f"{path} holds no run record (run.json is missing)")
    doc = {"run_id": path.name}
    try:
        doc["report"] = str(write_report(path))
        if args.pdf:
            doc["pdf"] = str(write_pdf(path))
    except OSError as e:
        raise UsageError(f"cannot write the report in {path}: {e.strerror or e}") from None
    except RuntimeError as e:  # no browser, or it failed
        raise UsageError(str(e)) from None
    if args.json:
        emit_json(doc)
    else:
        for k in ("report", "pdf"):
            if k in doc:
                out.print(f"{k}: {doc[k]}")
    return EXIT_OK


def register(sub: Any) -> None:
    h = sub.add_parser("history", help="past runs")
    add_out(h)
    add_json(h)
    h.set_defaults(func=cmd_history)
    for name, func, helptext in (
        ("show", cmd_show, "one run"),
        ("report", cmd_report, "(re)write a run's HTML report"),
    ):
        c = sub.add_parser(name, help=helptext)
        c.add_argument("run", help="run id (or its start), or a run directory")
        add_out(c)
        add_json(c)
        if name == "report":
            c.add_argument(
                "--pdf", action="store_true", help="also print it to report.pdf (headless Chromium)"
            )
        c.set_defaults(func=func)
