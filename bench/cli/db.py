"""``bench db upgrade`` and ``bench db sync``: the results database (docs/architecture.md
§14)."""

from __future__ import annotations

import argparse
from typing import Any

from .common import (
    EXIT_FAILED,
    EXIT_OK,
    UsageError,
    add_bench,
    add_db,
    add_json,
    add_out,
    db_url,
    emit_json,
    out,
    styled,
)


def cmd_db(args: argparse.Namespace) -> int:
    if args.action == "upgrade":
        return cmd_upgrade(args)
    return cmd_sync(args)


def cmd_upgrade(args: argparse.Namespace) -> int:
    """Create the schema, or apply the migrations the database lacks."""
    from ..record import runs_dir
    from ..record.db import migrations, open_database

    root = runs_dir(args.out)
    url = db_url(args, root)
    db = open_database(url, root, check=False, statement_timeout_ms=0)
    assert db is not None
    try:
        before = db.version()
        applied = db.upgrade()
        version = db.version()
    finally:
        db.close()
    doc = {
        "db": url.masked,
        "from_version": before,
        "version": version,
        "applied": applied,
        "latest": migrations.LATEST,
    }
    if args.json:
        emit_json(doc)
    elif applied:
        out.print(
            f"{url.masked}: schema version {before} → {version} "
            f"(applied {', '.join(map(str, applied))})"
        )
    else:
        out.print(f"{url.masked}: schema version {version}, up to date")
    return EXIT_OK


def cmd_sync(args: argparse.Namespace) -> int:
    """Push the runs of the runs folder that the database lacks."""
    from ..record import runs_dir
    from ..record.db import open_database
    from ..record.db.sync import sync

    root = runs_dir(args.out)
    if not root.is_dir():
        raise UsageError(f"--out {root}: no runs folder there")
    url = db_url(args, root)
    db = open_database(url, root)
    assert db is not None
    try:
        result = sync(root, db, args.bench or "")
    finally:
        db.close()
    if args.json:
        emit_json(result.as_dict())
    else:
        out.print(
            f"{url.masked}: {result.pushed} run(s) pushed, {result.already} already there, "
            f"{result.failed} failed; {result.campaigns} campaign summaries, "
            f"{result.notes} order notes"
        )
        for p in result.problems:
            out.print(styled("  [red]not synced:[/] ", p), soft_wrap=True)
    return EXIT_OK if not result.failed else EXIT_FAILED


def register(sub: Any) -> None:
    d = sub.add_parser("db", help="the results database: create/migrate it, push runs to it")
    dsub = d.add_subparsers(dest="action", required=True)
    up = dsub.add_parser("upgrade", help="create or migrate the results database's schema")
    add_db(up)
    add_out(up)
    add_json(up)
    up.set_defaults(func=cmd_db)
    sy = dsub.add_parser(
        "sync", help="push the runs (and campaign summaries) the database lacks; idempotent"
    )
    add_out(sy)
    add_db(sy)
    add_bench(sy, recorded=True)
    add_json(sy)
    sy.set_defaults(func=cmd_db)
