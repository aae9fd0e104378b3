"""The dashboard's pages, rendered on the server: plain HTML with one stylesheet, forms
that filter by GET, and a few lines of inline script on the live page (no build step).
Every value from the database is escaped."""

from __future__ import annotations

import html
import json
import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any
from urllib.parse import quote, urlencode

from ..outcome import Outcome

if TYPE_CHECKING:
    from ..trend import Trend

CSS = """
body{font-family:system-ui,Segoe UI,Helvetica,Arial,sans-serif;margin:0;color:#222;font-size:14px}
header{background:#1f2d3d;color:#fff;padding:.6em 1.5em;display:flex;gap:1.5em;align-items:center}
header a{color:#fff;text-decoration:none} header a.here{border-bottom:2px solid #fff}
header .brand{font-weight:700;margin-right:1em} main{padding:1em 1.5em;max-width:80em}
table{border-collapse:collapse;margin:.6em 0;width:100%} td,th{border:1px solid #ccc;
padding:.25em .5em;text-align:left;vertical-align:top} th{background:#f3f3f3}
td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
.passed{color:#0a7d2c;font-weight:600} .failed{color:#b3261e;font-weight:600}
.aborted,.error,.interrupted,.running{color:#8a6d00;font-weight:600}
form.filters{display:flex;flex-wrap:wrap;gap:.6em;align-items:end;margin:.6em 0}
form.filters label{display:flex;flex-direction:column;font-size:.85em;color:#555}
.pages{display:flex;gap:1em;margin:.6em 0} .note{color:#666;font-size:.9em}
progress{width:12em} .stale{color:#b3261e;font-weight:600}
.banner{background:#fde7e9;border:1px solid #b3261e;color:#7a1a14;padding:.5em .8em}
 svg{max-width:100%;height:auto} code{font-size:.95em}
"""

ICON = (
    "<svg xmlns='http://www.w3.org/2000/svg' viewBox='0 0 16 16'>"
    "<rect width='16' height='16' rx='3' fill='#1f2d3d'/>"
    "<path d='M3 11h10M8 3v8' stroke='#fff' stroke-width='2'/></svg>"
)

NAV = (
    ("/", "Runs", "runs"),
    ("/live", "Live", "live"),
    ("/orders", "Orders", "orders"),
    ("/spc", "SPC", "spc"),
    ("/campaigns", "Campaigns", "campaigns"),
)


def esc(value: Any) -> str:
    return "" if value is None else html.escape(str(value))


def when(epoch: float | None) -> str:
    if epoch is None:
        return "—"
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(epoch)))


def num(value: Any) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.4g}"
    return esc(value)


def page(title: str, body: str, here: str = "", head: str = "") -> str:
    """A whole page: header with the navigation, then ``body``."""
    nav = "".join(
        f"<a href='{href}' class='{'here' if key == here else ''}'>{label}</a>"
        for href, label, key in NAV
    )
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width, initial-scale=1'>"
        f"<title>{esc(title)} — ValveBench</title><link rel='icon' href='/favicon.ico'>"
        f"<style>{CSS}</style>{head}</head><body><header><span class='brand'>ValveBench"
        f"</span>{nav}</header><main><h1>{esc(title)}</h1>{body}</main></body></html>"
    )


def _select(name: str, options: Sequence[str], chosen: str | None, label: str) -> str:
    opts = "".join(
        f"<option value='{esc(o)}'{' selected' if o == chosen else ''}>{esc(o) or 'any'}</option>"
        for o in ("", *options)
    )
    return f"<label>{label}<select name='{name}' id='f-{name}'>{opts}</select></label>"


def _field(name: str, value: str | None, label: str, kind: str = "text") -> str:
    return (
        f"<label>{label}<input type='{kind}' name='{name}' id='f-{name}' "
        f"value='{esc(value or '')}' maxlength='100'></label>"
    )


