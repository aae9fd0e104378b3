"""Signal analysis shared by the evaluations: loop branches, binned curves, inversion at
output levels, interpolated crossings. All robust to noise, quantisation and offsets."""

from __future__ import annotations

import math

import numpy as np

from twin.phasors import first_crossing, harmonic, harmonics

__all__ = [
    "branch_curves",
    "crossing_log",
    "crossing_log_spread",
    "directions",
    "first_crossing",
    "harmonic",
    "harmonics",
    "invert",
    "loop",
    "smooth",
]


def _binned(u: np.ndarray, x: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean of u and median of x in bins of u of ``width``; bins without samples are
    dropped. Vectorised: one sort by (bin, x), then each bin's middle element(s)."""
    if u.size == 0:
        return np.empty(0), np.empty(0)
    idx = np.floor((u - u.min()) / width).astype(np.int64)
    # one sort by (bin, x): x mapped into [0, 1) added to the bin number (an argsort of
    # one float key is several times quicker than a two-key lexsort)
    lo, span = float(np.min(x)), float(np.ptp(x))
    frac = (x - lo) / (span * (1 + 1e-9)) if span > 0 else np.zeros_like(x)
    order = np.argsort(idx + frac, kind="stable")
    idx, xs, us = idx[order], x[order], u[order]
    starts = np.flatnonzero(np.concatenate([[True], idx[1:] != idx[:-1]]))
    counts = np.diff(np.concatenate([starts, [idx.size]]))
    centers = np.add.reduceat(us, starts) / counts
    meds = 0.5 * (xs[starts + (counts - 1) // 2] + xs[starts + counts // 2])
    return centers, meds


def directions(u: np.ndarray) -> np.ndarray:
    """The command's change at each sample (the last repeats the one before): > 0 on a
    rising branch, < 0 on a falling one."""
    du = np.diff(u, append=u[-1])
    du[-1] = du[-2] if du.size > 1 else 0.0
    return du


def branch_curves(
    u: np.ndarray,
    x: np.ndarray,
    samples_per_bin: int = 5,
    min_width: float = 0.0,
    keep: np.ndarray | None = None,
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The rising-command and falling-command branches of a loop, each as (u, x) binned in
    u with at least ``samples_per_bin`` samples and ``min_width`` a bin (median: noise-
    and spike-robust); ``keep``: only the samples it selects (bins sized on the whole)."""
    du = directions(u)
    step = np.median(np.abs(du[du != 0])) if np.any(du != 0) else 1.0
    width = max(samples_per_bin * step, min_width, 1e-12)
    up, down = du > 0, du < 0
    if keep is not None:
        up, down = up & keep, down & keep
    return _binned(u[up], x[up], width), _binned(u[down], x[down], width)


def invert(u: np.ndarray, x: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """Command at which a branch x(u) reaches each of ``levels`` (NaN outside its range).

    The branch is first made monotone (running maximum, or minimum for a falling
    characteristic), so noise cannot make the inverse multivalued."""
    if u.size < 2:
        return np.full(levels.shape, np.nan)
    rising = np.polyfit(u, x, 1)[0] >= 0
    xm = np.maximum.accumulate(x) if rising else np.minimum.accumulate(x)
    if not rising:
        u, xm = u[::-1], xm[::-1]
    keep = np.concatenate([[True], np.diff(xm) > 0])
    u, xm = u[keep], xm[keep]
    if u.size < 2:
        return np.full(levels.shape, np.nan)
    out = np.interp(levels, xm, u)
    out[(levels < xm[0]) | (levels > xm[-1])] = np.nan
    return out


def loop(
    u: np.ndarray, x: np.ndarray, levels: np.ndarray, min_width: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(u_up, u_down) at each output level: the loop's two branches inverted."""
    (uu, xu), (ud, xd) = branch_curves(u, x, min_width=min_width)
    return invert(uu, xu, levels), invert(ud, xd, levels)


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over n points, ignoring NaN (NaN where a window has none)."""
    if n <= 1:
        return x
    good = np.isfinite(x)
    k = np.ones(n)
    num = np.convolve(np.where(good, x, 0.0), k, mode="same")
    den = np.convolve(good.astype(float), k, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def crossing_log_spread(f: np.ndarray, y: np.ndarray, level: float) -> float:
    """An estimate [Hz] of the error of :func:`crossing_log`'s linear interpolation: its
    distance from the mean crossing of the two parabolas (in log f) through the three
    neighbouring points on either side of the crossing (they bracket a smooth curve's
    crossing, their mean is a higher-order estimate); 0 where the points allow none."""
    x = crossing_log(f, y, level)
    below = np.flatnonzero(y < level)
    if x is None or below.size == 0:
        return 0.0
    i = int(below[0])
    found = []
    for lo in (i - 2, i - 1):
        if lo < 0 or lo + 3 > f.size:
            continue
        roots = np.roots(np.polyfit(np.log(f[lo : lo + 3]), y[lo : lo + 3] - level, 2))
        real = [float(r.real) for r in roots if abs(r.imag) < 1e-12]
        near = [r for r in real if math.log(f[i - 1]) - 1e-9 <= r <= math.log(f[i]) + 1e-9]
        if near:
            found.append(math.exp(near[0]))
    return abs(float(np.mean(found)) - x) if found else 0.0


def crossing_log(f: np.ndarray, y: np.ndarray, level: float) -> float | None:
    """First frequency where y falls through ``level``, linearly interpolated in log f;
    None if it never does in the swept range."""
    below = np.flatnonzero(y < level)
    if below.size == 0:
        return None
    i = int(below[0])
    if i == 0:
        return None  # already below at the first frequency: not a crossing we can place
    l0, l1 = math.log(f[i - 1]), math.log(f[i])
    frac = (y[i - 1] - level) / (y[i - 1] - y[i])
    return float(math.exp(l0 + frac * (l1 - l0)))
