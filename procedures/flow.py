"""Flow–signal characteristic, flow circuit (ISO 10770-1:2009 clause 8, performance tests;
terms after SAE ARP490 and Moog's servovalve terminology).

Plan: whole slow cycles (:func:`devices.waveforms.closed_cycles`): 0 → +A to set the
valve's play on its loop, then +A → −A → +A ``cycles`` times (``ramp_time_s`` per sweep),
then back to 0, with A and B joined through the flow meter; only the whole cycles are
evaluated.

Lag correction: the measuring chain delays the flow behind the command by
``τ = T/2 + 2ξ/ω_n + τ_meter`` (the command DAC's hold of a sample period T, the spool's
small-signal lag from the catalogue's smallest-amplitude Bode figures, the flow meter's
time constant from the rig's description). On a
ramp of rate r that would widen the loop by 2·r·τ and read as hysteresis; the branches are
therefore formed against the command delayed by τ, ``u(t − τ)``.

Evaluation on flow normalised to the rated valve drop by the √ law,
``q_n = q·√(Δp_rated/Δp_v)``, ``Δp_v = p_P − p_T − |p_A − p_B|``: the loop's two branches
are inverted at flow levels over the whole cycle; their horizontal distance is the
input-based hysteresis, their midpoint the *normal flow curve*. A lapped valve's flat zone
(flow levels where the normal curve's local gain is below a quarter of its gain line's: the
covered lands pass only leakage) is named and excluded from the hysteresis, which there is
a width of noise, not of the loop. Each characteristic's definition, its source and where
it departs from it are in QUANTITIES below.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from devices.base import Circuit, Recording
from twin.params import ValveParams

from . import plots
from .analysis import branch_curves, invert, smooth
from .base import (
    ARP490,
    MOOG_TERMS,
    OURS,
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
    quasi_static,
    ramp_params,
)

#: how long a command's jump is left out for, in the measuring chain's lags: a spool's
#: second-order response settles to 2 % in about 4/(ξ·ω_n), 3 to 5 of its lags 2ξ/ω_n at
#: ξ 0.6–0.8, the flow meter's first-order lag to 1 % in 5 of its time constants
SETTLE_LAGS = 10.0


def _jumps(static: np.ndarray) -> int:
    """How many runs of samples a mask leaves out."""
    return int(np.count_nonzero(np.diff(np.concatenate([[1], static.astype(int)])) == -1))


QUANTITIES = [
    Quantity(
        "rated_flow_pos_lpm",
        "Rated flow, positive signal",
        "l/min",
        "Flow at the largest positive command, normalised to the rated valve pressure drop "
        "(q·√(Δp_rated/Δp_valve)).",
        0.01,
        MOOG_TERMS,
        "normalised to the rated valve drop by the √ law from the drop measured",
    ),
    Quantity(
        "rated_flow_neg_lpm",
        "Rated flow, negative signal",
        "l/min",
        "Flow at the largest negative command, normalised to the rated valve pressure drop.",
        0.01,
        MOOG_TERMS,
        "normalised to the rated valve drop by the √ law from the drop measured",
    ),
    Quantity(
        "flow_gain_pos_lpm_per_pct",
        "Flow gain, positive side",
        "l/min per %",
        "Slope of the normal flow-gain line: the straight line fitted to the normal flow "
        "curve (midpoint of the loop's branches) between 10 % and 90 % of that side's flow.",
        0.001,
        ARP490,
        "the fitting range (10–90 % of the side's flow) is ours",
    ),
    Quantity(
        "flow_gain_neg_lpm_per_pct",
        "Flow gain, negative side",
        "l/min per %",
        "Slope of the negative side's normal flow-gain line (10–90 % of its flow).",
        0.001,
        ARP490,
        "the fitting range (10–90 % of the side's flow) is ours",
    ),
    Quantity(
        "symmetry_pct",
        "Symmetry error",
        "%",
        "|g₊ − g₋| / max(g₊, g₋) · 100 of the two flow gains.",
        0.01,
        ARP490,
    ),
    Quantity(
        "linearity_pct",
        "Linearity error",
        "%",
        "Largest horizontal distance of the normal flow curve from its nominal curve between "
        "5 % and 95 % of flow, % of rated signal. The nominal curve is the flow-gain line of "
        "a linear valve; for an inflected valve, the catalogue's flow curve, scaled to each "
        "side's measured rated flow and laid through the measured null.",
        0.01,
        ARP490,
        "for an inflected valve the nominal curve is the catalogue's, not a straight line "
        "(against a line such a valve fails by design)",
    ),
    Quantity(
        "hysteresis_pct",
        "Hysteresis",
        "%",
        "Largest difference of input between the two branches of a slow full cycle for the "
        "same flow, anywhere in the cycle (branch widths averaged over 5 % of rated flow), "
        "% of rated signal; a lapped valve's flat zone, where the covered lands pass "
        "only leakage, is excluded and named.",
        0.001,
        MOOG_TERMS,
        "the flat zone of a lapped valve is left out (its widths are noise, not loop)",
    ),
    Quantity(
        "hysteresis_at_flow_pct",
        "Where the hysteresis is largest",
        "%",
        "The flow level at which the loop is widest, % of the side's rated flow (signed: "
        "positive on the P→A side).",
        0.1,
        OURS,
        has_uncertainty=False,
    ),
    Quantity(
        "null_bias_pct",
        "Null bias",
        "%",
        "The command at which the normal flow curve crosses zero flow, % of rated signal; "
        "for a lapped valve whose flow stays at zero over a span (the flat zone), the "
        "midpoint of the two flow-gain lines' zero-flow intercepts (the construction the "
        "lap is read from). The note says which.",
        0.001,
        ARP490,
        "over a flat zone, the gain lines' intercepts' midpoint stands in for the zero "
        "crossing a flat curve has not",
    ),
    Quantity(
        "null_flat_centre_pct",
        "Centre of the flat zone",
        "%",
        "For a lapped valve whose flow stays at zero over a span (the flat zone), the "
        "midpoint of the normal flow curve's commands at the zone's two edges (±2 % of "
        "rated flow), % of rated signal: a diagnostic beside the null bias; not determined "
        "without a flat zone.",
        0.001,
        OURS,
    ),
    Quantity(
        "lap_pct",
        "Lap (total)",
        "%",
        "The separation of the two flow-gain lines' zero-flow intercepts, % of rated signal: "
        "positive overlap, negative underlap.",
        0.001,
        ARP490,
    ),
    Quantity(
        "overlap_pct",
        "Lap per control edge",
        "%",
        "Half the total lap: each edge's share of the intercepts' separation, % of rated "
        "signal (positive overlap, negative underlap).",
        0.001,
        ARP490,
        "per edge, as a catalogue states a spool's lap; ARP490 states the total",
    ),
    Quantity(
        "overlap_stroke_pct",
        "Lap per control edge, spool stroke",
        "%",
        "Half the separation, on the spool position channel, of the spool positions at the "
        "two flow-gain lines' zero-flow intercepts: each edge's lap in % of spool stroke.",
        0.001,
        OURS,
    ),
    Quantity(
        "polarity",
        "Polarity",
        "",
        "+1 if a positive command gives positive meter flow (A→B), else −1.",
        1,
        ARP490,
        has_uncertainty=False,
    ),
]
NAMES = [q.key for q in QUANTITIES]
#: commands within this many % of signal of the ramp's end take part in the rated flow
PEAK_WINDOW_PCT = 0.1
#: the normal flow-gain line is fitted from this share of a side's flow (to 90 %)
GAIN_FROM = 0.10


LINE_NAMES = (
    "flow_gain_pos_lpm_per_pct",
    "flow_gain_neg_lpm_per_pct",
    "symmetry_pct",
    "linearity_pct",
    "null_bias_pct",
    "lap_pct",
    "overlap_pct",
)
#: the branch widths are averaged over flow levels spanning this share of rated flow
#: (light: the old 5–95 % band and 10 % of the range smoothed a loop widest near null away)
SMOOTH_SHARE = 0.05
#: the zero crossing is read from the normal curve within this share of rated flow of it
NULL_FIT_LEVEL = 0.05
#: a flat zone is looked for within ±FLAT_LEVEL of rated flow of zero flow ...
FLAT_LEVEL = 0.02
#: ... and is there when the normal curve spans more than this many times the command the
#: gain lines need for that flow (the covered lands of a lapped valve pass only leakage)
FLAT_SPAN_RATIO = 2.0


def flow_band(levels: np.ndarray, q_pos: float, q_neg: float) -> np.ndarray:
    """The flow levels between 5 % and 95 % of each side's flow."""
    return ((levels > 0.05 * q_pos) & (levels < 0.95 * q_pos)) | (
        (levels < -0.05 * q_neg) & (levels > -0.95 * q_neg)
    )


