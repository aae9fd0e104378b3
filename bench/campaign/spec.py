"""The campaign file: checked completely (file, line, key) before any member runs, and
the members it defines, each drawn reproducibly from ``(seed, member)``.

```yaml
campaign: 1
name: Hysteresis limit on worn valves
recipe: ../recipes/flow.yaml     # relative to this file
count: 200
seed: 7
vary:
  hysteresis_pct: {uniform: [0.2, 1.6]}
  null_bias_pct: {normal: [0.0, 0.3]}            # mean, standard deviation
  natural_frequency_hz: {normal_rel: [1.0, 0.05]} # relative to the valve's own value
  overlap_pct: {choice: [0, 1, 2]}
faults:
  - {share: 0.05, kind: sensor_dropout, channel: flow, at_s: 1.0}
```
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.validate import FINITE, Range, did_you_mean
from core.yamlspec import (
    NUMBER,
    Document,
    Key,
    Problem,
    SpecError,
    check_mapping,
    load,
    value_problem,
)
from devices.faults import Fault, fault_problems
from twin.params import ValveParams

from ..recipe import Recipe, load_recipe

#: members a campaign may have (a campaign of 10⁶ members is a cluster's week)
MAX_COUNT = 1_000_000
TOP = {
    "campaign": Key(
        int, True, (lambda v: None if v == 1 else f"version {v} is not supported; use campaign: 1",)
    ),
    "name": Key(str, True),
    "description": Key(str, False),
    "recipe": Key(str, True),
    "count": Key(int, True, (Range(1, MAX_COUNT, integer=True),)),
    "seed": Key(int, True, (Range(0, 2**63 - 1, integer=True),)),
    "vary": Key(dict, False),
    "faults": Key(list, False),
    "transducer_errors": Key(
        bool, False, doc="draw each transducer's systematic errors within its accuracy"
    ),
}
DISTRIBUTIONS = ("uniform", "normal", "normal_rel", "choice")
#: the twin parameters a campaign may vary (docs/architecture.md §5)
VARIABLE = tuple(
    sorted(
        {f.name for f in dataclasses.fields(ValveParams)}
        - {"flow_curve", "transition_pressure_bar"}
        - {f"overlap_{e}_pct" for e in ("pa", "at", "pb", "bt")}
        | {"overlap_pct"}
    )
)
SHARE = {"share": Key(NUMBER, True, (Range(0, 1, low_open=True),))}


@dataclass(frozen=True)
class Distribution:
    """How one parameter is drawn: ``uniform [a, b]``, ``normal [mean, sd]``,
    ``normal_rel [mean, sd]`` (× the valve's own value), ``choice [v, ...]``."""

    kind: str
    args: tuple[float, ...]

    def draw(self, rng: np.random.Generator, base: float) -> float:
        a = self.args
        if self.kind == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if self.kind == "normal":
            return float(rng.normal(a[0], a[1]))
        if self.kind == "normal_rel":
            return float(base * rng.normal(a[0], a[1]))
        return float(a[int(rng.integers(len(a)))])

    def describe(self) -> dict[str, list[float]]:
        return {self.kind: list(self.args)}


@dataclass(frozen=True)
class FaultSpec:
    share: float
    fault: Fault


@dataclass(frozen=True)
class Member:
    """One member: its index, the drawn overrides, its faults and its noise seed."""

    index: int
    overrides: dict[str, float]
    faults: tuple[Fault, ...]
    noise_seed: int
    #: each transducer's drawn systematic error (gain, offset [unit]; ``command``: the
    #: command output's), with ``transducer_errors: true``
    errors: dict[str, tuple[float, float]] = field(default_factory=dict)


@dataclass
class Campaign:
    path: Path
    text: str
    name: str
    recipe: Recipe
    count: int
    seed: int
    vary: dict[str, Distribution]
    faults: list[FaultSpec] = field(default_factory=list)
    transducer_errors: bool = False

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def member(self, index: int, base: ValveParams) -> Member:
        """Member ``index``, drawn from ``(seed, index)`` alone: the same on any worker
        count and in any order. ``base``: the twin the draws vary (``normal_rel``)."""
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, index]))
        overrides = {}
        for key, dist in self.vary.items():
            current = getattr(base, "overlap_pa_pct" if key == "overlap_pct" else key)
            overrides[key] = dist.draw(rng, float(current))
        faults = tuple(f.fault for f in self.faults if rng.random() < f.share)
        noise = int(np.random.SeedSequence([self.seed, index, 1]).generate_state(1)[0])
        errors = {}
        if self.transducer_errors:  # a stream of their own: adding them moves no other draw
            erng = np.random.default_rng(np.random.SeedSequence([self.seed, index, 2]))
            rig = self.recipe.rig
            for s in rig.transducers:
                if s.accuracy is not None and s.accuracy.stated:
                    errors[s.name] = transducer_error(
                        s.accuracy.pct_reading, s.accuracy.pct_fs, s.accuracy.offset, s.span, erng
                    )
        return Member(index, overrides, faults, noise, errors)


