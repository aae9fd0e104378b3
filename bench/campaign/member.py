"""One campaign member, as a Dask task: the recipe on the embedded twin with the member's
drawn parameters, faults and noise seed (fast pacing, no run record), and for every check
the truth beside the measurement. A pure function of its arguments: the same member gives
the same row on any worker."""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any

from core.signals import SignalRange
from core.validate import ParameterError
from devices.twin import TwinDevice
from procedures import PROCEDURES
from twin.params import ValveParams

from ..limits import GUARDED, PASS, Limit
from ..outcome import Outcome
from ..recipe import Recipe
from ..sequencer import Sequencer
from .spec import Member

log = logging.getLogger(__name__)

#: a member's chunks: nobody watches it live, so 0.5 s of samples a chunk (not the 50 ms
#: a screen wants) — a tenth of the per-chunk work; interlocks still see every chunk
MEMBER_CHUNK_S = 0.5


@dataclass(frozen=True)
class CheckRef:
    """A check of the recipe: its column name ``<procedure>.<characteristic>``, the step
    it belongs to, the characteristic and its limit."""

    column: str
    step: int
    procedure: str
    characteristic: str
    limit: Limit
    supply_bar: float


def checks_of(recipe: Recipe) -> list[CheckRef]:
    """Every check of the recipe, named ``<procedure>.<characteristic>`` (with the step
    index, ``<procedure>[i].<characteristic>``, where a procedure runs twice)."""
    seen = [s.procedure for s in recipe.steps]
    out = []
    for i, step in enumerate(recipe.steps):
        proc = step.procedure if seen.count(step.procedure) == 1 else f"{step.procedure}[{i}]"
        for name, limit in step.limits.items():
            out.append(
                CheckRef(f"{proc}.{name}", i, step.procedure, name, limit, step.supply_pressure_bar)
            )
    return out


def columns(vary: list[str], checks: list[CheckRef]) -> list[str]:
    """The member columns (docs/architecture.md §10), in order."""
    cols = ["member", "seed", "status", "reason", "wall_s"]
    cols += [f"param.{k}" for k in vary]
    for c in checks:
        cols += [
            f"true.{c.column}",
            f"measured.{c.column}",
            f"uncertainty.{c.column}",
            f"interval_low.{c.column}",
            f"interval_high.{c.column}",
            f"truth_pass.{c.column}",
            f"bench_pass.{c.column}",
        ]
    return cols


def with_errors(rig: Any, errors: dict[str, tuple[float, float]]) -> Any:
    """The rig profile whose transducers (and command output) have ``errors``."""
    if not errors:
        return rig
    sensors = {
        k: dataclasses.replace(s, error=errors[k]) if k in errors else s
        for k, s in rig.sensors.items()
    }
    command = rig.command
    if "command" in errors:
        command = dataclasses.replace(command, error=errors["command"])
    return dataclasses.replace(rig, sensors=sensors, command=command)


def _finite(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and math.isfinite(x) else None


def run_member(
    recipe: Recipe, base: ValveParams, member: Member, checks: list[CheckRef]
) -> dict[str, Any]:
    """The member's row: status, reason, drawn parameters, and per check the truth, the
    measurement and both verdicts. Never raises: a member that cannot run is a row with
    status ``error`` and the reason."""
    import time

    t0 = time.perf_counter()
    row: dict[str, Any] = {
        "member": member.index,
        "seed": member.noise_seed,
        "status": Outcome.ERROR.value,
        "reason": "",
    }
    row.update({f"param.{k}": v for k, v in member.overrides.items()})
    for c in checks:
        row.update(
            {
                f"true.{c.column}": None,
                f"measured.{c.column}": None,
                f"uncertainty.{c.column}": None,
                f"interval_low.{c.column}": None,
                f"interval_high.{c.column}": None,
                f"truth_pass.{c.column}": None,
                f"bench_pass.{c.column}": None,
            }
        )
    try:
        params = base.replace(**member.overrides)
    except ParameterError as e:
        row["reason"] = f"drawn parameters are not a valve: {e}"
        row["wall_s"] = time.perf_counter() - t0
        return row
    try:
        rig = with_errors(dataclasses.replace(recipe.rig, seed=member.noise_seed), member.errors)
        device = TwinDevice(
            params,
            rig,
            signal=SignalRange.from_dict(recipe.valve.signal),
            faults=member.faults,
            chunk_s=MEMBER_CHUNK_S,
            identity={"valve_id": recipe.valve.id, "campaign_member": member.index},
        )
        # U only where the campaign asks something of it: the coverage of the stated U
        # (transducer errors) or a check that decides with it (the guarded rule)
        needs_u = bool(member.errors) or any(c.limit.rule in GUARDED for c in checks)
        seq = Sequencer(recipe, device, [], run_id=f"member-{member.index}", uncertainty=needs_u)
        with device:
            result = seq.run()
        row["status"] = str(result.status)
        row["reason"] = result.reason
        for c in checks:
            measured = u = None
            if c.step < len(result.steps):
                step = result.steps[c.step]
                measured = _finite(step.characteristics.get(c.characteristic))
                u = _finite(step.uncertainty.get(c.characteristic))
                # a result stated as an interval (folded, censored): its U may be None
                iv = step.interval.get(c.characteristic)
                if iv is not None:
                    row[f"interval_low.{c.column}"] = _finite(iv[0])
                    row[f"interval_high.{c.column}"] = _finite(iv[1])
            row[f"uncertainty.{c.column}"] = u
            true = _finite(
                PROCEDURES[c.procedure].true_value(c.characteristic, params, c.supply_bar)
            )
            row[f"measured.{c.column}"] = measured
            row[f"true.{c.column}"] = true
            row[f"truth_pass.{c.column}"] = None if true is None else c.limit.passes(true)
            # the bench's verdict as the check decides it (its rule, with its U)
            row[f"bench_pass.{c.column}"] = c.limit.decide(measured, u) == PASS
    except Exception as e:  # a defect: the member says so, the campaign goes on
        log.exception("campaign member %d failed", member.index)
        row["status"] = Outcome.ERROR.value
        row["reason"] = f"internal error: {type(e).__name__}: {e}"
    row["wall_s"] = time.perf_counter() - t0
    return row
