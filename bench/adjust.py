"""Adjustment mode (``bench adjust``): the bench repeats a slow triangle of a few % of
rated signal around null on the flow circuit, and evaluates the latest whole period of it
every ``update_s`` (:mod:`procedures.null_adjust`) — null bias, flow gain near null,
symmetry and hysteresis, each with U, against the recipe's windows, with the direction to
adjust the null in. The operator adjusts the valve (on the twin: its console, the served
twin's adjust frame, or :meth:`~devices.protocols.Tunable.set_valve`) and ends the session
(:meth:`AdjustSession.stop`, or a duration); every end goes through the device's
``safe()``.

The readings are paced by the device: one every ``update_s`` of acquired samples, so a
real-time device gives them at the wall clock's pace. A change of the valve is in every
reading whose period began after it: within a period plus an update of it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.channels import Circuit
from devices.base import Collector, Recording
from devices.protocols import Device
from procedures.null_adjust import (
    FIGURES,
    UNITS,
    Excitation,
    Figures,
    beyond,
    evaluate,
    expanded,
    type_b,
)

from .limits import Limit

log = logging.getLogger(__name__)

#: evaluations per second of acquired samples: one every UPDATE_S
UPDATE_S = 0.25
#: the longest acquisition of the triangle; the next follows at once (0 → +A again)
SEGMENT_S = 600.0
#: the recipe's limits that stand for the figures' windows (the flow step's, by name)
WINDOW_OF = {
    "null_bias_pct": "null_bias_pct",
    "flow_gain_pos_lpm_per_pct": "flow_gain_pos_lpm_per_pct",
    "flow_gain_neg_lpm_per_pct": "flow_gain_neg_lpm_per_pct",
    "symmetry_pct": "symmetry_pct",
    "hysteresis_pct": "hysteresis_pct",
}


class AdjustError(ValueError):
    """A recipe or setting the adjustment cannot use (the CLI's exit 2)."""


def windows_of(limits: Mapping[str, Limit]) -> dict[str, Limit]:
    """The figures' windows: the flow step's limits of the same names (the mean flow gain
    has none of its own)."""
    return {fig: limits[name] for fig, name in WINDOW_OF.items() if name in limits}


def flow_step(recipe: Any) -> Any:
    """The recipe's first flow step (its supply and limits); AdjustError without one."""
    for step in recipe.steps:
        if step.procedure == "flow":
            return step
    raise AdjustError(
        f"{recipe.path}: no flow step — the adjustment reads the flow circuit and takes "
        "its windows from a flow step's limits (e.g. recipes/flow.yaml)"
    )


@dataclass
class Suggestion:
    """Which way to move the null: ``null`` ``"decrease"`` / ``"increase"`` / ``"hold"``
    (inside its window, centred within U) with ``by_pct`` the move to the window's centre
    [% of signal]; ``gain`` likewise for the flow gain (electrical gain) where the recipe
    has a window; ``repair``: figures outside their windows that no adjustment sets
    (symmetry, hysteresis: a mechanical fault)."""

    null: str | None = None
    by_pct: float | None = None
    gain: str | None = None
    repair: list[str] = field(default_factory=list)
    text: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "null": self.null,
            "by_pct": self.by_pct,
            "gain": self.gain,
            "repair": self.repair,
            "text": self.text,
        }


def suggest(
    values: Mapping[str, float | None],
    u: Mapping[str, float | None],
    windows: Mapping[str, Limit],
    beyond_side: str | None,
) -> Suggestion:
    """The direction of adjustment: the null moved toward its window's centre (0 without
    a window), held once it lies within U of it; see :class:`Suggestion`."""
    s = Suggestion()
    texts = []
    w = windows.get("null_bias_pct")
    centre = 0.0
    if w is not None and w.min is not None and w.max is not None:
        centre = 0.5 * (w.min + w.max)
    b = values.get("null_bias_pct")
    if b is None and beyond_side:
        s.null = "decrease" if beyond_side == "+" else "increase"
        texts.append(
            f"null beyond the excitation on the {beyond_side} side: move it toward "
            f"{'negative' if beyond_side == '+' else 'positive'} command"
        )
    elif b is not None:
        move = centre - b
        ub = u.get("null_bias_pct") or 0.0
        if abs(move) <= ub:
            s.null, s.by_pct = "hold", 0.0
            texts.append("null centred (within its U)")
        else:
            s.null, s.by_pct = ("increase" if move > 0 else "decrease"), move
            texts.append(
                f"move the null by {move:+.3f} % of signal (toward "
                f"{'positive' if move > 0 else 'negative'} command)"
            )
    g = values.get("flow_gain_pos_lpm_per_pct")
    wg = windows.get("flow_gain_pos_lpm_per_pct")
    if g is not None and wg is not None and not wg.passes(g):
        s.gain = "increase" if wg.min is not None and g < wg.min else "decrease"
        texts.append(f"{s.gain} the gain")
    for name in ("symmetry_pct", "hysteresis_pct"):
        v, lim = values.get(name), windows.get(name)
        if v is not None and lim is not None and not lim.passes(v):
            s.repair.append(name)
    if s.repair:
        texts.append(f"not set by adjustment: {', '.join(s.repair)} outside (repair)")
    s.text = "; ".join(texts)
    return s


