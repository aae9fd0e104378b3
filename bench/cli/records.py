"""``bench history``, ``bench show``, ``bench report``: the run records."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rich.text import Text

from ..outcome import Outcome

if TYPE_CHECKING:
    from ..record import RunRecord
    from ..record.filters import RunFilter
    from ..record.protocols import ResultsDatabase
    from ..tables import Fitted
from .common import (
    EXIT_OK,
    UsageError,
    add_bench,
    add_db,
    add_json,
    add_out,
    db_url,
    emit_json,
    out,
)

COLOURS = {Outcome.PASSED: "green", Outcome.FAILED: "red"}


def results_db(
    args: argparse.Namespace | None, root: Path, readonly: bool = True
) -> ResultsDatabase | None:
    """The results database of ``--db`` (default ``$VALVEBENCH_DB``, else the runs
    folder's index); for reading, None when that is an SQLite file not there yet — the
    runs folder's own index only: an SQLite file named by ``--db`` or ``$VALVEBENCH_DB``
    that does not exist is a UsageError (a mistyped path would show no runs silently)."""
    from ..record.db import open_database
    from ..record.db.url import ENV

    url = db_url(args, root)
    given = getattr(args, "db", None)
    if (
        readonly
        and (given or os.environ.get(ENV))
        and not url.is_postgres
        and url.path is not None
        and not url.path.exists()
    ):
        where = "--db" if given else f"${ENV}"
        raise UsageError(f"{where} {url.masked}: no such SQLite file ({url.path} does not exist)")
    return open_database(url, root, readonly=readonly)


def index_rows(
    root: Path, args: argparse.Namespace | None = None, where: RunFilter | None = None
) -> list[dict[str, Any]]:
    """The results database's runs, newest first, filtered (none when the runs folder
    has no index); all of them unless ``where`` gives a limit."""
    from ..record.filters import RunFilter

    index = results_db(args, root)
    if index is None:
        return []
    try:
        return index.rows(where or RunFilter(limit=0))
    finally:
        index.close()


def open_run(args: argparse.Namespace, ref: str | None = None) -> RunRecord:
    """The run ``ref`` (default ``args.run``) names — a run id, its start, or a run
    folder — in the runs folder of ``--out`` (looked up in the results database of
    ``--db``, of the bench of ``--bench``); RecordError (exit 2) if there is none."""
    from ..record import find_run, runs_dir
    from ..record.format import INDEX

    root = runs_dir(getattr(args, "out", None))
    ref = ref if ref is not None else args.run
    bench = getattr(args, "bench", None)
    url = db_url(args, root)
    if url.same_file(root / INDEX):
        return find_run(root, ref, bench=bench)
    db = results_db(args, root)
    try:
        return find_run(root, ref, db, bench)
    finally:
        if db is not None:
            db.close()


def cmd_history(args: argparse.Namespace) -> int:
    from ..record import runs_dir
    from ..record.filters import RunFilter
    from ..record.format import INDEX

    root = runs_dir(args.out)
    where = RunFilter.from_args(args, limit=args.limit or 0)
    rows = index_rows(root, args, where)
    if args.json or args.order:
        rows = with_orders(rows)
    if args.order:
        rows = [r for r in rows if r["order"] == args.order]
    if args.json:
        emit_json({"runs": rows})
        return EXIT_OK
    where = db_url(args, root)
    title = f"Runs in {root}" if where.same_file(root / INDEX) else f"Runs in {where.masked}"
    out.print(history_table(rows, title), crop=False)
    return EXIT_OK


def history_table(rows: list[dict[str, Any]], title: str, width: int = 0) -> Fitted:
    """The runs, every column: a table where it fits the console, else one block per run
    (the run id and serial whole, on one line each). ``width`` is the console's, read
    when printed; kept for callers that pass it."""
    from ..tables import Col, fitted

    columns = [
        Col("run"),
        Col("started"),
        Col("status"),
        Col("valve"),
        Col("serial"),
        Col("bench"),
        Col("operator"),
        Col("device"),
        Col("summary", wrap=True),
        Col("reason", wrap=True),
    ]
    table = [
        [
            r["id"],
            time.strftime("%Y-%m-%d %H:%M", time.localtime(r["started"])),
            Text(str(r["status"]), COLOURS.get(r["status"], "yellow")),
            r["valve"] or "",
            r["serial"] or "",
            r.get("bench") or "",
            r["operator"] or "",
            r["device"] or "",
            r["summary"] or "",
            r["reason"] or "",
        ]
        for r in rows
    ]
    return fitted(columns, table, title)


def cmd_show(args: argparse.Namespace) -> int:
    record = open_run(args)
    doc = record.as_dict()
    if args.json:
        emit_json(doc)
        return EXIT_OK
    from ..console import checks_table
    from ..tables import Col, fitted

    out.print(Text(doc["run_id"], "bold"), soft_wrap=True)
    data = [a for a in doc["acquisitions"] if a.endswith(".h5")]
    fields: list[tuple[str, str]] = [
        ("status", str(doc["status"])),
        ("reason", doc["reason"] or ""),
        ("valve", doc["valve"]),
        ("serial", doc["serial"] or "—"),
        ("operator", doc["operator"] or "—"),
        ("device", doc["device"]),
        ("recipe", doc["recipe"]),
        ("acquisitions", str(len(data))),
    ]
    out.print(fitted([Col(k, wrap=k == "reason") for k, _ in fields], [[v for _, v in fields]]))
    out.print(f"{len(data)} acquisitions in:")
    out.print(str(record.path / "data"), soft_wrap=True)
    if doc["procedures"]:
        out.print(checks_table(doc), crop=False)
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    from ..report import write_pdf, write_report

    if getattr(args, "order", None):
        if args.run:
            raise UsageError("bench report: give a run or --order ORDER, not both")
        return report_order(args)
    if not args.run:
        raise UsageError("bench report: give a run (or --order ORDER)")
    record = open_run(args)
    path = record.path
    doc = {"run_id": record.run_id}
    try:
        doc["report"] = str(write_report(record))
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


def report_order(args: argparse.Namespace) -> int:
    """``bench report --order``: the order's certificate, as found and as left."""
    from ..orders import write_order_report
    from ..record import runs_dir
    from .orders import load

    root = runs_dir(args.out)
    rep = load(args)  # from the results database where --db names one, else the folders
    try:
        rep, path, pdf = write_order_report(root, args.order, pdf=args.pdf, rep=rep)
    except OSError as e:
        raise UsageError(f"cannot write the order's report: {e.strerror or e}") from None
    except RuntimeError as e:  # no browser, or it failed
        raise UsageError(str(e)) from None
    doc = {"report": str(path), **({"pdf": str(pdf)} if pdf else {}), **rep.as_dict()}
    if args.json:
        emit_json(doc)
    else:
        out.print(f"report: {path}" + (f"\npdf: {pdf}" if pdf else ""))
    return EXIT_OK


