"""``bench twin fit``: the digital twin of one valve, from its measured runs
(docs/architecture.md §11).

Static parameters from the evaluated acquisitions, each by the definition its procedure
states: rated flow (positive side) and the B side's ratio from the flow test's rated
flows; hysteresis and null bias from the flow test (the pressure test's null bias where
there is no flow test); threshold from the threshold test; leakage and pilot flow from
the leakage test (two-stage valves: the pilot is the tank flow at full signal, where the
spool's lands cover the ports; the internal leakage is the rest at null); the lap per
side by inverting the twin's own flow curve, read as the flow procedure reads a measured
one (``FitEvidence.twin_gain_lines``), so that it shows the measured gain-line
intercepts — clearance leakage makes a flow curve show more lap than the spool has, and
the inversion removes it. Dynamic parameters (f_n, ξ, stroke time) by least squares on
the twin's model (:mod:`twin.identify`) from the raw step acquisitions and the frequency
responses. Each procedure says what its steps tell the fit
(:meth:`procedures.base.Procedure.fit_evidence`): the fit names no procedure and imports
none of their modules. The valve is the one the runs measured, from their records (a
user's own valve file too). Several runs of one valve combine (the mean of a static
figure; all dynamic data together). A parameter no acquisition informs keeps its
catalogue value and is listed as kept.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.optimize import least_squares

from procedures import PROCEDURES
from procedures.base import FitEvidence
from twin.catalogue import from_catalogue
from twin.identify import BodeData, StepData, fit_dynamics, strong
from twin.params import ValveParams
from twin.truth import covered_share, full_signal_share
from twin.valvefile import load_valve

from .record import RunRecord

log = logging.getLogger(__name__)

#: the gain lines a procedure reads off the twin of given parameters at a supply [bar]
TwinGainLines = Callable[[ValveParams, float], Mapping[str, Any] | None]

STATIC = (
    "rated_flow_lpm",
    "flow_ratio_b",
    "hysteresis_pct",
    "threshold_pct",
    "null_bias_pct",
    "overlap_pa_pct",
    "overlap_pb_pct",
    "leakage_lpm",
    "pilot_flow_lpm",
)


class FitError(ValueError):
    """A run that cannot be fitted (aborted, of another valve, nothing to fit)."""


@dataclass
class Fit:
    valve_id: str
    params: ValveParams
    uncertainty: dict[str, float]
    sources: dict[str, str]
    kept: list[str]
    correlations: dict[str, float] = field(default_factory=dict)
    residuals: dict[str, float] = field(default_factory=dict)
    runs: list[str] = field(default_factory=list)
    serial: str = ""
    wall_s: float = 0.0
    #: the catalogue-style figures the runs measured (step and frequency response)
    figures: dict[str, list[dict[str, float]]] = field(default_factory=dict)
    #: the valve file the runs measured (their records' own copy)
    valve: Any = None


def _completed(record: RunRecord) -> RunRecord:
    if not record.completed:
        reason = f": {record.reason}" if record.reason else ""
        raise FitError(
            f"run {record.run_id} ended {record.status.value}{reason}; only a completed run "
            "can be fitted"
        )
    return record


def _evidence(record: RunRecord) -> list[tuple[str, FitEvidence]]:
    """What each step of ``record`` tells the fit, from its procedure (label, evidence)."""
    out = []
    for step in record.steps:
        proc = PROCEDURES.get(step.procedure)
        if proc is None:
            continue
        label = f"{record.run_id} {step.procedure}"

        def recordings(index: int = step.index) -> Iterator[dict[str, np.ndarray]]:
            for a in record.acquisitions(index):
                yield a.read()[0]

        ev = proc.fit_evidence(step, record.curves(step.index), recordings, label)
        if ev is not None:
            out.append((label, ev))
    return out


def fit_runs(records: list[RunRecord]) -> Fit:
    """The twin of the valve measured in ``records`` (completed runs of one valve)."""
    t0 = time.monotonic()
    runs = [_completed(r) for r in records]
    valves = {r.valve for r in runs}
    if len(valves) != 1:
        raise FitError(f"the runs are of different valves ({', '.join(sorted(valves))})")
    serials = {r.serial for r in runs}
    if len(serials - {""}) > 1:
        raise FitError(f"the runs are of different serial numbers ({', '.join(sorted(serials))})")
    (valve_id,) = valves
    vf = runs[-1].valve_file()  # the valve as run, from the record
    catalogue = from_catalogue(vf)
    measured: dict[str, list[float]] = {}
    fallback: dict[str, tuple[float, str]] = {}
    sources: dict[str, str] = {}
    steps: list[StepData] = []
    bodes: list[BodeData] = []
    figures: dict[str, list[dict[str, float]]] = {}
    gain_lines: tuple[dict[str, Any], float, str, TwinGainLines] | None = None
    stated: dict[str, float] = {}
    for run in runs:
        for label, ev in _evidence(run):
            for key, value in ev.values.items():
                if math.isfinite(value):
                    measured.setdefault(key, []).append(float(value))
                    sources[key] = label if key not in sources else f"{sources[key]}; {label}"
            for key, value in ev.fallback.items():
                if math.isfinite(value):
                    fallback[key] = (float(value), label)
            steps += ev.steps
            bodes += ev.bodes
            figures.update(ev.figures)  # the latest run's figures
            if ev.gain_lines and ev.twin_gain_lines is not None:
                gain_lines = (ev.gain_lines, ev.supply_bar or 70.0, label, ev.twin_gain_lines)
            if ev.uncertainty:
                stated = ev.uncertainty
    for key, (value, label) in fallback.items():
        if key not in measured:
            measured[key] = [value]
            sources[key] = label
    # several runs of one valve combine: the mean of each figure
    values = {k: float(np.mean(v)) for k, v in measured.items()}
    if "threshold_pct" in values and "hysteresis_pct" in values:
        values["threshold_pct"] = min(values["threshold_pct"], values["hysteresis_pct"])
    derived: dict[str, float] = {
        k: values.pop(k)
        for k in ("rated_flow_pos", "rated_flow_neg", "tank_null", "tank_full", "leak_supply")
        if k in values
    }
    params = catalogue.replace(**values)
    if gain_lines is not None:
        params, lap_sources = _laps(params, *gain_lines)
        sources.update(lap_sources)
    params, more = _flows(params, derived, vf.kind, sources)
    values.update(more)
    dyn = fit_dynamics(params, steps, bodes)
    params = params.replace(**dyn.values)
    for k in dyn.values:
        if k not in dyn.kept:
            sources[k] = "least squares on the twin's model: " + ", ".join(sorted(dyn.residuals))
    informed = set(sources)
    kept = [
        k for k in (*STATIC, "overlap_at_pct", "overlap_bt_pct", *dyn.values) if k not in informed
    ]
    uncertainty = dict(dyn.uncertainty)
    uncertainty.update(_evaluation_uncertainty(stated, params))
    uncertainty.update(_static_uncertainty(measured))
    return Fit(
        valve_id=valve_id,
        params=params,
        uncertainty=uncertainty,
        sources=sources,
        kept=sorted(set(kept)),
        correlations=strong(dyn.correlations),
        residuals=dyn.residuals,
        runs=[r.run_id for r in runs],
        serial=next(iter(serials - {""}), ""),
        wall_s=time.monotonic() - t0,
        figures=figures,
        valve=vf,
    )


def _flows(
    params: ValveParams, derived: dict[str, float], kind: str, sources: dict[str, str]
) -> tuple[ValveParams, dict[str, float]]:
    """Rated flow and B-side ratio from the rated flows at full signal (the input side
    keeps the spool short of full stroke: :func:`twin.truth.full_signal_share`);
    internal leakage and pilot flow from the tank flow at null and at full signal (what
    still leaks over the covered lands there: :func:`twin.truth.covered_share`;
    a direct-operated valve has no pilot)."""
    out: dict[str, float] = {}
    if "rated_flow_pos" in derived:
        out["rated_flow_lpm"] = derived["rated_flow_pos"] / full_signal_share(params, 1.0)
        sources["rated_flow_lpm"] = sources.pop("rated_flow_pos")
        if "rated_flow_neg" in derived:
            neg = derived["rated_flow_neg"] / full_signal_share(params, -1.0)
            out["flow_ratio_b"] = neg / out["rated_flow_lpm"]
            sources["flow_ratio_b"] = sources.pop("rated_flow_neg")
    sources.pop("rated_flow_neg", None)
    if "tank_null" in derived and "tank_full" in derived:
        null, full = derived["tank_null"], derived["tank_full"]
        supply = derived.get("leak_supply", params.leakage_at_bar)
        if kind == "two-stage":
            k = covered_share(params.replace(leakage_lpm=max(null, 1e-3)), supply)
            leak = max((null - full) / (1 - k), 0.0)
            out["pilot_flow_lpm"] = max(null - leak, 0.0)
            sources["pilot_flow_lpm"] = sources["tank_full"]
        else:
            leak, out["pilot_flow_lpm"] = null, 0.0
        # stated at the catalogue's reference supply, by the twin's √Δp law
        out["leakage_lpm"] = leak * math.sqrt(params.leakage_at_bar / supply)
        sources["leakage_lpm"] = f"{sources.pop('tank_null')}, at {supply:g} bar"
        sources.pop("tank_full", None)
        sources.pop("leak_supply", None)
    return params.replace(**out), out


def _laps(
    params: ValveParams,
    lines: dict[str, Any],
    supply: float,
    label: str,
    twin_lines: TwinGainLines,
) -> tuple[ValveParams, dict[str, str]]:
    """The lap per side whose twin flow curve has the measured gain-line intercepts
    (``lines``, measured at ``supply`` bar), the twin's lines read by ``twin_lines``
    (the measuring procedure's own reading, ``FitEvidence.twin_gain_lines``)."""
    bias = params.null_bias_pct
    target = np.array([lines["pos"][1] - bias, -(lines["neg"][1] - bias)])

    def laps(x: np.ndarray) -> ValveParams:
        return params.replace(overlap_pct={"pa": x[0], "bt": x[0], "pb": x[1], "at": x[1]})

    def residual(x: np.ndarray) -> np.ndarray:
        out = twin_lines(laps(x).replace(null_bias_pct=0.0), supply)
        if out is None:
            return np.array([10.0, 10.0])
        return np.array([out["pos"][1], -out["neg"][1]]) - target

    sol = least_squares(residual, target, bounds=(-49, 99), diff_step=1e-2, xtol=1e-6)
    src = f"{label} (gain-line intercepts, through the twin's own flow curve)"
    edges = ("overlap_pa_pct", "overlap_bt_pct", "overlap_pb_pct", "overlap_at_pct")
    return laps(sol.x), dict.fromkeys(edges, src)


def _evaluation_uncertainty(u: dict[str, float], params: ValveParams) -> dict[str, float]:
    """Standard uncertainties the flow evaluation states from its own scatter (gain-line
    regressions, loop width, rated-flow samples), carried to the parameters: the lap's to
    every edge, the rated flow's through the full-signal share."""
    out = {k: u[k] for k in ("null_bias_pct", "hysteresis_pct") if u.get(k) is not None}
    if u.get("overlap_pct") is not None:
        out.update(
            dict.fromkeys(
                ("overlap_pa_pct", "overlap_at_pct", "overlap_pb_pct", "overlap_bt_pct"),
                u["overlap_pct"],
            )
        )
    if u.get("rated_flow_pos_lpm") is not None:
        out["rated_flow_lpm"] = u["rated_flow_pos_lpm"] / full_signal_share(params, 1.0)
    return out


def _static_uncertainty(measured: dict[str, list[float]]) -> dict[str, float]:
    """Standard uncertainty of a static parameter measured in several runs: the spread
    of the runs' values, s/√n. One run alone does not say it (no entry)."""
    return {
        k: float(np.std(v, ddof=1) / math.sqrt(len(v))) for k, v in measured.items() if len(v) > 1
    }


def valve_document(fit: Fit, target_id: str) -> dict[str, Any]:
    """The fitted valve file (docs/architecture.md §4 and §11)."""
    vf = fit.valve or load_valve(fit.valve_id)
    p = fit.params
    runs = ", ".join(fit.runs)
    doc: dict[str, Any] = {
        "id": target_id,
        "manufacturer": vf.manufacturer,
        "model": f"{vf.model}" + (f", serial {fit.serial}" if fit.serial else ""),
        "source": f"fitted from run {runs}" + (f" (serial {fit.serial})" if fit.serial else ""),
        "kind": vf.kind,
        "signal": dict(vf.signal),
    }
    if vf.spool_signal:
        doc["spool_signal"] = dict(vf.spool_signal)
    doc.update(
        {
            "rated_flow_lpm": round(p.rated_flow_lpm, 4),
            "rated_dp_bar": p.rated_dp_bar,
            "max_pressure_bar": vf.max_pressure_bar,
            "overlap_pct": {e: round(v, 4) for e, v in p.overlap_pct.items()},
            "flow_curve": vf.figures.get("flow_curve", "linear"),
            "hysteresis_pct": round(p.hysteresis_pct, 4),
            "threshold_pct": round(p.threshold_pct, 4),
            "leakage_lpm": round(p.leakage_lpm, 4),
            "leakage_at_bar": p.leakage_at_bar,
            "pilot_flow_lpm": round(p.pilot_flow_lpm, 4),
            **fit.figures,
        }
    )
    twin = {k: v for k, v in p.as_dict().items() if k != "flow_curve"}
    twin = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in twin.items()}
    doc["twin"] = twin
    doc["fit"] = {
        "runs": fit.runs,
        "serial": fit.serial,
        "parameters": {
            k: {
                "value": twin.get(k),
                "uncertainty": fit.uncertainty.get(k),
                "from": fit.sources.get(k),
            }
            for k in twin
            if k in fit.sources
        },
        "kept_from_catalogue": fit.kept,
        "correlations": fit.correlations,
        "residuals": fit.residuals,
    }
    return doc


def write_valve_file(fit: Fit, path: Path) -> Path:
    """The valve file at ``path`` (its id is the file's stem), checked by loading it."""
    doc = valve_document(fit, path.stem)
    text = (
        f"# The digital twin of one valve, fitted by `bench twin fit` on "
        f"{time.strftime('%Y-%m-%d %H:%M')}.\n"
        + yaml.safe_dump(
            json.loads(json.dumps(doc, default=float)), sort_keys=False, allow_unicode=True
        )
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    load_valve(path)  # what we wrote reads back as a valid valve file
    return path