def transducer_error(
    pct_reading: float, pct_fs: float, offset: float, span: float, rng: np.random.Generator
) -> tuple[float, float]:
    """One member's systematic errors of a transducer, (gain, offset [unit]) with the
    reading ``x·(1 + gain) + offset``: uniform within its stated accuracy — the gain within
    ± ``pct_reading`` % of the reading, the offset within ± ``pct_fs`` % of ``span`` plus
    ± ``offset``. The campaign's own code, on purpose: the truth a campaign checks the
    stated uncertainty against must not be drawn by the code that states it
    (procedures.uncertainty, procedures.montecarlo, core.sensors.Accuracy.draw)."""
    lo_hi = np.array([pct_reading / 100, pct_fs / 100 * span, offset])
    u = rng.uniform(-lo_hi, lo_hi)  # one draw per bound, each its own rectangle
    return float(u[0]), float(u[1] + u[2])


def load_campaign(path: str | Path) -> Campaign:
    """Load and check a campaign file and its recipe; SpecError lists every problem."""
    path = Path(path)
    doc = load(path)
    d = doc.data
    problems = check_mapping(doc, (), d, TOP)
    recipe = None
    if isinstance(d.get("recipe"), str):
        rpath = (path.parent / d["recipe"]).resolve()
        try:
            recipe = load_recipe(rpath)
        except SpecError as e:
            problems += e.problems
    vary = _vary(doc, d.get("vary", {}), problems) if isinstance(d.get("vary", {}), dict) else {}
    faults = []
    for i, raw in enumerate(d.get("faults", []) if isinstance(d.get("faults", []), list) else []):
        found = fault_problems(doc, ("faults", i), raw, SHARE)
        problems += found
        if not found:
            faults.append(
                FaultSpec(
                    float(raw["share"]),
                    Fault.from_dict({k: v for k, v in raw.items() if k != "share"}),
                )
            )
    if recipe is not None and not any(s.limits for s in recipe.steps):
        problems.append(
            doc.problem(("recipe",), "the recipe checks nothing: give its steps limits")
        )
    if problems:
        raise SpecError(problems)
    assert recipe is not None
    return Campaign(
        path,
        path.read_text(encoding="utf-8"),
        d["name"],
        recipe,
        d["count"],
        d["seed"],
        vary,
        faults,
        bool(d.get("transducer_errors", False)),
    )


def _vary(doc: Document, raw: dict[str, Any], problems: list[Problem]) -> dict[str, Distribution]:
    out = {}
    for key, spec in raw.items():
        kpath = ("vary", key)
        if key not in VARIABLE:
            problems.append(
                doc.problem(
                    kpath, "not a twin parameter" + did_you_mean(key, VARIABLE, "parameters")
                )
            )
            continue
        if not isinstance(spec, dict) or len(spec) != 1:
            problems.append(
                doc.problem(kpath, f"give one distribution: {', '.join(DISTRIBUTIONS)}")
            )
            continue
        ((kind, args),) = spec.items()
        dpath = (*kpath, kind)
        if kind not in DISTRIBUTIONS:
            problems.append(
                doc.problem(
                    dpath, "not a distribution" + did_you_mean(kind, DISTRIBUTIONS, "distributions")
                )
            )
            continue
        if not isinstance(args, list) or not args:
            problems.append(doc.problem(dpath, "must be a list of numbers"))
            continue
        bad = [value_problem(a, NUMBER, FINITE) for a in args]
        if any(bad):
            problems += [doc.problem((*dpath, i), b) for i, b in enumerate(bad) if b]
            continue
        msg = None
        if kind == "uniform" and not (len(args) == 2 and args[0] < args[1]):
            msg = "uniform needs [low, high] with low below high"
        elif kind in ("normal", "normal_rel") and not (len(args) == 2 and args[1] > 0):
            msg = f"{kind} needs [mean, standard deviation] with a positive deviation"
        elif kind == "normal_rel" and not args[0] > 0:
            msg = "normal_rel's mean is a factor on the valve's value: it must be positive"
        if msg:
            problems.append(doc.problem(dpath, msg))
            continue
        out[key] = Distribution(kind, tuple(float(a) for a in args))
    return out
