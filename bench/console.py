"""The plain console view of a run (rich): progress with ETA per step and overall, live
key values, and the checks table at the end. Used for ``--no-ui`` and pipes."""

from __future__ import annotations

import time
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeRemainingColumn
from rich.table import Column
from rich.text import Text

from procedures import PROCEDURES

from .events import (
    AcquisitionDiscarded,
    AcquisitionDone,
    AcquisitionStarted,
    ChunkAcquired,
    Handlers,
    InterlockTripped,
    OperatorRequest,
    RunFinished,
    RunStarted,
    StepDone,
    handles,
)
from .limits import Limit, value_with_u
from .outcome import Outcome
from .tables import Col, Fitted, fitted


def checks_table(result: dict[str, Any], failed_only: bool = False) -> Fitted:
    """The checks of a run's result (``--json`` shape): each with its readable name, unit,
    value ± U at its resolution, limit and decision, as the report states them; a table
    where it fits the console, else one block per check (print it with ``crop=False``)."""
    columns = [
        Col("procedure"),
        Col("characteristic", wrap=True),
        Col("value", justify="right", wrap=True),
        Col("unit"),
        Col("limit", wrap=True),
        Col("result"),
    ]
    rows: list[list[str | Text]] = []
    for p in result["procedures"]:
        proc = PROCEDURES.get(p["name"])
        for c in p["checks"]:
            if failed_only and c["passed"]:
                continue
            d = proc.describe(c["name"]) if proc else None
            res = d.resolution if d else None
            decision = c.get("decision") or ("pass" if c["passed"] else "fail")
            ok = Text("pass", "green") if c["passed"] else Text(decision.upper(), "bold red")
            limit = Limit(c.get("min"), c.get("max"), c.get("nominal"))
            rows.append(
                [
                    p["name"],
                    d.title if d else c["name"],
                    value_with_u(
                        c["value"],
                        c.get("uncertainty"),
                        res,
                        c.get("coverage_factor"),
                        c.get("uncertainty_interval"),
                    ),
                    d.unit if d else "",
                    limit_text(limit, res, c.get("limit")),
                    ok,
                ]
            )
    return fitted(columns, rows, "Failed checks" if failed_only else "Checks")


def limit_text(limit: Limit, resolution: float | None, given: str | None = None) -> str:
    """A limit at the characteristic's resolution (``≤ 1.00``, ``36.00 … 44.00``); the
    recipe's own wording (``40 ± 10 %``) where it was a tolerance."""
    if limit.nominal is not None and given:
        return given
    lo, hi = limit.min, limit.max
    if lo is not None and hi is not None:
        return f"{value_with_u(lo, None, resolution)} … {value_with_u(hi, None, resolution)}"
    if lo is not None:
        return f"≥ {value_with_u(lo, None, resolution)}"
    if hi is not None:
        return f"≤ {value_with_u(hi, None, resolution)}"
    return "any"


