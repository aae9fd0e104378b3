"""``bench spc``: the process capability of one characteristic across runs (bench/spc.py)."""

from __future__ import annotations

import argparse
from typing import Any

from .common import (
    EXIT_OK,
    add_bench,
    add_db,
    add_json,
    add_out,
    emit_json,
    out,
)


def cmd_spc(args: argparse.Namespace) -> int:
    from .. import spc
    from ..record import runs_dir
    from ..record.filters import RunFilter
    from .records import read_characteristic
    from .runs import part_of

    root = runs_dir(args.out)
    part = part_of(args)
    where = RunFilter.from_args(args, **({"valve": part.valve_id} if part else {}))
    cap = read_characteristic(args, root, spc.load, where)
    doc = {**cap.as_dict(), "filter": where.query()}
    if args.json:
        emit_json(doc)
        return EXIT_OK
    out.print(text(doc))
    return EXIT_OK


def _f(v: Any, fmt: str = ".4g") -> str:
    return "—" if v is None else format(v, fmt)


def text(d: dict[str, Any]) -> str:
    """The capability as lines for a terminal."""
    unit = f" {d['unit']}" if d["unit"] else ""
    ci = lambda k: "" if not d[k] else f" (95 % CI {_f(d[k][0], '.3f')} … {_f(d[k][1], '.3f')})"  # noqa: E731
    lines = [
        f"{d['characteristic']}: n = {d['n']}, mean = {_f(d['mean'])}{unit}, "
        f"s = {_f(d['s'])}{unit}",
        f"limits {_f(d['lsl'])} … {_f(d['usl'])}{unit}"
        + (" (the runs' limits differ: the newest are used)" if d["limits_varied"] else ""),
        f"Cp = {_f(d['cp'], '.3f')}{ci('cp_ci')}",
        f"Cpk = {_f(d['cpk'], '.3f')}{ci('cpk_ci')}",
    ]
    u = d["uncertainty"]
    if u.get("large"):
        lines.append(
            f"{u['note']}: s_corr = {_f(u['s_corr'])}, Cp = {_f(u['cp_corr'], '.3f')}, "
            f"Cpk = {_f(u['cpk_corr'], '.3f')}"
        )
    c = d["chart"]
    if c["ucl"] is not None:
        lines.append(
            f"individuals chart: centre {_f(c['center'])}, MR̄ {_f(c['mr_bar'])}, "
            f"limits {_f(c['lcl'])} … {_f(c['ucl'])}; rule 1: {len(c['rule1'])} point(s) beyond"
        )
        lines += [f"  {p['run_id']}: {_f(p['value'])} ({p['side']})" for p in c["rule1"]]
        mr = c["moving_range"]
        lines.append(
            f"moving-range chart: centre MR̄ {_f(mr['center'])}, UCL 3.267·MR̄ = "
            f"{_f(mr['ucl'])}, LCL 0; {len(mr['beyond'])} range(s) above"
        )
        lines.append(
            f"run rules (Western Electric), σ̂ = {c['sigma_estimate']} = {_f(c['sigma'])}{unit}:"
        )
        lines += [
            f"  rule {r['rule']} ({r['description']}): {len(r['indices'])} point(s)"
            for r in c["rules"]
        ]
        lines += [
            f"  value #{p['index'] + 1} {p['run_id']}: {_f(p['value'])}{unit} ({p['side']} "
            f"the centre) — rule{'s' if len(p['rules']) > 1 else ''} "
            + ", ".join(str(r) for r in p["rules"])
            for p in c["violations"]
        ]
    y = d["first_pass_yield"]
    if y["serials"]:
        lines.append(
            f"first-pass yield {y['passed_first']}/{y['serials']} = {100 * y['fpy']:.1f} %"
        )
    if d["pareto"]:
        lines.append("failing checks (Pareto):")
        lines += [
            f"  {p['failures']:4d}  {p['procedure']}.{p['characteristic']}  "
            f"{100 * p['cumulative']:.0f} % cumulative"
            for p in d["pareto"]
        ]
    return "\n".join(lines)


def register(sub: Any) -> None:
    p = sub.add_parser("spc", help="process capability (Cp, Cpk) of a characteristic across runs")
    p.add_argument("characteristic", help="e.g. null_bias_pct")
    p.add_argument("--valve", help="only this catalogue id")
    p.add_argument(
        "--part", metavar="CODE", help="only the valve of this ordering code (the parts table)"
    )
    p.add_argument("--parts", metavar="FILE", help="the parts table (default recipes/parts.yaml)")
    p.add_argument("--serial", help="only this serial number")
    p.add_argument("--procedure", help="only from this procedure (e.g. flow)")
    p.add_argument("--since", metavar="YYYY-MM-DD", help="measured on or after this day")
    p.add_argument("--until", metavar="YYYY-MM-DD", help="measured on or before this day")
    add_bench(p)
    add_out(p)
    add_db(p)
    add_json(p)
    p.set_defaults(func=cmd_spc)
