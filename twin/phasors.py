"""Signal-analysis helpers the twin's responses (:mod:`twin.response`) share with the
procedures' evaluations: the least-squares phasor at one frequency and the interpolated
first crossing of a level. Plain numpy — neither the kernel (numba) nor scipy."""

from __future__ import annotations

import math

import numpy as np


def harmonic(t: np.ndarray, x: np.ndarray, f: float) -> complex:
    """Least-squares phasor of ``x`` at frequency ``f`` [Hz]: x ≈ c + d·t + Re/Im parts.

    Returns X such that ``x(t) ≈ |X|·sin(2πft + arg X)`` (sine reference, as the command).
    A mean and a linear drift are fitted alongside so offsets and slow drift do not leak
    into the phasor; over an integer number of periods this equals a single-bin DFT.
    """
    return complex(harmonics(t, np.asarray(x)[:, None], f)[0])


def harmonics(t: np.ndarray, xs: np.ndarray, f: float) -> np.ndarray:
    """:func:`harmonic` of each column of ``xs`` (samples × signals), in one least-squares
    solve: the phasors, complex, one per column."""
    w = 2 * math.pi * f
    tc = t - t.mean()
    A = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t), tc])
    coef, *_ = np.linalg.lstsq(A, xs, rcond=None)
    return np.asarray(coef[0] + 1j * coef[1])


def first_crossing(t: np.ndarray, x: np.ndarray, level: float) -> float:
    """Time at which ``x`` first reaches ``level`` (rising if level > x[0]); NaN if it
    never does. Between the last sample short of the level and the first at or past it,
    the crossing of the cubic through the four samples around them (two either side; the
    straight line where there are not four): a response sampled coarsely against its
    time scale (a 5 ms step at 1 kHz) reads within a few µs of its continuous crossing,
    where a straight line between samples errs by up to h²·x''/(8·x') (40 µs)."""
    rising = level >= x[0]
    hit = np.nonzero(x >= level if rising else x <= level)[0]
    if hit.size == 0:
        return math.nan
    i = int(hit[0])
    if i == 0:
        return float(t[0])
    x0, x1 = x[i - 1], x[i]
    frac = (level - x0) / (x1 - x0)
    if 2 <= i < len(x) - 1:
        frac = _cubic_crossing(t[i - 2 : i + 2], x[i - 2 : i + 2], level, frac)
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def _cubic_crossing(t4: np.ndarray, x4: np.ndarray, level: float, linear: float) -> float:
    """The first root in [0, 1] of p(s) = level, p the cubic through the four samples,
    s the position between the middle two; ``linear`` if none is real (noise)."""
    span = float(t4[2] - t4[1])
    s4 = (np.asarray(t4, dtype=float) - t4[1]) / span
    coef = np.polyfit(s4, np.asarray(x4, dtype=float) - level, 3)
    roots = np.roots(coef)
    real = roots[np.abs(roots.imag) < 1e-9].real
    inside = real[(real >= -1e-12) & (real <= 1 + 1e-12)]
    return float(np.clip(inside.min(), 0.0, 1.0)) if inside.size else linear