@functools.lru_cache(maxsize=16)
def static_characteristics(params: ValveParams, supply_bar: float) -> dict[str, Any]:
    """What a twin's flow curve is by construction: its steady-state meter flow at 81
    commands over ±100 % (no play, no bias, no noise, no lag: each held until settled),
    normalised to the rated drop like a measurement (:func:`twin.truth.steady_flow`),
    through :func:`gain_lines`; the null bias adds the twin's own. The truth of the flow
    characteristics the parameters do not state one-to-one (lap as the flow shows it —
    clearance leakage through the covered edges makes a zero-lap spool read a little
    lap —, gains, symmetry, linearity)."""
    from twin.truth import steady_flow

    plain = params.replace(hysteresis_pct=0.0, threshold_pct=0.0, null_bias_pct=0.0)
    commands = np.linspace(-100.0, 100.0, 81)
    q = steady_flow(plain, commands, supply_bar)
    q_pos, q_neg = float(q[-1]), float(-q[0])
    levels = np.linspace(-0.97 * q_neg, 0.97 * q_pos, 500)
    mid = invert(commands, q, levels)
    out = gain_lines(levels, mid, q_pos, q_neg) or {}
    if out:
        null, _, flat = normal_null(lambda lv: invert(commands, q, lv), out, q_pos, q_neg)
        out["null_bias_pct"] = null + params.null_bias_pct
        if flat is not None:
            centre = flat_centre(lambda lv: invert(commands, q, lv), q_pos, q_neg)
            out["null_flat_centre_pct"] = centre + params.null_bias_pct
        if params.flow_curve:  # an inflected valve: against its nominal curve
            nominal = nominal_commands(levels, params.flow_curve, q_pos, q_neg, null)
            band = flow_band(levels, q_pos, q_neg) & np.isfinite(mid)
            out["linearity_pct"] = float(np.max(np.abs(mid - nominal)[band]))
    return out


