"""``bench twin compare``: a measured run beside the twin of a valve file — the run's own
recipe re-run on that twin, every characteristic side by side with the difference and
the accuracy it is judged by, and the curves overlaid.

The accuracy per unit, each with its source (:data:`ACCURACY`): flows ±2.5 % of the
rated flow — the flow instrument's accuracy of ISO 10770-1:2009 clause 6 (ISO 10770-1
is the part for four-port valves; ISO 10770-2, cited here before, is the three-port
part); the rest are ValveBench's own comparison thresholds, tighter than an instrument
class where a twin is compared with a measurement made on the same bench (clause 6's
input-signal accuracy, ±1.5 %, would hide every hysteresis and bias of a servovalve):
times and frequencies ±1 % of the measured value; characteristics in % of rated signal
(bias, lap, hysteresis, threshold, linearity) ±0.1 % of rated signal; pressures ±0.5 %
of the supply. Characteristics without one are shown without a verdict.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import numpy as np

from core.yamlspec import SpecError
from procedures import PROCEDURES, plots
from twin.catalogue import from_catalogue
from twin.valvefile import load_valve

from .recipe import load_recipe
from .record import RunRecord
from .runner import execute

#: the accuracy each unit is judged by: (the figure, its source)
ACCURACY = {
    "l/min": ("±2.5 % of rated flow", "ISO 10770-1:2009 clause 6 (instrument accuracy)"),
    "ms": ("±1 % of the value", "ValveBench's own"),
    "Hz": ("±1 % of the value", "ValveBench's own"),
    "%": ("±0.1 % of rated signal", "ValveBench's own"),
    "bar": ("±0.5 % of the supply", "ValveBench's own"),
}


def accuracy_source(unit: str) -> str | None:
    """Where the accuracy of a characteristic in ``unit`` comes from (:data:`ACCURACY`)."""
    key = "l/min" if unit == "l/min per %" else unit
    return ACCURACY[key][1] if key in ACCURACY else None


def accuracy(unit: str, measured: float | None, rated_flow: float, supply: float) -> float | None:
    """The accuracy a characteristic is compared with (:data:`ACCURACY`)."""
    if measured is None:
        return None
    if unit in ("l/min", "l/min per %"):
        return 0.025 * rated_flow if unit == "l/min" else 0.025 * abs(measured)
    if unit in ("ms", "Hz"):
        return 0.01 * abs(measured)
    if unit == "%":
        return 0.1
    if unit == "bar":
        return 0.005 * supply
    return None


def compare(record: RunRecord, valve_file: Path, out: Path | None = None) -> dict[str, Any]:
    """Re-run the recipe of ``record`` on the twin of ``valve_file``; rows of every
    characteristic (measured, twin, difference, accuracy, within) and an HTML page."""
    run_dir = record.path
    # the run's own plan (its automatic sweep ranges came from the valve it was run as),
    # played on the twin of the valve file alone (no twin overrides of the recipe's)
    valve_as_run = record.valve_path or record.valve
    try:
        recipe = load_recipe(run_dir / "recipe.yaml", valve_override=str(valve_as_run))
    except SpecError:
        recipe = load_recipe(run_dir / "recipe.yaml", valve_override=str(valve_file))
    result = execute(
        recipe,
        "twin",
        out=out or run_dir.parent,
        serial=record.serial,
        operator="bench twin compare",
        device_options={"twin": from_catalogue(load_valve(valve_file))},
    )
    twin = RunRecord.open(result.record_dir)
    rated = recipe.info.rated_flow_lpm
    rows = []
    for i, (m_step, t_step) in enumerate(zip(record.steps, twin.steps, strict=False)):
        proc = PROCEDURES.get(m_step.procedure)
        supply = recipe.steps[i].supply_pressure_bar if i < len(recipe.steps) else 70.0
        for name, mv in m_step.characteristics.items():
            tv = t_step.characteristics.get(name)
            d = proc.describe(name) if proc else None
            unit = d.unit if d else ""
            diff = None if mv is None or tv is None else tv - mv
            # a sign or a location (polarity, where a loop is widest) has no accuracy
            acc = accuracy(unit, mv, rated, supply) if d is None or d.has_uncertainty else None
            rows.append(
                {
                    "step": i,
                    "procedure": m_step.procedure,
                    "characteristic": name,
                    "title": d.title if d else name,
                    "unit": unit,
                    "measured": mv,
                    "twin": tv,
                    "difference": diff,
                    "accuracy": acc,
                    "accuracy_source": accuracy_source(unit) if acc is not None else None,
                    "within": None if diff is None or acc is None else abs(diff) <= acc,
                }
            )
    doc = {
        "run_id": record.run_id,
        "valve_file": str(valve_file),
        "twin_run": result.run_id,
        "twin_record": result.record_dir,
        "rows": rows,
        "within": sum(1 for r in rows if r["within"]),
        "judged": sum(1 for r in rows if r["within"] is not None),
    }
    page = run_dir / f"compare-{valve_file.stem}.html"
    page.write_text(render(doc, record, twin), encoding="utf-8")
    doc["page"] = str(page)
    return doc


def _overlays(record: RunRecord, twin: RunRecord) -> list[str]:
    """Measured and twin curves together, per step, where the curves allow."""
    out = []
    for step in record.steps:
        ca, cb = record.curves(step.index), twin.curves(step.index)
        name = step.procedure
        if "u" in ca and "u" in cb:
            ykey = next(k for k in ("q", "tank_flow", "p_a") if k in ca)
            out.append(
                plots.xy(
                    [
                        (np.array(ca["u"]), np.array(ca[ykey]), "measured"),
                        (np.array(cb["u"]), np.array(cb[ykey]), "twin"),
                    ],
                    "command [% of rated signal]",
                    ykey,
                    f"{name}: measured and twin",
                )
            )
        bode = {k: v for k, v in ca.items() if isinstance(v, dict) and "f_hz" in v}
        if bode:
            series = []
            for k, v in bode.items():
                series.append((np.array(v["f_hz"]), np.array(v["magnitude_db"]), f"measured {k}"))
                if k in cb:
                    series.append(
                        (np.array(cb[k]["f_hz"]), np.array(cb[k]["magnitude_db"]), f"twin {k}")
                    )
            out.append(plots.xy(series, "frequency [Hz]", "amplitude ratio [dB]", f"{name}"))
    return out


def render(doc: dict[str, Any], record: RunRecord, twin: RunRecord) -> str:
    def f(v: Any) -> str:
        return "—" if v is None else (f"{v:.4g}" if isinstance(v, float) else html.escape(str(v)))

    rows = "".join(
        f"<tr><td>{html.escape(r['procedure'])}</td><td>{html.escape(r['title'])}</td>"
        f"<td>{html.escape(r['unit'])}</td><td>{f(r['measured'])}</td><td>{f(r['twin'])}</td>"
        f"<td>{f(r['difference'])}</td><td>{f(r['accuracy'])}</td>"
        f"<td>{'—' if r['within'] is None else ('yes' if r['within'] else '<b>no</b>')}</td></tr>"
        for r in doc["rows"]
    )
    figs = "".join(f"<div>{svg}</div>" for svg in _overlays(record, twin))
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>Measured and twin</title>"
        "<style>body{font-family:system-ui,sans-serif;max-width:62em;margin:2em auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:.2em .5em}"
        "svg{max-width:100%;height:auto}</style></head><body>"
        f"<h1>Run {html.escape(doc['run_id'])} and the twin of "
        f"{html.escape(doc['valve_file'])}</h1>"
        f"<p>{doc['within']} of {doc['judged']} characteristics within their accuracy: "
        + "; ".join(f"{u}: {a} ({src})" for u, (a, src) in ACCURACY.items())
        + ".</p>"
        "<table><tr><th>procedure</th><th>characteristic</th><th>unit</th><th>measured</th>"
        "<th>twin</th><th>difference</th><th>accuracy</th><th>within</th></tr>"
        f"{rows}</table>{figs}</body></html>"
    )
