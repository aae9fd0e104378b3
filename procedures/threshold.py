"""Threshold and response sensitivity, flow circuit (ISO 10770-1:2009 clause 8,
performance tests; threshold after SAE ARP490 and Moog's servovalve terminology, response
sensitivity after DIN 24311 as the HAWE fluid lexicon states it).

Plan, at the operating point ``at_pct`` (10 % by default, clear of any lap), in each
direction: approach the point from beyond (a travel of ``approach_pct``, enough to set the
valve's play on its loop), hold, then step the command back in a staircase of increments of
``resolution_pct`` (each held ``step_s``) up to ``max_step_pct`` — the reversal. Then, for
the response sensitivity, approach again from the same side, hold, and step on in the same
direction in the same staircase (no reversal), up to ``sensitivity_max_pct``.

Sampled at 2 kHz by default: near the onset a step changes the output by a few
thousandths of stroke, and the mean of its samples is what sees it. Evaluation, per
staircase, on the output (spool by default, or flow): the mean output of
each step (its last 2/3) against the hold before the staircase — from the step's
planned instant on a DAC-driven valve; on a digital valve from where it took the step on
its recorded command (a SYNC period or more later: its bus, ``procedures.base.held_edge``)
until that command moves on, on the valve's own samples of its spool where it sent them
(``Recording.native``) where they come three or more a window, else on the DAQ's. Near its onset the
response grows from zero faster than linearly (a valve's play gives way gradually: on the
twin's smooth play the slope starts at a third of the gain), so neither the first step
whose change clears the noise (that is one or two steps late) nor a straight line through
the first changes (it lands early or late with the curvature) is the onset. The onset is
the kink of a least-squares fit of "flat, then a quadratic" to the staircase's changes;
the threshold is the smallest tested increment at or above it — an increment that moved
the output, to the test's resolution; the onset itself is kept as a diagnostic. Mean of
both directions.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from core.validate import PERCENT, Range
from devices.base import Circuit, Recording
from devices.waveforms import Ramp

from . import plots
from .base import (
    ARP490,
    DIN_24311,
    OURS,
    Action,
    Columns,
    FitEvidence,
    LiveView,
    Param,
    Plan,
    Procedure,
    Quantity,
    RecordedStep,
    Result,
    ValveInfo,
    has_command_dac,
    held_edge,
    output_param,
    rate_param,
    with_defaults,
)

QUANTITY_LIST = [
    Quantity(
        "threshold_pct",
        "Threshold",
        "%",
        "The smallest command increment, applied after a reversal, that changes the output: "
        "the smallest tested increment (the test's resolution) at or above the onset of the "
        "output's change; mean of both directions, % of rated signal, at the operating point "
        "the note states.",
        0.001,
        ARP490,
        "the onset is the kink of a fit to the staircase of increments, not the first step "
        "whose change clears the noise",
    ),
    Quantity(
        "threshold_onset_pct",
        "Threshold onset (diagnostic)",
        "%",
        "The onset of the output's change after a reversal: the kink of the least-squares "
        "fit of 'flat, then a quadratic' to the changes over the increments; mean of both "
        "directions, % of rated signal.",
        0.001,
        OURS,
    ),
    Quantity(
        "response_sensitivity_pct",
        "Response sensitivity",
        "%",
        "The smallest command increment in the same direction (no reversal) that changes the "
        "output at the operating point: the smallest tested increment at or above the onset "
        "of the change; mean of both directions, % of rated signal.",
        0.001,
        DIN_24311,
    ),
]
#: the approach to the operating point, and the hold before each staircase [s]
APPROACH_S = 0.1
BASELINE_S = 0.3
#: a change the detection cannot see below: 1e-4 of stroke (or of rated flow)
MIN_DETECT = 1e-4
#: what the evaluation reads (a buffering DAQ takes these, and the supply, at 2 kHz)
CHANNELS = ("command", "spool", "flow")
#: trial increments at most in a staircase (``max_step_pct / resolution_pct``)
MAX_TRIALS = 500


class Threshold(Procedure):
    name = "threshold"
    title = "Threshold and response sensitivity"
    circuit = Circuit.FLOW
    params: ClassVar[Mapping[str, Param]] = {
        "max_step_pct": Param((int, float), 1.0, PERCENT, "largest increment after a reversal"),
        "resolution_pct": Param(
            (int, float), 0.0025, PERCENT, "the staircase's increment: the test's resolution"
        ),
        "sensitivity_max_pct": Param(
            (int, float), 0.2, PERCENT, "largest increment in the same direction"
        ),
        "approach_pct": Param(
            (int, float), 5.0, PERCENT, "travel of the approach to the operating point"
        ),
        "at_pct": Param((int, float), 10.0, Range(-90, 90, unit="%"), "operating point"),
        "step_s": Param(
            (int, float),
            0.03,
            Range(0, None, low_open=True, unit="s"),
            "hold of each increment",
        ),
        "sample_rate_hz": rate_param(2000),
        "output": output_param(),
    }
    live = LiveView(series=("spool",), title="spool [%] over u [%]")

    quantity_list = QUANTITY_LIST

    def true_value(self, name: str, params: Any, supply_bar: float) -> float | None:
        """The twin's threshold is its hard play; in the same direction nothing holds the
        input back (response sensitivity 0)."""
        if name in ("threshold_pct", "threshold_onset_pct"):
            return float(params.threshold_pct)
        if name == "response_sensitivity_pct":
            return 0.0
        return None

    def catalogue_figure(self, name: str, valve: ValveInfo, supply_bar: float) -> float | None:
        return valve.figure("threshold_pct") if name == "threshold_pct" else None

    def check(
        self, params: Mapping[str, Any], valve: ValveInfo, max_rate_hz: float
    ) -> list[tuple[str, str]]:
        found = []
        for key in ("max_step_pct", "sensitivity_max_pct"):
            trials = params[key] / params["resolution_pct"]
            if trials > MAX_TRIALS:
                found.append(
                    (
                        "resolution_pct",
                        f"{trials:.0f} increments up to {key}; at most {MAX_TRIALS} a staircase",
                    )
                )
        if params["step_s"] * params["sample_rate_hz"] < 6:
            found.append(("step_s", "each increment needs at least 6 samples (longer, or faster)"))
        return found + super().check(params, valve, max_rate_hz)

    def plots(
        self, curves: Mapping[str, Any], valve: ValveInfo, checks: Sequence[Any]
    ) -> list[str]:
        series = [
            (np.array(c["delta_pct"]), np.array(c["change"]) * 100, name)
            for name, c in curves.items()
            if isinstance(c, dict) and "delta_pct" in c
        ]
        if not series:
            return []
        return [
            plots.xy(
                series,
                "increment [% of rated signal]",
                "output change [% of stroke or of rated flow]",
                self.title,
            )
        ]

    def staircases(self, p: Mapping[str, Any]) -> list[tuple[str, int, bool, np.ndarray]]:
        """(name, direction of the approach, reversal?, increments [%]) of each staircase."""
        rev, same = increments(p["max_step_pct"], p), increments(p["sensitivity_max_pct"], p)
        return [
            ("reversal down", +1, True, rev),
            ("reversal up", -1, True, rev),
            ("onward up", +1, False, same),
            ("onward down", -1, False, same),
        ]

    def tested_interval(
        self, name: str, value: float, params: Mapping[str, Any]
    ) -> tuple[float, float] | None:
        """The threshold and the response sensitivity are the first increment tested that
        moved the output (ISO 10770-1 clause 8: the increment "required to produce" a
        change): the true one lies above the increment tested before it (0 below the
        first: censored) and at most at this one."""
        if name not in ("threshold_pct", "response_sensitivity_pct"):
            return None
        p = with_defaults(params, self.params)
        top = p["max_step_pct"] if name == "threshold_pct" else p["sensitivity_max_pct"]
        below = increments(top, p)
        below = below[below < value - 1e-9]
        return (float(below[-1]) if below.size else 0.0, float(value))

    def plan(self, params: Mapping[str, Any], valve: ValveInfo, supply_bar: float) -> Plan:
        p = with_defaults(params, self.params)
        u0, travel, step = p["at_pct"] / 100, p["approach_pct"] / 100, p["step_s"]
        pts: list[tuple[float, float]] = [(0.0, u0 - travel)]
        t = 0.0
        for _, direction, reversal, deltas in self.staircases(p):
            start = u0 - direction * travel  # approached from below when direction is +1
            sign = -direction if reversal else direction
            pts += [(t + 1e-3, start), (t + APPROACH_S, u0), (t + APPROACH_S + BASELINE_S, u0)]
            t += APPROACH_S + BASELINE_S
            for d in deltas / 100:
                pts += [(t + 1e-3, u0 + sign * d), (t + step, u0 + sign * d)]
                t += step
        wave = Ramp(pts)
        action = Action(
            self.circuit, supply_bar, wave, p["sample_rate_hz"], "staircases", channels=CHANNELS
        )
        return Plan(self.name, p, [action])

    def evaluate(self, recordings: Sequence[Recording], plan: Plan, valve: ValveInfo) -> Result:
        res = Result(self.name)
        p = plan.params
        rec = recordings[0]
        y = np.asarray(rec[p["output"]], dtype=float)
        if p["output"] == "flow":
            y = y / valve.rated_flow_lpm  # changes as a share of rated flow
        step, res_pct = p["step_s"], p["resolution_pct"]
        t = 0.0
        found: dict[str, list[tuple[float, float]]] = {"reversal": [], "onward": []}
        # a digital valve takes each increment a SYNC period or more after the plan (its
        # recorded command says where): its steps are read from there, and on its
        # spool's own samples where it sent them (each window's count is then that of
        # its independent samples, not of the DAQ's interpolated between them)
        edge = None if has_command_dac(rec) else held_edge(rec, step)
        native = rec.native.get(p["output"]) if edge is not None else None
        if native is not None and not dense(native[0], step):
            native = None  # too few of its own samples a window: the DAQ's, joined
        windows = Windows(rec.t, y) if native is None else Windows(*native)
        command = np.asarray(rec["command"], dtype=float)
        for name, _, reversal, deltas in self.staircases(p):
            n0, y0, var0 = windows.stats(
                t + APPROACH_S + BASELINE_S / 3, t + APPROACH_S + BASELINE_S
            )
            y0 = y0 if n0 >= 3 else math.nan
            var0 = var0 / max(1, n0)
            t += APPROACH_S + BASELINE_S
            starts = t + np.arange(len(deltas)) * step
            t += len(deltas) * step
            ends = starts + step
            if edge is not None:  # each step from where it was taken until it moves on
                starts = np.array([edge(rec.t, s) for s in starts])
                ends = held_until(rec.t, command, starts + step / 3, starts + step)
            n, mean, var = windows.stats(starts + step / 3, ends)
            enough = n >= 2
            ch = np.where(enough, mean - y0, math.nan)
            sigmas = np.where(enough, np.sqrt(var / np.maximum(n, 1) + var0), math.nan)
            sign = None
            if sign is None:  # the change's sign: that of the largest change
                sign = 1.0 if np.nansum(ch) >= 0 else -1.0
            ch = sign * ch
            onset = onset_of(deltas, ch, sigmas)
            res.curves[name] = {
                "delta_pct": deltas,
                "change": ch,
                "sigma": sigmas,  # the change's standard deviation, of the windows' noise
                "onset_pct": onset,
            }
            if onset is not None:
                tested = deltas[deltas >= onset - 1e-9]
                if tested.size:
                    found["reversal" if reversal else "onward"].append((float(tested[0]), onset))
        where = f"at {p['at_pct']:g} % signal, resolution {res_pct:g} %"
        if len(found["reversal"]) == 2:
            res.set("threshold_pct", float(np.mean([f[0] for f in found["reversal"]])))
            res.set("threshold_onset_pct", float(np.mean([f[1] for f in found["reversal"]])))
            res.notes["threshold_pct"] = where
        else:
            res.all_missing(
                ["threshold_pct", "threshold_onset_pct"],
                f"no measurable {p['output']} change for increments up to "
                f"{p['max_step_pct']:g} % after a reversal ({where})",
            )
        if len(found["onward"]) == 2:
            res.set("response_sensitivity_pct", float(np.mean([f[0] for f in found["onward"]])))
            res.notes["response_sensitivity_pct"] = where
        else:
            res.missing(
                "response_sensitivity_pct",
                f"no measurable {p['output']} change for increments up to "
                f"{p['sensitivity_max_pct']:g} % in the same direction ({where})",
            )
        return res

    def fit_evidence(
        self,
        step: RecordedStep,
        curves: Mapping[str, Any],
        recordings: Callable[[], Iterable[Columns]],
        label: str,
    ) -> FitEvidence:
        v = step.value("threshold_onset_pct")
        if v is None:
            v = step.value("threshold_pct")
        return FitEvidence(values={} if v is None else {"threshold_pct": v})


PROCEDURE = Threshold()


def dense(t: np.ndarray, step_s: float) -> bool:
    """Whether samples at ``t`` come often enough to average a step's window (its last
    2/3 of ``step_s``) over three or more: their median spacing at most 2/9 of a step."""
    return bool(t.size >= 2 and np.median(np.diff(t)) <= step_s * 2 / 9)


def held_until(t: np.ndarray, u: np.ndarray, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
    """For each window from ``t0``: the first instant after it where the held command
    ``u`` moves off the value it has at ``t0`` (the setpoint of the next step, even a
    part-way one a stream's SYNC caught mid-transition), at most ``t1``."""
    out = np.array(t1, dtype=float)
    for i, (a, b) in enumerate(zip(t0, t1, strict=True)):
        j0, j1 = np.searchsorted(t, [a, b])
        if j0 >= min(j1, t.size):
            continue
        moved = np.flatnonzero(u[j0:j1] != u[j0])
        if moved.size:
            out[i] = t[j0 + moved[0]]
    return out


def onset_of(deltas: np.ndarray, change: np.ndarray, sigma: np.ndarray) -> float | None:
    """The onset of a staircase's response: the kink t₀ of the least-squares fit of
    ``c = 0`` below t₀ and ``c = a·(δ − t₀) + b·(δ − t₀)²`` (a, b ≥ 0) above it, over the
    increments up to where the change first exceeds ten times its detection level (the
    response well under way); t₀ searched on a grid ten times finer than the increments.
    None when the change never clears 4σ (and MIN_DETECT) at three increments in a row."""
    ok = np.isfinite(change) & np.isfinite(sigma)
    d, c, s = deltas[ok], change[ok], sigma[ok]
    if d.size < 4:
        return None
    detect = np.maximum(4 * s, MIN_DETECT)
    above = c > detect
    runs = above[:-2] & above[1:-1] & above[2:]
    if not runs.any():
        return None
    first = int(np.flatnonzero(runs)[0])
    big = np.flatnonzero(c > 10 * detect)
    end = int(big[big > first][0]) + 1 if np.any(big > first) else d.size
    end = max(end, first + 4)
    d, c = d[:end], c[:end]
    step = float(d[1] - d[0]) if d.size > 1 else float(d[0])
    lo = 0.0
    hi = float(d[min(first + 1, d.size - 1)])
    t0s = np.arange(lo, hi + step / 20, step / 10)
    x = np.clip(d[None, :] - t0s[:, None], 0.0, None)  # one row per candidate kink
    x2 = x * x
    # least squares of c on [x, x²] per row (normal equations), then a, b clipped at 0
    s11, s12, s22 = (x2).sum(1), (x2 * x).sum(1), (x2 * x2).sum(1)
    b1, b2 = (x * c).sum(1), (x2 * c).sum(1)
    det = s11 * s22 - s12 * s12
    ok = det > 1e-12 * np.maximum(s11 * s22, 1e-300)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(ok, (b1 * s22 - b2 * s12) / det, np.where(s11 > 0, b1 / s11, 0.0))
        b = np.where(ok, (b2 * s11 - b1 * s12) / det, 0.0)
    a, b = np.maximum(a, 0.0), np.maximum(b, 0.0)
    sse = ((a[:, None] * x + b[:, None] * x2 - c[None, :]) ** 2).sum(1)
    return float(t0s[int(np.argmin(sse))]) if t0s.size else None


class Windows:
    """Count, mean and variance of ``y`` over time windows [t0, t1), from cumulative sums
    (many windows of one recording at the cost of one pass). ``t`` must be sorted."""

    def __init__(self, t: np.ndarray, y: np.ndarray) -> None:
        self.t = np.asarray(t, float)
        y = np.asarray(y, float)
        self.mean0 = float(np.mean(y)) if y.size else 0.0
        yc = y - self.mean0  # centred: sums of squares without cancellation
        self.s1 = np.concatenate([[0.0], np.cumsum(yc)])
        self.s2 = np.concatenate([[0.0], np.cumsum(yc * yc)])

    def stats(self, t0: Any, t1: Any) -> tuple[Any, Any, Any]:
        """(n, mean, population variance) of the samples with t0 ≤ t < t1."""
        i0 = np.searchsorted(self.t, t0, side="left")
        i1 = np.searchsorted(self.t, t1, side="left")
        n = i1 - i0
        with np.errstate(invalid="ignore", divide="ignore"):
            m = (self.s1[i1] - self.s1[i0]) / n
            v = (self.s2[i1] - self.s2[i0]) / n - m * m
        return n, m + self.mean0, np.maximum(v, 0.0)


def increments(top_pct: float, p: Mapping[str, Any]) -> np.ndarray:
    """The staircase's increments [%]: ``resolution_pct``, 2·…, up to ``top_pct``."""
    n = max(1, math.floor(top_pct / p["resolution_pct"] + 1e-9))
    if n > MAX_TRIALS:
        raise ValueError(f"{n} increments; at most {MAX_TRIALS} (raise resolution_pct)")
    return np.arange(1, n + 1) * p["resolution_pct"]
