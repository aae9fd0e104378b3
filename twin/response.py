"""Spool step and frequency response of the twin (the signal-analysis helpers it shares
with the measurement procedures are in :mod:`twin.phasors`, numba-free).

These run the spool part of the twin alone (no hydraulics), which is what catalogue
step-response and Bode figures describe (spool position, or no-load flow, which is
proportional to it).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from . import model as m
from .phasors import first_crossing, harmonic, harmonics  # noqa: F401 (re-exported)

#: −3 dB as an amplitude ratio
MINUS_3DB = 10 ** (-3 / 20)


def _fresh_state(P: np.ndarray) -> np.ndarray:
    S = np.zeros(m.NS)
    S[m.Z] = S[m.UE] = -P[m.BIAS]
    S[m.Y] = S[m.UE]
    return S


def _step_for(f: float | None = None) -> float:
    return 10e-6 if f is None else min(10e-6, 1.0 / (400.0 * f))


def step_response(
    P: np.ndarray, amplitude: float, duration_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Spool position after a command step 0 → ``amplitude`` (relative) from rest."""
    dt = _step_for()
    n = max(2, round(duration_s / dt))
    out = np.empty((n, 1))
    m.spool_only(P, _fresh_state(P), np.full(n, float(amplitude)), dt, 1, out)
    return (np.arange(n) + 1) * dt, out[:, 0]


def step_time(P: np.ndarray, amplitude: float, to_frac: float, horizon_s: float = 0.5) -> float:
    """Time [s] for the spool to first reach ``to_frac`` of a step of ``amplitude``.

    A figure "to 100 %" is taken at 99 %: a second-order spool that does not overshoot
    reaches 100 % only asymptotically.
    """
    t, y = step_response(P, amplitude, horizon_s)
    return first_crossing(t, y, amplitude * min(to_frac, 0.99))


def spool_frequency_response(P: np.ndarray, amplitude: float, f: float) -> complex:
    """Spool-over-command phasor ratio for a sine of ``amplitude`` (relative) at ``f`` Hz,
    from rest; the first ≥ 4 periods (≥ 20 ms) settle, the next 2 are fitted."""
    dt = _step_for(f)
    period = 1.0 / f
    settle = max(4, math.ceil(0.02 / period))
    n_per = max(8, round(period / dt))
    dt = period / n_per
    n = (settle + 2) * n_per
    t = (np.arange(n) + 1) * dt
    u = amplitude * np.sin(2 * math.pi * f * t)
    out = np.empty((n, 1))
    m.spool_only(P, _fresh_state(P), u, dt, 1, out)
    k = settle * n_per
    return harmonic(t[k:], out[k:, 0], f) / harmonic(t[k:], u[k:], f)


def gain_phase(h: complex) -> tuple[float, float]:
    """(amplitude ratio, phase in degrees unwrapped to (−270, 90])."""
    ph = math.degrees(math.atan2(h.imag, h.real))
    if ph > 90:
        ph -= 360
    return abs(h), ph


def find_frequency(
    fun: Callable[[float], float], f_lo: float, f_hi: float, points: int = 12
) -> float:
    """First frequency in [f_lo, f_hi] where ``fun`` changes sign from + to −, found on a
    log grid and refined by Brent's method; NaN if there is none."""
    from scipy.optimize import brentq  # 0.6 s to import: not with every command's start

    grid = np.geomspace(f_lo, f_hi, points)
    prev_f, prev_v = grid[0], fun(grid[0])
    if prev_v <= 0:
        return math.nan
    for f in grid[1:]:
        v = fun(f)
        if v <= 0:
            return float(
                np.exp(
                    brentq(lambda lf: fun(math.exp(lf)), math.log(prev_f), math.log(f), xtol=1e-10)
                )
            )
        prev_f, prev_v = f, v
    return math.nan


def bode_figures(P: np.ndarray, amplitude: float, f_lo: float, f_hi: float) -> tuple[float, float]:
    """(f_−3dB, f_−90°) in Hz of the spool at ``amplitude``, searched in [f_lo, f_hi]."""

    def mag(f: float) -> float:
        return gain_phase(spool_frequency_response(P, amplitude, f))[0] - MINUS_3DB

    def phase(f: float) -> float:
        return gain_phase(spool_frequency_response(P, amplitude, f))[1] + 90.0

    return find_frequency(mag, f_lo, f_hi), find_frequency(phase, f_lo, f_hi)