def runs_page(
    rows: Sequence[Mapping[str, Any]],
    filters: Mapping[str, Any],
    benches: Sequence[str],
    page_no: int,
    pages: int,
    total: int,
    characteristics: Sequence[str],
) -> str:
    """The runs, filtered, one page of them."""
    form = (
        "<form class='filters' method='get' action='/'>"
        + _field("serial", filters.get("serial"), "serial")
        + _field("valve", filters.get("valve"), "valve")
        + _select("status", [o.value for o in Outcome], filters.get("status"), "status")
        + _select("bench", benches, filters.get("bench"), "bench")
        + _field("since", filters.get("since"), "since", "date")
        + _field("until", filters.get("until"), "until", "date")
        + "<button type='submit' id='apply'>filter</button></form>"
    )
    head = (
        "<tr><th>run</th><th>started</th><th>bench</th><th>status</th><th>valve</th>"
        "<th>serial</th><th>operator</th><th>summary</th></tr>"
    )
    body = "".join(
        f"<tr class='run' data-run='{esc(r['run_id'])}'>"
        f"<td><a href='/runs/{quote(str(r['run_id']))}'>{esc(r['run_id'])}</a></td>"
        f"<td>{when(r['started'])}</td><td>{esc(r.get('bench'))}</td>"
        f"<td class='{esc(r['status'])}'>{esc(r['status'])}</td><td>{esc(r['valve'])}</td>"
        f"<td>{esc(r['serial'])}</td><td>{esc(r['operator'])}</td>"
        f"<td>{esc(r['summary'])}</td></tr>"
        for r in rows
    )
    query = {k: v for k, v in filters.items() if v}
    nav = []
    if page_no > 1:
        nav.append(f"<a id='prev' href='/?{urlencode({**query, 'page': page_no - 1})}'>← newer</a>")
    nav.append(f"<span>page {page_no} of {max(pages, 1)} ({total} runs)</span>")
    if page_no < pages:
        nav.append(f"<a id='next' href='/?{urlencode({**query, 'page': page_no + 1})}'>older →</a>")
    trend = (
        "<form class='filters' method='get' action='/trend'><label>trend of a characteristic"
        "<input name='characteristic' list='chars' id='f-characteristic' maxlength='100'>"
        "</label><datalist id='chars'>"
        + "".join(f"<option value='{esc(c)}'>" for c in characteristics)
        + "</datalist><button type='submit'>trend</button></form>"
    )
    table = f"<table id='runs'>{head}{body}</table>" if rows else "<p id='none'>No runs.</p>"
    return page("Runs", form + table + f"<div class='pages'>{''.join(nav)}</div>" + trend, "runs")


def filter_form(
    action: str,
    filters: Mapping[str, Any],
    benches: Sequence[str],
    dates: bool = False,
    button_id: str | None = None,
) -> str:
    """The filter form of a page across runs (valve, serial, bench, procedure; with
    ``dates`` also since and until), submitting to ``action`` by GET."""
    fields = (
        _field("valve", filters.get("valve"), "valve")
        + _field("serial", filters.get("serial"), "serial")
        + _select("bench", benches, filters.get("bench"), "bench")
        + _field("procedure", filters.get("procedure"), "procedure")
    )
    if dates:
        fields += _field("since", filters.get("since"), "since", "date")
        fields += _field("until", filters.get("until"), "until", "date")
    button = f" id='{esc(button_id)}'" if button_id else ""
    return (
        f"<form class='filters' method='get' action='{action}'>{fields}"
        f"<button type='submit'{button}>filter</button></form>"
    )


def trend_page(
    t: Trend,
    filters: Mapping[str, Any],
    benches: Sequence[str],
    svg: str,
) -> str:
    """One characteristic across runs: the plot with its limits, then the values."""
    name = t.characteristic
    form = filter_form(f"/trend/{quote(name)}", filters, benches)
    head = (
        "<tr><th>date</th><th>run</th><th>bench</th><th>serial</th><th>valve</th>"
        f"<th>value ± U [{esc(t.unit)}]</th><th>min</th><th>max</th><th>result</th>"
        "<th>rule</th></tr>"
    )
    body = "".join(
        f"<tr class='value'><td>{when(r.time)}</td>"
        f"<td><a href='/runs/{quote(r.run_id)}'>{esc(r.run_id)}</a></td>"
        f"<td>{esc(r.bench)}</td><td>{esc(r.serial)}</td><td>{esc(r.valve)}</td>"
        f"<td class='num'>{esc(t.value_text(r))}</td>"
        f"<td class='num'>{num(r.min)}</td><td class='num'>{num(r.max)}</td>"
        f"<td class='{'passed' if r.passed else 'failed'}'>"
        f"{esc(r.result)}</td><td>{esc(r.rule or '—')}</td></tr>"
        for r in t.rows
    )
    content = (
        f"<div class='plot'>{svg}</div><table id='values'>{head}{body}</table>"
        if t.rows
        else "<p id='none'>No recorded values.</p>"
    )
    title = f"Trend of {t.title}" + (f" ({name})" if t.title != name else "")
    return page(title, form + content, "runs")


