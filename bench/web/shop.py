"""The dashboard's repair-shop pages: ``/orders`` (every repair order the results
database holds), ``/orders/<order>`` (its certificate: as found and as left side by side,
each with U and its decision, the change, the findings and parts — the page ``bench report
--order`` writes), ``/spc`` and ``/spc/<characteristic>`` (the capability ``bench spc``
reports: n, mean, s, Cp and Cpk with their 95 % intervals, the individuals chart with its
limits and the points its Western Electric run rules flag, the moving-range chart, the
first-pass yield, the Pareto of the failing checks).

The charts are drawn here as plain SVG (no plotting library): each value a circle carrying
its run id, value and the rules that flag it (``data-run``, ``data-value``,
``data-rules``), its class the most serious of them (``rule1`` … ``rule4``, each its own
colour, with the rule numbers written beside it; ``point`` when none does), the centre
line, the control limits (x̄ ± 2.66·MR̄) and the specification limits as lines; the
moving ranges with their centre MR̄ and UCL 3.267·MR̄ (a range above it ``mr-beyond``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any
from urllib.parse import quote

from .pages import esc, filter_form, num, page, when

if TYPE_CHECKING:
    from ..orders import OrderReport
    from ..spc import Capability

#: the query parameters of the capability page
SPC_FILTERS = ("valve", "serial", "bench", "procedure", "since", "until")

SHOP_CSS = (
    "<style>.pass{color:#0a7d2c;font-weight:600}.fail{color:#b3261e;font-weight:600}"
    ".certificate table.meta td:first-child{width:12em;color:#555}"
    ".certificate>h1{display:none}"  # the page's own heading says it
    ".signatures{display:flex;gap:3em;margin-top:2em}.signatures div{border-top:1px solid"
    " #999;padding-top:.3em;min-width:14em;color:#555}"
    "svg .rule1{fill:#b3261e}svg .point{fill:#1f5fa8}svg .rule2{fill:#d98c00}"
    "svg .rule3{fill:#7b3fa0}svg .rule4{fill:#00838f}svg .mr-beyond{fill:#b3261e}"
    ".legend span{margin-right:1.2em}.legend i{display:inline-block;width:.8em;height:.8em;"
    "border-radius:50%;margin-right:.3em;vertical-align:middle}</style>"
)


def orders_page(rows: Sequence[Mapping[str, Any]]) -> str:
    """Every repair order, the newest first: serial, valve, part, benches, runs and the
    outcome as found and as left."""

    def stage(r: Mapping[str, Any] | None) -> str:
        if not r:
            return "<td>—</td>"
        return (
            f"<td class='{esc(r['status'])}'><a href='/runs/{quote(str(r['run_id']))}'>"
            f"{esc(r['status'])}</a></td>"
        )

    head = (
        "<tr><th>order</th><th>serial</th><th>valve</th><th>part</th><th>benches</th>"
        "<th>runs</th><th>last run</th><th>as found</th><th>as left</th></tr>"
    )
    body = "".join(
        f"<tr class='order' data-order='{esc(r['order'])}'>"
        f"<td><a href='/orders/{quote(str(r['order']))}'>{esc(r['order'])}</a></td>"
        f"<td>{esc(r['serial'])}</td><td>{esc(r['valve'])}</td><td>{esc(r['part'])}</td>"
        f"<td>{esc(', '.join(r['benches']))}</td><td class='num'>{num(r['runs'])}</td>"
        f"<td>{when(r['last'])}</td>{stage(r['as_found'])}{stage(r['as_left'])}</tr>"
        for r in rows
    )
    content = (
        f"<table id='orders'>{head}{body}</table>"
        if rows
        else "<p id='none'>No repair orders (<code>bench run … --order ORDER --stage "
        "as-found|as-left</code>).</p>"
    )
    return page("Repair orders", content, "orders", SHOP_CSS)


def order_page(rep: OrderReport) -> str:
    """One order: links to its runs, then its certificate as ``bench report --order``
    writes it."""
    runs = "".join(
        f"<li><a href='/runs/{quote(r.run_id)}'>{esc(r.run_id)}</a> {esc(r.stage or 'no stage')}"
        f", <span class='{esc(r.status)}'>{esc(r.status)}</span>, bench {esc(r.bench or '—')}"
        "</li>"
        for r in rep.runs
    )
    from ..orders import certificate

    links = (
        f"<p class='note'><a href='/orders' id='back'>← orders</a> · the certificate as "
        f"<code>bench report --order {esc(rep.order)} --db URL</code> writes it</p>"
        f"<ul id='order-runs'>{runs}</ul>"
    )
    return page(f"Repair order {rep.order}", links + certificate(rep), "orders", SHOP_CSS)


def spc_index_page(characteristics: Sequence[str]) -> str:
    """The characteristics a capability can be asked of."""
    items = "".join(f"<li><a href='/spc/{quote(c)}'>{esc(c)}</a></li>" for c in characteristics)
    content = f"<ul id='characteristics'>{items}</ul>" if items else "<p id='none'>No checks.</p>"
    return page("Capability (SPC)", content, "spc")


def _ci(ci: Sequence[float] | None) -> str:
    return "—" if not ci else f"{ci[0]:.3f} … {ci[1]:.3f}"


def spc_page(cap: Capability, filters: Mapping[str, Any], benches: Sequence[str]) -> str:
    """One characteristic's capability: the figures, the U note (and the figures with U
    taken out of the spread), the individuals chart, the first-pass yield, the Pareto."""
    name = cap.characteristic
    form = filter_form(f"/spc/{quote(name)}", filters, benches, dates=True, button_id="apply")
    unit = f" {cap.unit}" if cap.unit else ""
    f3 = lambda v: "—" if v is None else f"{v:.3f}"  # noqa: E731
    figures = (
        ("n", "n", str(cap.n)),
        ("mean", "mean", f"{num(cap.mean)}{unit}"),
        ("s", "s (sample standard deviation)", f"{num(cap.s)}{unit}"),
        ("limits", "limits (LSL … USL)", f"{num(cap.lsl)} … {num(cap.usl)}{unit}"),
        ("cp", "Cp = (USL − LSL) / 6s", f3(cap.cp)),
        ("cp_ci", "Cp 95 % interval (chi-square)", _ci(cap.cp_ci)),
        ("cpk", "Cpk = min(USL − x̄, x̄ − LSL) / 3s", f3(cap.cpk)),
        ("cpk_ci", "Cpk 95 % interval (Bissell)", _ci(cap.cpk_ci)),
    )
    table = "".join(
        f"<tr><th>{esc(label)}</th><td class='num' id='spc-{key}'>{esc(v)}</td></tr>"
        for key, label, v in figures
    )
    notes = []
    if cap.limits_varied:
        notes.append("The runs' limits differ: the newest are used.")
    u = cap.uncertainty
    if u.get("large"):
        notes.append(
            f"{u['note']}: with U/k removed from the spread s = {num(u.get('s_corr'))}{unit}, "
            f"Cp = {f3(u.get('cp_corr'))}, Cpk = {f3(u.get('cpk_corr'))}."
        )
    note = "".join(f"<p class='banner' id='u-note'>{esc(n)}</p>" for n in notes)
    y = cap.first_pass_yield
    fpy = (
        f"<p id='fpy'>First-pass yield: {y['passed_first']} of {y['serials']} serials "
        f"passed their first run = {100 * y['fpy']:.1f} %</p>"
        if y.get("serials")
        else "<p id='fpy'>First-pass yield: no serialised runs.</p>"
    )
    pareto = "".join(
        f"<tr class='pareto'><td>{esc(p['procedure'])}</td><td>{esc(p['characteristic'])}</td>"
        f"<td class='num'>{p['failures']}</td><td class='num'>{100 * p['share']:.0f} %</td>"
        f"<td class='num'>{100 * p['cumulative']:.0f} %</td></tr>"
        for p in cap.pareto
    )
    pareto_table = (
        "<h2>Failing checks (Pareto)</h2><table id='pareto'><tr><th>procedure</th>"
        "<th>characteristic</th><th>failures</th><th>share</th><th>cumulative</th></tr>"
        f"{pareto}</table>"
        if pareto
        else "<p id='pareto-none'>No failing checks.</p>"
    )
    c = cap.chart
    mr = c.get("moving_range") or {}
    chart_note = (
        f"<p class='note'>Individuals chart: centre {num(c['center'])}, MR̄ {num(c['mr_bar'])}, "
        f"limits {num(c['lcl'])} … {num(c['ucl'])} (x̄ ± 2.66·MR̄); rule 1: "
        f"{len(c['rule1'])} point(s) beyond them. Run rules (Western Electric) with "
        f"σ̂ = {esc(c['sigma_estimate'])} = {num(c['sigma'])}{unit}.</p>"
        + legend(cap)
        + f"<div class='plot'>{mr_chart_svg(cap)}</div>"
        f"<p class='note' id='mr-note'>Moving-range chart: centre MR̄ {num(mr.get('center'))}, "
        f"UCL 3.267·MR̄ = {num(mr.get('ucl'))}, LCL 0; {len(mr.get('beyond', []))} range(s) "
        "above.</p>"
        if c.get("ucl") is not None
        else ""
    )
    content = (
        form
        + note
        + f"<table id='spc'>{table}</table>"
        + f"<div class='plot'>{chart_svg(cap)}</div>"
        + chart_note
        + fpy
        + pareto_table
        + f"<p class='note'><a href='/trend/{quote(name)}'>trend of {esc(name)}</a> · "
        f"<code>bench spc {esc(name)} --db URL --json</code></p>"
    )
    return page(f"Capability of {name}", content, "spc", SHOP_CSS)


def legend(cap: Capability) -> str:
    """What the marks of the individuals chart mean: each run rule, its colour, how many
    points it flags."""
    rules = cap.chart.get("rules") or []
    if not rules:
        return ""
    items = "".join(
        f"<span class='rule{r['rule']}' data-rule='{r['rule']}'><svg width='10' height='10'>"
        f"<circle class='rule{r['rule']}' cx='5' cy='5' r='5'/></svg> rule {r['rule']}: "
        f"{esc(r['description'])} — {len(r['indices'])}</span>"
        for r in rules
    )
    return f"<p class='legend note' id='rules'>{items}</p>"


def mr_chart_svg(cap: Capability, width: int = 720, height: int = 160) -> str:
    """The moving-range chart of ``cap``: |xᵢ − xᵢ₋₁| in the order measured, the centre
    MR̄ and the UCL 3.267·MR̄; empty with fewer than two values."""
    mr = cap.chart.get("moving_range")
    if not mr or not mr["values"]:
        return ""
    vals = list(mr["values"])
    hi = max([*vals, mr["ucl"]]) * 1.08 or 1.0
    left, right, top, bottom = 60, 90, 8, 22
    w, h = width - left - right, height - top - bottom
    n = len(vals)

    def x(i: int) -> float:  # range i joins values i and i + 1 (numbered from 1)
        return left + (w * i / n if n > 1 else w / 2)

    def y(v: float) -> float:
        return top + h * (hi - v) / hi

    out = [
        f"<svg xmlns='http://www.w3.org/2000/svg' id='mr-chart' viewBox='0 0 {width} {height}' "
        f"width='{width}' height='{height}' role='img' aria-label='moving-range chart'>",
        f"<rect x='{left}' y='{top}' width='{w}' height='{h}' fill='none' stroke='#999'/>",
    ]
    for key, v, colour, dash in (
        ("mr_center", mr["center"], "#444", ""),
        ("mr_ucl", mr["ucl"], "#d98c00", "6 3"),
    ):
        out.append(
            f"<line class='limit' data-line='{key}' data-value='{v!r}' x1='{left}' "
            f"x2='{left + w}' y1='{y(v):.2f}' y2='{y(v):.2f}' stroke='{colour}' "
            f"stroke-dasharray='{dash}'/><text x='{left + w + 4}' y='{y(v) + 4:.2f}' "
            f"font-size='11' fill='{colour}'>{'MR̄' if key == 'mr_center' else 'UCL'} "
            f"{v:.4g}</text>"
        )
    path = " ".join(f"{x(i + 1):.2f},{y(v):.2f}" for i, v in enumerate(vals))
    out.append(f"<polyline points='{path}' fill='none' stroke='#1f5fa8' stroke-width='1'/>")
    beyond = set(mr["beyond"])
    for i, v in enumerate(vals):
        cls = "mr-beyond" if i + 1 in beyond else "point"
        out.append(
            f"<circle class='{cls}' data-value='{v!r}' cx='{x(i + 1):.2f}' cy='{y(v):.2f}' "
            f"r='{5 if cls != 'point' else 3}'/>"
        )
    out.append(
        f"<text x='{left + w / 2}' y='{height - 5}' font-size='11' text-anchor='middle'>"
        f"moving range |xᵢ − xᵢ₋₁| [{esc(cap.unit)}]</text></svg>"
    )
    return "".join(out)


def chart_svg(cap: Capability, width: int = 720, height: int = 300) -> str:
    """The individuals chart of ``cap``: the values in the order measured, the centre line,
    the control limits and the specification limits; empty without values."""
    pts = cap.points
    if not pts:
        return "<p id='chart-none'>No values.</p>"
    c = cap.chart
    lines = {
        "center": c.get("center"),
        "ucl": c.get("ucl"),
        "lcl": c.get("lcl"),
        "usl": cap.usl,
        "lsl": cap.lsl,
    }
    ys = [v for _, v, _ in pts] + [v for v in lines.values() if v is not None]
    lo, hi = min(ys), max(ys)
    pad = (hi - lo) * 0.08 or abs(hi) * 0.1 or 1.0
    lo, hi = lo - pad, hi + pad
    left, right, top, bottom = 60, 90, 12, 28
    w, h = width - left - right, height - top - bottom
    n = len(pts)

    def x(i: int) -> float:
        return left + (w * i / (n - 1) if n > 1 else w / 2)

    def y(v: float) -> float:
        return top + h * (hi - v) / (hi - lo)

    out = [
        f"<svg xmlns='http://www.w3.org/2000/svg' id='chart' viewBox='0 0 {width} {height}' "
        f"width='{width}' height='{height}' role='img' aria-label='individuals chart'>",
        f"<rect x='{left}' y='{top}' width='{w}' height='{h}' fill='none' stroke='#999'/>",
    ]
    style = {
        "center": ("#444", ""),
        "ucl": ("#d98c00", "6 3"),
        "lcl": ("#d98c00", "6 3"),
        "usl": ("#b3261e", ""),
        "lsl": ("#b3261e", ""),
    }
    labels = {"center": "x̄", "ucl": "UCL", "lcl": "LCL", "usl": "USL", "lsl": "LSL"}
    for key, v in lines.items():
        if v is None:
            continue
        colour, dash = style[key]
        out.append(
            f"<line class='limit' data-line='{key}' data-value='{v!r}' x1='{left}' "
            f"x2='{left + w}' y1='{y(v):.2f}' y2='{y(v):.2f}' stroke='{colour}' "
            f"stroke-dasharray='{dash}'/>"
            f"<text x='{left + w + 4}' y='{y(v) + 4:.2f}' font-size='11' fill='{colour}'>"
            f"{labels[key]} {v:.4g}</text>"
        )
    path = " ".join(f"{x(i):.2f},{y(v):.2f}" for i, (_, v, _) in enumerate(pts))
    out.append(f"<polyline points='{path}' fill='none' stroke='#1f5fa8' stroke-width='1'/>")
    flagged = {p["index"]: p["rules"] for p in c.get("violations", [])}
    for i, (run_id, v, t) in enumerate(pts):
        rules = flagged.get(i, [])
        cls = f"rule{min(rules)}" if rules else "point"
        stamp = time.strftime("%Y-%m-%d %H:%M", time.localtime(t)) if t else ""
        said = f" — rule {', '.join(map(str, rules))}" if rules else ""
        out.append(
            f"<circle class='{cls}' data-run='{esc(run_id)}' data-value='{v!r}' "
            f"data-rules='{' '.join(map(str, rules))}' "
            f"cx='{x(i):.2f}' cy='{y(v):.2f}' r='{5 if rules else 3.5}'>"
            f"<title>{esc(run_id)} {stamp}: {v:.4g}{said}</title></circle>"
        )
        if rules:
            out.append(
                f"<text class='rule-label' x='{x(i):.2f}' y='{y(v) - 8:.2f}' font-size='10' "
                f"text-anchor='middle'>{','.join(map(str, rules))}</text>"
            )
    for v in (lo + pad, hi - pad):
        out.append(
            f"<text x='{left - 4}' y='{y(v) + 4:.2f}' font-size='11' text-anchor='end'>"
            f"{v:.4g}</text>"
        )
    out.append(
        f"<text x='{left + w / 2}' y='{height - 6}' font-size='11' text-anchor='middle'>"
        f"value number (in the order measured), {n} values [{esc(cap.unit)}]</text></svg>"
    )
    return "".join(out)
