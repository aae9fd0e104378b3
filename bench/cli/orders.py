"""``bench order note`` and ``bench order show``: a repair order's findings and replaced
parts (bench/orders.py); its certificate is ``bench report --order``."""

from __future__ import annotations

import argparse
from typing import Any

from .common import EXIT_OK, UsageError, add_json, add_out, emit_json, out


def cmd_note(args: argparse.Namespace) -> int:
    from ..orders import OrderError, add_note
    from ..record import runs_dir

    try:
        doc = add_note(
            runs_dir(args.out), args.order, args.finding, args.part or [], args.operator or ""
        )
    except OrderError as e:
        raise UsageError(str(e)) from None
    except OSError as e:
        raise UsageError(f"cannot write the orders file: {e.strerror or e}") from None
    if args.json:
        emit_json(doc)
    else:
        out.print(f"order {args.order}: {len(doc['notes'])} note(s)")
    return EXIT_OK


def cmd_show(args: argparse.Namespace) -> int:
    from ..orders import OrderError, load_order
    from ..record import runs_dir

    try:
        doc = load_order(runs_dir(args.out), args.order).as_dict()
    except OrderError as e:
        raise UsageError(str(e)) from None
    if args.json:
        emit_json(doc)
        return EXIT_OK
    for r in doc["runs"]:
        out.print(f"{r['run_id']}  {r['stage'] or '—'}  {r['status']}")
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
    add_json(n)
    n.set_defaults(func=cmd_note)
    s = osub.add_parser("show", help="an order's runs (as found, as left) and notes")
    s.add_argument("order", metavar="ORDER")
    add_out(s)
    add_json(s)
    s.set_defaults(func=cmd_show)