#: a running run's live row not updated for longer than this is shown stale [s]
STALE_S = 30.0


def live_status(row: Mapping[str, Any], now: float) -> tuple[str, str]:
    """What the live page shows of a run's state, and its class: a finished run its
    outcome (never "running"), a running one not updated for :data:`STALE_S` as stale."""
    status = str(row.get("status") or "")
    if status != "running":
        return status, status
    updated = float(row.get("updated") or 0)
    if now - updated > STALE_S:
        clock = time.strftime("%H:%M:%S", time.localtime(updated))
        return f"stale — no update since {clock}", "stale"
    return str(row.get("state") or status), "running"


def latest_text(latest: Mapping[str, Any] | None) -> str:
    """The latest values with their units (``spool 0.5012 rel, p_a 101.3 bar``)."""
    from core.channels import UNITS

    parts = []
    for k, v in (latest or {}).items():
        unit = UNITS.get(k, "")
        parts.append(f"{k} {num(v)}" + (f" {unit}" if unit else ""))
    return ", ".join(parts)


def live_cells(r: Mapping[str, Any], now: float) -> str:
    """One live row's cells (as the page's script makes them from a stream's row)."""
    pct = round(100 * float(r.get("progress") or 0))
    text, cls = live_status(r, now)
    run = quote(str(r["run_id"]))
    return (
        f"<td><a href='/runs/{run}'>{esc(r['run_id'])}</a></td><td>{esc(r.get('bench'))}</td>"
        f"<td>{esc(r.get('recipe'))}</td><td>{esc(r.get('serial'))}</td>"
        f"<td>{esc(r.get('step') or 0)}/{esc(r.get('steps') or 0)} "
        f"{esc(r.get('procedure') or '')}</td>"
        f"<td class='progress'><progress max='100' value='{pct}'></progress> {pct} %</td>"
        f"<td class='{esc(cls)}'>{esc(text)}</td><td>{esc(latest_text(r.get('latest')))}</td>"
        f"<td>{time.strftime('%H:%M:%S', time.localtime(float(r.get('updated') or 0)))}</td>"
    )