def twin_gain_lines(params: ValveParams, supply_bar: float) -> Mapping[str, Any] | None:
    """The flow-gain lines ``{"pos": [g, u0], "neg": [g, u0]}`` (slope [l/min per %],
    zero-flow intercept [% of rated signal]) of the twin of ``params`` at ``supply_bar``
    [bar], read by :func:`gain_lines` from :func:`static_characteristics`; None where its
    flow curve does not cover a side's fitting range."""
    return static_characteristics(params, supply_bar).get("lines")


def flat_zone(
    level_commands: tuple[float, float], lines: Mapping[str, Any], q_pos: float, q_neg: float
) -> tuple[float, float] | None:
    """The flow levels (−ε, +ε) around zero flow over which the normal flow curve is flat,
    ε = FLAT_LEVEL of each side's rated flow: the curve's commands at −ε and +ε
    (``level_commands``) lie more than FLAT_SPAN_RATIO times as far apart as the gain
    lines need for that flow — a lapped valve's covered lands; None when the curve crosses
    zero flow with gain."""
    g_pos = abs(lines["flow_gain_pos_lpm_per_pct"])
    g_neg = abs(lines["flow_gain_neg_lpm_per_pct"])
    lo, hi = -FLAT_LEVEL * q_neg, FLAT_LEVEL * q_pos
    needed = hi / g_pos - lo / g_neg if g_pos > 0 and g_neg > 0 else math.inf
    span = level_commands[1] - level_commands[0]
    if not (math.isfinite(span) and span > FLAT_SPAN_RATIO * needed):
        return None
    return lo, hi


