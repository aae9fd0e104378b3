"""Internal leakage against signal, ports blocked, tank return flow measured (ISO
10770-1:2009 clause 8, performance tests).

Plan: whole slow cycles of ±A in the leakage circuit; with ``supply_pressures_bar``, then
the command held at null for ``hold_s`` at each of those supplies (internal leakage at
several supply pressures).

Evaluation on the tank-line flow (internal leakage plus, for two-stage valves, the pilot
flow, as a rig measures it), binned over the command and averaged over both directions:

- ``leakage_null_lpm``: the flow at the valve's null (``at: null``, the default) — the
  null found by the step itself: the command of the largest tank flow within
  ±NULL_SEARCH_PCT of zero on each branch of the slow cycle, averaged over the two
  branches (a servovalve's leakage peaks in a cusp at the centred spool; the play puts
  the branches' peaks half the hysteresis either side of the null) — or at zero command
  (``at: zero``, as before); the note says which and where;
- ``leakage_max_lpm``: the largest flow (binned medians, smoothed over 0.15 % of signal);
- ``leakage_max_signal_pct``: the command where that maximum lies;
- ``leakage_null_lpm_p<bar>``: the tank-line flow at null at each further supply (mean of
  the hold's second half), and ``leakage_exponent``: n of ``Q = k·p_sⁿ`` fitted to them
  (½ for turbulent clearance flow, 1 for laminar; a two-stage valve's constant pilot flow
  lowers it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from core.validate import Range
from devices.base import Circuit, Recording
from devices.waveforms import Hold

from .analysis import branch_curves, smooth
from .base import (
    MOOG_TERMS,
    OURS,
    Action,
    Characteristic,
    Columns,
    FitEvidence,
    LiveView,
    Param,
    Plan,
    Quantity,
    RampProcedure,
    RecordedStep,
    Result,
    ValveInfo,
    chain_lag_s,
    command_seen,
    number_list,
    ramp_params,
    with_defaults,
)

#: where the leakage at null is read (``at``): at the valve's null, found by the step, or
#: at zero command
AT_CHOICES = ("null", "zero")
#: the null is looked for within this much of zero command [% of rated signal]
NULL_SEARCH_PCT = 10.0


def null_quantity(at: str = "null") -> Quantity:
    """``leakage_null_lpm`` read at the valve's null (``at: null``) or at zero command."""
    where = (
        "at the valve's null (the command of the largest tank flow within "
        f"±{NULL_SEARCH_PCT:g} % of zero on each branch of the slow cycle, averaged over the "
        "two branches)"
        if at == "null"
        else "at zero command (at: zero; off null it reads low)"
    )
    return Quantity(
        "leakage_null_lpm",
        "Internal leakage at null",
        "l/min",
        f"Tank-line flow {where} (internal leakage plus pilot flow), binned over the "
        "command and averaged over both directions.",
        0.001,
        MOOG_TERMS,
        "the tank line's flow, a two-stage valve's pilot flow included, as a rig measures "
        "it; the null found by the step itself"
        if at == "null"
        else "the tank line's flow, a two-stage valve's pilot flow included, as a rig "
        "measures it; read at zero command, not at the valve's null",
    )


QUANTITIES = [
    null_quantity("null"),
    Quantity(
        "leakage_max_lpm",
        "Largest internal leakage",
        "l/min",
        "The largest tank-line flow of the binned curve (medians, smoothed over 0.15 % of signal).",
        0.001,
        MOOG_TERMS,
        "the tank line's flow, a two-stage valve's pilot flow included",
    ),
    Quantity(
        "leakage_max_signal_pct",
        "Signal of the largest leakage",
        "%",
        "The command at which the largest leakage lies, % of rated signal.",
        0.01,
        OURS,
    ),
]
NAMES = [q.key for q in QUANTITIES]
#: the leakage curve is averaged over this much of the signal [%]: light, as a servovalve's
#: leakage peaks sharply at null
SMOOTH_PCT = 0.15
AT_SUPPLY = Quantity(
    "leakage_null_lpm_p",
    "Internal leakage at null",
    "l/min",
    "Tank-line flow at zero command at one supply pressure (mean of the second half of a "
    "hold at zero command: the hold is planned before the null is found).",
    0.001,
    MOOG_TERMS,
    "the tank line's flow, a two-stage valve's pilot flow included",
)
EXPONENT = Quantity(
    "leakage_exponent",
    "Leakage pressure exponent",
    "",
    "n of Q = k·p_sⁿ fitted (least squares in logarithms) to the leakage at null over the "
    "supply pressures: ½ for turbulent clearance flow, 1 for laminar.",
    0.01,
    OURS,
)