def live_page(
    rows: Sequence[Mapping[str, Any]] = (), error: str | None = None, now: float | None = None
) -> str:
    """Runs in progress on every bench: the rows as they are now, kept up to date by
    server-sent events; ``error``: why the database could not be read (a banner, also
    raised and cleared by the stream)."""
    from core.channels import UNITS

    now = time.time() if now is None else now
    script = """
<script>
const UNITS = %UNITS%;
const STALE_S = %STALE%;
const skew = Date.now() / 1000 - %NOW%;
const fmt = v => (typeof v === 'number') ? v.toPrecision(4) : String(v);
const clock = t => new Date(1000 * t).toLocaleTimeString([], {hour12: false});
function shown(r) {
  if (r.status !== 'running') return [r.status, r.status];
  if (Date.now() / 1000 - skew - r.updated > STALE_S)
    return ['stale \u2014 no update since ' + clock(r.updated), 'stale'];
  return [r.state, 'running'];
}
const rows = {};
function upsert(r) {
  rows[r.run_id] = r;
  const id = 'live-' + r.run_id;
  let tr = document.getElementById(id);
  if (!tr) {
    tr = document.createElement('tr');
    tr.id = id;
    tr.className = 'live';
    document.getElementById('live-rows').prepend(tr);
    document.getElementById('none').hidden = true;
  }
  const latest = Object.entries(r.latest || {})
    .map(([k, v]) => k + ' ' + fmt(v) + (UNITS[k] ? ' ' + UNITS[k] : '')).join(', ');
  const pct = Math.round(100 * (r.progress || 0));
  const [text, cls] = shown(r);
  const cells = [
    ['a', r.run_id], ['', r.bench], ['', r.recipe], ['', r.serial],
    ['', (r.step || 0) + '/' + (r.steps || 0) + ' ' + (r.procedure || '')],
    ['p', pct], ['s', text], ['', latest], ['', clock(r.updated)]
  ];
  tr.replaceChildren(...cells.map(([kind, v]) => {
    const td = document.createElement('td');
    if (kind === 'a') {
      const a = document.createElement('a');
      a.href = '/runs/' + encodeURIComponent(v);
      a.textContent = v;
      td.append(a);
    } else if (kind === 'p') {
      const bar = document.createElement('progress');
      bar.max = 100; bar.value = v;
      td.append(bar, ' ' + v + ' %');
      td.className = 'progress';
    } else {
      td.textContent = v;
      if (kind === 's') td.className = cls;
    }
    return td;
  }));
  tr.dataset.progress = r.progress || 0;
  tr.dataset.state = r.state;
  tr.dataset.status = r.status;
  tr.dataset.shown = cls;
  tr.dataset.eventTime = r.event_time;
}
function banner(text) {
  const b = document.getElementById('db-error');
  b.hidden = !text;
  b.textContent = text ? 'Results database unavailable: ' + text : '';
}
for (const r of %ROWS%) rows[r.run_id] = r;
setInterval(() => { for (const r of Object.values(rows)) upsert(r); }, 5000);
const source = new EventSource('/live/events');
source.addEventListener('run', e => { banner(''); upsert(JSON.parse(e.data)); });
source.addEventListener('dberror', e => banner(JSON.parse(e.data)));
source.addEventListener('dbok', () => banner(''));
source.onopen = () => { document.getElementById('conn').textContent = 'connected'; };
source.onerror = () => { document.getElementById('conn').textContent = 'reconnecting…'; };
</script>"""
    data = json.dumps(list(rows), allow_nan=False, default=str).replace("<", "\\u003c")
    script = (
        script.replace("%UNITS%", json.dumps(UNITS).replace("<", "\\u003c"))
        .replace("%STALE%", repr(STALE_S))
        .replace("%NOW%", repr(now))
        .replace("%ROWS%", data)
    )
    ordered = sorted(rows, key=lambda r: float(r.get("updated") or 0), reverse=True)
    trs = "".join(
        f"<tr class='live' id='live-{esc(r['run_id'])}' data-status='{esc(r.get('status'))}' "
        f"data-state='{esc(r.get('state'))}' data-progress='{esc(r.get('progress') or 0)}' "
        f"data-shown='{esc(live_status(r, now)[1])}'>{live_cells(r, now)}</tr>"
        for r in ordered
    )
    banner = (
        f"<p id='db-error' class='banner' role='alert'>Results database unavailable: "
        f"{esc(error)}</p>"
        if error
        else "<p id='db-error' class='banner' role='alert' hidden></p>"
    )
    body = (
        banner + "<p class='note'>Runs in progress on every bench, and those that ended in the "
        "last hour; updated as the benches publish (server-sent events): "
        "<span id='conn'>connecting…</span></p>"
        "<table><thead><tr><th>run</th><th>bench</th><th>recipe</th><th>serial</th>"
        "<th>step</th><th>progress</th><th>state</th><th>latest values</th><th>updated</th>"
        f"</tr></thead><tbody id='live-rows'>{trs}</tbody></table>"
        f"<p id='none'{' hidden' if rows else ''}>No run in progress.</p>"
    )
    return page("Live", body + script, "live")


def run_nav(run_id: str, characteristics: Sequence[str], pdf: bool) -> str:
    """The dashboard's bar above a run's report: back to the runs, the trend of each of
    its characteristics, the PDF (or how to make it) and the exports."""
    rid = quote(run_id)
    link = "color:#fff;margin-right:1em"
    trends = " ".join(
        f"<a style='{link}' href='/trend/{quote(c)}'>{esc(c)}</a>" for c in characteristics
    )
    pdf_part = (
        f"<a style='{link}' id='pdf' href='/runs/{rid}/report.pdf'>PDF</a>"
        if pdf
        else f"<span id='pdf'>no PDF yet: <code>bench report {esc(run_id)} --pdf</code></span> "
    )
    return (
        "<nav id='dash-nav' style='background:#1f2d3d;color:#fff;padding:.5em 1.5em;"
        "font:14px system-ui,sans-serif'>"
        f"<a style='{link}' id='back' href='/'>← runs</a>{pdf_part}"
        f"<a style='{link}' id='csv' href='/runs/{rid}/checks.csv'>checks.csv</a>"
        f"<a style='{link}' id='json' href='/runs/{rid}/checks.json'>checks.json</a>"
        f"<span>curves: <code>bench export {esc(run_id)} --format mdf4|tdms|xlsx</code></span>"
        + (f"<div id='trends'>trends: {trends}</div>" if trends else "")
        + "</nav>"
    )


