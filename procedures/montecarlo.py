"""Validation of a step's GUM uncertainty by the Monte Carlo method (JCGM 101:2008).

The propagation of distributions (JCGM 101 §5.9, §7) through the procedure's own
evaluation: every trial draws each input from its own distribution — each stated
transducer error rectangular within its bounds (:meth:`core.sensors.Accuracy.draw`: the
gain error and the two offsets, each drawn, not its standard uncertainty), fresh white
noise at the record's own level for the repeatability — applies them all at once and
re-evaluates. What the GUM evaluation adds beside the record (the method's stated
uncertainty, a noise bias's correction and its uncertainty) is added to each trial as a
draw of its own distribution (Gaussian, as its standard uncertainty states it).

Adaptive (JCGM 101 §7.9): blocks of ``block`` trials; after each, the standard deviations
of the block values of y, u(y) and the probabilistically symmetric 95.45 % interval's
endpoints (§7.7) give the uncertainties of their averages; the trials stop when twice
each is below the numerical tolerance δ of the GUM u (§7.9.2: u written with ``digits``
significant digits, c·10^l, δ = 10^l/2), or at ``max_trials``. JCGM 101 suggests blocks
of 10⁴; a procedure's evaluation takes milliseconds, so blocks of 10⁴ would take minutes
each, and the default block here is 1000 (the stopping rule is the standard's, on the
averages of however many blocks).

Comparison (JCGM 101 §8): d_low = |y − U − y_low|, d_high = |y + U − y_high|; the GUM
interval is validated when both are at most δ.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.sensors import Accuracy

from .uncertainty import (
    COVERAGE,
    METHOD,
    NOISE_BIAS,
    Evaluations,
    StepUncertainty,
    perturbed_native,
)

log = logging.getLogger(__name__)

#: trials a block (see the module: JCGM 101 §7.9 suggests 10⁴)
BLOCK = 1000
MAX_TRIALS = 100_000
#: significant digits of the GUM u the tolerance is set from (JCGM 101 §7.9.2: 1 or 2)
DIGITS = 1
#: the probabilistically symmetric coverage interval's tail probabilities
TAIL = (1.0 - COVERAGE) / 2


def tolerance(u: float, digits: int = DIGITS) -> float:
    """δ of JCGM 101 §7.9.2: u written as c·10^l with ``digits`` significant digits in c,
    δ = 10^l/2."""
    if not (u > 0 and math.isfinite(u)):
        return math.nan
    exponent = math.floor(math.log10(u)) - (digits - 1)
    return 0.5 * 10.0**exponent


@dataclass(frozen=True)
class _Trials:
    """What every Monte Carlo trial of one step needs (picklable)."""

    step: Evaluations
    errors: Mapping[str, tuple[Accuracy, float]]
    names: tuple[str, ...]

    def run(self, seeds: Sequence[np.random.SeedSequence]) -> np.ndarray:
        """The trials' values, one row a trial, one column a name (NaN: not determined)."""
        from procedures import PROCEDURES

        proc = PROCEDURES[self.step.procedure]
        out = np.full((len(seeds), len(self.names)), math.nan)
        for i, seed in enumerate(seeds):
            g = np.random.default_rng(seed)
            drawn = {c: acc.draw(span, g) for c, (acc, span) in self.errors.items()}
            recs = []
            for r, noise in zip(self.step.recordings, self.step.noise, strict=True):
                data = dict(r.data)
                for c in sorted(data):
                    x = np.asarray(data[c], dtype=float)
                    gain, offset = drawn.get(c, (0.0, 0.0))
                    s = noise.get(c, 0.0)
                    y = x * (1.0 + gain) + offset
                    if s > 0:
                        y = y + g.normal(0.0, s, x.size)
                    data[c] = y
                native = perturbed_native(r.native, drawn, noise, g)
                recs.append(dataclasses.replace(r, data=data, native=native))
            try:
                got = proc.evaluate(recs, self.step.plan, self.step.valve).characteristics
            except Exception:
                log.exception("monte carlo: %s trial failed", self.step.procedure)
                continue
            for j, n in enumerate(self.names):
                v = got.get(n)
                if isinstance(v, int | float) and math.isfinite(v):
                    out[i, j] = float(v)
        return out


def _run(state: _Trials, seeds: Sequence[np.random.SeedSequence]) -> np.ndarray:
    return state.run(seeds)


