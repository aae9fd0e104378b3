"""Step response, flow circuit (ISO 10770-1:2009 clause 8, performance tests; the step
response time after IEC 60050-351, which leaves the percentage of the change to be stated:
``response_pct``, 90 % by default; a catalogue's "0–100 % stroke" names the step).

Plan: for each amplitude A, the command steps 0 → −A → 0 → +A → 0 → −A → 0, each level
held ``hold_s``, sampled at 10 kHz. The first excursion sets the valve's play: each step
out of null then starts from the rest the valve reached coming back from the other side
(a valve with play rests off its centre by half its hysteresis, on the side it came
from), whatever ran before — so a step's figures do not depend on the previous test.

The command is a DAC's: each sample is put out at its instant and held for a sample
period (zero-order hold). The edge is where the DAC puts the new level out: the first sample
instant at or after the planned k·``hold_s`` (:func:`dac_edge`; the planned instant itself
when ``hold_s`` is a whole number of sample periods, as at the default 0.1 s), so the
valve gets an exact step at the edge and the times below count from it — whatever the
rate.

Evaluation per step edge, on the output channel (spool position by default, or flow):
initial value = mean of the last 20 % of the previous hold, final value = mean of the
last 30 % of this hold, change = final − initial:

- ``t90_ms`` (``t<p>_ms`` with ``response_pct: p``): time from the command edge to the
  first crossing of p % of the change (90 % unless the step states another), read on the
  cubic through the two samples either side of the crossing (within a few µs of the
  continuous crossing at 1 kHz; a straight line between samples erred by tens of µs);
- ``t100_ms``: the same at 99 % (a response that does not overshoot reaches 100 % only
  asymptotically; the catalogue fit uses the same reading);
- ``overshoot_pct``: the largest excursion beyond the final value, % of the change;
- ``settling_ms``: time after which the output stays within ±5 % of the change.

The characteristics ``…_a<A>`` are the mean of the two steps out of null (0 → +A after
−A, and 0 → −A after +A); every edge is kept in the curves.

A digital valve (no command DAC: the recorded command is the setpoint it held, from
the instant it held it) is read from where it took each level (:func:`held_edge`), each
level ending where it took the next. Its output is its own samples, one per SYNC,
joined by a monotone cubic onto the DAQ's instants; a crossing read where two of those
samples either side of it are more than :data:`GAP_FACTOR` × their median spacing
apart (answers missing: a pause of the SYNC stream) is not known to the join's
accuracy, and that step's figure is left out with a note, as is a step whose first
answer already shows the spool moving (:func:`moved_before`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from core.validate import Range
from devices.base import Circuit, Recording
from devices.waveforms import Steps

from . import plots
from .analysis import first_crossing
from .base import (
    AMPLITUDES,
    DYNAMIC_CHANNELS,
    IEV_351,
    Action,
    Characteristic,
    Columns,
    FitEvidence,
    LiveView,
    Param,
    PerAmplitude,
    Plan,
    Quantity,
    RecordedStep,
    Result,
    ValveInfo,
    amp_suffix,
    has_command_dac,
    held_edge,
    output_param,
    rate_param,
    with_defaults,
)

#: the percentage of the change the step response time is read at unless a step states
#: another (``response_pct``): IEC 60050-351 defines the response time to a stated
#: percentage and leaves the percentage open; 90 % is the one data sheets state
RESPONSE_PCT = 90.0


def response_key(pct: float) -> str:
    """The step response time's key for a reading at ``pct`` % (90 → ``t90_ms``)."""
    return f"t{pct:g}_ms"


def response_quantity(pct: float) -> Quantity:
    """The step response time read at ``pct`` % of the change."""
    return Quantity(
        response_key(pct),
        f"Step response time to {pct:g} %",
        "ms",
        f"Time from the command edge to the first crossing of {pct:g} % of the output's "
        "change (the percentage stated by the step's response_pct; initial value: mean of "
        "the last 20 % of the previous hold; final value: mean of the last 30 % of this "
        "hold); mean of the steps 0 → +A and 0 → −A, each from the rest reached coming back "
        "from the other side. The edge is a sample instant, where the command DAC puts the "
        "new level out and holds it; the crossing is read on the cubic through the two "
        "samples either side of it.",
        0.01,
        IEV_351,
        f"the percentage, {pct:g} %, is a stated choice (IEC 60050-351 leaves it open); mean "
        "of the steps 0 → +A and 0 → −A, each after an excursion to the other side",
    )


