"""Recipes (docs/architecture.md §6): loaded with ``yaml.safe_load`` semantics (and the
limits of :func:`core.yamlspec.load`) and validated completely before anything moves.
Every problem names file, line, key and what is wrong.

```yaml
recipe: 1
name: Flow-signal characteristic
valve: example-servo-40          # catalogue id, or a path relative to this file
rig: {supply_pressure_bar: 70, tank_pressure_bar: 0}
twin: {null_bias_pct: 0.5, faults: [{kind: spool_stuck, at_s: 3}]}
steps:
  - procedure: flow
    ramp_time_s: 20
    limits:
      rated_flow_pos_lpm: {nominal: catalogue, tolerance_pct: 10}
      hysteresis_pct: {max: 1.0}
```
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.channels import DAQ_MAX_RATE_HZ
from core.validate import ParameterError, Range, did_you_mean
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
    value_problem,
)
from devices.faults import Fault, fault_problems
from devices.rig import RigProfile, rig_problems
from procedures import PROCEDURES
from procedures.base import Param, ValveInfo
from twin.valvefile import ValveFile, load_valve, static_params

from .limits import RULES, Limit

TOP = {
    "recipe": Key(
        int,
        True,
        (
            lambda v: (
                None if v == 1 else f"version {v} is not supported; this bench reads recipe: 1"
            ),
        ),
    ),
    "name": Key(str, True),
    "description": Key(str, False),
    "valve": Key(str, False),
    "rig": Key(dict, False),
    "twin": Key(dict, False),
    "conditions": Key(dict, False),
    "decision_rule": Key(
        str,
        False,
        (one_of(*RULES),),
        doc="simple (default), guarded or guarded_binary, for every limit",
    ),
    "steps": Key(list, True),
}
#: the test conditions a certificate states, as the operator or the recipe enters them
CONDITION_KEYS = {
    "fluid": Key(str, False, doc="the test fluid, e.g. 'HLP 46 mineral oil'"),
    "viscosity_mm2_s": Key(NUMBER, False, (number(0, 100_000, low_open=True),)),
    "oil_temp_c": Key(NUMBER, False, (number(-20, 150),)),
    "ambient_temp_c": Key(NUMBER, False, (number(-40, 60),), doc="the room's temperature"),
    "cleanliness": Key(
        str,
        False,
        (
            lambda v: (
                None
                if re.fullmatch(r"(ISO 4406 )?\d{1,2}/\d{1,2}/\d{1,2}", v.strip())
                else f"{v!r}: give the ISO 4406 code, e.g. 17/15/12"
            ),
        ),
    ),
    "notes": Key(str, False),
}
LIMIT = {
    "min": Key((int, float, str), False),
    "max": Key((int, float, str), False),
    "nominal": Key((int, float, str), False),
    "tolerance": Key(NUMBER, False, (number(0),)),
    "tolerance_pct": Key(NUMBER, False, (number(0),)),
    "decision_rule": Key(str, False, (one_of(*RULES),), doc="this limit's own rule"),
}
SUPPLY_RANGE = Range(0, 1000, low_open=True, unit="bar")
STEP_COMMON = {"procedure", "limits", "supply_pressure_bar", "name"}


@dataclass
class Step:
    """One procedure run: its parameters (defaults filled in), limits, supply."""

    procedure: str
    params: dict[str, Any]
    limits: dict[str, Limit]
    supply_pressure_bar: float
    name: str = ""
    #: the line of the step in its recipe file (for problems found in its plan)
    line: int | None = None


@dataclass
class Recipe:
    path: Path
    text: str
    name: str
    valve: ValveFile
    rig: RigProfile
    twin_overrides: dict[str, Any]
    faults: list[Fault]
    steps: list[Step]
    #: the recipe's own ``rig:`` block as written (test conditions, overrides): applied
    #: again on top of a rig file's profile (:func:`bench.rigs.with_rig`)
    rig_block: dict[str, Any] = field(default_factory=dict)
    #: the test conditions the certificate states (fluid, viscosity, temperature,
    #: cleanliness), from the recipe's ``conditions:`` and ``--condition``
    conditions: dict[str, Any] = field(default_factory=dict)
    #: the decision rule of its limits unless a limit states its own (bench.limits.RULES)
    decision_rule: str = "simple"
    info: ValveInfo = field(init=False)

    def __post_init__(self) -> None:
        self.info = ValveInfo.from_catalogue(self.valve)

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def plans(self) -> list[Any]:
        return [
            PROCEDURES[s.procedure].plan(s.params, self.info, s.supply_pressure_bar)
            for s in self.steps
        ]

    @property
    def duration_s(self) -> float:
        return sum(p.duration_s for p in self.plans())


def load_recipe(
    path: str | Path,
    valve_override: str | None = None,
    twin_sets: dict[str, Any] | None = None,
    entered: dict[str, Any] | None = None,
    conditions: dict[str, Any] | None = None,
) -> Recipe:
    """Load and validate a recipe; raises SpecError listing every problem found.
    ``entered``: values the operator measured (``--entered``) for the steps that ask for
    them; ``conditions``: test conditions (``--condition``) over the recipe's."""
    path = Path(path)
    doc = load(path)
    d = doc.data
    problems = check_mapping(doc, (), d, TOP)
    if any(p.key in ("steps", "recipe") or p.key == "" for p in problems) or not isinstance(
        d.get("steps"), list
    ):
        raise SpecError(problems)
    valve = _valve(doc, path, valve_override, problems)
    rig = _rig(doc, problems)
    overrides, faults = _twin(doc, valve, twin_sets or {}, problems)
    steps = []
    if not d["steps"]:
        problems.append(doc.problem(("steps",), "no steps: a recipe needs at least one"))
    supply_default = rig.supply_pressure_bar if rig else 70.0
    for i, raw in enumerate(d["steps"]):
        step = _step(doc, i, raw, valve, supply_default, problems, rig)
        if step:
            steps.append(step)
    _enter(doc, steps, entered, problems)
    rule = d.get("decision_rule", "simple") if d.get("decision_rule") in RULES else "simple"
    for step in steps:  # the recipe's rule where a limit states none of its own
        step.limits = {k: v if v.rule else v.with_rule(rule) for k, v in step.limits.items()}
    conds = _conditions(doc, conditions or {}, problems)
    if problems:
        raise SpecError(problems)
    assert valve is not None and rig is not None
    return Recipe(
        path,
        path.read_text(encoding="utf-8"),
        d["name"],
        valve,
        rig,
        overrides,
        faults,
        steps,
        dict(d.get("rig") or {}),
        conds,
        rule,
    )


