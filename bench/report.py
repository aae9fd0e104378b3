"""The run report: one self-contained HTML page (plots inline as SVG), the page a
customer receives with a repaired valve."""

from __future__ import annotations

import html
import json
import time
from pathlib import Path
from typing import Any

from procedures import PROCEDURES
from procedures.base import ValveInfo

CSS = """
body{font-family:system-ui,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:60em;
color:#222}
h1{font-size:1.5em;margin-bottom:.2em} h2{font-size:1.2em;border-bottom:1px solid #ccc;
padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.6em 0} td,th{border:1px solid #ccc;padding:.25em .6em;
text-align:left} th{background:#f3f3f3} td.num{text-align:right;font-variant-numeric:tabular-nums}
.pass{color:#0a7d2c;font-weight:600} .fail{color:#b3261e;font-weight:600}
.badge{display:inline-block;padding:.2em .8em;border-radius:1em;color:#fff;font-weight:600}
.passed{background:#0a7d2c} .failed{background:#b3261e} .aborted,.error,.interrupted,
.running{background:#8a6d00} .meta td:first-child{color:#555} svg{max-width:100%;height:auto}
.note{color:#666;font-size:.9em}
"""


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def _plots_for(step: dict[str, Any], curves: dict[str, Any], info: ValveInfo) -> list[str]:
    proc = PROCEDURES.get(step["name"])
    return proc.plots(curves, info, step.get("checks", [])) if proc and curves else []


def _characteristics_table(p: dict[str, Any]) -> str:
    rows = []
    for k, v in p["characteristics"].items():
        note = p.get("notes", {}).get(k)
        extra = f"<div class='note'>{html.escape(note)}</div>" if note else ""
        rows.append(f"<tr><td>{k}</td><td class='num'>{_fmt(v)}{extra}</td></tr>")
    return "<table><tr><th>characteristic</th><th>value</th></tr>" + "".join(rows) + "</table>"


def render(run_dir: Path) -> str:
    meta = json.loads((run_dir / "run.json").read_text())
    results = (
        json.loads((run_dir / "results.json").read_text())
        if (run_dir / "results.json").exists()
        else {"status": "interrupted", "procedures": []}
    )
    curves = (
        json.loads((run_dir / "curves.json").read_text())
        if (run_dir / "curves.json").exists()
        else {}
    )
    status = results.get("status", "interrupted")
    figures = meta.get("valve_figures", {})
    info = ValveInfo(
        float(figures.get("rated_flow_lpm") or 40.0),
        float(figures.get("rated_dp_bar") or 70.0),
        float(figures.get("max_pressure_bar") or 350.0),
        figures,
    )
    rows = [
        ("Valve", meta.get("valve_model", meta.get("valve"))),
        ("Catalogue id", meta.get("valve")),
        ("Serial number", meta.get("serial") or "—"),
        ("Operator", meta.get("operator") or "—"),
        ("Recipe", meta.get("recipe")),
        ("Recipe SHA-256", meta.get("recipe_sha256", "")[:16] + "…"),
        ("Device", meta.get("device", {}).get("kind")),
        ("Started", time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(meta["started"]))),
        ("Run", meta.get("run_id")),
        ("Software", f"ValveBench {meta.get('software')}"),
    ]
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>Valve test report "
        f"{html.escape(meta['run_id'])}</title><style>{CSS}</style></head><body>",
        f"<h1>Valve test report</h1><p><span class='badge {status}'>{status.upper()}"
        f"</span> {html.escape(results.get('reason') or '')}</p>",
        "<table class='meta'>"
        + "".join(f"<tr><td>{k}</td><td>{_fmt(v)}</td></tr>" for k, v in rows)
        + "</table>",
    ]
    all_checks = [(p["name"], c) for p in results.get("procedures", []) for c in p["checks"]]
    if all_checks:
        parts.append(
            "<h2>Checks</h2><table><tr><th>procedure</th><th>characteristic</th>"
            "<th>value</th><th>limit</th><th>result</th></tr>"
        )
        for proc, c in all_checks:
            ok = (
                "<span class='pass'>pass</span>"
                if c["passed"]
                else ("<span class='fail'>FAIL</span>")
            )
            note = f"<div class='note'>{html.escape(c['note'])}</div>" if c.get("note") else ""
            parts.append(
                f"<tr><td>{proc}</td><td>{c['name']}</td><td class='num'>"
                f"{_fmt(c['value'])}{note}</td><td>{html.escape(c['limit'])}</td>"
                f"<td>{ok}</td></tr>"
            )
        parts.append("</table>")
    for i, p in enumerate(results.get("procedures", [])):
        parts.append(
            f"<h2>{i + 1}. {html.escape(p['step'])} ({p['name']}) — "
            f"<span class='{'pass' if p['status'] == 'passed' else 'fail'}'>"
            f"{p['status']}</span></h2>"
        )
        parts += _plots_for(p, curves.get(str(i), {}), info)
        parts.append(_characteristics_table(p))
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(run_dir: Path) -> Path:
    path = run_dir / "report.html"
    path.write_text(render(run_dir), encoding="utf-8")
    return path