def normal_null(
    level_commands: Callable[[np.ndarray], np.ndarray],
    lines: Mapping[str, Any],
    q_pos: float,
    q_neg: float,
) -> tuple[float, str, tuple[float, float] | None]:
    """(null bias [%], how it was found, the flat zone): the command at which the normal
    flow curve crosses zero flow (a cubic of command over flow fitted to the curve
    within ±NULL_FIT_LEVEL of rated flow, at zero flow), or — over a flat zone
    (:func:`flat_zone`) — the midpoint of the gain lines' zero-flow intercepts
    (``lines["intercepts_null_pct"]``: the lap's own construction; the zone's centre is
    :func:`flat_centre`). ``level_commands(levels)``: the
    normal curve's command at flow levels, inverted from the branches themselves (not off
    a grid: near null the curve may be steep in command)."""
    edges = level_commands(np.array([-FLAT_LEVEL * q_neg, FLAT_LEVEL * q_pos]))
    flat = flat_zone((float(edges[0]), float(edges[1])), lines, q_pos, q_neg)
    if flat is None:
        # the crossing from the curve around it, not from one level: a cubic of command
        # over flow fitted to the normal curve within ±NULL_FIT_LEVEL of rated flow, at
        # zero flow (one level alone carries the noise of a few samples)
        band = np.linspace(-NULL_FIT_LEVEL * q_neg, NULL_FIT_LEVEL * q_pos, 81)
        cmds = level_commands(band)
        ok = np.isfinite(cmds)
        if ok.sum() >= 8:
            zero = float(np.polyval(np.polyfit(band[ok], cmds[ok], 3), 0.0))
        else:
            zero = float(level_commands(np.array([0.0]))[0])
        return zero, "zero crossing of the normal flow curve", None
    return (
        float(lines["intercepts_null_pct"]),
        (
            "midpoint of the flow-gain lines' zero-flow intercepts (a lapped valve's flow "
            f"stays at zero over the flat zone {edges[0]:.3f} … {edges[1]:.3f} %)"
        ),
        flat,
    )


def flat_centre(
    level_commands: Callable[[np.ndarray], np.ndarray], q_pos: float, q_neg: float
) -> float:
    """The centre of a flat zone [% of signal]: the midpoint of the normal curve's
    commands at its two edges (±FLAT_LEVEL of each side's rated flow)."""
    edges = level_commands(np.array([-FLAT_LEVEL * q_neg, FLAT_LEVEL * q_pos]))
    return float(0.5 * (edges[0] + edges[1]))


def nominal_commands(
    levels: np.ndarray, curve: Any, q_pos: float, q_neg: float, null: float
) -> np.ndarray:
    """The command [%] at each flow level on the catalogue's inflected flow curve
    (``[[signal_pct, flow_pct], ...]`` through the origin), each side scaled to its
    measured rated flow and laid through the measured null."""
    pts = np.asarray(curve, dtype=float)
    sig = np.concatenate([[0.0], pts[:, 0]])
    flo = np.concatenate([[0.0], pts[:, 1]])
    frac = np.where(levels >= 0, levels / q_pos, -levels / q_neg) * 100
    u = np.interp(frac, flo, sig)
    return null + np.where(levels >= 0, u, -u)


def gain_lines(
    levels: np.ndarray, mid: np.ndarray, q_pos: float, q_neg: float
) -> dict[str, Any] | None:
    """The characteristics of a normal flow curve ``mid(levels)`` (command in % at each
    flow level) that its gain lines give: each side's line fitted from GAIN_FROM to 90 % of
    its flow, their slopes, symmetry, the lap from their zero-flow intercepts (total and
    per edge), the linearity error against them (5–95 % of flow), and the intercepts'
    midpoint as a diagnostic of the null; None when a side does not cover its range."""
    fits = {}
    for name, sign, q_side in (("pos", 1.0, q_pos), ("neg", -1.0, q_neg)):
        sel = (sign * levels > GAIN_FROM * q_side) & (sign * levels < 0.90 * q_side)
        sel &= np.isfinite(mid)
        if sel.sum() < 5:
            return None
        (g, b), cov = np.polyfit(mid[sel], levels[sel], 1, cov=True)
        # the intercept -b/g and its standard error from the fit's covariance
        u0 = -b / g
        grad = np.array([b / g**2, -1 / g])
        fits[name] = (float(g), float(u0), float(np.sqrt(max(grad @ cov @ grad, 0.0))))
    (g_pos, u0_pos, s_pos), (g_neg, u0_neg, s_neg) = fits["pos"], fits["neg"]
    band = flow_band(levels, q_pos, q_neg)
    line = np.where(levels >= 0, u0_pos + levels / g_pos, u0_neg + levels / g_neg)
    dev = np.abs(mid - line)[band & np.isfinite(mid)]
    return {
        "flow_gain_pos_lpm_per_pct": g_pos,
        "flow_gain_neg_lpm_per_pct": g_neg,
        "symmetry_pct": abs(g_pos - g_neg) / max(g_pos, g_neg) * 100,
        "linearity_pct": float(dev.max()) if dev.size else None,
        "null_bias_pct": 0.5 * (u0_pos + u0_neg),
        "intercepts_null_pct": 0.5 * (u0_pos + u0_neg),
        "lap_pct": u0_pos - u0_neg,
        "overlap_pct": 0.5 * (u0_pos - u0_neg),
        "lines": {"pos": [g_pos, u0_pos], "neg": [g_neg, u0_neg]},
        # standard errors of the intercepts' mean, difference and half difference
        "uncertainty": {
            "intercepts_null_pct": 0.5 * math.hypot(s_pos, s_neg),
            "lap_pct": math.hypot(s_pos, s_neg),
            "overlap_pct": 0.5 * math.hypot(s_pos, s_neg),
        },
    }


