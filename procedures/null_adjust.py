"""The live figures of an adjustment around null (``bench adjust``): a slow triangle of a
few % of rated signal on the flow circuit, repeated, the way a technician sets the null;
every update evaluates the latest whole period of it through the flow procedure's own
evaluation (:class:`procedures.flow.Flow`: lag correction, loop branches, normal flow
curve, gain lines, zero crossing).

Figures, each over one period of the triangle (±A, the excitation's amplitude):

- ``null_bias_pct``: the flow procedure's null bias — the command at which the normal
  flow curve crosses zero flow [% of rated signal];
- ``flow_gain_pos_lpm_per_pct`` / ``flow_gain_neg_lpm_per_pct``: the slopes of the flow
  procedure's gain lines fitted from 10 % to 90 % of each side's flow *at ±A* — the flow
  gain near null [l/min per %], and ``flow_gain_lpm_per_pct`` their mean;
- ``symmetry_pct``: ``|g₊ − g₋| / max(g₊, g₋) · 100`` of those two gains;
- ``hysteresis_pct``: the widest input distance of the loop's branches [% of signal].

Their expanded uncertainty, a cheap one per update: ``U = k·√(u_fit² + u_B²)``, k = 2,
with ``u_fit`` the standard error the evaluation states of its own fits on this period
(the gain-line intercepts for the null, each line's slope for its gain, the branch widths'
scatter for the hysteresis; the symmetry's from the gains' by propagation) and ``u_B`` the
transducers' Type B contributions (the command output, flow meter and pressures, within
their stated accuracies) — the budget entries other than the repeatability of the GUM
evaluation (:func:`procedures.uncertainty.step_uncertainty`), evaluated once, on the
first whole period.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from core.channels import Circuit
from devices.base import Recording
from devices.waveforms import Ramp, closed_cycles

from .base import Action, Plan, ValveInfo
from .flow import GAIN_FROM
from .flow import PROCEDURE as FLOW

#: the live figures, in the order they are shown
FIGURES = (
    "null_bias_pct",
    "flow_gain_lpm_per_pct",
    "flow_gain_pos_lpm_per_pct",
    "flow_gain_neg_lpm_per_pct",
    "symmetry_pct",
    "hysteresis_pct",
)
UNITS = {
    "null_bias_pct": "%",
    "flow_gain_lpm_per_pct": "l/min per %",
    "flow_gain_pos_lpm_per_pct": "l/min per %",
    "flow_gain_neg_lpm_per_pct": "l/min per %",
    "symmetry_pct": "%",
    "hysteresis_pct": "%",
}
#: coverage factor of the live U (normal distribution, 95.45 %)
K = 2.0


@dataclass(frozen=True)
class Excitation:
    """The triangle around null: ±``amplitude_pct`` [% of rated signal], ``ramp_time_s``
    [s] a sweep from −A to +A (a period is two), sampled at ``sample_rate_hz`` [Hz], at
    ``supply_bar`` [bar] on the flow circuit."""

    amplitude_pct: float = 5.0
    ramp_time_s: float = 0.5
    sample_rate_hz: float = 500.0
    supply_bar: float = 70.0

    @property
    def period_s(self) -> float:
        return 2.0 * self.ramp_time_s

    @property
    def approach_s(self) -> float:
        """The quick approach from 0 to +A that begins each acquisition [s]."""
        return float(FLOW.approach_s(self.params))

    @property
    def params(self) -> dict[str, Any]:
        """The flow procedure's parameters of one period of it."""
        return {
            "amplitude_pct": self.amplitude_pct,
            "ramp_time_s": self.ramp_time_s,
            "cycles": 1,
            "sample_rate_hz": self.sample_rate_hz,
        }

    def plan(self) -> Plan:
        """The flow procedure's plan of one period (what a window is evaluated as)."""
        return Plan(
            FLOW.name,
            self.params,
            [
                Action(
                    Circuit.FLOW,
                    self.supply_bar,
                    self.waveform(1),
                    self.sample_rate_hz,
                    "ramp",
                )
            ],
        )

    def waveform(self, cycles: int) -> Ramp:
        """One acquisition: 0 → +A, ``cycles`` periods, back to 0."""
        return closed_cycles(
            self.amplitude_pct / 100, self.ramp_time_s, max(1, int(cycles)), self.approach_s
        )