def with_orders(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows with each run's repair ``order`` and ``stage`` from its run.json (None
    for a run without, or whose folder is not on this machine)."""
    import json

    for r in rows:
        if r.get("repair_order"):  # the database has it (schema version 4)
            r["order"], r["stage"] = r["repair_order"], r.get("stage") or None
            continue
        meta: Any = {}
        try:
            meta = json.loads((Path(r.get("dir") or "") / "run.json").read_text("utf-8"))
        except (OSError, ValueError):
            pass
        meta = meta if isinstance(meta, dict) else {}
        r["order"], r["stage"] = meta.get("order"), meta.get("stage")
    return rows


def read_characteristic(args: argparse.Namespace, root: Path, load: Any, where: Any) -> Any:
    """``load(index, where)`` on the results database of ``--db`` (closed after), a
    characteristic no check has being a UsageError that lists the known ones."""
    from .. import trend

    index = results_db(args, root)
    try:
        return load(index, where)
    except trend.UnknownCharacteristic as e:
        raise UsageError(f"{e} (in {db_url(args, root).masked})") from None
    finally:
        if index is not None:
            index.close()


def cmd_trend(args: argparse.Namespace) -> int:
    """One characteristic over time, across runs: a table and a plot (exit 2 for a name
    no check in the database has, listing the known ones)."""
    from .. import trend
    from ..record import runs_dir
    from ..record.filters import RunFilter

    root = runs_dir(args.out)
    where = RunFilter.from_args(args)
    t = read_characteristic(args, root, trend.load, where)
    doc = t.as_dict(where)
    if args.plot and t.rows:
        try:
            Path(args.plot).write_text(trend.svg(t), encoding="utf-8")
        except OSError as e:
            raise UsageError(f"--plot {args.plot}: {e.strerror or e}") from None
        doc["plot"] = args.plot
    if args.json:
        emit_json(doc)
        return EXIT_OK
    if not t.rows:
        out.print(f"no recorded values of {t.characteristic} under these filters in {root}")
        return EXIT_OK
    from ..tables import Col, fitted

    columns = ("date", "run", "bench", "serial", "valve", "value", "limit", "result", "rule")
    rows: list[list[str | Text]] = [
        [
            r.date,
            r.run_id,
            r.bench or "—",
            r.serial or "—",
            r.valve,
            t.value_text(r),
            str(r.limit),
            Text(r.result, "green" if r.passed else "red"),
            r.rule or "—",
        ]
        for r in t.rows
    ]
    title = f"{t.title} ({t.characteristic}) over time [{t.unit}]"
    cols = [Col(c, wrap=c in ("value", "limit", "rule")) for c in columns]
    out.print(fitted(cols, rows, title), crop=False)
    out.print(trend.terminal_plot(t))
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    """Checks (and curves) of one or more runs as CSV or xlsx; the curves with the run's
    metadata as MDF4 or TDMS."""
    from ..export import write_csv, write_xlsx
    from ..record import runs_dir

    records = [open_run(args, ref) for ref in args.runs]
    default = runs_dir(args.out) / "export"  # beside the runs, not in the current folder
    try:
        if args.format in ("mdf4", "tdms"):
            from ..export_measurement import write_measurement

            try:
                files = write_measurement(records, Path(args.output or default), args.format)
            except ValueError as e:
                raise UsageError(str(e)) from None
        elif args.format == "xlsx":
            target = Path(args.output or default / "export.xlsx")
            if target.suffix != ".xlsx":
                raise UsageError(f"-o {target}: an xlsx export is a .xlsx file")
            files = [write_xlsx(records, target, all_samples=args.all_samples)]
        else:
            target = Path(args.output or default)
            if target.suffix.lower() == ".csv":  # a file: the curves go beside it
                checks = target
                curves = (
                    Path(args.curves) if args.curves else target.with_name(f"{target.stem}-curves")
                )
            else:  # a folder: checks.csv and curves/ in it
                checks = target / "checks.csv"
                curves = Path(args.curves) if args.curves else target / "curves"
            files = write_csv(records, checks, curves)
    except OSError as e:
        raise UsageError(f"cannot write the export: {e.strerror or e} ({e.filename})") from None
    doc = {
        "runs": [r.run_id for r in records],
        "format": args.format,
        "files": [str(f) for f in files],
    }
    if args.json:
        emit_json(doc)
    else:
        out.print(
            f"{len(records)} run(s) exported"
            + (f" ({len(files) - 1} curve files beside it)" if len(files) > 1 else "")
            + " to:"
        )
        out.print(str(files[0]), soft_wrap=True)
    return EXIT_OK


def register(sub: Any) -> None:
    ex = sub.add_parser(
        "export", help="checks and curves of runs as CSV, xlsx, MDF4 or TDMS, for QA systems"
    )
    ex.add_argument("runs", nargs="+", metavar="RUN", help="run ids (or their start) or folders")
    ex.add_argument(
        "--format",
        choices=("csv", "xlsx", "mdf4", "tdms"),
        default="csv",
        help="the file format (default csv)",
    )
    ex.add_argument(
        "-o",
        "--output",
        metavar="PATH",
        help="csv: a .csv file for the checks (curves beside it, in STEM-curves/) or a "
        "folder (default RUNS/export, RUNS the runs folder: checks.csv and curves/); xlsx: "
        "a .xlsx file (default RUNS/export/export.xlsx); mdf4/tdms: a .mf4/.tdms file for "
        "one run, else a folder of RUN_ID.mf4/.tdms files (default RUNS/export)",
    )
    ex.add_argument("--curves", metavar="DIR", help="csv: the folder for the curves")
    ex.add_argument(
        "--all-samples",
        action="store_true",
        help="xlsx: every sample of each curve (default: thinned evenly to 2000 rows; the "
        "samples sheet says which rows)",
    )
    add_out(ex)
    add_db(ex)
    add_bench(ex)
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
    add_bench(h)
    h.add_argument("--limit", type=int, metavar="N", help="only the newest N runs")
    h.add_argument("--order", metavar="ORDER", help="only the runs of this repair order")
    add_db(h)
    h.set_defaults(func=cmd_history)
    tr = sub.add_parser("trend", help="one characteristic over time, across runs and serials")
    tr.add_argument("characteristic", help="e.g. hysteresis_pct")
    tr.add_argument("--valve", help="only this catalogue id")
    tr.add_argument("--serial", help="only this serial number")
    tr.add_argument("--procedure", help="only from this procedure (e.g. flow)")
    tr.add_argument("--since", metavar="YYYY-MM-DD", help="measured on or after this day")
    tr.add_argument("--until", metavar="YYYY-MM-DD", help="measured on or before this day")
    tr.add_argument("--plot", metavar="FILE.svg", help="also draw it to an SVG file")
    add_bench(tr)
    tr.add_argument(
        "--limit", type=int, metavar="N", help="only the newest N values (default and most 20000)"
    )
    add_out(tr)
    add_db(tr)
    add_json(tr)
    tr.set_defaults(func=cmd_trend)
    for name, func, helptext in (
        ("show", cmd_show, "one run"),
        ("report", cmd_report, "(re)write a run's HTML report"),
    ):
        c = sub.add_parser(name, help=helptext)
        c.add_argument(
            "run",
            nargs="?" if name == "report" else None,
            help="run id (or its start), or a run directory",
        )
        add_out(c)
        add_db(c)
        add_bench(c)
        add_json(c)
        if name == "report":
            c.add_argument(
                "--pdf", action="store_true", help="also print it to report.pdf (headless Chromium)"
            )
            c.add_argument(
                "--order",
                metavar="ORDER",
                help="instead of a run: the repair order's certificate (as found, as left)",
            )
        c.set_defaults(func=func)