def _enter(
    doc: Document, steps: list[Step], entered: dict[str, Any] | None, problems: list[Problem]
) -> None:
    """The operator's entered values into the steps that ask for them (``'entered'``);
    a value none asks for is a problem, and — when values are given at all (a run: None
    only checks a recipe) — one still missing."""
    used: set[str] = set()
    check_missing = entered is not None
    entered = entered or {}
    for step in steps:
        proc = PROCEDURES[step.procedure]
        for key, value in list(step.params.items()):
            if value != "entered":
                continue
            where = Problem(doc.file, step.line, f"--entered {key}", "")
            if key not in entered and not check_missing:
                continue
            if key not in entered:
                problems.append(
                    dataclasses.replace(
                        where,
                        message=f"step {step.name} asks for it: give --entered {key}=VALUE",
                    )
                )
                continue
            bad = value_problem(entered[key], proc.params[key].types, proc.params[key].check, key)
            if bad or entered[key] == "entered":
                problems.append(dataclasses.replace(where, message=bad or "a value, not 'entered'"))
                continue
            step.params[key] = entered[key]
            used.add(key)
    for key in sorted(set(entered) - used):
        problems.append(
            Problem(doc.file, None, f"--entered {key}", "no step of the recipe asks for it")
        )


def _conditions(doc: Document, cli: dict[str, Any], problems: list[Problem]) -> dict[str, Any]:
    """The test conditions: the recipe's ``conditions:`` block, ``--condition`` over it."""
    raw = doc.data.get("conditions") or {}
    found = check_mapping(doc, ("conditions",), raw, CONDITION_KEYS)
    for key, value in cli.items():
        if key not in CONDITION_KEYS:
            found.append(
                Problem(
                    doc.file,
                    None,
                    f"--condition {key}",
                    "unknown condition" + did_you_mean(key, CONDITION_KEYS),
                )
            )
            continue
        spec = CONDITION_KEYS[key]
        bad = value_problem(value, spec.types, spec.checks, key)
        if bad:
            found.append(Problem(doc.file, None, f"--condition {key}", bad))
    problems += found
    return {} if found else {**raw, **cli}