@dataclass
class Reading:
    """One live reading: ``t`` [s] since the session began (wall clock), ``device_t``
    [s] the end of its period on the device's acquisition clock, the figures with U, each
    window's decision and ``inside`` (the value within the window: green). U is
    :func:`procedures.null_adjust.expanded`'s: k = 2 on the fits' standard errors of this
    period and the transducers' Type B part."""

    t: float
    device_t: float
    values: dict[str, float | None]
    u: dict[str, float | None]
    inside: dict[str, bool | None]
    decision: dict[str, str | None]
    suggest: Suggestion
    notes: dict[str, str]
    index: int
    #: whether U holds the transducers' part yet (evaluated once, beside the first
    #: readings; before, U is the fits' alone)
    u_type_b: bool = False

    def as_dict(self) -> dict[str, Any]:
        """The JSON object of ``bench adjust --json`` (one a line)."""
        return {
            "event": "reading",
            "index": self.index,
            "t": round(self.t, 4),
            "device_t": round(self.device_t, 4),
            **dict(self.values),
            "u": dict(self.u),
            "u_type_b": self.u_type_b,
            "inside": dict(self.inside),
            "decision": dict(self.decision),
            "suggest": self.suggest.as_dict(),
            **({"notes": dict(self.notes)} if self.notes else {}),
        }


@dataclass
class Summary:
    """How a session ended: ``reason``, the readings given, wall seconds, the last
    reading, whether the device was driven safe."""

    reason: str
    readings: int
    wall_s: float
    last: Reading | None
    safe: bool
    u_type_b: dict[str, float] = field(default_factory=dict)


