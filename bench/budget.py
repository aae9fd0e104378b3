"""What a recipe's plan costs before it runs — duration, record size and memory — and
whether it fits: the limits a run must keep and what the device can take (a plan out of
proportion, or one the device cannot play, is refused before anything moves; ``bench
validate`` and ``bench run`` ask the same functions).

Sizes follow the run record: one float64 a sample for the time and for every channel
(:data:`devices.base.CHANNELS`), once in the streamed ``.partial`` file and once in the
HDF5 file it becomes (the partial is removed then, so a record needs the sum of its
acquisitions plus the largest one while it is converted).
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from core.channels import CHANNELS
from core.yamlspec import Problem
from devices.capabilities import Capabilities

if TYPE_CHECKING:  # the recipe and the procedures load when a plan is costed, not at start
    from .recipe import Recipe

#: bytes a sample takes in the record: time and every channel as float64
BYTES_PER_SAMPLE = 8 * (len(CHANNELS) + 1)
#: a run's plan may last at most this long unless ``--max-duration`` says otherwise [s]
DEFAULT_MAX_DURATION_S = 4 * 3600.0
#: one acquisition is held in memory while it runs and is evaluated (and once more while
#: it becomes an HDF5 file): at most this many samples (880 MB at 88 bytes a sample)
MAX_ACQUISITION_SAMPLES = 10_000_000
#: the record must leave this much of the runs folder's disk free
FREE_MARGIN_BYTES = 64 * 1024 * 1024


@dataclass(frozen=True)
class StepCost:
    index: int
    line: int | None
    procedure: str
    duration_s: float
    samples: int
    largest_acquisition_samples: int

    @property
    def record_bytes(self) -> int:
        return self.samples * BYTES_PER_SAMPLE


@dataclass(frozen=True)
class Cost:
    """A plan's acquisition time, samples and record size, per step and in total."""

    steps: list[StepCost]

    @property
    def duration_s(self) -> float:
        return sum(s.duration_s for s in self.steps)

    @property
    def record_bytes(self) -> int:
        largest = max((s.largest_acquisition_samples for s in self.steps), default=0)
        return sum(s.record_bytes for s in self.steps) + largest * BYTES_PER_SAMPLE

    def as_dict(self) -> dict[str, float | int]:
        return {"duration_s": self.duration_s, "record_bytes": self.record_bytes}


def cost(recipe: Recipe) -> Cost:
    """The cost of every step of ``recipe``'s plan."""
    from devices.waveforms import sample_count

    steps = []
    for i, plan in enumerate(recipe.plans()):
        counts = [sample_count(a.duration_s, a.sample_rate_hz) for a in plan.actions]
        line = recipe.steps[i].line
        steps.append(
            StepCost(i, line, plan.procedure, plan.duration_s, sum(counts), max(counts, default=0))
        )
    return Cost(steps)


def human_bytes(n: float) -> str:
    for unit in ("bytes", "kB", "MB", "GB", "TB"):
        if abs(n) < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} TB"


def human_duration(s: float) -> str:
    if not math.isfinite(s):
        return "forever"
    if s < 120:
        return f"{s:.1f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    if s < 3 * 86400:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.3g} days"


def budget_problems(
    recipe: Recipe, runs_root: Path | None = None, max_duration_s: float = DEFAULT_MAX_DURATION_S
) -> list[Problem]:
    """Why ``recipe`` may not run: a plan longer than ``max_duration_s``, an acquisition
    larger than memory allows, or a record that would not fit the free space of
    ``runs_root`` (checked when given). Each problem names the step it comes from."""
    c = cost(recipe)
    out = []
    name = str(recipe.path)
    if c.duration_s > max_duration_s:
        longest = max(c.steps, key=lambda s: s.duration_s)
        out.append(
            Problem(
                name,
                longest.line,
                f"steps[{longest.index}]",
                f"{longest.procedure} plans {human_duration(longest.duration_s)} of acquisition; "
                f"the run would take {human_duration(c.duration_s)}, more than the maximum "
                f"{human_duration(max_duration_s)} (--max-duration-s to allow longer)",
            )
        )
    for s in c.steps:
        if s.largest_acquisition_samples > MAX_ACQUISITION_SAMPLES:
            out.append(
                Problem(
                    name,
                    s.line,
                    f"steps[{s.index}]",
                    f"{s.procedure}: one acquisition of {s.largest_acquisition_samples:,} "
                    f"samples exceeds the {MAX_ACQUISITION_SAMPLES:,} a run holds in memory "
                    "(shorten it or lower its sample rate)",
                )
            )
    if runs_root is not None:
        free = _free_bytes(runs_root)
        if free is not None and c.record_bytes + FREE_MARGIN_BYTES > free:
            biggest = max(c.steps, key=lambda s: s.record_bytes)
            out.append(
                Problem(
                    name,
                    biggest.line,
                    f"steps[{biggest.index}]",
                    f"the record needs {human_bytes(c.record_bytes)} ({biggest.procedure}: "
                    f"{human_bytes(biggest.record_bytes)}); {runs_root} has "
                    f"{human_bytes(free)} free",
                )
            )
    return out


def _free_bytes(path: Path) -> int | None:
    """Free bytes on the disk that holds ``path`` (or its nearest existing parent)."""
    p = Path(path).resolve()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return None


def device_problems(recipe: Recipe, caps: Capabilities) -> list[Problem]:
    """Why the device of ``caps`` cannot play ``recipe``, at each step's line: every
    step's sample rates within the device's (each procedure checking its own and saying
    how to make it fit), then each acquisition against what else the device limits (its
    circuits, its load valve, its buffer)."""
    from procedures import PROCEDURES

    problems = []
    for i, (step, plan) in enumerate(zip(recipe.steps, recipe.plans(), strict=True)):
        proc = PROCEDURES[step.procedure]
        top = caps.max_rate_hz
        found = [m for _, m in proc.check(step.params, recipe.info, top)]
        rates = sorted({a.sample_rate_hz for a in plan.actions if a.sample_rate_hz > top})
        if rates:
            found.append(
                f"{plan.procedure} samples at {rates[-1]:g} Hz; this device samples at most "
                f"{top:g} Hz ({proc.rate_hint(top)})"
            )
        else:
            for action in plan.actions:
                circuit = caps.circuit_problem(action.circuit)
                problem = circuit.reason if circuit else caps.acquisition_problem(action)
                if action.tank_pressure_bar is not None and not caps.tank_pressure:
                    problem = f"the {caps.kind} rig cannot set the tank pressure"
                if problem:
                    found.append(f"{plan.procedure} ({action.label}): {problem}")
                    break
        problems += [Problem(str(recipe.path), step.line, f"steps[{i}]", m) for m in found]
    return problems