class Leakage(RampProcedure):
    name = "leakage"
    noise_biased = ("leakage_max_lpm",)
    title = "Internal leakage"
    circuit = Circuit.LEAKAGE
    reads = ("command", "tank_flow", "p_p")
    params: ClassVar[Mapping[str, Param]] = {
        **ramp_params(100, 500),
        "supply_pressures_bar": Param(
            (list,),
            [],
            lambda x: (
                None
                if x == []
                else number_list(Range(0, 1000, low_open=True, unit="bar"), 12, "pressure")(x)
            ),
            "further supplies for the leakage at null (none by default)",
        ),
        "hold_s": Param(
            (int, float), 2.0, Range(0.2, 600, unit="s"), "hold at null at each supply"
        ),
        "at": Param(
            (str,),
            "null",
            lambda x: None if x in AT_CHOICES else f"one of {', '.join(AT_CHOICES)}",
            "where leakage_null_lpm is read: the valve's null (found by the step) or zero command",
        ),
    }

    def quantities(self) -> list[Quantity]:
        return [*QUANTITIES, AT_SUPPLY, EXPONENT]

    def characteristics(self, params: Mapping[str, Any]) -> list[Characteristic]:
        p = with_defaults(params, self.params)
        out = [null_quantity(p["at"]).at(self.clause), *(q.at(self.clause) for q in QUANTITIES[1:])]
        out += [AT_SUPPLY.at_pressure(self.clause, bar) for bar in p["supply_pressures_bar"]]
        if len(p["supply_pressures_bar"]) >= 2:
            out.append(EXPONENT.at(self.clause))
        return out

    def check(
        self, params: Mapping[str, Any], valve: ValveInfo, max_rate_hz: float
    ) -> list[tuple[str, str]]:
        over = [x for x in params.get("supply_pressures_bar", []) if x > valve.max_pressure_bar]
        if over:
            return [
                (
                    "supply_pressures_bar",
                    f"{max(over):g} bar exceeds the valve's max_pressure_bar "
                    f"{valve.max_pressure_bar:g}",
                )
            ]
        return super().check(params, valve, max_rate_hz)

    def plan(self, params: Mapping[str, Any], valve: ValveInfo, supply_bar: float) -> Plan:
        plan = super().plan(params, valve, supply_bar)
        p = plan.params
        for bar in p["supply_pressures_bar"]:
            plan.actions.append(
                Action(
                    self.circuit,
                    float(bar),
                    Hold(0.0, float(p["hold_s"])),
                    p["sample_rate_hz"],
                    f"null at {bar:g} bar",
                )
            )
        return plan

    live = LiveView(series=("tank_flow",), title="tank flow [l/min] over u [%]")

    quantity_list = QUANTITIES

    def true_value(self, name: str, params: Any, supply_bar: float) -> float | None:
        """The twin's tank-line flow at its null by construction (the default ``at:
        null``): its steady state with the spool where the null command puts it on each
        branch of a slow cycle (±h/2: half its play), averaged — a servovalve's leakage
        peaks in a cusp at the centred spool, so the play lowers it. (At zero command the
        spool sits at −b ± h/2 instead: :func:`twin.truth.zero_command_leakage` of the
        valve itself.)"""
        from twin.truth import zero_command_leakage

        if name != "leakage_null_lpm":
            return None
        return zero_command_leakage(params.replace(null_bias_pct=0.0), float(supply_bar))

    def catalogue_figure(self, name: str, valve: ValveInfo, supply_bar: float) -> float | None:
        """Catalogue leakage at ``leakage_at_bar``, √ scaling to this supply, plus the
        pilot flow (the tank line carries both)."""
        if name not in ("leakage_null_lpm", "leakage_max_lpm"):
            return None
        q, at = valve.figure("leakage_lpm"), valve.figure("leakage_at_bar")
        if q is None or not at:
            return None
        return q * math.sqrt(supply_bar / at) + (valve.figure("pilot_flow_lpm") or 0.0)

    def plots(
        self, curves: Mapping[str, Any], valve: ValveInfo, checks: Sequence[Any]
    ) -> list[str]:
        return self.over_command(curves, "tank_flow", "tank return flow", "leakage [l/min]")

    def evaluate(self, recordings: Sequence[Recording], plan: Plan, valve: ValveInfo) -> Result:
        res = Result(self.name)
        rec = self.slow_cycles(recordings[0], plan.params)
        # the tank line's flow lags the command as the flow does (the spool, the meter):
        # the branches are formed against the command as the meter sees it
        tau = chain_lag_s(rec, valve)
        u = command_seen(rec, tau) * 100
        q = rec["tank_flow"]
        if float(np.median(rec["p_p"])) < 1.0:
            for c in NAMES:
                res.missing(c, "no supply pressure")
            return res
        grid_step = 0.05
        grid = np.arange(u.min(), u.max() + grid_step, grid_step)
        (uu, qu), (ud, qd) = branch_curves(u, q, min_width=grid_step)
        width = max(1, round(SMOOTH_PCT / grid_step))
        up = smooth(np.interp(grid, uu, qu), width)
        down = smooth(np.interp(grid, ud, qd), width)
        curve = smooth(0.5 * (np.interp(grid, uu, qu) + np.interp(grid, ud, qd)), width)
        i = int(np.nanargmax(curve))
        res.set("leakage_max_lpm", float(curve[i]))
        res.set("leakage_max_signal_pct", float(grid[i]))
        at = plan.params.get("at", "null")
        near = np.abs(grid) <= NULL_SEARCH_PCT
        if not (grid[0] <= 0.0 <= grid[-1]):
            res.missing("leakage_null_lpm", "the ramp does not pass through zero command")
        elif at == "zero":
            res.set("leakage_null_lpm", float(np.interp(0.0, grid, curve)))
            res.notes["leakage_null_lpm"] = "at zero command (at: zero)"
        else:
            # the null: the command of each branch's largest tank flow near zero, averaged
            # (the play puts the branches' peaks half the hysteresis either side of it)
            peaks = [float(grid[near][int(np.nanargmax(b[near]))]) for b in (up, down)]
            null = 0.5 * (peaks[0] + peaks[1])
            res.set("leakage_null_lpm", float(np.interp(null, grid, curve)))
            res.notes["leakage_null_lpm"] = (
                f"at the valve's null, {null:+.2f} % of signal (the command of the largest "
                f"tank flow on each branch within ±{NULL_SEARCH_PCT:g} % of zero, averaged)"
            )
            res.curves["null_pct"] = null
        res.curves.update(u=grid, tank_flow=curve)
        pressures = plan.params["supply_pressures_bar"]
        points = []
        for bar, hold in zip(pressures, recordings[1:], strict=False):
            second = hold.t >= hold.t[-1] / 2 if len(hold) else np.zeros(0, bool)
            q_null = float(np.mean(hold["tank_flow"][second])) if second.any() else None
            res.set(AT_SUPPLY.at_pressure(self.clause, bar).name, q_null, "no samples of the hold")
            if q_null is not None and q_null > 0:
                points.append((float(bar), q_null))
        if len(pressures) >= 2:
            if len({b for b, _ in points}) >= 2:
                n = np.polyfit(np.log([b for b, _ in points]), np.log([q for _, q in points]), 1)[0]
                res.set("leakage_exponent", float(n))
            else:
                res.missing("leakage_exponent", "leakage found at fewer than two supplies")
            res.curves["at_supply"] = {
                "supply_bar": [b for b, _ in points],
                "leakage_lpm": [q for _, q in points],
            }
        return res

    def fit_evidence(
        self,
        step: RecordedStep,
        curves: Mapping[str, Any],
        recordings: Callable[[], Iterable[Columns]],
        label: str,
    ) -> FitEvidence | None:
        """The tank flow at null and at full signal (where the spool's lands cover the
        ports: what remains is pilot flow and the lands' leakage), and the supply."""
        u = np.asarray(curves.get("u", []), float)
        q = np.asarray(curves.get("tank_flow", []), float)
        ok = np.isfinite(q)
        if ok.sum() <= 10:
            return None
        u, q = u[ok], q[ok]
        ends = np.abs(u) >= 0.9 * np.abs(u).max()
        values = {"tank_null": float(np.interp(0.0, u, q)), "tank_full": float(np.mean(q[ends]))}
        if step.supply_pressure_bar is not None:
            values["leak_supply"] = float(step.supply_pressure_bar)
        return FitEvidence(values=values)


PROCEDURE = Leakage()
