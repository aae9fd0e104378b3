"""The typed result of a run and of each of its steps, as the sequencer builds them;
plain dictionaries only at the output edge (:meth:`RunResult.as_dict`: the ``--json``
document and ``results.json``, docs/architecture.md §8)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .conditions import Condition
from .limits import Check
from .outcome import Outcome

#: what a run that checked nothing is: measured and recorded, but not judged
CHARACTERISED = "characterised"


@dataclass
class StepResult:
    """One step: its characteristics (None: not determined, the reason in ``notes``),
    its checks against the recipe's limits, and its curves for the report."""

    name: str
    procedure: str
    status: Outcome = Outcome.PENDING
    characteristics: dict[str, float | None] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)
    checks: list[Check] = field(default_factory=list)
    curves: dict[str, Any] = field(default_factory=dict)
    #: each characteristic's expanded uncertainty U = k·u_c (same unit; None: not
    #: determined, or stated as an interval), its coverage factor k and effective degrees
    #: of freedom (None: infinite), its budget (the signed contributions c_i·u_i by
    #: input, largest first: k·√Σ c_i·u_i² = U) and, for a result that is not
    #: symmetric, its coverage interval [low, high] (procedures.uncertainty)
    uncertainty: dict[str, float | None] = field(default_factory=dict)
    budget: dict[str, dict[str, float]] = field(default_factory=dict)
    coverage_factor: dict[str, float] = field(default_factory=dict)
    dof: dict[str, float | None] = field(default_factory=dict)
    interval: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: the evaluations the uncertainty took (0: none computed)
    trials: int = 0
    #: the supply, return pressure and oil temperature it was measured at
    conditions: dict[str, Condition] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.procedure,
            "step": self.name,
            "status": self.status,
            "characteristics": self.characteristics,
            "uncertainty": self.uncertainty,
            "uncertainty_budget": self.budget,
            "coverage_factor": self.coverage_factor,
            "dof": self.dof,
            "uncertainty_interval": {k: list(v) for k, v in self.interval.items()},
            "uncertainty_trials": self.trials,
            "conditions": {k: c.as_dict() for k, c in self.conditions.items()},
            "notes": self.notes,
            "checks": [c.as_dict() for c in self.checks],
        }


@dataclass
class RunResult:
    """A run: how it ended (``status``, ``reason``), where its record is, and its steps."""

    run_id: str
    status: Outcome = Outcome.RUNNING
    state: str = "idle"
    reason: str = ""
    record_dir: str = ""
    device: str = ""
    valve: str = ""
    steps: list[StepResult] = field(default_factory=list)
    #: whether a shared results database got the run (``--db`` other than the runs
    #: folder's index): ``{"url", "reached", "reason"}``, set once the run has ended
    database: dict[str, Any] | None = None

    @property
    def checks(self) -> list[Check]:
        return [c for s in self.steps for c in s.checks]

    @property
    def failed_checks(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    @property
    def verdict(self) -> str:
        """The status, except that a run that passed without a single check is
        ``characterised``: nothing was judged."""
        if self.status == Outcome.PASSED and not self.checks:
            return CHARACTERISED
        return str(self.status)

    def as_dict(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "status": self.status,
            "verdict": self.verdict,
            "reason": self.reason,
            "record_dir": self.record_dir,
            "device": self.device,
            "valve": self.valve,
            "procedures": [s.as_dict() for s in self.steps],
            **({} if self.database is None else {"database": self.database}),
        }
