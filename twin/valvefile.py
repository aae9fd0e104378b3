"""Valve catalogue files (docs/architecture.md §4): their schema, loading with every
problem at its file, line and key, and the figures that map one-to-one onto twin
parameters.

A catalogue file holds only what a manufacturer publishes; a figure the source lacks is
given under ``assumed:`` with the same key, so it is never presented as catalogue data.
:mod:`twin.catalogue` derives the twin's parameters from a loaded file.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.signals import signal_problems
from core.validate import ParameterError
from core.yamlspec import (
    NUMBER,
    Document,
    Key,
    Problem,
    SpecError,
    check_mapping,
    load,
    number,
    one_of,
    raise_if,
)

from .params import ValveParams

VALVES_DIR = Path(
    os.environ.get("BENCH_VALVES", Path(__file__).resolve().parents[1] / "recipes" / "valves")
)

STEP_KEYS = {
    "amplitude_pct": Key(NUMBER, True, (number(0, 100, low_open=True),)),
    "time_ms": Key(NUMBER, True, (number(0, 10000, low_open=True),)),
    "to_pct": Key(NUMBER, False, (number(0, 100, low_open=True),)),
}
BODE_KEYS = {
    "amplitude_pct": Key(NUMBER, True, (number(0, 100, low_open=True),)),
    "f_minus3db_hz": Key(NUMBER, False, (number(0, 1000, low_open=True),)),
    "f_minus90deg_hz": Key(NUMBER, False, (number(0, 1000, low_open=True),)),
}


def _pct_range(x: Any) -> str | None:
    """[low, high] in % (a supply range a catalogue states for a figure)."""
    if (
        len(x) != 2
        or not all(isinstance(v, NUMBER) and not isinstance(v, bool) for v in x)
        or not 0 <= x[0] < x[1] <= 200
    ):
        return f"must be [low, high] with 0 ≤ low < high ≤ 200 %, got {x!r}"
    return None


FIGURE_KEYS = {
    "rated_flow_lpm": Key(NUMBER, False, (number(0, 10000, low_open=True),)),
    "rated_dp_bar": Key(NUMBER, False, (number(0, 1000, low_open=True),)),
    "max_pressure_bar": Key(NUMBER, False, (number(0, 2000, low_open=True),)),
    "overlap_pct": Key((int, float, dict), False),
    "flow_curve": Key((str, list), False),
    "hysteresis_pct": Key(NUMBER, False, (number(0, 20),)),
    "threshold_pct": Key(NUMBER, False, (number(0, 20),)),
    "leakage_lpm": Key(NUMBER, False, (number(0, 1000),)),
    "leakage_at_bar": Key(NUMBER, False, (number(0, 1000, low_open=True),)),
    "pilot_flow_lpm": Key(NUMBER, False, (number(0, 1000),)),
    "step_response": Key(list, False),
    "frequency_response": Key(list, False),
    "null_shift_pct": Key(
        NUMBER, False, (number(0, 20),), doc="null shift over null_shift_range_pct, % of signal"
    ),
    "null_shift_range_pct": Key(
        list, False, (_pct_range,), doc="the null shift's supply range, % of the nominal supply"
    ),
    "coil_resistance_ohm": Key(NUMBER, False, (number(0, 1e6, low_open=True, unit="Ω"),)),
}
TOP_KEYS = {
    "id": Key(str, True),
    "manufacturer": Key(str, True),
    "model": Key(str, True),
    "source": Key(str, True),
    "kind": Key(str, True, (one_of("two-stage", "direct-operated"),)),
    "signal": Key(dict, True),
    "spool_signal": Key(dict, False, doc="spool-position feedback output, if the valve has one"),
    "notes": Key(str, False),
    "assumed": Key(dict, False),
    "twin": Key(dict, False, doc="twin parameters (§5) that take precedence over the figures"),
    "fit": Key(dict, False, doc="how a fitted valve file's twin block was found"),
    **FIGURE_KEYS,
}
REQUIRED_FIGURES = ("rated_flow_lpm", "rated_dp_bar", "max_pressure_bar")
#: The one reading of a catalogue's step figure: "0–100 % stroke, 6.5 ms" names a step
#: from 0 to 100 % of stroke, and its time is read where the response reaches 90 % of the
#: step (``to_pct: 90``), the percentage data sheets state (IEC 60050-351 leaves it open); a
#: reading at (nearly) 100 % is refused: a response that does not overshoot reaches it
#: only asymptotically, and for a second-order spool the two differ by a large factor.
STEP_READ_MAX_PCT = 95.0

#: stated defaults for figures neither the file nor its ``assumed:`` gives (with a warning)
DEFAULTS: dict[str, Any] = {
    "overlap_pct": 0.0,
    "flow_curve": "linear",
    "hysteresis_pct": 0.0,
    "threshold_pct": 0.0,
    "leakage_lpm": 0.0,
    "leakage_at_bar": 100.0,
}
#: pilot flow default: 0 for direct-operated valves; two-stage valves must state theirs
PILOT_DEFAULT = {"direct-operated": 0.0, "two-stage": 0.5}


@dataclass(frozen=True)
class StepFigure:
    amplitude_pct: float
    time_ms: float
    to_pct: float = 90.0


@dataclass(frozen=True)
class BodeFigure:
    amplitude_pct: float
    f_minus3db_hz: float | None = None
    f_minus90deg_hz: float | None = None


@dataclass
class ValveFile:
    """A validated catalogue file. ``figures`` merges the catalogue's own figures with the
    ``assumed:`` ones; ``assumed_keys`` says which are which."""

    id: str
    path: Path
    manufacturer: str
    model: str
    source: str
    kind: str
    signal: dict[str, Any]
    spool_signal: dict[str, Any] | None
    figures: dict[str, Any]
    assumed_keys: frozenset[str]
    defaulted_keys: frozenset[str] = field(default_factory=frozenset)
    text_hash: str = ""
    #: twin parameters (docs/architecture.md §5) that take precedence over the figures
    twin: dict[str, Any] = field(default_factory=dict)
    #: a fitted file's record of the fit (uncertainties, residuals, source runs)
    fit: dict[str, Any] = field(default_factory=dict)

    @property
    def rated_flow_lpm(self) -> float:
        return float(self.figures["rated_flow_lpm"])

    @property
    def max_pressure_bar(self) -> float:
        return float(self.figures["max_pressure_bar"])

    @property
    def step_figures(self) -> list[StepFigure]:
        return [StepFigure(**s) for s in self.figures.get("step_response", [])]

    @property
    def bode_figures(self) -> list[BodeFigure]:
        return sorted(
            (BodeFigure(**b) for b in self.figures.get("frequency_response", [])),
            key=lambda b: b.amplitude_pct,
        )


def valve_path(valve: str | Path, relative_to: Path | None = None) -> Path:
    """A catalogue id (``recipes/valves/<id>.yaml``) or a path (relative to a recipe)."""
    p = Path(valve)
    if p.suffix in (".yaml", ".yml") or len(p.parts) > 1:
        return (relative_to / p) if relative_to and not p.is_absolute() else p
    return VALVES_DIR / f"{valve}.yaml"


def list_valves(directory: Path | None = None) -> list[Path]:
    return sorted((directory or VALVES_DIR).glob("*.yaml"))


def load_valve(valve: str | Path, relative_to: Path | None = None) -> ValveFile:
    """Load and validate a catalogue file; SpecError names file, line and key."""
    path = valve_path(valve, relative_to)
    if not path.exists():
        known = ", ".join(p.stem for p in list_valves()) or "none"
        raise SpecError(
            [
                Problem(
                    str(path),
                    None,
                    "valve",
                    f"no catalogue file for {str(valve)!r} (known ids: {known})",
                )
            ]
        )
    doc = load(path)
    raise_if(_problems(doc, path))
    d = doc.data
    assumed = d.get("assumed", {})
    figures = {k: d[k] for k in FIGURE_KEYS if k in d}
    for k, v in assumed.items():
        figures.setdefault(k, v)
    defaulted = set()
    for k, v in DEFAULTS.items():
        if k not in figures:
            figures[k] = v
            defaulted.add(k)
    if "pilot_flow_lpm" not in figures:
        figures["pilot_flow_lpm"] = PILOT_DEFAULT[d["kind"]]
        if d["kind"] == "two-stage":
            defaulted.add("pilot_flow_lpm")
    for k in sorted(defaulted):
        warnings.warn(
            f"{path}: {k} not given; using the stated default {figures[k]!r}", stacklevel=2
        )
    return ValveFile(
        id=d["id"],
        path=path,
        manufacturer=d["manufacturer"],
        model=d["model"],
        source=d["source"],
        kind=d["kind"],
        signal=d["signal"],
        spool_signal=d.get("spool_signal"),
        figures=figures,
        assumed_keys=frozenset(assumed),
        defaulted_keys=frozenset(defaulted),
        text_hash=hashlib.sha256(path.read_bytes()).hexdigest(),
        twin=dict(d.get("twin") or {}),
        fit=dict(d.get("fit") or {}),
    )


def _problems(doc: Document, path: Path) -> list[Problem]:
    d = doc.data
    problems = check_mapping(doc, (), d, TOP_KEYS)
    if problems:
        return problems
    if d["id"] != path.stem:
        problems.append(doc.problem(("id",), f"{d['id']!r} must equal the file name {path.stem!r}"))
    for key in ("signal", "spool_signal"):
        if key in d:
            problems += signal_problems(doc, (key,), d[key])
    assumed = d.get("assumed", {})
    problems += check_mapping(doc, ("assumed",), assumed, FIGURE_KEYS)
    for src, base in ((d, ()), (assumed, ("assumed",))):
        for k in src:
            if k in FIGURE_KEYS and k in assumed and base == ():
                problems.append(
                    doc.problem(("assumed", k), "given both as catalogue data and as assumed")
                )
        for i, s in enumerate(src.get("step_response", []) or []):
            spath = (*base, "step_response", i)
            found = check_mapping(doc, spath, s, STEP_KEYS)
            problems += found
            if not found and s.get("to_pct", 90.0) > STEP_READ_MAX_PCT:
                problems.append(
                    doc.problem(
                        (*spath, "to_pct"),
                        f"{s['to_pct']:g} %: a step response reaches 100 % only "
                        "asymptotically; a catalogue's '0–100 % stroke' time names the step "
                        "and is read at 90 % of it (to_pct: 90)",
                    )
                )
        for i, b in enumerate(src.get("frequency_response", []) or []):
            problems += check_mapping(doc, (*base, "frequency_response", i), b, BODE_KEYS)
            if isinstance(b, dict) and not ({"f_minus3db_hz", "f_minus90deg_hz"} & set(b)):
                problems.append(
                    doc.problem(
                        (*base, "frequency_response", i), "needs f_minus3db_hz or f_minus90deg_hz"
                    )
                )
        curve = src.get("flow_curve")
        if isinstance(curve, str) and curve != "linear":
            problems.append(
                doc.problem(
                    (*base, "flow_curve"), "must be 'linear' or a list of [signal_pct, flow_pct]"
                )
            )
    for k in REQUIRED_FIGURES:
        if k not in d and k not in assumed:
            problems.append(Problem(doc.file, doc.line(()), k, "missing required key"))
    if problems:
        return problems
    if d.get("twin"):
        try:
            ValveParams().replace(**{k: v for k, v in d["twin"].items()})
        except ParameterError as e:
            problems.append(doc.problem(("twin", e.key.split(".")[0]), str(e).split(": ", 1)[1]))
        except TypeError as e:
            problems.append(doc.problem(("twin",), str(e)))
    try:
        figures_params(d | {k: v for k, v in assumed.items() if k not in d}, d["kind"])
    except ParameterError as e:
        key = "overlap_pct" if e.key.startswith("overlap") else e.key
        where = ("assumed", key) if key in assumed else (key,)
        problems.append(doc.problem(where, str(e).split(": ", 1)[1]))
    return problems


def static_params(vf: ValveFile) -> ValveParams:
    """The twin parameters a loaded catalogue file fixes without fitting (all but the
    spool dynamics, which keep their defaults): cheap, for validating overrides."""
    return figures_params(vf.figures, vf.kind)


def figures_params(f: dict[str, Any], kind: str) -> ValveParams:
    """The catalogue figures that map one-to-one onto twin parameters (lap, hysteresis,
    threshold, leakage, pilot flow, rated flow, flow curve); dynamics at defaults."""
    curve = f.get("flow_curve", "linear")
    values = dict(
        rated_flow_lpm=f["rated_flow_lpm"],
        rated_dp_bar=f["rated_dp_bar"],
        hysteresis_pct=f.get("hysteresis_pct", 0.0),
        threshold_pct=f.get("threshold_pct", 0.0),
        leakage_lpm=f.get("leakage_lpm", 0.0),
        leakage_at_bar=f.get("leakage_at_bar", 100.0),
        pilot_flow_lpm=f.get("pilot_flow_lpm", PILOT_DEFAULT[kind]),
        flow_curve=() if curve == "linear" else tuple(tuple(p) for p in curve),
    )
    return ValveParams().replace(**values, overlap_pct=f.get("overlap_pct", 0.0))