def _valve(
    doc: Document, path: Path, override: str | None, problems: list[Problem]
) -> ValveFile | None:
    ref = override or doc.data.get("valve")
    if not ref:
        problems.append(
            Problem(
                doc.file,
                doc.line(()),
                "valve",
                "missing: give a catalogue id or a path (or --valve)",
            )
        )
        return None
    try:
        return load_valve(ref, relative_to=None if override else path.parent)
    except SpecError as e:
        for p in e.problems:
            if p.key == "valve":  # no such file: point at the recipe's valve key
                problems.append(
                    Problem(
                        doc.file,
                        None if override else doc.line(("valve",)),
                        "--valve" if override else "valve",
                        p.message,
                    )
                )
            else:  # the valve file itself is bad: its own file, line and key
                problems.append(p)
        return None


def _rig(doc: Document, problems: list[Problem]) -> RigProfile | None:
    raw = doc.data.get("rig", {})
    found = rig_problems(doc, ("rig",), raw)
    problems += found
    if found:
        return None
    return RigProfile().with_overrides(raw)


def _twin(
    doc: Document, valve: ValveFile | None, sets: dict[str, Any], problems: list[Problem]
) -> tuple[dict[str, Any], list[Fault]]:
    raw = dict(doc.data.get("twin", {}) or {})
    if not isinstance(doc.data.get("twin", {}), dict):
        problems.append(doc.problem(("twin",), "must be a mapping"))
        return {}, []
    faults_raw = raw.pop("faults", [])
    faults = []
    if not isinstance(faults_raw, list):
        problems.append(doc.problem(("twin", "faults"), "must be a list"))
        faults_raw = []
    for i, fr in enumerate(faults_raw):
        found = fault_problems(doc, ("twin", "faults", i), fr)
        if not found:
            faults.append(Fault.from_dict(fr))
        problems += found
    overrides = {**raw, **sets}
    if overrides and valve is not None:
        try:  # against the valve's own static figures (hysteresis bounds the threshold...)
            static_params(valve).replace(**overrides)
        except ParameterError as e:
            in_recipe = e.key.split(".")[0] in raw or e.key.startswith("overlap")
            where = ("twin", e.key.split(".")[0]) if in_recipe else ()
            key = f"twin.{e.key}" if in_recipe else f"--twin-set {e.key}"
            problems.append(Problem(doc.file, doc.line(where), key, str(e).split(": ", 1)[1]))
    return overrides, faults


def _check_param(doc: Document, path: tuple, value: Any, spec: Param) -> list[Problem]:
    msg = value_problem(value, spec.types, spec.check, str(path[-1]))
    return [doc.problem(path, msg)] if msg else []


def _step(
    doc: Document,
    i: int,
    raw: Any,
    valve: ValveFile | None,
    supply_default: float,
    problems: list[Problem],
    rig: RigProfile | None = None,
) -> Step | None:
    path = ("steps", i)
    if not isinstance(raw, dict):
        problems.append(doc.problem(path, f"a step must be a mapping, got {raw!r}"))
        return None
    name = raw.get("procedure")
    if name is None:
        problems.append(
            Problem(doc.file, doc.line(path), f"steps[{i}].procedure", "missing required key")
        )
        return None
    if name not in PROCEDURES:
        problems.append(
            doc.problem(
                (*path, "procedure"),
                f"unknown procedure {name!r}" + did_you_mean(name, PROCEDURES, "procedures"),
            )
        )
        return None
    proc = PROCEDURES[name]
    start = len(problems)
    params = {}
    for key, value in raw.items():
        if key in STEP_COMMON:
            continue
        if key not in proc.params:
            allowed = [*proc.params, *sorted(STEP_COMMON)]
            problems.append(
                doc.problem(
                    (*path, key), f"unknown key for procedure {name}" + did_you_mean(key, allowed)
                )
            )
            continue
        found = _check_param(doc, (*path, key), value, proc.params[key])
        problems += found
        if not found:  # a bad value is reported; its default stands in to check the limits
            params[key] = value
    supply = raw.get("supply_pressure_bar", supply_default)
    bad = value_problem(supply, NUMBER, SUPPLY_RANGE, "supply_pressure_bar")
    if bad:
        problems.append(doc.problem((*path, "supply_pressure_bar"), bad))
        supply = supply_default
    if valve is not None and supply > valve.max_pressure_bar:
        where = (
            (*path, "supply_pressure_bar")
            if "supply_pressure_bar" in raw
            else ("rig", "supply_pressure_bar")
        )
        problems.append(
            doc.problem(
                where,
                f"supply {supply:g} bar exceeds the valve's "
                f"max_pressure_bar {valve.max_pressure_bar:g}",
            )
        )
    full = proc.resolve(params, float(supply))
    info = ValveInfo.from_catalogue(valve) if valve is not None else ValveInfo()
    if len(problems) == start:
        issues = proc.check(full, info, DAQ_MAX_RATE_HZ)
        issues += proc.rig_problems(full, rig) if rig is not None else []
        for key, msg in issues:
            problems.append(doc.problem((*path, key), msg))
    limits = _limits(doc, path, raw.get("limits", {}), proc, full, info, float(supply), problems)
    if len(problems) > start:
        return None
    return Step(name, full, limits, float(supply), str(raw.get("name", name)), doc.line(path))


