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
    """Time at which ``x`` first reaches ``level`` (rising if level > x[0]), linearly
    interpolated; NaN if it never does."""
    rising = level >= x[0]
    hit = np.nonzero(x >= level if rising else x <= level)[0]
    if hit.size == 0:
        return math.nan
    i = int(hit[0])
    if i == 0:
        return float(t[0])
    x0, x1 = x[i - 1], x[i]
    return float(t[i - 1] + (level - x0) / (x1 - x0) * (t[i] - t[i - 1]))