@dataclass
class Validation:
    """One characteristic's Monte Carlo against its GUM evaluation (JCGM 101 §8)."""

    name: str
    y: float
    gum_U: float
    gum_k: float
    delta: float
    mc_y: float = math.nan
    mc_u: float = math.nan
    mc_low: float = math.nan
    mc_high: float = math.nan
    d_low: float = math.nan
    d_high: float = math.nan
    trials: int = 0
    converged: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def validated(self) -> bool:
        return bool(self.d_low <= self.delta and self.d_high <= self.delta)

    def as_dict(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "characteristic": self.name,
            "value": num(self.y),
            "gum_U": num(self.gum_U),
            "gum_k": num(self.gum_k),
            "gum_low": num(self.y - self.gum_U),
            "gum_high": num(self.y + self.gum_U),
            "mc_y": num(self.mc_y),
            "mc_u": num(self.mc_u),
            "mc_low": num(self.mc_low),
            "mc_high": num(self.mc_high),
            "d_low": num(self.d_low),
            "d_high": num(self.d_high),
            "delta": num(self.delta),
            "validated": self.validated,
            "converged": self.converged,
            "trials": self.trials,
            **({"notes": self.notes} if self.notes else {}),
        }


def validate_step(
    step: Evaluations,
    errors: Mapping[str, tuple[Accuracy, float]],
    values: Mapping[str, float | None],
    gum: StepUncertainty,
    *,
    seed: int = 0,
    block: int = BLOCK,
    max_trials: int = MAX_TRIALS,
    digits: int = DIGITS,
    executor: Executor | None = None,
) -> list[Validation]:
    """The adaptive Monte Carlo of JCGM 101 §7.9 for every characteristic of ``gum``
    stated as value ± U (``values``: the step's evaluation, before any correction), and
    its comparison with the GUM interval (§8)."""
    out: list[Validation] = []
    for n, U in gum.expanded.items():
        v = values.get(n)
        if U is None or v is None or not math.isfinite(v):
            continue
        k = gum.coverage_factor[n]
        y = float(v) + gum.corrections.get(n, 0.0)
        out.append(Validation(n, y, U, k, tolerance(U / k, digits)))
    if not out:
        return out
    names = tuple(r.name for r in out)
    state = _Trials(step, dict(errors), names)
    root = np.random.SeedSequence(seed)
    extra = np.random.default_rng(root.spawn(1)[0])
    # what the GUM adds beside the record: per name, (shift of a trial, its σ)
    shift = np.zeros(len(names))
    sigma = np.zeros(len(names))
    for j, n in enumerate(names):
        b = gum.budget.get(n, {})
        sigma[j] = math.hypot(b.get(METHOD, 0.0), b.get(NOISE_BIAS, 0.0))
        if n in gum.corrections:  # a trial's noise is √2 times the record's: √2·b
            shift[j] = math.sqrt(2.0) * gum.corrections[n]
    values_all: list[np.ndarray] = []
    blocks: list[np.ndarray] = []  # per block: (4, names) — y, u, low, high
    total = 0
    while total < max_trials:
        seeds = root.spawn(block)
        if executor is None:
            got = state.run(seeds)
        else:
            parts = [seeds[i::4] for i in range(4)]
            rows = list(executor.map(_run, [state] * 4, parts))
            got = np.empty((block, len(names)))
            for i, part in enumerate(rows):
                got[i::4] = part
        got = got + shift + sigma * extra.standard_normal(got.shape)
        values_all.append(got)
        total += block
        blocks.append(_summary(got))
        if len(blocks) >= 2:
            sd = np.std(np.array(blocks), axis=0, ddof=1) / math.sqrt(len(blocks))
            deltas = np.array([r.delta for r in out])
            if np.all(2 * sd <= deltas):
                for r in out:
                    r.converged = True
                break
    allv = np.vstack(values_all)
    final = _summary(allv)
    for j, r in enumerate(out):
        r.mc_y, r.mc_u, r.mc_low, r.mc_high = (float(x) for x in final[:, j])
        r.trials = total
        r.d_low = abs(r.y - r.gum_U - r.mc_low)
        r.d_high = abs(r.y + r.gum_U - r.mc_high)
        lost = int(np.sum(~np.isfinite(allv[:, j])))
        if lost:
            r.notes.append(f"{lost} of {total} trials not determined")
        if not r.converged:
            r.notes.append(f"not converged to δ = {r.delta:g} in {total} trials")
    return out


def _summary(v: np.ndarray) -> np.ndarray:
    """Per column: the mean, the standard deviation and the probabilistically symmetric
    95.45 % interval's endpoints (JCGM 101 §7.7), NaNs left out."""
    out = np.full((4, v.shape[1]), math.nan)
    for j in range(v.shape[1]):
        x = v[:, j][np.isfinite(v[:, j])]
        if x.size > 1:
            lo, hi = np.quantile(x, [TAIL, 1.0 - TAIL])
            out[:, j] = (np.mean(x), np.std(x, ddof=1), lo, hi)
    return out