def _limits(
    doc: Document,
    path: tuple,
    raw: Any,
    proc: Any,
    params: dict[str, Any],
    info: ValveInfo,
    supply: float,
    problems: list[Problem],
) -> dict[str, Limit]:
    produced = proc.characteristic_names(params)
    lpath = (*path, "limits")
    if not isinstance(raw, dict):
        problems.append(doc.problem(lpath, "must be a mapping of characteristic: limit"))
        return {}
    out = {}
    for name, spec in raw.items():
        kpath = (*lpath, name)
        if name not in produced:
            problems.append(
                doc.problem(
                    kpath,
                    "the procedure does not produce this characteristic"
                    + did_you_mean(name, produced, "it produces"),
                )
            )
            continue
        found = check_mapping(doc, kpath, spec, LIMIT, "min/max/nominal/tolerance")
        if found:
            problems += found
            continue
        values = {}
        for k in ("min", "max", "nominal"):
            if k not in spec:
                continue
            v = spec[k]
            if isinstance(v, str):
                if v != "catalogue":
                    problems.append(
                        doc.problem((*kpath, k), f"{v!r}: give a number or 'catalogue'")
                    )
                    continue
                v = proc.catalogue_figure(name, info, supply) if info.figures else None
                if v is None:
                    problems.append(
                        doc.problem(
                            (*kpath, k), f"the catalogue of the valve gives no figure for {name}"
                        )
                    )
                    continue
            values[k] = float(v)
        if "nominal" in spec:
            if ("tolerance" in spec) == ("tolerance_pct" in spec):
                problems.append(
                    doc.problem(kpath, "nominal needs exactly one of tolerance or tolerance_pct")
                )
                continue
            if "min" in spec or "max" in spec:
                problems.append(doc.problem(kpath, "give nominal ± tolerance or min/max, not both"))
                continue
            if "nominal" in values:
                out[name] = Limit.nominal_with(
                    values["nominal"], spec.get("tolerance"), spec.get("tolerance_pct")
                ).with_rule(spec.get("decision_rule", ""))
            continue
        if "tolerance" in spec or "tolerance_pct" in spec:
            problems.append(doc.problem(kpath, "a tolerance needs a nominal"))
            continue
        if not set(spec) - {"decision_rule"}:
            problems.append(doc.problem(kpath, "empty limit: give min, max or nominal"))
            continue
        if "min" in values and "max" in values and values["min"] > values["max"]:
            problems.append(
                doc.problem(
                    (*kpath, "min"), f"min {values['min']:g} is above max {values['max']:g}"
                )
            )
            continue
        if len(values) == sum(k in spec for k in ("min", "max")):
            out[name] = Limit(
                values.get("min"), values.get("max"), rule=spec.get("decision_rule", "")
            )
    return out


def is_recipe(path: Path) -> bool:
    """Whether ``path`` is a recipe file — a YAML file whose top level names its format
    (``recipe: 1``), as other YAML files beside recipes (``recipes/parts.yaml``) do not."""
    if path.suffix not in (".yaml", ".yml") or not path.is_file():
        return False
    try:
        head = path.read_text(encoding="utf-8")[:4000]
    except (OSError, UnicodeDecodeError):
        return False
    return any(line.startswith("recipe:") for line in head.splitlines())