def with_nav(report: str, nav: str) -> str:
    """The report with the bar right after its ``<body>`` (else first)."""
    i = report.find("<body")
    j = report.find(">", i) + 1 if i >= 0 else 0
    return report[:j] + nav + report[j:]


def run_live_page(r: Mapping[str, Any], now: float | None = None) -> str:
    """A run in progress whose record this dashboard cannot read (yet): its progress and
    latest values, from the live table."""
    now = time.time() if now is None else now
    text, cls = live_status(r, now)
    pct = round(100 * float(r.get("progress") or 0))
    items = (
        ("bench", esc(r.get("bench"))),
        ("recipe", esc(r.get("recipe"))),
        ("valve", esc(r.get("valve"))),
        ("serial", esc(r.get("serial"))),
        ("operator", esc(r.get("operator"))),
        ("started", when(r.get("started"))),
        (
            "step",
            f"{esc(r.get('step') or 0)}/{esc(r.get('steps') or 0)} {esc(r.get('procedure'))}",
        ),
        ("progress", f"<progress max='100' value='{pct}'></progress> {pct} %"),
        ("state", f"<span class='{esc(cls)}' id='state'>{esc(text)}</span>"),
        ("latest values", esc(latest_text(r.get("latest")))),
        ("updated", when(r.get("updated"))),
    )
    table = "".join(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in items)
    note = (
        "<p class='note'>The run's report is made when it ends; until then its progress "
        "as its bench publishes it (<a href='/live'>live page</a>). "
        "<a href='/' id='back'>← runs</a></p>"
    )
    head = "<meta http-equiv='refresh' content='5'>" if r.get("status") == "running" else ""
    return page(f"Run {r['run_id']}", note + f"<table id='run-live'>{table}</table>", "", head)


def campaigns_page(rows: Sequence[Mapping[str, Any]]) -> str:
    head = (
        "<tr><th>campaign</th><th>started</th><th>bench</th><th>name</th><th>status</th>"
        "<th>members</th><th>errors</th><th>wall time</th></tr>"
    )
    body = "".join(
        f"<tr><td><a href='/campaigns/{quote(str(r['id']))}'>{esc(r['id'])}</a></td>"
        f"<td>{when(r['started'])}</td><td>{esc(r['bench'])}</td><td>{esc(r['name'])}</td>"
        f"<td>{esc(r['status'])}</td><td class='num'>{num(r['members'])}</td>"
        f"<td class='num'>{num(r['errors'])}</td><td class='num'>{num(r['wall_s'])} s</td></tr>"
        for r in rows
    )
    content = f"<table id='campaigns'>{head}{body}</table>" if rows else "<p>No campaigns.</p>"
    return page("Campaigns", content, "campaigns")


def campaign_page(row: Mapping[str, Any]) -> str:
    s = row.get("summary") or {}
    head = (
        "<tr><th>characteristic</th><th>n</th><th>bias</th><th>sd</th><th>U95</th>"
        "<th>false accept</th><th>false reject</th><th>guard band</th></tr>"
    )
    lines = []
    checks = s.get("checks") or {}
    for name, stats in (s.get("characteristics") or {}).items():
        c = checks.get(name) or {}
        lines.append(
            f"<tr><td>{esc(name)}</td><td class='num'>{num(stats.get('n'))}</td>"
            f"<td class='num'>{num(stats.get('bias'))}</td>"
            f"<td class='num'>{num(stats.get('sd'))}</td>"
            f"<td class='num'>{num(stats.get('u95'))}</td>"
            f"<td class='num'>{num(c.get('false_accept_rate'))}</td>"
            f"<td class='num'>{num(c.get('false_reject_rate'))}</td>"
            f"<td class='num'>{num(c.get('guard_band'))}</td></tr>"
        )
    meta = (
        f"<p>{esc(row['name'])} — {esc(row['status'])}, {num(row['members'])} members "
        f"({num(row['errors'])} did not complete), {num(row['wall_s'])} s on bench "
        f"{esc(row['bench'])}; recipe <code>{esc(row['recipe'])}</code></p>"
    )
    raw = html.escape(json.dumps(s, indent=1, allow_nan=False, default=str))
    return page(
        f"Campaign {row['id']}",
        meta
        + f"<table id='summary'>{head}{''.join(lines)}</table>"
        + f"<details><summary>summary.json</summary><pre>{raw}</pre></details>",
        "campaigns",
    )


def message_page(title: str, text: str) -> str:
    return page(title, f"<p id='message'>{esc(text)}</p>")