class Flow(RampProcedure):
    name = "flow"
    noise_biased = ("hysteresis_pct", "linearity_pct")
    folded = ("symmetry_pct", "hysteresis_pct", "linearity_pct")
    title = "Flow–signal characteristic"
    circuit = Circuit.FLOW
    reads = ("command", "flow", "p_p", "p_t", "p_a", "p_b", "spool")
    params: ClassVar[Mapping[str, Param]] = {
        **ramp_params(100, 1000),
        "cycles": Param(
            (int,),
            1,
            lambda x: None if 1 <= x <= 100 else f"{x!r} is outside 1 … 100 cycles",
            "full cycles",
        ),
    }
    live = LiveView(series=("flow",), title="Q [l/min] over u [%]")
    compared = ("rated_flow_pos_lpm", "rated_flow_neg_lpm")

    quantity_list = QUANTITIES

    def catalogue_figure(self, name: str, valve: ValveInfo, supply_bar: float) -> float | None:
        key = {
            "rated_flow_pos_lpm": "rated_flow_lpm",
            "rated_flow_neg_lpm": "rated_flow_lpm",
            "hysteresis_pct": "hysteresis_pct",
            "overlap_pct": "overlap_pct",
        }.get(name)
        return valve.figure(key) if key else None

    def true_value(self, name: str, params: ValveParams, supply_bar: float) -> float | None:
        """The member's truth: hysteresis, rated flows (full stroke carries the rated
        flow, the B side times ``flow_ratio_b``, full signal
        :func:`twin.truth.full_signal_share` of it) and polarity from the parameters, the
        rest from :func:`static_characteristics`."""
        from twin.truth import full_signal_share

        rated = params.rated_flow_lpm
        direct = {
            "hysteresis_pct": params.hysteresis_pct,
            "rated_flow_pos_lpm": rated * full_signal_share(params, 1.0),
            "rated_flow_neg_lpm": rated * params.flow_ratio_b * full_signal_share(params, -1.0),
            "polarity": 1.0,
        }
        if name in direct:
            return direct[name]
        if name == "hysteresis_at_flow_pct":
            return None  # the twin's loop is as wide everywhere: no place is the truth
        static = static_characteristics(params, float(supply_bar))
        if name == "overlap_stroke_pct":  # the twin's spool follows its command at rest
            return static.get("overlap_pct")
        return static.get(name)

    def plots(
        self, curves: Mapping[str, Any], valve: ValveInfo, checks: Sequence[Any]
    ) -> list[str]:
        if "u" not in curves:
            return []
        lines = []
        for side, (g, u0) in (curves.get("gain_lines") or {}).items():
            uu = np.array([u0, 100.0 if side == "pos" else -100.0])
            lines.append((uu, g * (uu - u0), f"flow-gain line ({side})"))
        rated, lap = valve.figure("rated_flow_lpm"), max(valve.figure("overlap_pct") or 0.0, 0.0)
        if rated:  # the catalogue's characteristic: rated flow at full signal, past the lap
            uu = np.array([-100.0, -lap, lap, 100.0])
            lines.append((uu, np.array([-rated, 0.0, 0.0, rated]), "catalogue"))
        lims = plots.limits_of(checks)
        bars = [
            (at, sign, lims[name])
            for name, at, sign in (
                ("rated_flow_pos_lpm", 100.0, 1),
                ("rated_flow_neg_lpm", -100.0, -1),
            )
            if name in lims
        ]
        return [
            plots.xy(
                [(np.array(curves["u"]), np.array(curves["q"]), "Q(u)")],
                "command [% of rated signal]",
                "flow [l/min] at rated Δp",
                self.title,
                lines,
                tolerances=[
                    (at, None if lo is None else sign * lo, None if hi is None else sign * hi)
                    for at, sign, (lo, hi) in bars
                ],
            )
        ]

    def catalogue_comparison(self, valve: ValveInfo) -> dict[str, Any] | None:
        return {"ramp_time_s": 10}

    def evaluate(self, recordings: Sequence[Recording], plan: Plan, valve: ValveInfo) -> Result:
        res = Result(self.name)
        rec = self.slow_cycles(recordings[0], plan.params)
        amp = plan.params["amplitude_pct"]
        tau = chain_lag_s(rec, valve)
        u = command_seen(rec, tau) * 100  # the command as the meter sees it
        dp_v = rec["p_p"] - rec["p_t"] - np.abs(rec["p_a"] - rec["p_b"])
        with np.errstate(invalid="ignore", divide="ignore"):
            qn = rec["flow"] * np.sqrt(valve.rated_dp_bar / np.where(dp_v > 0.5, dp_v, np.nan))
        # a jump of the command (a digital valve's stream caught up at once) and the
        # valve's response to it are no points of the static curve: left out for the
        # chain's settling, 10 of its lags
        static = quasi_static(rec, SETTLE_LAGS * tau)
        ok = np.isfinite(qn) & static
        if not static.all():
            res.notes["hysteresis_pct"] = (
                f"{int((~static).sum())} samples after {_jumps(static)} jump(s) of the "
                "command left out (not quasi-static)"
            )
        if ok.sum() < 10:
            for c in NAMES:
                res.missing(c, "no supply pressure across the valve")
            return res
        u, qn = u[ok], qn[ok]
        spread = np.std(qn)
        if spread < max(0.005 * valve.rated_flow_lpm, 1e-6):
            for c in NAMES:
                res.missing(c, "no flow response to the command (dead valve or no supply)")
            return res
        polarity = 1.0 if np.corrcoef(u, qn)[0, 1] >= 0 else -1.0
        res.set("polarity", polarity)
        q = polarity * qn
        top = u >= u.max() - PEAK_WINDOW_PCT
        bottom = u <= u.min() + PEAK_WINDOW_PCT
        q_pos, q_neg = float(np.median(q[top])), float(-np.median(q[bottom]))
        res.set("rated_flow_pos_lpm", q_pos)
        res.set("rated_flow_neg_lpm", q_neg)

        levels = np.linspace(-0.97 * q_neg, 0.97 * q_pos, 500)
        # bins of 0.1 % of the amplitude: about 1/5 of a level spacing, many samples each
        (uu, qu), (ud, qd) = branch_curves(u, q, min_width=amp * 1e-3)
        u_up, u_down = invert(uu, qu, levels), invert(ud, qd, levels)
        width = u_up - u_down
        mid = 0.5 * (u_up + u_down)
        res.curves.update(
            u=u[:: max(1, u.size // 4000)],
            q=q[:: max(1, u.size // 4000)],
            levels=levels,
            u_up=u_up,
            u_down=u_down,
        )

        lines = gain_lines(levels, mid, q_pos, q_neg)
        flat, null, how = None, None, ""
        if lines is not None:

            def level_commands(lv: np.ndarray) -> np.ndarray:
                return 0.5 * (invert(uu, qu, lv) + invert(ud, qd, lv))

            null, how, flat = normal_null(level_commands, lines, q_pos, q_neg)
            if flat is not None:
                res.set("null_flat_centre_pct", flat_centre(level_commands, q_pos, q_neg))
            else:
                res.missing("null_flat_centre_pct", "no flat zone: the curve crosses zero flow")
        outside = np.ones(levels.size, bool)
        if flat is not None:
            outside = (levels < flat[0]) | (levels > flat[1])
        spacing = float(levels[1] - levels[0])
        window = max(3, round(SMOOTH_SHARE * 0.5 * (q_pos + q_neg) / spacing))
        w = smooth(np.where(outside, width, np.nan), window)
        if np.any(np.isfinite(w)):
            k = int(np.nanargmax(w))
            res.set("hysteresis_pct", float(w[k]))
            side = q_pos if levels[k] >= 0 else q_neg
            res.set("hysteresis_at_flow_pct", float(levels[k] / side * 100))
        else:
            res.all_missing(
                ["hysteresis_pct", "hysteresis_at_flow_pct"],
                "the loop branches do not overlap in flow",
            )
        if flat is not None:
            zone = f"flat zone between {flat[0]:.3g} and {flat[1]:.3g} l/min left out"
            before = res.notes.get("hysteresis_pct")
            res.notes["hysteresis_pct"] = f"{before}; {zone}" if before else zone
        if lines is None:
            for c in (*LINE_NAMES, "overlap_stroke_pct", "null_flat_centre_pct"):
                res.missing(c, "flow does not cover 10–90 % of rated flow on both sides")
            return res
        for c in LINE_NAMES:
            res.set(c, lines[c])
        res.set("null_bias_pct", null)
        res.notes["null_bias_pct"] = how
        curve = valve.figures.get("flow_curve")
        assert null is not None  # found with the gain lines
        if isinstance(curve, list) and curve:
            nominal = nominal_commands(levels, curve, q_pos, q_neg, null)
            band = flow_band(levels, q_pos, q_neg) & np.isfinite(mid) & outside
            dev = np.abs(mid - nominal)[band]
            res.set("linearity_pct", float(dev.max()) if dev.size else None)
            res.notes["linearity_pct"] = "against the catalogue's inflected flow curve"
        self._stroke_lap(res, rec, u, ok, lines)
        # standard uncertainties from the evaluation's own scatter, for a fit of the twin
        finite = w[np.isfinite(w)]
        res.curves.update(
            gain_lines=lines["lines"],
            flat_zone=flat,
            intercepts_null_pct=lines["intercepts_null_pct"],
            uncertainty={
                **lines["uncertainty"],
                "null_bias_pct": lines["uncertainty"]["intercepts_null_pct"],
                "hysteresis_pct": float(np.std(finite) / np.sqrt(max(1, finite.size / window)))
                if finite.size > 1
                else None,
                "rated_flow_pos_lpm": float(np.std(q[top]) / np.sqrt(max(1, top.sum()))),
                "rated_flow_neg_lpm": float(np.std(q[bottom]) / np.sqrt(max(1, bottom.sum()))),
            },
        )
        if not math.isclose(amp, 100):
            res.notes["rated_flow_pos_lpm"] = f"flow at ±{amp:g} % signal (ramp amplitude)"
        return res

    @staticmethod
    def _stroke_lap(
        res: Result, rec: Recording, u: np.ndarray, ok: np.ndarray, lines: Mapping[str, Any]
    ) -> None:
        """The lap per edge in % of stroke, from the spool channel: half the distance of
        the spool positions at the gain lines' zero-flow intercepts (the normal spool
        curve, both branches averaged)."""
        y = np.asarray(rec["spool"])[ok] * 100 if "spool" in rec.data else np.empty(0)
        if y.size != u.size or not np.all(np.isfinite(y)):
            res.missing("overlap_stroke_pct", "no spool position channel in this acquisition")
            return
        (uu, yu), (ud, yd) = branch_curves(u, y, min_width=0.05)
        u0 = np.array([lines["lines"]["pos"][1], lines["lines"]["neg"][1]])
        spool = 0.5 * (np.interp(u0, uu, yu) + np.interp(u0, ud, yd))
        res.set("overlap_stroke_pct", 0.5 * float(spool[0] - spool[1]))

    def fit_evidence(
        self,
        step: RecordedStep,
        curves: Mapping[str, Any],
        recordings: Callable[[], Iterable[Columns]],
        label: str,
    ) -> FitEvidence:
        """Rated flows per side at full signal, hysteresis and null bias as evaluated,
        the gain lines for the lap (and how this evaluation reads them off a twin:
        :func:`twin_gain_lines`), and the evaluation's own uncertainties."""
        ev = FitEvidence(
            gain_lines=curves.get("gain_lines") or None,
            supply_bar=step.supply_pressure_bar,
            twin_gain_lines=twin_gain_lines,
        )
        for key, name in (
            ("rated_flow_pos", "rated_flow_pos_lpm"),
            ("rated_flow_neg", "rated_flow_neg_lpm"),
            ("hysteresis_pct", "hysteresis_pct"),
            ("null_bias_pct", "null_bias_pct"),
        ):
            v = step.value(name)
            if v is not None:
                ev.values[key] = v
        u = curves.get("uncertainty") or {}
        ev.uncertainty = {k: float(v) for k, v in u.items() if isinstance(v, int | float)}
        return ev


PROCEDURE = Flow()