def response_pct_of(name: str) -> float | None:
    """The percentage of a step response time's key (``t90_ms`` → 90), None for another
    key (``t100_ms``, read at 99 %, is a diagnostic, not a stated response time)."""
    if not (name.startswith("t") and name.endswith("_ms")) or name == "t100_ms":
        return None
    try:
        return float(name[1:-3])
    except ValueError:
        return None


QUANTITY_LIST = [
    response_quantity(RESPONSE_PCT),
    Quantity(
        "t100_ms",
        "Step response time to 100 %",
        "ms",
        "As t90, at 99 % of the change (a response that does not overshoot reaches 100 % "
        "only asymptotically).",
        0.01,
        IEV_351,
        "read at 99 %: a catalogue's '0–100 %' names the step, and is read at the step "
        "response time's percentage (t90 by default)",
    ),
    Quantity(
        "overshoot_pct",
        "Overshoot",
        "%",
        "The largest excursion beyond the final value, % of the change.",
        0.1,
        IEV_351,
    ),
    Quantity(
        "settling_ms",
        "Settling time (±5 %)",
        "ms",
        "Time after the edge from which the output stays within ±5 % of the change "
        "(linearly interpolated between samples).",
        0.01,
        IEV_351,
        "the band, ±5 % of the change, is ours",
    ),
]
QUANTITIES = tuple(q.key for q in QUANTITY_LIST)
SETTLE_BAND = 0.05
#: how long each level of the truth's step sequence is held [s]
TRUTH_HORIZON_S = 0.4
#: the plan's levels, in units of the amplitude, and the edges (1-based: the edge at the
#: end of level k − 1) that step out of null: 0 → +A after −A, 0 → −A after +A
LEVELS = (0.0, -1.0, 0.0, 1.0, 0.0, -1.0, 0.0)
OUT_OF_NULL = (3, 5)


def realised_steps(params: Any, amplitude: float, supply_bar: float) -> tuple[Any, Any]:
    """(t [s], spool, relative) of the twin from rest at zero command through the plan's
    levels (LEVELS × ``amplitude``, relative) up to the last step out of null's, each held
    TRUTH_HORIZON_S: :func:`twin.truth.spool_steps`."""
    from twin.truth import spool_steps

    levels = np.asarray(LEVELS[: max(OUT_OF_NULL) + 1]) * float(amplitude)
    return spool_steps(params, levels, TRUTH_HORIZON_S, supply_bar)


