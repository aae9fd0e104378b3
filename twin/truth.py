"""What the twin of a valve really does — the truths the procedures' known-answer checks,
a campaign's ``true.<column>`` and ``bench twin fit`` compare a measurement with.

Each function runs the twin (:class:`twin.solver.Twin`, the real-time solver at its
default step, on the default rig hydraulics) or reads its model (:mod:`twin.model`) and
states one figure in the bench's units: commands and spool positions relative (−1 … 1)
or in % of rated signal where named ``_pct``, pressures in bar, flows in l/min, times in
s. The parameters are a :class:`twin.params.ValveParams`; the twin is the one they
build, input side (null bias, play) included — a caller that wants it without passes
parameters without.

This module loads the compiled kernel (numba) and scipy; the procedures import it inside
the function that needs a truth, never at their top (docs/architecture.md §1).
"""

from __future__ import annotations

import functools

import numpy as np

from core.channels import Circuit

from . import model as m
from .params import ValveParams
from .response import bode_figures as _bode_figures
from .solver import DEFAULT_STEP_S, Twin
from .units import BAR, LPM

__all__ = [
    "DEFAULT_STEP_S",
    "bode_figures",
    "covered_share",
    "full_signal_share",
    "null_crossing_pct",
    "spool_steps",
    "steady_flow",
    "zero_command_leakage",
]


def steady_flow(params: ValveParams, commands_pct: np.ndarray, supply_bar: float) -> np.ndarray:
    """The twin's settled flow-meter reading [l/min] in the flow circuit at each command
    ``commands_pct`` [% of rated signal], supply ``supply_bar`` [bar], tank at 0 —
    normalised to the rated valve drop by the √ law as the flow procedure normalises a
    measurement, ``q·√(Δp_rated/Δp_v)`` with ``Δp_v = p_s − |p_A − p_B|``. Each command
    from rest (:meth:`Twin.reset`: placed there, hydraulics settled for 0.1 s)."""
    tw = Twin(params, Circuit.FLOW)
    commands = np.asarray(commands_pct, dtype=float)
    q = np.empty(commands.size)
    for i, c in enumerate(commands):
        tw.reset(c / 100, supply_bar * BAR, 0.0)
        S = tw.S
        dp_v = supply_bar - abs(S[m.PA] - S[m.PB]) / BAR
        q[i] = S[m.QM] / LPM * np.sqrt(params.rated_dp_bar / dp_v)
    return q


def null_crossing_pct(params: ValveParams, supply_bar: float, level_share: float = 0.005) -> float:
    """The twin's null [% of rated signal]: the command at which its settled flow crosses
    zero — the midpoint of the commands where the plain twin (no play, no bias) passes
    ±``level_share`` of its rated flow (so that a lapped valve's flat zone has a centre),
    each found by bisection on :func:`steady_flow`, plus the twin's own null bias (its
    input side shifts the whole curve by it)."""
    plain = params.replace(hysteresis_pct=0.0, threshold_pct=0.0, null_bias_pct=0.0)
    level = level_share * params.rated_flow_lpm

    def crossing(target: float) -> float:
        lo, hi = -20.0, 20.0
        for _ in range(30):  # 40 %/2^30: far below any figure's resolution
            mid = 0.5 * (lo + hi)
            q = float(steady_flow(plain, np.array([mid]), supply_bar)[0])
            lo, hi = (mid, hi) if q < target else (lo, mid)
        return 0.5 * (lo + hi)

    return 0.5 * (crossing(level) + crossing(-level)) + params.null_bias_pct


def full_signal_share(params: ValveParams, sign: float) -> float:
    """The share of its rated flow a twin passes at full signal on one side (+1: P→A,
    −1: P→B), from the model's flow curve: the input side keeps the spool short of full
    stroke on the branch that reaches the end (null bias and half the hysteresis), so the
    opening is ``y − o`` of ``1 − o``, ``g(y − o)/g(1 − o)`` with g the flow curve."""
    b, h = params.null_bias_pct / 100, params.hysteresis_pct / 100
    y = min(1.0, 1.0 - sign * b - h / 2)
    lap = params.overlap_pa_pct if sign > 0 else params.overlap_pb_pct
    curve = m.curve_points(params)
    full = m.curve_area(1.0 - lap / 100, curve)
    return m.curve_area(max(0.0, y - lap / 100), curve) / full if full > 0 else 0.0


