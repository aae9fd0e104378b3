"""``bench order note`` and ``bench order show``: a repair order's findings and replaced
parts (bench/orders.py); its certificate is ``bench report --order``. With ``--db URL``
(or ``$VALVEBENCH_DB``) an order is read from the results database — its runs on every
bench — and a note goes there too."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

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

if TYPE_CHECKING:
    from ..orders import OrderReport


def shared_db(args: argparse.Namespace) -> bool:
    """Whether ``--db``/``$VALVEBENCH_DB`` names a results database other than the runs
    folder's own index (then orders are read from it)."""
    from ..record import runs_dir
    from ..record.format import INDEX

    root = runs_dir(getattr(args, "out", None))
    return not db_url(args, root).same_file(root / INDEX)


def load(args: argparse.Namespace) -> OrderReport:
    """The order of ``args.order``: from the results database where one is named, else
    from the run folders of ``--out``; a UsageError when there is none of it."""
    from ..orders import OrderError, load_order, load_order_db
    from ..record import runs_dir
    from .records import results_db

    root = runs_dir(getattr(args, "out", None))
    try:
        if not shared_db(args):
            return load_order(root, args.order)
        db = results_db(args, root)
        assert db is not None  # a named SQLite file that is not there is a UsageError
        try:
            return load_order_db(db, args.order)
        finally:
            db.close()
    except OrderError as e:
        raise UsageError(str(e)) from None


def cmd_note(args: argparse.Namespace) -> int:
    import socket

    from ..events import StoreError
    from ..orders import OrderError, add_note, note_id
    from ..record import runs_dir
    from .records import results_db

    root = runs_dir(args.out)
    bench = args.bench or socket.gethostname()
    shared = shared_db(args)  # a bad --db is exit 2 before anything is written
    try:
        doc = add_note(root, args.order, args.finding, args.part or [], args.operator or "", bench)
    except OrderError as e:
        raise UsageError(str(e)) from None
    except OSError as e:
        raise UsageError(f"cannot write the orders file: {e.strerror or e}") from None
    if shared:  # the file is the record; the database gets it as a sync would
        note = doc["notes"][-1]
        reached: dict[str, object] = {"url": db_url(args, root).masked, "reached": True}
        try:
            db = results_db(args, root, readonly=False)
            assert db is not None
            try:
                db.put_notes(args.order, [{**note, "id": note_id(args.order, note)}])
            finally:
                db.close()
        except StoreError as e:
            reached.update(reached=False, reason=f"{e}; `bench db sync` pushes the note later")
        doc = {**doc, "database": reached}
    if args.json:
        emit_json(doc)
    else:
        out.print(f"order {args.order}: {len(doc['notes'])} note(s)")
        if doc.get("database", {}).get("reason"):
            out.print(doc["database"]["reason"])
    return EXIT_OK


def cmd_show(args: argparse.Namespace) -> int:
    doc = load(args).as_dict()
    if args.json:
        emit_json(doc)
        return EXIT_OK
    for r in doc["runs"]:
        out.print(f"{r['run_id']}  {r['stage'] or '—'}  {r['status']}")
    out.print(f"from {doc['source']}")
    for f in doc["findings"]:
        out.print(f"finding: {f}")
    for p in doc["parts"]:
        out.print(f"replaced: {p}")
    return EXIT_OK


def register(sub: Any) -> None:
    o = sub.add_parser("order", help="a repair order: findings, replaced parts, its runs")
    osub = o.add_subparsers(dest="order_command", required=True)
    n = osub.add_parser("note", help="add a finding and/or replaced parts to an order")
    n.add_argument("order", metavar="ORDER")
    n.add_argument("--finding", metavar="TEXT", help="what was found")
    n.add_argument(
        "--part", action="append", metavar="PN", help="a replaced part's number; repeatable"
    )
    n.add_argument("--operator", metavar="NAME", help="who made the finding (recorded with it)")
    add_out(n)
    add_db(n)
    add_bench(n, recorded=True)
    add_json(n)
    n.set_defaults(func=cmd_note)
    s = osub.add_parser("show", help="an order's runs (as found, as left) and notes")
    s.add_argument("order", metavar="ORDER")
    add_out(s)
    add_db(s)
    add_json(s)
    s.set_defaults(func=cmd_show)
