"""The run report: one self-contained HTML document (plots inline as SVG) that is also the
printed and PDF certificate — the page a customer receives with a repaired valve.

Page one is a one-page test certificate (valve, catalogue id, serial, operator, rig,
device, date, software, recipe hash, verdict, signature lines); then every check with its
readable name, unit, nominal, limits, measured value at the characteristic's resolution,
margin to the nearest limit, and its definition one click away; then each step's plots,
drawn with what was checked. A run on the digital twin says so on every page (screen and
print). One template for screen and paper: a print stylesheet (A4) does the rest, and
:func:`write_pdf` prints it with headless Chromium.
"""

from __future__ import annotations

import html
import logging
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from procedures import PROCEDURES
from procedures.base import Characteristic, ValveInfo

from .conditions import LABELS, common
from .events import Handlers, RunFinished, handles
from .limits import Limit, decimals, value_with_u
from .outcome import Outcome
from .record import RunRecord, StepRecord
from .results import CHARACTERISED

log = logging.getLogger(__name__)

CSS = """
body{font-family:system-ui,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:60em;
color:#222;font-size:14px}
h1{font-size:1.5em;margin:.2em 0} h2{font-size:1.2em;border-bottom:1px solid #ccc;
padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.6em 0;width:100%} td,th{border:1px solid #ccc;
padding:.25em .5em;text-align:left;vertical-align:top} th{background:#f3f3f3}
td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
.pass{color:#0a7d2c;font-weight:600} .fail{color:#b3261e;font-weight:600}
.badge{display:inline-block;padding:.2em .8em;border-radius:1em;color:#fff;font-weight:600}
.passed{background:#0a7d2c} .failed{background:#b3261e}
.aborted,.error,.interrupted,.running{background:#8a6d00}
.meta td:first-child{color:#555;width:30%} svg{max-width:100%;height:auto}
.note{color:#666;font-size:.9em} details summary{cursor:pointer}
.twin{background:#fff3cd;border:1px solid #e0c36c;padding:.3em .8em;margin:.5em 0;
font-weight:600;color:#6b4e00}
.signatures{display:flex;gap:3em;margin-top:2.5em} .signatures div{flex:1;
border-top:1px solid #222;padding-top:.3em;color:#555}
.certificate{border:2px solid #222;padding:1em 1.5em}
@page{size:A4;margin:14mm}
@media print{
 body{margin:0;max-width:none;font-size:11px}
 .certificate{break-after:page;border:none;padding:0}
 .twin.every-page{position:fixed;top:0;right:0;font-size:9px;margin:0}
 details>summary{list-style:none} details>summary::-webkit-details-marker{display:none}
 .plots{break-inside:avoid} tr{break-inside:avoid}
 h2{break-after:avoid}
}
"""


