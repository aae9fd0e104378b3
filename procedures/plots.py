"""Catalogue-style plots the procedures draw (matplotlib, headless): Bode, step
responses, characteristic curves. Each function returns an SVG string, for files and for
self-contained HTML. matplotlib is loaded by the first plot, not by importing this
module (the procedures import it; a run that draws nothing never loads it)."""

from __future__ import annotations

import functools
import io
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


@functools.cache
def pyplot() -> Any:
    """matplotlib's pyplot on the headless Agg backend, loaded on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def to_svg(fig: Any) -> str:
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight")
    pyplot().close(fig)
    text = buf.getvalue()
    return text[text.find("<svg") :]


def limits_of(checks: Sequence[Mapping[str, Any]]) -> dict[str, tuple[float | None, float | None]]:
    """(min, max) of every check, by characteristic name."""
    return {c["name"]: (c.get("min"), c.get("max")) for c in checks}


def _span(
    ax: Any, lo: float | None, hi: float | None, at: float, vertical: bool, colour: Any
) -> None:
    """A tolerance as an error bar through ``at`` from lo to hi (open ends drawn to the
    axis edge)."""
    if lo is None and hi is None:
        return
    if vertical:
        a, b = ax.get_ylim()
        ax.plot(
            [at, at],
            [lo if lo is not None else a, hi if hi is not None else b],
            "-",
            color=colour,
            lw=3,
            alpha=0.35,
            solid_capstyle="butt",
        )
    else:
        a, b = ax.get_xlim()
        ax.plot(
            [lo if lo is not None else a, hi if hi is not None else b],
            [at, at],
            "-",
            color=colour,
            lw=3,
            alpha=0.35,
            solid_capstyle="butt",
        )


def bode(
    curves: Mapping[str, Mapping[str, Any]],
    catalogue: Sequence[Mapping[str, Any]] = (),
    title: str = "",
    checks: Sequence[Mapping[str, Any]] = (),
) -> str:
    """Magnitude and phase per amplitude; catalogue −3 dB / −90° figures marked (○), the
    checked tolerance on each drawn as a bar along the frequency axis."""
    plt = pyplot()
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    for key, c in curves.items():
        (line,) = ax_m.semilogx(c["f_hz"], c["magnitude_db"], label=f"±{key[1:]} %")
        ax_p.semilogx(c["f_hz"], c["phase_deg"], color=line.get_color())
        for cat in catalogue:
            if f"a{cat['amplitude_pct']:g}" != key:
                continue
            if cat.get("f_minus3db_hz"):
                ax_m.plot(cat["f_minus3db_hz"], -3, "o", mfc="none", color=line.get_color())
            if cat.get("f_minus90deg_hz"):
                ax_p.plot(cat["f_minus90deg_hz"], -90, "o", mfc="none", color=line.get_color())
    ax_m.axhline(-3, color="0.6", lw=0.8, ls="--")
    ax_p.axhline(-90, color="0.6", lw=0.8, ls="--")
    lims = limits_of(checks)
    for key, line in zip(curves, ax_m.get_lines(), strict=False):
        for name, ax, level in (("f_minus3db_hz_", ax_m, -3), ("f_minus90deg_hz_", ax_p, -90)):
            if name + key in lims:
                _span(ax, *lims[name + key], level, vertical=False, colour=line.get_color())
    ax_m.set_ylabel("amplitude ratio [dB]")
    ax_p.set_ylabel("phase [°]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_m.set_ylim(-12, 4)
    ax_p.set_ylim(-180, 10)
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", lw=0.4)
    ax_m.legend(title="amplitude (○ catalogue)")
    ax_m.set_title(title or "Frequency response")
    return to_svg(fig)


def steps(
    curves: Mapping[str, Mapping[str, Any]],
    title: str = "",
    checks: Sequence[Mapping[str, Any]] = (),
) -> str:
    """Step responses out of null overlaid by amplitude, normalised to the command; the
    checked t90 tolerance drawn as a bar at 90 %."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for key, c in curves.items():
        t = np.asarray(c["t"])
        amp = float(key[1:]) / 100
        hold = float(c.get("hold_s", t[-1] / 5 if t.size else 1.0))
        t0 = float(c.get("up_edge_s", hold))
        sel = (t >= t0) & (t < t0 + hold)
        ax.plot(
            (t[sel] - t0) * 1e3,
            np.asarray(c["output"])[sel] / amp * 100,
            label=f"0 → {key[1:]} %",
        )
    ax.axhline(90, color="0.6", lw=0.8, ls="--")
    ax.set_xlim(0, max(ax.get_xlim()[1] * 0.4, 1.0))
    lims = limits_of(checks)
    for key, line in zip(curves, ax.get_lines(), strict=False):
        if f"t90_ms_{key}" in lims:
            _span(ax, *lims[f"t90_ms_{key}"], 90, vertical=False, colour=line.get_color())
    ax.set_xlabel("time after the step [ms]")
    ax.set_ylabel("output [% of step]")
    ax.grid(True, lw=0.4)
    ax.legend()
    ax.set_title(title or "Step response")
    return to_svg(fig)


def xy(
    series: Sequence[tuple[np.ndarray, np.ndarray, str]],
    xlabel: str,
    ylabel: str,
    title: str,
    lines: Sequence[tuple[np.ndarray, np.ndarray, str]] = (),
    markers: bool = False,
    tolerances: Sequence[tuple[float, float | None, float | None]] = (),
) -> str:
    """Characteristic curves (Q(u), p(u), leakage(u)) with optional straight lines;
    ``markers``: points joined (few measured values) rather than a dense curve."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for x, y, label in series:
        ax.plot(x, y, "o-" if markers else "-", lw=0.8, label=label)
    for x, y, label in lines:
        ax.plot(x, y, "--", lw=0.9, label=label)
    for at, lo, hi in tolerances:  # checked tolerances, as bars along y at x = at
        _span(ax, lo, hi, at, vertical=True, colour="tab:red")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, lw=0.4)
    ax.legend()
    ax.set_title(title)
    return to_svg(fig)


def truth_scatter(
    true: np.ndarray,
    measured: np.ndarray,
    low: float | None,
    high: float | None,
    band: float | None,
    title: str = "measured against true",
) -> str:
    """Measured over true values with the identity, the limits (solid) and the
    guard-banded limits (dashed) on the measured axis."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 4))
    ax.plot(true, measured, ".", ms=3)
    lo, hi = float(min(true.min(), measured.min())), float(max(true.max(), measured.max()))
    ax.plot([lo, hi], [lo, hi], color="0.5", lw=0.8, label="measured = true")
    for limit, sign in ((low, 1), (high, -1)):
        if limit is None:
            continue
        ax.axhline(limit, color="tab:red", lw=0.9)
        ax.axvline(limit, color="tab:red", lw=0.6, alpha=0.4)
        if band:
            ax.axhline(limit + sign * band, color="tab:red", lw=0.9, ls="--")
    ax.set_xlabel("true")
    ax.set_ylabel("measured")
    ax.grid(True, lw=0.4)
    ax.set_title(title)
    return to_svg(fig)


def histogram(values: np.ndarray, title: str) -> str:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 4))
    ax.hist(values, bins=min(40, max(5, values.size // 5)))
    ax.axvline(0, color="0.3", lw=0.8)
    ax.set_xlabel("error")
    ax.set_ylabel("members")
    ax.grid(True, lw=0.4)
    ax.set_title(title)
    return to_svg(fig)
