"""Spool position against signal: hysteresis and linearity from the spool position channel
(ISO 10770-1:2009 clause 8, performance tests; terms after SAE ARP490 and Moog's
servovalve terminology, on the spool instead of the flow), flow circuit.

Plan: whole slow cycles of ±A (:class:`~procedures.base.RampProcedure`), the spool
position recorded with the command — a valve with spool feedback, or a rig with its own
spool transducer.

Evaluation on the spool position in % of stroke, against the command delayed by the
spool's small-signal lag (:meth:`~procedures.base.ValveInfo.spool_lag_s`, as the flow
evaluation does) and the command DAC's half-sample hold
(:func:`~procedures.base.dac_delay_s`): the loop's two branches inverted at
stroke levels over the whole cycle (to 97 % of the stroke reached); their horizontal
distance is the input-based spool hysteresis, their midpoint the normal spool curve.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from devices.base import Circuit, Recording

from .analysis import branch_curves, invert, loop, smooth
from .base import (
    ARP490,
    MOOG_TERMS,
    OURS,
    LiveView,
    Param,
    Plan,
    Quantity,
    RampProcedure,
    Result,
    ValveInfo,
    command_seen,
    dac_delay_s,
    ramp_params,
)

QUANTITIES = [
    Quantity(
        "spool_hysteresis_pct",
        "Spool position hysteresis",
        "%",
        "Largest difference of input between the two branches of a slow full cycle for the "
        "same spool position, anywhere in the cycle (widths averaged over 5 % of stroke), % "
        "of rated signal.",
        0.001,
        MOOG_TERMS,
        "on the spool position instead of the flow",
    ),
    Quantity(
        "spool_linearity_pct",
        "Spool position linearity error",
        "%",
        "Largest horizontal distance of the normal spool curve (midpoint of the branches) "
        "from the straight line fitted to it between 10 % and 90 % of the stroke reached on "
        "either side, % of rated signal.",
        0.01,
        ARP490,
        "on the spool position instead of the flow",
    ),
    Quantity(
        "spool_gain",
        "Spool position gain",
        "% per %",
        "Slope of that straight line: % of stroke per % of rated signal.",
        0.001,
        OURS,
    ),
    Quantity(
        "spool_null_pct",
        "Spool null",
        "%",
        "The command at which the normal spool curve crosses the spool's centre (0 % "
        "stroke), % of rated signal.",
        0.001,
        OURS,
    ),
]
NAMES = [q.key for q in QUANTITIES]
#: the widths are averaged over this much of the stroke [%]
SMOOTH_STROKE_PCT = 5.0


class Spool(RampProcedure):
    name = "spool"
    title = "Spool position against signal"
    circuit = Circuit.FLOW
    reads = ("command", "spool")
    params: ClassVar[Mapping[str, Param]] = ramp_params(100, 1000)
    live = LiveView(series=("spool",), title="spool [%] over u [%]")
    quantity_list = QUANTITIES

    def true_value(self, name: str, params: Any, supply_bar: float) -> float | None:
        """The twin's spool follows its input side at rest: its loop is the hysteresis,
        its centre the null bias, its gain 1, and it is straight."""
        return {
            "spool_hysteresis_pct": params.hysteresis_pct,
            "spool_linearity_pct": 0.0,
            "spool_gain": 1.0,
            "spool_null_pct": params.null_bias_pct,
        }.get(name)

    def evaluate(self, recordings: Sequence[Recording], plan: Plan, valve: ValveInfo) -> Result:
        res = Result(self.name)
        rec = self.slow_cycles(recordings[0], plan.params)
        y = np.asarray(rec["spool"], float) * 100
        # the spool lags its command by its small-signal lag and the command DAC's
        # half-sample hold: on a ramp of rate r that would widen the loop by 2·r·τ, so
        # the branches are formed against u(t − τ)
        tau = valve.spool_lag_s() + dac_delay_s(rec)
        u = command_seen(rec, tau) * 100
        ok = np.isfinite(y)
        if ok.sum() < 20 or np.ptp(y[ok]) < 1.0:
            return res.all_missing(NAMES, "no spool position response to the command")
        u, y = u[ok], y[ok]
        top, bottom = float(y.max()), float(-y.min())
        levels = np.linspace(-0.97 * bottom, 0.97 * top, 500)
        amp = float(plan.params["amplitude_pct"])
        u_up, u_down = loop(u, y, levels, min_width=amp * 1e-3)
        width, mid = u_up - u_down, 0.5 * (u_up + u_down)
        spacing = float(levels[1] - levels[0])
        w = smooth(width, max(3, round(SMOOTH_STROKE_PCT / spacing)))
        res.set(
            "spool_hysteresis_pct",
            float(np.nanmax(w)) if np.any(np.isfinite(w)) else None,
            "the loop branches do not overlap",
        )
        sel = np.isfinite(mid) & (
            ((levels > 0.1 * top) & (levels < 0.9 * top))
            | ((levels < -0.1 * bottom) & (levels > -0.9 * bottom))
        )
        if sel.sum() < 5:
            return res.all_missing(
                ["spool_linearity_pct", "spool_gain", "spool_null_pct"],
                "the spool covers too little of its stroke",
            )
        g, b = np.polyfit(mid[sel], levels[sel], 1)
        res.set("spool_gain", float(g))
        line = (levels - b) / g
        band = np.isfinite(mid) & (np.abs(levels) > 0.05 * min(top, bottom))
        res.set("spool_linearity_pct", float(np.max(np.abs(mid - line)[band])))
        (uu, yu), (ud, yd) = branch_curves(u, y, min_width=amp * 1e-3)
        zero = 0.5 * (invert(uu, yu, np.array([0.0])) + invert(ud, yd, np.array([0.0])))
        res.set("spool_null_pct", float(zero[0]), "the spool does not pass its centre")
        stride = max(1, u.size // 4000)
        res.curves.update(u=u[::stride], spool=y[::stride], line=[float(g), float(b)])
        return res

    def plots(
        self, curves: Mapping[str, Any], valve: ValveInfo, checks: Sequence[Any]
    ) -> list[str]:
        return self.over_command(curves, "spool", "spool(u)", "spool position [% of stroke]")


PROCEDURE = Spool()