def fmt(value: Any, resolution: float | None = None) -> str:
    """A value at a sensible precision: the characteristic's resolution, else 4 digits."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if resolution:
            return f"{value:.{decimals(resolution)}f}"
        return f"{value:.4g}"
    return html.escape(str(value))


def _describe(step: StepRecord, name: str) -> Characteristic | None:
    proc = PROCEDURES.get(step.procedure)
    return proc.describe(name, step.params) if proc else None


def valve_info(record: RunRecord) -> ValveInfo:
    """What the evaluations knew of the valve a run measured, from its record."""
    f = record.valve_figures
    return ValveInfo(
        float(f.get("rated_flow_lpm") or 40.0),
        float(f.get("rated_dp_bar") or 70.0),
        float(f.get("max_pressure_bar") or 350.0),
        f,
    )


def verdict(record: RunRecord) -> str:
    """PASSED, FAILED, CHARACTERISED (passed with nothing checked), ABORTED..."""
    status = record.status
    if status == Outcome.PASSED and not record.checks:
        return CHARACTERISED.upper()
    return status.value.upper()


def _certificate(record: RunRecord) -> str:
    """Page one: the test certificate as ISO/IEC 17025 §7.8.2 asks it — title and unique
    id, laboratory, customer, the item (model, serial, valve file's hash), dates, the
    methods of the tests that ran, the conditions common to every result, the verdict,
    the statements on uncertainty and on what the results relate to, the transducers'
    traceability and the authorisation."""
    meta = record.meta
    kind = record.device_kind or "?"
    status = record.status.value
    checks = [c for _, c in record.checks]
    passed = sum(c.passed for c in checks)
    ident = [
        ("Certificate number", meta.get("run_id")),
        ("Laboratory", _laboratory(meta)),
        ("Customer", meta.get("customer") or "—"),
        *_order(meta),
        ("Item tested", _item(meta)),
        ("Valve file SHA-256", meta.get("valve_sha256") or "not recorded"),
        ("Item received", meta.get("received") or "not stated"),
        ("Date of test", time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(meta["started"]))),
        ("Date of issue", time.strftime("%Y-%m-%d")),
    ]
    rows = [
        ("Operator", meta.get("operator") or "—"),
        ("Device", _device_text(record)),
        ("Bench", meta.get("bench") or "—"),
        *_common_conditions(record),
        *_conditions(meta),
        ("Methods", _methods(record)),
        ("Recipe", meta.get("recipe")),
        ("Recipe SHA-256", meta.get("recipe_sha256", "")),
        ("Software", f"ValveBench {meta.get('software')}"),
        (
            "Checks passed",
            f"{passed} of {len(checks)}" if checks else "none: the recipe sets no limits",
        ),
        ("Decision rule", RULE_TEXT.get(_rule(record), _rule(record))),
        *_conditional(checks),
    ]
    word = verdict(record)
    signer = meta.get("authorised_by") or {}
    authorised = ", ".join(
        html.escape(str(signer[k])) for k in ("name", "function") if signer.get(k)
    )
    return (
        "<section class='certificate' id='certificate'>"
        "<h1>Valve test certificate</h1>"
        + (
            "<p class='twin'>Measured on the digital twin of the valve type, not on a "
            "physical valve.</p>"
            if kind == "twin"
            else ""
        )
        + f"<p>Verdict: <span class='badge {status}' id='verdict'>{word}</span> "
        f"{html.escape(record.reason)}"
        + (
            " — the valve was measured and recorded; nothing was judged against limits"
            if word == CHARACTERISED.upper()
            else ""
        )
        + "</p>"
        + _meta_table(ident)
        + _checks_table(record)
        + "<h2>Test conditions and method</h2>"
        + _meta_table(rows)
        + "<p class='note statements'>The results relate only to the item tested, "
        "as received, under the conditions stated with each result. "
        + UNCERTAINTY_STATEMENT
        + " This certificate shall not be reproduced except in full without the "
        "laboratory's written approval.</p>"
        + _transducers(meta)
        + _digital_valve(record)
        + "<div class='signatures'><div>Tested by (name, signature)</div>"
        f"<div>Authorised by {authorised or '(name, function, signature)'}</div>"
        "<div>Date</div></div></section>"
    )


#: how the certificate names a repair order's stages
STAGE_TEXT = {
    "as-found": "as found (the valve as received, before adjustment or repair)",
    "as-left": "as left (the valve as returned, after adjustment and repair)",
}


def _order(meta: dict[str, Any]) -> list[tuple[str, str]]:
    """The rows of the run's repair order, its stage and the part's ordering code (none
    for a run without them)."""
    rows = []
    if meta.get("order"):
        rows.append(("Repair order", str(meta["order"])))
        stage = str(meta.get("stage") or "")
        rows.append(("Stage", STAGE_TEXT.get(stage, stage or "not stated")))
    if meta.get("part"):
        rows.append(("Part number", str(meta["part"])))
    return rows


#: how the certificate states the uncertainty (JCGM 100 §7.2.3, ILAC P14:09/2020 §5)
UNCERTAINTY_STATEMENT = (
    "Each measured value is stated as value ± U, U the expanded uncertainty: the combined "
    "standard uncertainty multiplied by the coverage factor k, for a coverage probability "
    "of about 95 % (95.45 %: k from the t-distribution at the effective degrees of "
    "freedom, k = 2 where they are infinite), evaluated by the law of propagation of "
    "uncertainty (JCGM 100:2008) through the evaluation from the transducers' stated "
    "accuracies and the record's own scatter; a result that is discrete, censored or "
    "folded at zero is stated as an interval or a bound. Values entered by the operator "
    "carry none."
)


def _meta_table(rows: list[tuple[str, Any]]) -> str:
    return (
        "<table class='meta'>"
        + "".join(f"<tr><td>{html.escape(k)}</td><td>{fmt(v)}</td></tr>" for k, v in rows)
        + "</table>"
    )


def _laboratory(meta: dict[str, Any]) -> str:
    lab = meta.get("laboratory") or {}
    if not lab.get("name"):
        return "not stated (no site file: $VALVEBENCH_SITE or ./site.yaml)"
    return ", ".join(str(lab[k]) for k in ("name", "address", "accreditation") if lab.get(k))


def _item(meta: dict[str, Any]) -> str:
    model = meta.get("valve_model") or meta.get("valve")
    return f"{model} (catalogue id {meta.get('valve')}), serial {meta.get('serial') or '—'}"


def _device_text(record: RunRecord) -> str:
    device, kind = record.device, record.device_kind or "?"
    if kind == "twin":
        return "digital twin (embedded) — not a physical valve"
    if kind == "can":
        return (
            f"test rig, CAN DAQ ({device.get('interface') or 'configured interface'} "
            f"{device.get('channel') or ''})"
        )
    return kind


#: the identity object's rows (0x1018, 0x1008) as the certificate names them
IDENTITY_ROWS = (
    ("name", "Device name (0x1008)"),
    ("vendor_id", "Vendor id (0x1018:01)"),
    ("product_code", "Product code (0x1018:02)"),
    ("revision", "Revision (0x1018:03)"),
    ("serial", "Serial number (0x1018:04)"),
)


def _digital_valve(record: RunRecord) -> str:
    """The section of a valve driven over a fieldbus (``device.canopen`` of the run's
    closing description): the identity the valve reported and every parameter whose
    value differs between the snapshots read before and after the run (object, name,
    before, after) — or that none did, or that the after snapshot could not be read.
    Empty for a run without such a valve."""
    co = record.device.get("canopen")
    if not isinstance(co, dict):
        return ""
    found = co.get("identity")
    ident: dict[str, Any] = found if isinstance(found, dict) else {}
    rows: list[tuple[str, Any]] = [
        (label, ident.get(key) if ident.get(key) not in (None, "") else "not read")
        for key, label in IDENTITY_ROWS
    ]
    rows.append(("Node id", co.get("node_id", "—")))
    rows += _stream_rows(co.get("streams"))
    changes = co.get("parameter_changes")
    if not isinstance(changes, list):
        why = (
            "the parameters were not read before the run"
            if "parameters_before" not in co
            else "the parameters could not be read after the run"
        )
        diff = f"<p class='note' id='parameter-changes'>Parameter changes unknown: {why}.</p>"
    elif not changes:
        diff = (
            "<p id='parameter-changes'>No parameter changed: every readable object of "
            "the valve's EDS had the same value after the run as before it (process data "
            "and the bench's own communication settings excepted).</p>"
        )
    else:
        body = "".join(
            "<tr>"
            + "".join(
                f"<td>{html.escape(_value_text(c.get(k)))}</td>"
                for k in ("object", "name", "before", "after")
            )
            + "</tr>"
            for c in changes
            if isinstance(c, dict)
        )
        diff = (
            "<table class='meta' id='parameter-changes'><tr><th>Object</th><th>Name</th>"
            f"<th>Before</th><th>After</th></tr>{body}</table>"
        )
    return (
        "<section id='digital-valve'><h2>Digital valve</h2>"
        "<p>Identity as the valve reported it over CANopen, and the parameters that "
        "changed between the snapshots read before and after the run.</p>"
        + _meta_table(rows)
        + diff
        + "</section>"
    )


def _stream_rows(streams: Any) -> list[tuple[str, Any]]:
    """The run's setpoint and actual-value streams as the certificate states them: the
    time base the valve's samples were dated on, how late the valve took them behind
    the SYNC (the worst acquisition's p99 and maximum), how many SYNCs it did not
    answer (lost answers: gaps in the spool record), and the valve's own pressure
    transducer against the rig's p_A − p_B (mean ± standard deviation of the difference,
    its largest magnitude, the number of samples)."""
    if not isinstance(streams, dict) or not streams.get("acquisitions"):
        return []
    rows: list[tuple[str, Any]] = [("Time base of the valve's samples", streams.get("time_base"))]
    if "valve_late_max_ms" in streams:
        rows.append(
            (
                "Valve behind its SYNC (worst p99 / max)",
                f"{streams.get('valve_late_p99_ms', 0.0):.1f} / "
                f"{streams['valve_late_max_ms']:.1f} ms",
            )
        )
    if "unanswered" in streams:  # each a sample of the spool the record joins over
        rows.append(("SYNCs the valve left unanswered", streams["unanswered"]))
    pv = streams.get("valve_pressure_vs_rig")
    if isinstance(pv, dict) and pv.get("n"):
        rows.append(
            (
                "Valve's pressure transducer − rig's p_A − p_B",
                f"{pv['mean_bar']:+.2f} ± {pv['sd_bar']:.2f} bar (max |Δ| "
                f"{pv['max_abs_bar']:.2f} bar, {pv['n']} samples)",
            )
        )
    return rows


def _value_text(v: Any) -> str:
    """A snapshot value as read: a number, a string, or an SDO abort/error."""
    if v is None:
        return "—"
    if isinstance(v, dict):
        return ", ".join(f"{k} {x}" for k, x in v.items())
    return str(v)


def _methods(record: RunRecord) -> str:
    """The standards' clauses of the tests that ran (none cited for a test that did not),
    each with the procedures that follow it; every result's own definition, source and
    departures are with the checks."""
    by_clause: dict[str, list[str]] = {}
    for p in record.steps:
        proc = PROCEDURES.get(p.procedure)
        clause = (proc.clause if proc else "") or "our procedure"
        names = by_clause.setdefault(clause, [])
        if p.procedure not in names:
            names.append(p.procedure)
    return "; ".join(f"{c}: {', '.join(n)}" for c, n in by_clause.items()) + (
        " — each result's definition, source and deviations are given with it"
    )


def _common_conditions(record: RunRecord) -> list[tuple[str, Any]]:
    """The measured conditions every result shares, as one row each; where the steps ran
    at different ones, the row says they are stated per result."""
    steps = [p.conditions for p in record.steps if p.conditions]
    if not steps:
        return []
    rows = []
    for name, label in CONDITION_NAMES.items():
        if not any(name in s for s in steps):
            continue
        same = common(steps, name)
        rows.append((label, f"{same} (every result)" if same else "per result: see Checks"))
    return rows


#: how the certificate names each measured condition
CONDITION_NAMES = {
    "supply_pressure_bar": "Supply pressure (measured)",
    "tank_pressure_bar": "Return pressure (measured)",
    "oil_temp_c": "Oil temperature (measured)",
}


def _step_conditions(p: StepRecord) -> str:
    """``supply 99.8 bar (99.1 … 100.4), return 0.0 bar, oil 40.0 °C (39.7 … 40.2)``."""
    return ", ".join(f"{LABELS[k]} {c.text()}" for k, c in p.conditions.items() if k in LABELS)


#: how the certificate names each test condition
CONDITION_LABELS = {
    "fluid": ("Test fluid", ""),
    "viscosity_mm2_s": ("Viscosity", "mm²/s"),
    "oil_temp_c": ("Fluid temperature (as entered)", "°C"),
    "cleanliness": ("Fluid cleanliness (ISO 4406)", ""),
    "ambient_temp_c": ("Ambient temperature", "°C"),
    "notes": ("Test conditions, notes", ""),
}


def _conditions(meta: dict[str, Any]) -> list[tuple[str, Any]]:
    """The test conditions entered for the run, as certificate rows — each one the
    certificate names, "not stated" where nobody gave it."""
    given = meta.get("conditions") or {}
    rows = []
    for key, (label, unit) in CONDITION_LABELS.items():
        if key in given:
            rows.append((label, f"{given[key]:g} {unit}" if unit else str(given[key])))
        elif key != "notes":
            rows.append((label, "not stated"))
    return rows


#: how the certificate states each decision rule
RULE_TEXT = {
    "simple": "simple acceptance (ILAC-G8:09/2019): the value against its limit; the "
    "uncertainty is stated, not used in the decision",
    "guarded": "non-binary statement with guard band w = U (ILAC G8:09/2019 §4.2.3): a "
    "pass only where value ± U (or the stated interval) lies within the limits, a fail "
    "only where it lies outside; otherwise a conditional pass or conditional fail, which "
    "is not a pass; a check without U is undetermined",
    "guarded_binary": "binary guarded acceptance, w = U (ILAC G8:09/2019 §4.2.2): "
    "accepted only where value ± U (or the stated interval) lies within the limits, "
    "otherwise rejected; a check without U is undetermined",
}


def _rule(record: RunRecord) -> str:
    rules = {c.rule for _, c in record.checks}
    if len(rules) > 1:
        return "mixed: " + ", ".join(sorted(rules)) + " (each check names its own)"
    return next(iter(rules), str(record.meta.get("decision_rule", "simple")))


def _conditional(checks: list[Any]) -> list[tuple[str, Any]]:
    n = sum(c.decision.startswith("conditional") for c in checks)
    return [("Conditional results", f"{n} (not a pass under the guarded rule)")] if n else []


def _transducers(meta: dict[str, Any]) -> str:
    """The transducers the uncertainties assume, each with its traceability: range,
    accuracy, and the calibration certificate (id, laboratory, date, due date, the
    calibration's own uncertainty) — "not stated" where the rig states none."""
    rows = meta.get("transducers") or {}
    if not rows:
        return ""

    def cells(r: dict[str, Any]) -> str:
        cert = r.get("certificate")
        if not isinstance(cert, dict):  # a record from before the certificate's fields
            cert = {"id": r.get("calibration", "not stated")}
        keys = ("id", "lab", "date", "due", "uncertainty")
        return "".join(f"<td>{html.escape(str(cert.get(k, '—')))}</td>" for k in keys)

    body = "".join(
        f"<tr><td>{html.escape(name)}</td><td>{html.escape(r.get('range', ''))}</td>"
        f"<td>{html.escape(r.get('accuracy', ''))}</td>{cells(r)}</tr>"
        for name, r in rows.items()
    )
    check = meta.get("calibration_check") or {}
    notes = [
        f"{html.escape(o['channel'])}: calibration {html.escape(o['id'])} expired on "
        f"{html.escape(o['due'])}; the run was made with --allow-expired-calibration"
        for o in check.get("overridden", [])
    ] + [
        f"{html.escape(o['channel'])}: calibration {html.escape(o['id'])} is due on "
        f"{html.escape(o['due'])}"
        for o in check.get("due_soon", [])
    ]
    return (
        "<h3 class='transducers'>Transducers and their calibrations</h3>"
        "<table class='transducers'><tr><th>channel</th><th>range</th><th>accuracy</th>"
        "<th>calibration</th><th>laboratory</th><th>calibrated</th><th>due</th>"
        f"<th>calibration uncertainty</th></tr>{body}</table>"
        + "".join(f"<p class='note calibration'>{n}</p>" for n in notes)
    )


def _budget(step: StepRecord, name: str) -> str:
    """A characteristic's uncertainty budget as a details element."""
    budget = step.budget.get(name) or {}
    if not budget:
        return ""
    rows = "".join(
        f"<tr><td>{html.escape(src)}</td><td class='num'>{fmt(v)}</td></tr>"
        for src, v in budget.items()
        if v is not None
    )
    k, nu = step.coverage_factor.get(name), step.dof.get(name)
    stated = (
        f"k = {k:.2f} at ν_eff = {'∞' if nu is None else f'{nu:.0f}'} (95.45 %)"
        if k is not None
        else ""
    )
    return (
        "<details class='budget'><summary>uncertainty budget</summary><table><tr><th>input"
        f"</th><th>contribution c·u (standard)</th></tr>{rows}</table><div class='note'>"
        f"GUM (JCGM 100), {stated}; {step.trials} evaluations</div></details>"
    )


def _with_u(step: StepRecord, name: str, value: Any, resolution: float | None) -> str:
    """value ± U (with k where it is not 2), or the interval of a result stated so."""
    return value_with_u(
        value,
        step.uncertainty.get(name),
        resolution,
        step.coverage_factor.get(name),
        step.interval.get(name),
    )


def _checks_table(record: RunRecord) -> str:
    rows = []
    for p in record.steps:
        if p.checks:
            measured = _step_conditions(p)
            rows.append(
                f"<tr class='step-conditions'><td colspan='8'>{p.index + 1}. "
                f"{html.escape(p.procedure)}"
                + (f" — measured at {html.escape(measured)}" if measured else "")
                + "</td></tr>"
            )
        for check in p.checks:
            c = check.as_dict()
            d = _describe(p, c["name"])
            title = d.title if d else c["name"]
            unit = d.unit if d else ""
            res = d.resolution if d else None
            definition = (
                f"<details><summary>{html.escape(title)}</summary><div class='note'>"
                f"{html.escape(d.definition)} Source: {html.escape(d.source or 'ours')}"
                + (f"; departs from it: {html.escape(d.departs)}" if d.departs else "")
                + f". — <code>{html.escape(c['name'])}</code></div></details>"
                if d
                else html.escape(title)
            )
            lo, hi = c.get("min"), c.get("max")
            if lo is not None and hi is not None:
                limits = f"{fmt(lo, res)} … {fmt(hi, res)}"
            elif lo is not None or hi is not None:
                limits = f"≥ {fmt(lo, res)}" if lo is not None else f"≤ {fmt(hi, res)}"
            else:
                limits = "—"
            margin = Limit(lo, hi).margin(c["value"])
            decision = c.get("decision") or ("pass" if c["passed"] else "fail")
            ok = (
                "<span class='pass'>pass</span>"
                if c["passed"]
                else f"<span class='fail'>{html.escape(decision.upper())}</span>"
            )
            note = f"<div class='note'>{html.escape(c['note'])}</div>" if c.get("note") else ""
            rows.append(
                f"<tr class='check' data-name='{html.escape(c['name'])}'>"
                f"<td>{html.escape(p.procedure)}</td><td>{definition}</td><td>{html.escape(unit)}</td>"
                f"<td class='num'>{fmt(c.get('nominal'), res)}</td><td class='num'>{limits}</td>"
                f"<td class='num'>{_with_u(p, c['name'], c['value'], res)}{note}"
                f"{_budget(p, c['name'])}</td>"
                f"<td class='num'>{fmt(margin, res)}</td><td>{ok}</td></tr>"
            )
    if not rows:
        return ""
    return (
        "<h2>Results</h2><table class='checks'><tr><th>procedure</th><th>characteristic</th>"
        "<th>unit</th><th>nominal</th><th>limits</th><th>measured ± U (or interval)</th>"
        "<th>margin</th><th>result</th></tr>" + "".join(rows) + "</table>"
    )


def _characteristics_table(p: StepRecord) -> str:
    rows = []
    for k, v in p.characteristics.items():
        d = _describe(p, k)
        note = p.notes.get(k)
        extra = f"<div class='note'>{html.escape(note)}</div>" if note else ""
        rows.append(
            f"<tr><td title='{html.escape(d.definition) if d else ''}'>"
            f"{html.escape(d.title if d else k)}</td><td>{html.escape(d.unit if d else '')}</td>"
            f"<td class='num'>{_with_u(p, k, v, d.resolution if d else None)}"
            f"{extra}{_budget(p, k)}</td></tr>"
        )
    # the step's own notes (not of one characteristic): the uncertainty analysis, a
    # transducer's range end
    general = [
        f"<p class='note step-note'>{html.escape(v)}</p>"
        for k, v in p.notes.items()
        if k not in p.characteristics and v
    ]
    return (
        "<table><tr><th>characteristic</th><th>unit</th><th>value ± U (or interval)</th></tr>"
        + "".join(rows)
        + "</table>"
        + "".join(general)
    )


#: the screen's folded sections open for print (a browser's own print; the PDF is rendered
#: with them open, :func:`render` ``printed``)
OPEN_FOR_PRINT = (
    "<script>addEventListener('beforeprint',()=>document.querySelectorAll('details')"
    ".forEach(d=>d.open=true))</script>"
)


def _page_css(record: RunRecord) -> str:
    """Every printed page names the certificate and counts its pages (``page 2 of 5``)."""
    run = record.run_id.replace("\\", "").replace('"', "")
    small = "font-size:8px;color:#555"
    return (
        f'@page{{@bottom-left{{content:"Certificate {run}";{small}}}'
        f'@bottom-right{{content:"page " counter(page) " of " counter(pages);{small}}}}}'
    )


def render(record: RunRecord, printed: bool = False) -> str:
    """The report of a run record as one HTML document; ``printed``: every folded section
    (definitions, budgets) open, as the PDF prints it."""
    info = valve_info(record)
    parts = [
        f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>Valve test report "
        f"{html.escape(record.run_id)}</title><style>{CSS}{_page_css(record)}</style>"
        f"{OPEN_FOR_PRINT}</head><body>",
        "<div class='twin every-page'>DIGITAL TWIN RUN — not a physical valve</div>"
        if record.is_twin
        else "",
        _certificate(record),
    ]
    for p in record.steps:
        proc = PROCEDURES.get(p.procedure)
        title = proc.title if proc else p.procedure
        word = CHARACTERISED if p.status == Outcome.PASSED and not p.checks else p.status.value
        parts.append(
            f"<h2>{p.index + 1}. {html.escape(title)} ({html.escape(p.procedure)}) — "
            f"<span class='{'pass' if p.status == Outcome.PASSED else 'fail'}'>"
            f"{word}</span></h2>"
        )
        if p.conditions:
            parts.append(
                f"<p class='conditions'>Measured at {html.escape(_step_conditions(p))}.</p>"
            )
        step_curves = record.curves(p.index)
        if proc and step_curves:
            checks = [c.as_dict() for c in p.checks]
            parts += [
                f"<div class='plots'>{svg}</div>" for svg in proc.plots(step_curves, info, checks)
            ]
        parts.append(_characteristics_table(p))
    parts.append("</body></html>")
    page = "\n".join(parts)
    if printed:
        page = page.replace("<details>", "<details open>").replace("<details ", "<details open ")
    return page


def write_report(run_dir: Path | RunRecord) -> Path:
    """``report.html`` in the run folder (RecordError for a damaged record)."""
    record = run_dir if isinstance(run_dir, RunRecord) else RunRecord.open(run_dir)
    path = record.path / "report.html"
    path.write_text(render(record), encoding="utf-8")
    return path


class ReportWriter(Handlers):
    """Writes the report once a run has ended and its record is closed (listening after
    the run store). The report is derived: a failure is logged, the record stands."""

    critical = False

    def __init__(self, store: Any) -> None:
        self.store = store

    @handles(RunFinished)
    def _finished(self, e: RunFinished) -> None:
        if not getattr(self.store, "complete", False) or self.store.dir is None:
            return
        try:
            write_report(self.store.dir)
        except Exception:  # the report is derived; the record itself is complete
            log.exception("could not write the report for %s", e.run_id)


#: the browsers :func:`write_pdf` looks for, in order
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


#: Chromium run as a renderer only: no sandbox (containers, root), no GPU, no network
#: chatter, updates, sync or first-run pages
QUIET_BROWSER_FLAGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


def find_browser() -> str | None:
    return next((p for b in BROWSERS if (p := shutil.which(b))), None)


def write_pdf(run_dir: Path, browser: str | None = None, timeout_s: float = 120) -> Path:
    """The report as ``report.pdf`` (A4, the print stylesheet), printed by headless
    Chromium. RuntimeError naming what is missing or what went wrong."""
    html_path = write_report(run_dir)
    run_dir = html_path.parent
    printed = run_dir / "report-print.html"  # every section open: what the PDF shows
    printed.write_text(render(RunRecord.open(run_dir), printed=True), encoding="utf-8")
    try:
        return _print_pdf(run_dir, printed, browser, timeout_s)
    finally:
        printed.unlink(missing_ok=True)


def _print_pdf(run_dir: Path, html_path: Path, browser: str | None, timeout_s: float) -> Path:
    exe = browser or find_browser()
    if exe is None:
        raise RuntimeError(
            f"a PDF needs Chromium (Debian: apt install chromium); the HTML report is {html_path}"
        )
    pdf = run_dir / "report.pdf"
    tmp_pdf = run_dir / "report.pdf.tmp"
    with tempfile.TemporaryDirectory() as profile:
        cmd = [
            exe,
            "--headless",
            *QUIET_BROWSER_FLAGS,
            f"--user-data-dir={profile}",
            "--no-pdf-header-footer",
            f"--print-to-pdf={tmp_pdf}",
            html_path.resolve().as_uri(),
        ]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"{exe} did not print the report in {timeout_s:g} s") from None
    if r.returncode != 0 or not tmp_pdf.exists() or tmp_pdf.stat().st_size == 0:
        tmp_pdf.unlink(missing_ok=True)
        raise RuntimeError(f"{exe} could not print the report: {r.stderr.strip()[-500:]}")
    tmp_pdf.replace(pdf)
    return pdf