class AdjustSession:
    """One adjustment on ``device`` (built, not yet open) at the recipe's flow step:
    ``windows`` the figures' limits, ``exc`` the triangle, ``sensors``/``command`` the
    rig's transducers (for U's Type B part), ``valve`` the flow evaluation's
    :class:`~procedures.base.ValveInfo`; ``on_reading`` is called with each reading (in
    the session's thread)."""

    def __init__(
        self,
        device: Device,
        valve: Any,
        exc: Excitation,
        windows: Mapping[str, Limit],
        *,
        sensors: Mapping[str, Any] | None = None,
        command: Any = None,
        on_reading: Callable[[Reading], None] | None = None,
        update_s: float = UPDATE_S,
    ) -> None:
        self.device, self.valve, self.exc = device, valve, exc
        self.windows = dict(windows)
        self.sensors, self.command = dict(sensors or {}), command
        self.on_reading = on_reading
        self.update_s = update_s
        self.readings = 0
        self.last: Reading | None = None
        #: the transducers' standard uncertainties (u_B) by figure, once evaluated
        self.u_b: dict[str, float] | None = None
        self._stop = threading.Event()
        self._reason = ""
        self._t0 = 0.0

    def stop(self, reason: str = "ended by the operator") -> None:
        """End the session (any thread): the acquisition stops within a chunk."""
        if not self._stop.is_set():
            self._reason = reason
            self._stop.set()
        self.device.stop()

    def emergency(self, reason: str) -> None:
        """Drive the device safe at once (any thread), and end."""
        self.stop(reason)
        self.device.safe()

    def run(self, duration_s: float | None = None) -> Summary:
        """Open, configure the flow circuit, and repeat the triangle until :meth:`stop` or
        ``duration_s`` [s] of wall clock from the first sample; always ends through
        ``safe()``. A device fault propagates after the device is safe."""
        self._t0 = time.monotonic()
        deadline = None if duration_s is None else self._t0 + duration_s
        try:
            self.device.open()
            self.device.configure(Circuit.FLOW, self.exc.supply_bar)
            self._t0 = time.monotonic()  # the session's clock: from the first period on
            deadline = None if duration_s is None else self._t0 + duration_s
            while not self._stop.is_set():
                left = SEGMENT_S if deadline is None else deadline - time.monotonic()
                if left <= 0:
                    self._reason = self._reason or f"duration {duration_s:g} s reached"
                    break
                cycles = math.ceil(min(SEGMENT_S, left) / self.exc.period_s) + 1
                self._segment(cycles, deadline)
        finally:
            self.device.safe()
            try:  # safe first, then the link let go (a bus's connection)
                self.device.close()
            except Exception:
                log.exception("adjust: closing the device failed (it is safe)")
        return Summary(
            self._reason or f"duration {duration_s:g} s reached",
            self.readings,
            time.monotonic() - self._t0,
            self.last,
            True,
            dict(self.u_b or {}),
        )

    def _segment(self, cycles: int, deadline: float | None) -> None:
        """One acquisition of ``cycles`` periods, evaluated as it comes."""
        exc = self.exc
        wave = exc.waveform(cycles)
        col = Collector(wave, exc.sample_rate_hz)
        first = exc.approach_s + exc.period_s  # the first whole period ends here
        last = exc.approach_s + cycles * exc.period_s  # the return to 0 begins here
        described = self.device.describe()
        next_at = first
        for chunk in self.device.acquire(wave, exc.sample_rate_hz):
            col.add(chunk)
            if col.n == 0:
                continue
            now = float(col.t[col.n - 1])
            while now >= next_at and next_at <= last + 1e-9:
                self._reading(col, next_at, described)
                next_at += self.update_s
            if deadline is not None and time.monotonic() >= deadline:
                self._reason = self._reason or "duration reached"
                self._stop.set()
            if self._stop.is_set():
                self.device.stop()
                break
            if next_at > last + 1e-9:  # the return to 0: a new acquisition follows
                self.device.stop()
                break

    def _reading(self, col: Collector, end: float, described: dict[str, Any]) -> None:
        exc = self.exc
        t = col.t[: col.n]
        lo = int(np.searchsorted(t, end - exc.period_s + 0.5 / exc.sample_rate_hz))
        hi = int(np.searchsorted(t, end + 0.5 / exc.sample_rate_hz))
        rec = Recording(
            t=t[lo:hi].copy(),
            data={k: v[lo:hi].copy() for k, v in col.data.items()},
            sample_rate_hz=exc.sample_rate_hz,
            start_time=col.start_time,
            device=described,
            circuit=str(Circuit.FLOW),
            supply_pressure_bar=exc.supply_bar,
        )
        figs = evaluate(rec, exc, self.valve)
        if self.u_b is None and figs.values["null_bias_pct"] is not None:
            try:  # once: about 20 evaluations, a tenth of a second
                self.u_b = type_b(rec, exc, self.valve, figs, self.sensors, self.command)
            except Exception:  # a reading without u_B is still a reading
                log.exception("adjust: the transducers' part of U failed; U is the fits' alone")
                self.u_b = {}
        self._emit(figs, end)

    def _emit(self, figs: Figures, device_t: float) -> None:
        u = expanded(figs.u_fit, self.u_b or {})
        inside: dict[str, bool | None] = {}
        decision: dict[str, str | None] = {}
        for n in FIGURES:
            lim, v = self.windows.get(n), figs.values.get(n)
            inside[n] = None if lim is None or v is None else lim.passes(v)
            decision[n] = None if lim is None or v is None else lim.decide(v, u.get(n))
        reading = Reading(
            time.monotonic() - self._t0,
            device_t,
            dict(figs.values),
            u,
            inside,
            decision,
            suggest(figs.values, u, self.windows, beyond(figs)),
            dict(figs.notes),
            self.readings,
            self.u_b is not None,
        )
        self.readings += 1
        self.last = reading
        if self.on_reading is not None:
            self.on_reading(reading)


__all__ = [
    "FIGURES",
    "UNITS",
    "AdjustError",
    "AdjustSession",
    "Reading",
    "Suggestion",
    "Summary",
    "flow_step",
    "suggest",
    "windows_of",
]