class ConsoleView(Handlers):
    """A listener that draws progress on ``console`` (stderr when stdout is JSON)."""

    critical = False

    def __init__(self, console: Console) -> None:
        self.console = console
        # the step's name whole (never an ellipsis); the bar takes what is left, and the
        # live values fold onto a second line where the width is short
        self.progress = Progress(
            TextColumn("{task.description}", table_column=Column(no_wrap=True)),
            BarColumn(bar_width=None, table_column=Column(ratio=1, min_width=5)),
            TextColumn("{task.percentage:>3.0f}%", table_column=Column(no_wrap=True)),
            TimeRemainingColumn(table_column=Column(no_wrap=True)),
            TextColumn("{task.fields[live]}", table_column=Column(no_wrap=True)),
            console=console,
            transient=False,
            expand=True,
        )
        self.overall: TaskID | None = None
        self.steps: list[Any] = []
        self.done_s = 0.0
        self._acq: dict[str, Any] = {}
        self._last = 0.0

    @handles(RunStarted)
    def _started(self, e: RunStarted) -> None:
        plans = e.plans
        total = sum(p["duration_s"] for p in plans)
        self.progress.start()
        self.overall = self.progress.add_task(f"[bold]{escape(e.recipe)}", total=total, live="")
        self.steps = [
            self.progress.add_task(
                f"  {i + 1}. {escape(p['procedure'])}", total=max(p["duration_s"], 1e-9), live=""
            )
            for i, p in enumerate(plans)
        ]

    @handles(AcquisitionStarted)
    def _acquisition_started(self, e: AcquisitionStarted) -> None:
        step = self.steps[e.step]
        self._acq = {
            "step": e.step,
            "duration": e.duration_s,
            "base": self.progress.tasks[step].completed,
        }

    @handles(ChunkAcquired)
    def _chunk(self, e: ChunkAcquired) -> None:
        c = e.chunk
        step = self.steps[e.step]
        t_end = float(c.t[-1]) if len(c) else 0.0
        now = time.monotonic()
        if now - self._last < 0.1:
            return
        self._last = now
        quantities = (
            f"u {c['command'][-1] * 100:+6.1f} %",
            f"Q {c['flow'][-1]:+6.2f} l/min",
            f"pA {c['p_a'][-1]:5.1f}",
            f"pB {c['p_b'][-1]:5.1f} bar",
        )  # on two lines, pairs kept whole, where one line does not fit beside the bar
        wide = self.console.width >= 110
        live = (
            "  ".join(quantities)
            if wide
            else "\n".join(map("  ".join, (quantities[:2], quantities[2:])))
        )
        self.progress.update(step, completed=self._acq["base"] + t_end, live=live)
        if self.overall is not None:
            self.progress.update(self.overall, completed=self.done_s + t_end, live="")

    @handles(AcquisitionDone)
    def _acquisition_done(self, e: AcquisitionDone) -> None:
        self.done_s += self._acq.get("duration", 0.0)
        step = self.steps[e.step]
        self.progress.update(step, completed=self._acq["base"] + self._acq["duration"])
        if self.overall is not None:
            self.progress.update(self.overall, completed=self.done_s)

    @handles(AcquisitionDiscarded)
    def _acquisition_discarded(self, e: AcquisitionDiscarded) -> None:
        step = self.steps[e.step]
        self.progress.update(
            step, completed=self._acq["base"], live="[yellow]paused — repeated on resume"
        )

    @handles(StepDone)
    def _step_done(self, e: StepDone) -> None:
        r = e.result
        step = self.steps[e.index]
        word = str(r.status) if r.checks else "characterised"
        colour = "green" if r.status == Outcome.PASSED else "red"
        self.progress.update(
            step, completed=self.progress.tasks[step].total, live=f"[{colour}]{word}"
        )

    @handles(InterlockTripped)
    def _interlock(self, e: InterlockTripped) -> None:
        self.progress.console.print(Text.assemble(("interlock:", "bold red"), " ", e.reason))

    @handles(OperatorRequest)
    def _operator(self, e: OperatorRequest) -> None:
        self.progress.console.print(Text.assemble(("operator:", "yellow"), " ", e.request))

    @handles(RunFinished)
    def _finished(self, e: RunFinished) -> None:
        self.progress.stop()
        r = e.result
        if r.checks:
            self.console.print(checks_table(r.as_dict()), crop=False)
        colour = {"passed": "green", "failed": "red", "characterised": "cyan"}.get(
            r.verdict, "yellow"
        )
        reason = f" — {r.reason}" if r.reason else ""
        note = (
            " — measured and recorded; the recipe sets no limits"
            if r.verdict == "characterised"
            else ""
        )
        self.console.print(Text.assemble((r.verdict.upper(), f"bold {colour}"), reason, note))
        self.console.print(f"record: {r.record_dir}", soft_wrap=True)