class Step(PerAmplitude):
    name = "step"
    noise_biased = ("overshoot_pct",)
    folded = ("overshoot_pct",)
    title = "Step response"
    circuit = Circuit.FLOW
    params: ClassVar[Mapping[str, Param]] = {
        "amplitudes_pct": Param((list,), [25, 100], AMPLITUDES, "step amplitudes, % signal"),
        "hold_s": Param(
            (int, float), 0.1, Range(0, None, low_open=True, unit="s"), "time each level is held"
        ),
        "sample_rate_hz": rate_param(10000),
        "output": output_param(),
        "response_pct": Param(
            (int, float),
            RESPONSE_PCT,
            Range(50, 95, unit="%"),
            "the step response time is read at this % of the change (t<p>_ms)",
        ),
    }
    live = LiveView(series=("spool",), title="spool [%] over u [%]")
    compared = ("t90_ms", "t100_ms")

    quantity_list = QUANTITY_LIST

    def quantities_at(self, pct: float) -> list[Quantity]:
        """The quantities with the step response time read at ``pct`` %."""
        return [response_quantity(pct), *QUANTITY_LIST[1:]]

    def characteristics(self, params: Mapping[str, Any]) -> list[Characteristic]:
        p = with_defaults(params, self.params)
        qs = self.quantities_at(float(p["response_pct"]))
        return [q.at(self.clause, a) for a in p["amplitudes_pct"] for q in qs]

    def true_value(self, name: str, params: Any, supply_bar: float) -> float | None:
        """The twin's own noise-free step figures: the twin itself — its full model at the
        device's solver step, fed as the device feeds it (each level put out at its edge
        and held, as a DAC does) — through the plan's levels from rest at the step's
        supply, input side and play included, read with this procedure's definitions
        (each figure from the edge, where the held command changes)."""
        base, _, amp = name.rpartition("_a")
        pct = response_pct_of(base)
        if base not in QUANTITIES and pct is None:
            return None
        pct = RESPONSE_PCT if pct is None else pct
        t, y = realised_steps(params, float(amp) / 100, float(supply_bar))
        figures = [
            edge_figures(t, y, k * TRUTH_HORIZON_S, TRUTH_HORIZON_S, pct) for k in OUT_OF_NULL
        ]
        values = [f[base] for f in figures if np.isfinite(f[base])]  # as evaluate() takes them
        return float(np.mean(values)) if values else None

    def catalogue_figure(self, name: str, valve: ValveInfo, supply_bar: float) -> float | None:
        base, _, amp = name.rpartition("_a")
        pct = response_pct_of(base)
        if pct is None and base != "t100_ms":
            return None
        to = 100.0 if pct is None else pct
        for s in valve.steps(float(amp)):
            if math.isclose(s.get("to_pct", 90), to):
                return float(s["time_ms"])
        return None

    def catalogue_comparison(self, valve: ValveInfo) -> dict[str, Any] | None:
        """The catalogue's amplitudes, read at the catalogue's percentage where the valve
        file states one (``to_pct``; all its step figures at one percentage)."""
        amps = sorted({float(s["amplitude_pct"]) for s in valve.steps()})
        if not amps:
            return None
        pcts = {float(s.get("to_pct", RESPONSE_PCT)) for s in valve.steps()}
        out: dict[str, Any] = {"amplitudes_pct": amps}
        if len(pcts) == 1:
            out["response_pct"] = pcts.pop()
        return out

    def plots(
        self, curves: Mapping[str, Any], valve: ValveInfo, checks: Sequence[Any]
    ) -> list[str]:
        return [plots.steps(curves, f"{self.title} (0 → A)", checks)] if curves else []

    def plan(self, params: Mapping[str, Any], valve: ValveInfo, supply_bar: float) -> Plan:
        p = with_defaults(params, self.params)
        actions = [
            Action(
                self.circuit,
                supply_bar,
                Steps([v * a / 100 for v in LEVELS], p["hold_s"]),
                p["sample_rate_hz"],
                f"steps ±{a:g} %",
                channels=DYNAMIC_CHANNELS,
            )
            for a in p["amplitudes_pct"]
        ]
        return Plan(self.name, p, actions)

    def evaluate(self, recordings: Sequence[Recording], plan: Plan, valve: ValveInfo) -> Result:
        res = Result(self.name)
        hold = plan.params["hold_s"]
        channel = plan.params["output"]
        pct = float(plan.params.get("response_pct", RESPONSE_PCT))
        names = [q.key for q in self.quantities_at(pct)]
        for amp, rec in zip(plan.params["amplitudes_pct"], recordings, strict=True):
            y = rec[channel]
            digital = not has_command_dac(rec)
            edge = held_edge(rec, hold) if digital else dac_edge
            # each level from its edge to the next level's: a digital valve takes each
            # one late by its own amount, so a level's end is where it took the next
            taken = [edge(rec.t, k * hold) for k in range(1, len(LEVELS))]
            ends = [*taken[1:], taken[-1] + hold]
            # a digital valve's own samples of the output: a crossing is read on the
            # cubic joining them, which is only as good as the two either side of it
            native = rec.native.get(channel) if digital else None
            if native is not None and native[0].size < 3:
                native = None
            spacing = float(np.median(np.diff(native[0]))) if native is not None else 0.0
            edges, unknown = [], []
            gapped: dict[str, list[float]] = {}
            for k, (t_edge, t_end) in enumerate(zip(taken, ends, strict=True), start=1):
                span = min(hold, t_end - t_edge)
                if digital and moved_before(rec.t, y, t_edge, span):
                    edges.append(dict.fromkeys((response_key(pct), *QUANTITIES[1:]), np.nan))
                    unknown.append(k)
                    continue
                e = edge_figures(rec.t, y, t_edge, span, pct, before_s=0.2 * hold)
                if native is not None and k in OUT_OF_NULL:
                    for q, gap in crossings_across_gaps(native[0], t_edge, e, spacing).items():
                        e[q] = np.nan
                        gapped.setdefault(q, []).append(gap)
                edges.append(e)
            out_of_null = [edges[k - 1] for k in OUT_OF_NULL]
            # each figure's notes: the steps left out and why — the reason a figure no
            # step gave is missing, the caveat of one that is not — after the percentage
            # a response time was read at
            notes: dict[str, list[str]] = {q: [] for q in names}
            read_at: dict[str, list[str]] = {q: [] for q in names}
            if not math.isclose(pct, RESPONSE_PCT):
                read_at[response_key(pct)] = [f"read at {pct:g} % of the change (response_pct)"]
            for q, gaps in gapped.items():
                apart = ", ".join(
                    f"{g * 1e3:.1f} ms apart" if math.isfinite(g) else "not on both sides"
                    for g in gaps
                )
                notes[q].append(
                    f"{len(gaps)} of the {len(OUT_OF_NULL)} steps out of null left out: the "
                    f"valve's samples either side of the crossing were {apart}, more than "
                    f"{GAP_FACTOR:g} × their median spacing (the crossing is not known to "
                    "the joining cubic's 0.17 ms there)"
                )
            left = [k for k in unknown if k in OUT_OF_NULL]
            if left:
                for q in names:
                    notes[q].append(
                        f"{len(left)} of the {len(OUT_OF_NULL)} steps out of null left out: "
                        "the valve's first answer holding the new setpoint showed its spool "
                        "moving already (answers before it missed: the step's instant is not "
                        "known)"
                    )
            for q in names:
                key = q + amp_suffix(amp)
                vals = [e[q] for e in out_of_null if np.isfinite(e[q])]
                if vals:
                    res.set(key, float(np.mean(vals)))
                else:
                    why = f"no measurable {channel} response to the ±{amp:g} % step"
                    notes[q] = notes[q] or [why]
                    res.missing(key, why)
                if read_at[q] + notes[q]:
                    res.notes[key] = "; ".join(read_at[q] + notes[q])
            stride = max(1, len(rec) // 4000)
            res.curves[f"a{amp:g}"] = {
                "t": rec.t[::stride],
                "command": rec["command"][::stride],
                "output": y[::stride],
                "edges": edges,
                "hold_s": hold,
                # where the plot's step 0 → +A starts [s]
                "up_edge_s": OUT_OF_NULL[0] * hold,
            }
        return res

    def fit_evidence(
        self,
        step: RecordedStep,
        curves: Mapping[str, Any],
        recordings: Callable[[], Iterable[Columns]],
        label: str,
    ) -> FitEvidence | None:
        """The raw step responses of the spool (a flow output carries the meter's lag,
        which the spool model has not: those are left out) and the t90 figures."""
        from twin.identify import StepData

        if step.params.get("output", "spool") != "spool":
            return None
        ev = FitEvidence()
        for k, cols in enumerate(recordings()):
            cmd = np.asarray(cols["command"])
            ev.steps.append(
                StepData(
                    np.asarray(cols["t"]),
                    cmd,
                    np.asarray(cols["spool"]),
                    float(np.max(np.abs(cmd))),
                    f"{label} {k:03d}",
                )
            )
        rows: list[dict[str, float]] = []
        for name, v in step.characteristics.items():
            base, _, amp = name.rpartition("_a")
            pct = response_pct_of(base)
            if pct is not None and v:
                rows.append({"amplitude_pct": float(amp), "time_ms": round(v, 3), "to_pct": pct})
        if rows:
            ev.figures["step_response"] = rows
        return ev


def dac_edge(t: np.ndarray, planned_s: float) -> float:
    """The instant the DAC puts a level planned at ``planned_s`` out: the first sample
    instant at or after it (as :class:`devices.waveforms.Steps` renders, to 1e-9 of the
    time); ``planned_s`` itself — a sample instant at the planned rates — where it is one,
    or past the recording's end."""
    k = int(np.searchsorted(t, planned_s * (1 - 1e-9) - 1e-12))
    return float(t[k]) if k < t.size else float(planned_s)


#: a digital valve's crossing is read where its own samples either side of it are at
#: most this many times their median spacing apart: on the twin's 7 ms rise sampled
#: 2 ms apart with the gaps of an uneven SYNC stream (9000 draws), the monotone cubic
#: joining the samples read t90 within 0.17 ms of the continuous crossing for brackets
#: up to 1.25 spacings, 0.31 ms up to 1.5 and 0.56 ms up to 2 (tests/procedures/
#: test_digital_valve_evaluation.py, ``test_the_gap_factor_bounds_the_joined_crossings_error``)
GAP_FACTOR = 1.25


def crossings_across_gaps(
    tn: np.ndarray, t_edge: float, figures: Mapping[str, float], spacing_s: float
) -> dict[str, float]:
    """The crossing times of an edge at ``t_edge`` (t<p>, t100, settling: ms from the
    edge, in ``figures``) that fall between two of the valve's own samples (at ``tn``,
    ``spacing_s`` apart at the median) more than :data:`GAP_FACTOR` × that apart, or
    outside them (where the join holds the first or last): {figure: the gap [s], inf
    outside}."""
    out: dict[str, float] = {}
    limit = GAP_FACTOR * spacing_s
    for q, v in figures.items():
        if q == "overshoot_pct" or not np.isfinite(v):
            continue
        tc = t_edge + v * 1e-3
        j = int(np.searchsorted(tn, tc, side="right"))  # tn[j - 1] <= tc < tn[j]
        if j == 0 or j == tn.size:
            if tn.size and tn[-1] == tc:  # on the last sample: known
                continue
            out[q] = math.inf
        elif tn[j - 1] != tc and tn[j] - tn[j - 1] > limit:
            out[q] = float(tn[j] - tn[j - 1])
    return out


#: a digital valve's edge whose output has moved this share of the step's change by the
#: edge (its first answer holding the new setpoint) is one whose instant is not known
EDGE_MOVED = 0.02


def moved_before(t: np.ndarray, y: np.ndarray, t_edge: float, hold_s: float) -> bool:
    """Whether ``y`` had already moved :data:`EDGE_MOVED` of the step's change from the
    level before (its mean over the fifth of a hold before the edge) by the last sample
    before the edge of a digital valve (its first answer holding the new setpoint: the
    spool there is the one joined to that answer's), the change read to
    the level held ``hold_s`` from the edge: then the valve took the step between that
    answer and the one before, which were more than a SYNC period apart (a lost or late
    SYNC), and the step's instant — t<p>'s origin — is unknown."""
    prev = (t >= t_edge - 0.2 * hold_s) & (t < t_edge - 0.02 * hold_s)
    tail = (t >= t_edge + 0.7 * hold_s) & (t < t_edge + hold_s)
    at = int(np.searchsorted(t, t_edge)) - 1  # the last sample before the answer
    if prev.sum() < 2 or tail.sum() < 2 or not 0 <= at < t.size:
        return False
    y0, y1 = float(np.mean(y[prev])), float(np.mean(y[tail]))
    return abs(float(y[at]) - y0) > EDGE_MOVED * abs(y1 - y0)


def edge_figures(
    t: np.ndarray,
    y: np.ndarray,
    t_edge: float,
    hold_s: float,
    response_pct: float = RESPONSE_PCT,
    before_s: float | None = None,
) -> dict[str, float]:
    """t<p>/t100/overshoot/settling of the edge at ``t_edge`` (NaN where undefined), the
    step response time read at ``response_pct`` % of the change: the level before is
    the mean over ``before_s`` (a fifth of ``hold_s`` unless given) before the edge, the
    new level the mean over the last 30 % of the ``hold_s`` the level lasts."""
    key = response_key(response_pct)
    before = 0.2 * hold_s if before_s is None else before_s
    prev = (t >= t_edge - before) & (t < t_edge)
    seg = (t >= t_edge) & (t < t_edge + hold_s)
    tail = (t >= t_edge + 0.7 * hold_s) & (t < t_edge + hold_s)
    nan = {q: np.nan for q in (key, *QUANTITIES[1:])}
    if prev.sum() < 2 or tail.sum() < 2:
        return nan
    y0, y1 = float(np.mean(y[prev])), float(np.mean(y[tail]))
    change = y1 - y0
    noise = float(np.std(y[tail])) + 1e-15
    if abs(change) < 10 * noise:
        return nan
    ts, ys = t[seg] - t_edge, (y[seg] - y0) / change  # normalised: 0 → 1
    out = {
        key: first_crossing(ts, ys, response_pct / 100) * 1e3,
        "t100_ms": first_crossing(ts, ys, 0.99) * 1e3,
        "overshoot_pct": max(0.0, float(ys.max()) - 1.0) * 100,
    }
    # settling: where the output last comes into the band, through the band's edge on
    # the side it came from, linearly interpolated between the last sample outside and
    # the next (as t90: not a sample's time)
    outside = np.flatnonzero(np.abs(ys - 1.0) > SETTLE_BAND)
    if not outside.size:
        out["settling_ms"] = 0.0
    elif outside[-1] + 1 >= ts.size:
        out["settling_ms"] = np.nan
    else:
        i = int(outside[-1])
        edge = 1.0 + SETTLE_BAND if ys[i] > 1.0 else 1.0 - SETTLE_BAND
        frac = (ys[i] - edge) / (ys[i] - ys[i + 1])
        out["settling_ms"] = float(ts[i] + frac * (ts[i + 1] - ts[i])) * 1e3
    return out


PROCEDURE = Step()