def window(rec: Recording, exc: Excitation) -> Recording:
    """``rec`` (the latest whole period of the triangle, any phase) laid where the flow
    procedure's plan of one period has its slow cycle: times shifted to start at the
    approach's end."""
    import dataclasses

    return dataclasses.replace(rec, t=rec.t - rec.t[0] + exc.approach_s)


def _slope_se(levels: np.ndarray, mid: np.ndarray, q_side: float, sign: float) -> float:
    """The standard error of one gain line's slope [l/min per %], refitted as
    :func:`procedures.flow.gain_lines` fits it (flow over command, GAIN_FROM … 90 % of
    the side's flow)."""
    sel = (sign * levels > GAIN_FROM * q_side) & (sign * levels < 0.90 * q_side)
    sel &= np.isfinite(mid)
    if sel.sum() < 5:
        return math.nan
    _, cov = np.polyfit(mid[sel], levels[sel], 1, cov=True)
    return float(math.sqrt(max(cov[0, 0], 0.0)))


@dataclass
class Figures:
    """One evaluation of a period: ``values`` by figure (None: not determined, ``notes``
    says why), ``u_fit`` their standard errors from the fits (same units), and the raw
    flow characteristics (``flow``) for the GUM's Type B pass."""

    values: dict[str, float | None]
    u_fit: dict[str, float]
    notes: dict[str, str]
    flow: dict[str, float | None]
    mean_flow_lpm: float


def evaluate(rec: Recording, exc: Excitation, valve: ValveInfo) -> Figures:
    """The figures of one whole period ``rec`` (its own time base) — see the module."""
    win = window(rec, exc)
    res = FLOW.evaluate([win], exc.plan(), valve)
    ch = res.characteristics
    values = _figures_of(ch)
    g_pos, g_neg = values["flow_gain_pos_lpm_per_pct"], values["flow_gain_neg_lpm_per_pct"]
    notes = {k: res.notes[k] for k in FIGURES if k in res.notes and values.get(k) is None}
    if values["flow_gain_lpm_per_pct"] is None and "flow_gain_pos_lpm_per_pct" in res.notes:
        notes["flow_gain_lpm_per_pct"] = res.notes["flow_gain_pos_lpm_per_pct"]
    u_fit: dict[str, float] = {}
    stated = res.curves.get("uncertainty") or {}
    for k in ("null_bias_pct", "hysteresis_pct"):
        if isinstance(stated.get(k), int | float):
            u_fit[k] = float(stated[k])
    if g_pos is not None and g_neg is not None and "levels" in res.curves:
        levels = np.asarray(res.curves["levels"])
        mid = 0.5 * (np.asarray(res.curves["u_up"]) + np.asarray(res.curves["u_down"]))
        q_pos, q_neg = ch.get("rated_flow_pos_lpm") or 0.0, ch.get("rated_flow_neg_lpm") or 0.0
        s_pos = _slope_se(levels, mid, q_pos, 1.0)
        s_neg = _slope_se(levels, mid, q_neg, -1.0)
        u_fit["flow_gain_pos_lpm_per_pct"] = s_pos
        u_fit["flow_gain_neg_lpm_per_pct"] = s_neg
        u_fit["flow_gain_lpm_per_pct"] = 0.5 * math.hypot(s_pos, s_neg)
        top = max(abs(g_pos), abs(g_neg))
        u_fit["symmetry_pct"] = 100.0 * math.hypot(s_pos, s_neg) / top if top > 0 else math.nan
    flow = np.asarray(rec["flow"]) if "flow" in rec.data else np.zeros(1)
    return Figures(values, u_fit, notes, dict(ch), float(np.nanmean(flow)))


