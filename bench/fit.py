"""``bench twin fit``: the digital twin of one valve, from its measured runs
(docs/architecture.md §11).

Static parameters from the evaluated acquisitions, each by the definition its procedure
states: rated flow (positive side) and the B side's ratio from the flow test's rated
flows; hysteresis and null bias from the flow test (the pressure test's null bias where
there is no flow test); threshold from the threshold test; leakage and pilot flow from
the leakage test (two-stage valves: the pilot is the tank flow at full signal, where the
spool's lands cover the ports; the internal leakage is the rest at null); the lap per
side by inverting the twin's own flow curve (:func:`procedures.flow.static_characteristics`)
so that it shows the measured gain-line intercepts — clearance leakage makes a flow curve
show more lap than the spool has, and the inversion removes it. Dynamic parameters (f_n,
ξ, stroke time) by least squares on the twin's model (:mod:`twin.identify`) from the raw
step acquisitions and the frequency responses. Several runs of one valve combine (the
latest value of a static figure; all dynamic data together). A parameter no acquisition
informs keeps its catalogue value and is listed as kept.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import yaml
from scipy.optimize import least_squares

from procedures.flow import static_characteristics
from twin.catalogue import from_catalogue, load_valve
from twin.identify import BodeData, StepData, fit_dynamics, strong
from twin.params import ValveParams

log = logging.getLogger(__name__)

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
    """A run that cannot be fitted (missing, aborted, of another valve, nothing to fit)."""


@dataclass
class RunData:
    path: Path
    meta: dict[str, Any]
    results: dict[str, Any]
    curves: dict[str, Any]

    @property
    def steps(self) -> list[dict[str, Any]]:
        return self.results.get("procedures", [])

    def step(self, procedure: str) -> tuple[int, dict[str, Any]] | None:
        """The last step of ``procedure`` in this run."""
        found = [(i, s) for i, s in enumerate(self.steps) if s["name"] == procedure]
        return found[-1] if found else None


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


def load_run(path: Path) -> RunData:
    meta_p = path / "run.json"
    if not meta_p.exists():
        raise FitError(f"{path} holds no run record")
    meta = json.loads(meta_p.read_text())
    results = (
        json.loads((path / "results.json").read_text()) if (path / "results.json").exists() else {}
    )
    if results.get("status") not in ("passed", "failed"):
        raise FitError(
            f"run {meta['run_id']} ended {results.get('status', 'interrupted')}"
            f"{': ' + results['reason'] if results.get('reason') else ''}; only a completed run "
            "can be fitted"
        )
    curves = (
        json.loads((path / "curves.json").read_text()) if (path / "curves.json").exists() else {}
    )
    return RunData(path, meta, results, curves)


def _value(run: RunData, procedure: str, name: str) -> float | None:
    found = run.step(procedure)
    if not found:
        return None
    v = found[1]["characteristics"].get(name)
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else None


def _recipe(run: RunData) -> dict[str, Any]:
    path = run.path / "recipe.yaml"
    return (yaml.safe_load(path.read_text()) or {}) if path.exists() else {}


def _supply(run: RunData, index: int) -> float:
    """The supply the run's step ``index`` ran at [bar] (its own, else the rig's)."""
    recipe = _recipe(run)
    steps = recipe.get("steps") or []
    if index < len(steps) and "supply_pressure_bar" in steps[index]:
        return float(steps[index]["supply_pressure_bar"])
    return float((recipe.get("rig") or {}).get("supply_pressure_bar", 70.0))


def fit_runs(paths: list[Path]) -> Fit:
    """The twin of the valve measured in ``paths`` (runs of one valve)."""
    t0 = time.monotonic()
    runs = [load_run(p) for p in paths]
    valves = {r.meta["valve"] for r in runs}
    if len(valves) != 1:
        raise FitError(f"the runs are of different valves ({', '.join(sorted(valves))})")
    serials = {r.meta.get("serial") or "" for r in runs}
    if len(serials - {""}) > 1:
        raise FitError(f"the runs are of different serial numbers ({', '.join(sorted(serials))})")
    (valve_id,) = valves
    vf = load_valve(valve_id)
    catalogue = from_catalogue(vf)
    measured: dict[str, list[float]] = {}
    sources: dict[str, str] = {}

    def take(key: str, value: float | None, source: str) -> None:
        if value is not None and math.isfinite(value):
            measured.setdefault(key, []).append(float(value))
            sources[key] = source if key not in sources else f"{sources[key]}; {source}"

    for run in runs:
        rid = run.meta["run_id"]
        q_pos = _value(run, "flow", "rated_flow_pos_lpm")
        q_neg = _value(run, "flow", "rated_flow_neg_lpm")
        take("rated_flow_pos", q_pos, f"{rid} flow")
        take("rated_flow_neg", q_neg, f"{rid} flow")
        take("hysteresis_pct", _value(run, "flow", "hysteresis_pct"), f"{rid} flow")
        bias = _value(run, "flow", "null_bias_pct")
        if bias is None:
            bias = _value(run, "pressure", "null_bias_pct")
            take("null_bias_pct", bias, f"{rid} pressure")
        else:
            take("null_bias_pct", bias, f"{rid} flow")
        take("threshold_pct", _value(run, "threshold", "threshold_pct"), f"{rid} threshold")
        leak = run.step("leakage")
        if leak:
            i, _ = leak
            c = run.curves.get(str(i), {})
            u, q = np.asarray(c.get("u", []), float), np.asarray(c.get("tank_flow", []), float)
            ok = np.isfinite(q)
            if ok.sum() > 10:
                u, q = u[ok], q[ok]
                ends = np.abs(u) >= 0.9 * np.abs(u).max()
                take("tank_null", float(np.interp(0.0, u, q)), f"{rid} leakage (at null)")
                take("tank_full", float(np.mean(q[ends])), f"{rid} leakage (at full signal)")
                take("leak_supply", _supply(run, i), f"{rid} leakage (its supply)")
    # several runs of one valve combine: the mean of each figure
    values = {k: float(np.mean(v)) for k, v in measured.items()}
    if "threshold_pct" in values and "hysteresis_pct" in values:
        values["threshold_pct"] = min(values["threshold_pct"], values["hysteresis_pct"])
    derived = {
        k: values.pop(k)
        for k in ("rated_flow_pos", "rated_flow_neg", "tank_null", "tank_full", "leak_supply")
        if k in values
    }
    params = catalogue.replace(**values)
    params, lap_sources = _laps(runs, params)
    sources.update(lap_sources)
    params, more = _flows(params, derived, vf.kind, sources)
    values.update(more)
    steps, bodes = _dynamic_data(runs)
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
    uncertainty.update(_evaluation_uncertainty(runs, params))
    uncertainty.update(_static_uncertainty(measured))
    return Fit(
        valve_id=valve_id,
        params=params,
        uncertainty=uncertainty,
        sources=sources,
        kept=sorted(set(kept)),
        correlations=strong(dyn.correlations),
        residuals=dyn.residuals,
        runs=[r.meta["run_id"] for r in runs],
        serial=next(iter(serials - {""}), ""),
        wall_s=time.monotonic() - t0,
        figures=_figures(runs),
    )


def _figures(runs: list[RunData]) -> dict[str, list[dict[str, float]]]:
    """Step and Bode figures as a catalogue states them, from the latest run that
    measured them; Bode frequencies made non-increasing with amplitude (a valve file's
    rule: velocity saturation only lowers them) where noise put one a hair above."""
    out: dict[str, list[dict[str, float]]] = {}
    for run in runs:
        for _, s in enumerate(run.steps):
            c = s["characteristics"]
            if s["name"] == "step":
                rows = [
                    {
                        "amplitude_pct": float(k.rpartition("_a")[2]),
                        "time_ms": round(v, 3),
                        "to_pct": 90,
                    }
                    for k, v in c.items()
                    if k.startswith("t90_ms_a") and v
                ]
                if rows:
                    out["step_response"] = rows
            if s["name"] == "frequency":
                amps = sorted({float(k.rpartition("_a")[2]) for k in c if k.startswith("f_minus")})
                rows = []
                for a in amps:
                    row: dict[str, float] = {"amplitude_pct": a}
                    for q in ("f_minus3db_hz", "f_minus90deg_hz"):
                        v = c.get(f"{q}_a{a:g}")
                        if v:
                            row[q] = round(v, 3)
                    if len(row) > 1:
                        rows.append(row)
                for q in ("f_minus3db_hz", "f_minus90deg_hz"):
                    top = math.inf
                    for row in rows:
                        if q in row:
                            row[q] = top = min(row[q], top)
                if rows:
                    out["frequency_response"] = rows
    return out


def _flows(
    params: ValveParams, derived: dict[str, float], kind: str, sources: dict[str, str]
) -> tuple[ValveParams, dict[str, float]]:
    """Rated flow and B-side ratio from the rated flows at full signal (the input side
    keeps the spool short of full stroke: :func:`procedures.flow.full_signal_share`);
    internal leakage and pilot flow from the tank flow at null and at full signal (what
    still leaks over the covered lands there: :func:`procedures.leakage.covered_share`;
    a direct-operated valve has no pilot)."""
    from procedures.flow import full_signal_share
    from procedures.leakage import covered_share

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


def _laps(runs: list[RunData], params: ValveParams) -> tuple[ValveParams, dict[str, str]]:
    """The lap per side whose twin flow curve has the measured gain-line intercepts (of
    the latest run with a flow test)."""
    found = [
        (run, i, run.curves.get(str(i), {}).get("gain_lines"))
        for run in runs
        for i, s in enumerate(run.steps)
        if s["name"] == "flow"
    ]
    found = [f for f in found if f[2]]
    if not found:
        return params, {}
    run, i, lines = found[-1]
    bias = params.null_bias_pct
    target = np.array([lines["pos"][1] - bias, -(lines["neg"][1] - bias)])
    supply = _supply(run, i)

    def laps(x: np.ndarray) -> ValveParams:
        return params.replace(overlap_pct={"pa": x[0], "bt": x[0], "pb": x[1], "at": x[1]})

    def residual(x: np.ndarray) -> np.ndarray:
        out = static_characteristics(laps(x).replace(null_bias_pct=0.0), supply)
        if "lines" not in out:
            return np.array([10.0, 10.0])
        return np.array([out["lines"]["pos"][1], -out["lines"]["neg"][1]]) - target

    sol = least_squares(residual, target, bounds=(-49, 99), diff_step=1e-2, xtol=1e-6)
    src = f"{run.meta['run_id']} flow (gain-line intercepts, through the twin's own flow curve)"
    edges = ("overlap_pa_pct", "overlap_bt_pct", "overlap_pb_pct", "overlap_at_pct")
    return laps(sol.x), dict.fromkeys(edges, src)


def _dynamic_data(runs: list[RunData]) -> tuple[list[StepData], list[BodeData]]:
    steps: list[StepData] = []
    bodes: list[BodeData] = []
    for run in runs:
        rsteps = _recipe(run).get("steps") or []
        for i, s in enumerate(run.steps):
            output = (rsteps[i] if i < len(rsteps) else {}).get("output", "spool")
            if output != "spool":
                continue  # the model is the spool's; a flow output carries the meter too
            if s["name"] == "step":
                for f in sorted((run.path / "data").glob(f"{i:02d}-step-*.h5")):
                    if f.name.endswith((".incomplete.h5", ".discarded.h5")):
                        continue
                    with h5py.File(f, "r") as h:
                        cmd = h["command"][()]
                        steps.append(
                            StepData(
                                h["t"][()],
                                cmd,
                                h["spool"][()],
                                float(np.max(np.abs(cmd))),
                                f"{run.meta['run_id']} {f.stem}",
                            )
                        )
            elif s["name"] == "frequency":
                for key, c in run.curves.get(str(i), {}).items():
                    if "f_hz" in c:
                        bodes.append(
                            BodeData(
                                float(key[1:]) / 100,
                                np.asarray(c["f_hz"], float),
                                np.asarray(c["magnitude_db"], float),
                                np.asarray(c["phase_deg"], float),
                                f"{run.meta['run_id']} bode ±{key[1:]} %",
                            )
                        )
    return steps, bodes


def _evaluation_uncertainty(runs: list[RunData], params: ValveParams) -> dict[str, float]:
    """Standard uncertainties the flow evaluation states from its own scatter (gain-line
    regressions, loop width, rated-flow samples), carried to the parameters: the lap's to
    every edge, the rated flow's through the full-signal share."""
    from procedures.flow import full_signal_share

    for run in reversed(runs):
        found = run.step("flow")
        if not found:
            continue
        u = run.curves.get(str(found[0]), {}).get("uncertainty") or {}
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
    return {}


def _static_uncertainty(measured: dict[str, list[float]]) -> dict[str, float]:
    """Standard uncertainty of a static parameter measured in several runs: the spread
    of the runs' values, s/√n. One run alone does not say it (no entry)."""
    return {
        k: float(np.std(v, ddof=1) / math.sqrt(len(v))) for k, v in measured.items() if len(v) > 1
    }


def valve_document(fit: Fit, target_id: str) -> dict[str, Any]:
    """The fitted valve file (docs/architecture.md §4 and §11)."""
    vf = load_valve(fit.valve_id)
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
