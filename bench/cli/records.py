"""``bench history``, ``bench show``, ``bench report``: the run records."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from ..limits import Limit
from ..outcome import Outcome
from .common import EXIT_OK, UsageError, add_json, add_out, emit_json, out

COLOURS = {Outcome.PASSED: "green", Outcome.FAILED: "red"}


def _index(root: Path) -> Any:
    from ..store import Index

    return Index(root, readonly=True) if (root / "index.sqlite").exists() else None


def index_rows(root: Path, **filters: Any) -> list[dict[str, Any]]:
    """The index's rows, newest first, filtered (none when the folder has no index)."""
    index = _index(root)
    if index is None:
        return []
    try:
        return index.rows(**filters)
    finally:
        index.close()


def day(text: str | None, option: str) -> float | None:
    """``YYYY-MM-DD`` (local time) as epoch seconds; UsageError if it is not a date."""
    if text is None:
        return None
    try:
        return time.mktime(time.strptime(text, "%Y-%m-%d"))
    except ValueError:
        raise UsageError(f"{option} {text!r}: give a date as YYYY-MM-DD") from None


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
    until = day(args.until, "--until")
    rows = index_rows(
        root,
        serial=args.serial,
        valve=args.valve,
        status=args.status,
        since=day(args.since, "--since"),
        until=None if until is None else until + 86400,  # through the day given
    )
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


def cmd_trend(args: argparse.Namespace) -> int:
    """One characteristic over time, across runs: a table and a plot."""
    from ..store import runs_dir
    from ..ui.plot import braille

    root = runs_dir(args.out)
    index = _index(root)
    rows = []
    if index is not None:
        try:
            rows = index.checks(
                args.characteristic, valve=args.valve, serial=args.serial, procedure=args.procedure
            )
        finally:
            index.close()
    doc = {
        "characteristic": args.characteristic,
        "valve": args.valve,
        "serial": args.serial,
        "values": [
            {
                k: r[k]
                for k in (
                    "time",
                    "run_id",
                    "serial",
                    "valve",
                    "procedure",
                    "unit",
                    "value",
                    "min",
                    "max",
                    "nominal",
                    "passed",
                )
            }
            for r in rows
        ],
    }
    for v in doc["values"]:
        v["passed"] = bool(v["passed"])
    if args.plot and rows:
        from procedures import plots

        t0 = rows[0]["time"]
        days = [(r["time"] - t0) / 86400 for r in rows]
        series = [
            (
                np.array(days),
                np.array([r["value"] if r["value"] is not None else np.nan for r in rows]),
                args.characteristic,
            )
        ]
        # each run's own limits, as dashed lines through the runs (a limit may change)
        limits = [
            (np.array(days), np.array([np.nan if r[k] is None else r[k] for r in rows]), label)
            for k, label in (("min", "lower limit"), ("max", "upper limit"))
            if any(r[k] is not None for r in rows)
        ]
        Path(args.plot).write_text(
            plots.xy(
                series,
                f"days since {time.strftime('%Y-%m-%d', time.localtime(t0))}",
                f"{args.characteristic} [{rows[0]['unit']}]",
                f"Trend of {args.characteristic}",
                lines=limits,
                markers=True,
            ),
            encoding="utf-8",
        )
        doc["plot"] = args.plot
    if args.json:
        emit_json(doc)
        return EXIT_OK
    if not rows:
        out.print(f"no recorded values of {args.characteristic} in {root}")
        return EXIT_OK
    t = Table(title=f"{args.characteristic} over time ({rows[0]['unit']})")
    for c in ("date", "run", "serial", "valve", "value", "limit", "result"):
        t.add_column(c, overflow="fold")
    for r in rows:
        lim = str(Limit(r["min"], r["max"]))
        t.add_row(
            time.strftime("%Y-%m-%d %H:%M", time.localtime(r["time"])),
            r["run_id"],
            r["serial"] or "—",
            r["valve"],
            "—" if r["value"] is None else f"{r['value']:.4g}",
            lim,
            "[green]pass[/]" if r["passed"] else "[red]FAIL[/]",
        )
    out.print(t)
    xs = np.arange(len(rows), dtype=float)
    ys = np.array([np.nan if r["value"] is None else r["value"] for r in rows])
    out.print(braille([(xs, ys, "cyan")], 70, 10, title=f"{args.characteristic}, run by run"))
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    """Checks (and curves) of one or more runs as CSV or xlsx."""
    from ..export import write_csv, write_xlsx

    dirs = []
    for ref in args.runs:
        args.run = ref
        path, _ = run_dir(args)
        if not (path / "run.json").exists():
            raise UsageError(f"{path} holds no run record (run.json is missing)")
        dirs.append(path)
    try:
        if args.format == "xlsx":
            target = Path(args.output or "export.xlsx")
            if target.suffix != ".xlsx":
                raise UsageError(f"-o {target}: an xlsx export is a .xlsx file")
            files = [write_xlsx(dirs, target)]
        else:
            files = write_csv(dirs, Path(args.output or "export"))
    except OSError as e:
        raise UsageError(f"cannot write the export: {e.strerror or e} ({e.filename})") from None
    doc = {"runs": [d.name for d in dirs], "format": args.format, "files": [str(f) for f in files]}
    if args.json:
        emit_json(doc)
    else:
        out.print(
            f"{len(dirs)} run(s) exported to {files[0]}"
            + (f" and {len(files) - 1} curve files" if len(files) > 1 else "")
        )
    return EXIT_OK


def register(sub: Any) -> None:
    ex = sub.add_parser("export", help="checks and curves of runs as CSV or xlsx, for QA systems")
    ex.add_argument("runs", nargs="+", metavar="RUN", help="run ids (or their start) or folders")
    ex.add_argument("--format", choices=("csv", "xlsx"), default="csv")
    ex.add_argument(
        "-o", "--output", metavar="PATH", help="csv: a folder (default ./export); xlsx: a file"
    )
    add_out(ex)
    add_json(ex)
    ex.set_defaults(func=cmd_export)

    h = sub.add_parser("history", help="past runs")
    add_out(h)
    add_json(h)
    h.add_argument("--serial", help="only this serial number")
    h.add_argument("--valve", help="only this catalogue id")
    h.add_argument("--status", choices=[o.value for o in Outcome], help="only runs that ended so")
    h.add_argument("--since", metavar="YYYY-MM-DD", help="started on or after this day")
    h.add_argument("--until", metavar="YYYY-MM-DD", help="started on or before this day")
    h.set_defaults(func=cmd_history)
    tr = sub.add_parser("trend", help="one characteristic over time, across runs and serials")
    tr.add_argument("characteristic", help="e.g. hysteresis_pct")
    tr.add_argument("--valve", help="only this catalogue id")
    tr.add_argument("--serial", help="only this serial number")
    tr.add_argument("--procedure", help="only from this procedure (e.g. flow)")
    tr.add_argument("--plot", metavar="FILE.svg", help="also draw it to an SVG file")
    add_out(tr)
    add_json(tr)
    tr.set_defaults(func=cmd_trend)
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