@functools.lru_cache(maxsize=64)
def zero_command_leakage(params: ValveParams, supply_bar: float) -> float:
    """The twin's steady tank-line flow [l/min] in the leakage circuit at zero command
    and supply ``supply_bar`` [bar]: the mean over the two spool positions ``−b ± h/2``
    where zero command leaves the spool on each branch of a slow cycle (b the null bias,
    h the hysteresis, relative), pilot flow included."""
    plain = params.replace(hysteresis_pct=0.0, threshold_pct=0.0, null_bias_pct=0.0)
    tw = Twin(plain, Circuit.LEAKAGE)
    b, h = params.null_bias_pct / 100, params.hysteresis_pct / 100
    flows = []
    for y in (-b + h / 2, -b - h / 2):
        tw.reset(y, supply_bar * BAR, 0.0)
        flows.append(float(tw.S[m.QT]) / LPM)
    return 0.5 * (flows[0] + flows[1])


def covered_share(params: ValveParams, supply_bar: float) -> float:
    """Internal leakage at full signal as a share of that at null (dimensionless), for
    the twin at ``supply_bar`` [bar]: with the spool at its stops the ports are held open
    to P and T, and what leaks to tank crosses the covered lands at full drop. The
    leakage circuit's tank flow, pilot flow off, settled (0.05 s) at 0 and at ±100 %:
    ``(q(+1) + q(−1)) / (2·q(0))``, 0 when nothing leaks at null."""
    plain = params.replace(pilot_flow_lpm=0.0, hysteresis_pct=0.0, threshold_pct=0.0)
    tw = Twin(plain, Circuit.LEAKAGE)
    flows = []
    for u in (0.0, 1.0, -1.0):
        tw.reset(u, supply_bar * BAR, 0.0)
        tw.hold(0.05, u, supply_bar * BAR)
        flows.append(tw.S[m.QT] / LPM)
    return 0.5 * (flows[1] + flows[2]) / flows[0] if flows[0] > 0 else 0.0


def spool_steps(
    params: ValveParams, levels: np.ndarray, hold_s: float, supply_bar: float
) -> tuple[np.ndarray, np.ndarray]:
    """(t [s], spool position, relative) of the twin in the flow circuit at
    ``supply_bar`` [bar], from rest at zero command through the command ``levels``
    (relative), each held ``hold_s`` (at least two solver steps), at DEFAULT_STEP_S — as
    a DAC puts a step out and the twin device applies it: the level changes at its edge
    (k·hold_s) and is held (the kernel's hold mode), so the spool at an edge has not yet
    moved. Times are those of the states: the end of each step."""
    tw = Twin(params, Circuit.FLOW, hold=True)
    tw.reset(0.0, supply_bar * BAR, 0.0)
    n = max(2, round(hold_s / DEFAULT_STEP_S))
    u = np.repeat(np.asarray(levels, dtype=float), n)
    out = tw.advance(u, supply_bar * BAR)
    return (np.arange(u.size) + 1) * DEFAULT_STEP_S, out[:, 0]


def bode_figures(
    params: ValveParams, amplitude: float, f_lo_hz: float, f_hi_hz: float
) -> tuple[float, float]:
    """(f_−3dB, f_−90°) [Hz] of the twin's spool (its spool model, input side included)
    at ``amplitude`` (relative), each the first frequency in [f_lo_hz, f_hi_hz] where the
    amplitude ratio falls to −3 dB, or the phase lag reaches 90°; NaN where none is."""
    return _bode_figures(m.pack(params, Circuit.FLOW), amplitude, f_lo_hz, f_hi_hz)
