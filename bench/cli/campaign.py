"""``bench campaign CAMPAIGN | show ID | report ID``: validation campaigns on Dask."""

from __future__ import annotations

import argparse
import json
from typing import Any

from rich.markup import escape

from .common import (
    EXIT_ABORTED,
    EXIT_OK,
    UsageError,
    add_bench,
    add_db,
    add_json,
    add_out,
    db_url,
    emit_json,
    err,
    out,
)


def _record(args: argparse.Namespace, ident: str):
    from ..campaign.engine import campaigns_dir

    root = campaigns_dir(args.out)
    path = root / ident
    if not (path / "campaign.json").exists():
        matches = sorted(p for p in root.glob(f"{ident}*") if (p / "campaign.json").exists())
        if len(matches) != 1:
            raise UsageError(f"no campaign {ident!r} in {root}")
        path = matches[0]
    return path


def _quiet_dask(verbose: int) -> None:
    """Dask's scheduler, nanny and worker lines only with ``-v`` (warnings always): set
    before ``distributed`` is imported (its logging is configured then), and on its
    loggers in case it already was."""
    import logging

    import dask

    level = "info" if verbose else "warning"
    dask.config.set({"logging.distributed": level})
    logging.getLogger("distributed").setLevel(level.upper())


def cmd_campaign(args: argparse.Namespace) -> int:
    words = args.what
    if words[0] in ("show", "report"):
        if len(words) != 2:
            raise UsageError(f"bench campaign {words[0]} ID")
        return (campaign_show if words[0] == "show" else campaign_report)(args, words[1])
    if len(words) != 1:
        raise UsageError("bench campaign CAMPAIGN.yaml (or: show ID, report ID)")
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers and --scheduler exclude each other")
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise UsageError(f"--workers {args.workers}: must be within 1 .. 1024")
    _quiet_dask(args.verbose)
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from ..campaign.engine import CampaignRun
    from ..campaign.spec import load_campaign
    from ..record import runs_dir

    db_url(args, runs_dir(args.out))  # a bad --db is bad usage, before anything runs

    campaign = load_campaign(words[0])
    console = err if args.json else out
    bar = Progress(
        TextColumn(f"[bold]{escape(campaign.name)}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} members"),
        TextColumn("{task.fields[failed]} failed"),
        TextColumn("{task.fields[rate]:.2f}/s"),
        TimeRemainingColumn(),
        console=console,
    )
    task = bar.add_task("members", total=campaign.count, failed=0, rate=0.0)

    def progress(p: Any) -> None:
        bar.update(task, completed=p.done, failed=p.failed, rate=p.rate)

    engine = CampaignRun(
        campaign,
        args.out,
        workers=args.workers,
        scheduler=args.scheduler,
        resume=args.resume,
        on_progress=progress,
    )
    with bar:
        summary = engine.run()
    from ..record.db.remote import push_campaign

    push_campaign(db_url(args, runs_dir(args.out)), runs_dir(args.out), engine.dir, args.bench)
    if args.json:
        emit_json(summary)
    else:
        print_summary(summary)
    return EXIT_OK if summary["status"] == "done" else EXIT_ABORTED


def print_summary(summary: dict[str, Any]) -> None:
    from ..tables import Col, fitted

    columns = ("check", "n", "bias", "u95", "false accept", "false reject", "guarded limit")
    rows = []
    for col, ch in summary["checks"].items():
        s = summary["characteristics"][col]

        def rate(x: Any) -> str:
            return "—" if x is None else f"{x * 100:.1f} %"

        rows.append(
            [
                f"{col} {ch['limit']}",
                str(s["n"]),
                "—" if s["bias"] is None else f"{s['bias']:+.4g}",
                "—" if s["u95"] is None else f"{s['u95']:.4g}",
                f"{ch['false_accept']} ({rate(ch['false_accept_rate'])})",
                f"{ch['false_reject']} ({rate(ch['false_reject_rate'])})",
                json.dumps(ch.get("guarded_limit")),
            ]
        )
    title = f"Campaign {summary['campaign_id']} — {summary['status']}"
    cols = [Col(c, wrap=c in ("check", "guarded limit")) for c in columns]
    out.print(fitted(cols, rows, title), crop=False)
    out.print(
        f"{summary['members']} members ({summary['errors']} did not complete) on "
        f"{summary['workers']} workers in {summary['wall_s']:.1f} s; record:"
    )
    out.print(str(summary["record_dir"]), soft_wrap=True)


def campaign_show(args: argparse.Namespace, ident: str) -> int:
    path = _record(args, ident)
    summary_path = path / "summary.json"
    if not summary_path.exists():
        meta = json.loads((path / "campaign.json").read_text())
        doc = {
            "campaign_id": meta["campaign_id"],
            "status": meta["status"],
            "record_dir": str(path),
        }
        if args.json:
            emit_json(doc)
        else:  # not finished: what it is and where, the path whole on its own line
            out.print(f"campaign {doc['campaign_id']}: {doc['status']}, no summary yet; record:")
            out.print(doc["record_dir"], soft_wrap=True)
        return EXIT_OK
    summary = json.loads(summary_path.read_text())
    emit_json(summary) if args.json else print_summary(summary)
    return EXIT_OK


def campaign_report(args: argparse.Namespace, ident: str) -> int:
    from ..campaign.report import write_report

    path = _record(args, ident)
    if not (path / "summary.json").exists():
        raise UsageError(f"campaign {path.name} has no summary yet (--resume it first)")
    report = write_report(path)
    emit_json({"campaign_id": path.name, "report": str(report)}) if args.json else out.print(
        f"report: {report}", soft_wrap=True
    )
    return EXIT_OK


def register(sub: Any) -> None:
    c = sub.add_parser(
        "campaign",
        help="a recipe against a population of twins (Dask): false accept, false reject, "
        "guard bands; also: campaign show ID, campaign report ID",
    )
    c.add_argument("what", nargs="+", metavar="CAMPAIGN | show ID | report ID")
    c.add_argument("--workers", type=int, help="local Dask worker processes (default: cores)")
    c.add_argument(
        "--scheduler", metavar="ADDRESS", help="an existing Dask cluster, tcp://HOST:8786"
    )
    c.add_argument("--resume", metavar="ID", help="finish an interrupted campaign")
    add_out(c)
    add_db(c)
    add_bench(c, recorded=True)
    add_json(c)
    c.set_defaults(func=cmd_campaign)