def type_b(
    rec: Recording,
    exc: Excitation,
    valve: ValveInfo,
    figures: Figures,
    sensors: Mapping[str, Any],
    command: Any = None,
) -> dict[str, float]:
    """u_B of each figure: the transducers' part of the GUM evaluation of the flow
    evaluation of ``rec`` (:mod:`procedures.uncertainty`, its Type B inputs: each channel
    read with a stated accuracy, a gain and an offset error, rectangular), √Σ(c_i·u_i)²
    with ``c_i·u_i = (f(x_i + u_i) − f(x_i − u_i))/2`` through the flow evaluation — the
    GUM's own contributions, at a fold the larger one-sided change (its rule). The
    repeatability is left out: the fits' standard errors state it per period. Two
    evaluations an input (about 20, a tenth of a second)."""
    from .uncertainty import Evaluations, channel_errors, run_jobs, type_b_inputs

    plan = exc.plan()
    recs = FLOW.evaluated([window(rec, exc)], plan.params)
    read = set(FLOW.channels_read(plan.params))
    channels = sorted({c for r in recs for c in r.data} & read)
    inputs = type_b_inputs(channel_errors(sensors, command, channels))
    jobs: list[Any] = []
    for i in inputs:
        for sign in (+1.0, -1.0):
            d = sign * i.u
            jobs.append(("shift", i.channel, *((d, 0.0) if i.kind == "gain" else (0.0, d))))
    state = Evaluations(FLOW.name, list(recs), plan, valve, [{}])
    got = [_figures_of(ch) for ch in run_jobs(state, jobs)]
    out: dict[str, float] = {}
    for n in FIGURES:
        y = figures.values.get(n)
        if y is None:
            continue
        total = 0.0
        for j in range(len(inputs)):
            hi, lo = got[2 * j].get(n), got[2 * j + 1].get(n)
            if hi is None or lo is None:
                total = math.nan
                break
            c = (hi - lo) / 2
            one_sided = max(abs(hi - y), abs(lo - y))
            if n in FOLDED and (hi - y) * (lo - y) > 0 and abs(c) < 0.5 * one_sided:
                c = one_sided  # at the fold: both one way
            total += c * c
        out[n] = math.sqrt(total)
    return out


#: the figures that are an absolute value or a maximum (folded at 0: the GUM's rule)
FOLDED = ("symmetry_pct", "hysteresis_pct")


def _figures_of(ch: Mapping[str, Any]) -> dict[str, float | None]:
    """The figures of one flow evaluation's characteristics."""
    g_pos, g_neg = ch.get("flow_gain_pos_lpm_per_pct"), ch.get("flow_gain_neg_lpm_per_pct")
    return {
        "null_bias_pct": ch.get("null_bias_pct"),
        "flow_gain_pos_lpm_per_pct": g_pos,
        "flow_gain_neg_lpm_per_pct": g_neg,
        "flow_gain_lpm_per_pct": None if g_pos is None or g_neg is None else 0.5 * (g_pos + g_neg),
        "symmetry_pct": ch.get("symmetry_pct"),
        "hysteresis_pct": ch.get("hysteresis_pct"),
    }


def expanded(u_fit: Mapping[str, float], u_b: Mapping[str, float]) -> dict[str, float | None]:
    """U = K·√(u_fit² + u_B²) of each figure (None where the fit states none)."""
    out: dict[str, float | None] = {}
    for n in FIGURES:
        a = u_fit.get(n)
        if a is None or not math.isfinite(a):
            out[n] = None
            continue
        b = u_b.get(n, 0.0)
        out[n] = K * math.hypot(a, b if math.isfinite(b) else 0.0)
    return out


def beyond(figures: Figures) -> str | None:
    """Where the null lies when a period shows no zero crossing: ``"+"`` when the flow
    stays negative over the whole triangle (the null lies beyond +A), ``"-"`` when it
    stays positive (beyond −A); None when the null was found."""
    if figures.values["null_bias_pct"] is not None:
        return None
    return "+" if figures.mean_flow_lpm < 0 else "-"
