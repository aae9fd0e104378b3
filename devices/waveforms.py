"""Command waveforms: each knows its exact duration and renders at any rate.

Values are relative commands (−1..1). ``render(t)`` evaluates the waveform at times
``t`` [s] from its start (held at the end value past the end); ``samples(rate)`` gives
``floor(duration·rate) + 1`` samples at ``k/rate``, both endpoints included when the
duration is a whole number of sample periods.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def sample_count(duration_s: float, rate_hz: float) -> int:
    """Samples of a waveform of ``duration_s`` at ``rate_hz``: t = 0 … ≤ duration."""
    return math.floor(duration_s * rate_hz + 1e-9) + 1


class Waveform:
    """Base of all waveforms. Subclasses define ``duration_s`` and ``_value(t)``."""

    duration_s: float
    kind: str = "waveform"

    def _value(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def render(self, t: np.ndarray | float) -> np.ndarray:
        """The command at times ``t`` (clipped to [0, duration])."""
        tt = np.clip(np.asarray(t, dtype=float), 0.0, self.duration_s)
        return np.asarray(self._value(tt), dtype=float)

    def samples(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """(t, command) at ``rate_hz`` over the whole waveform."""
        t = np.arange(sample_count(self.duration_s, rate_hz)) / rate_hz
        return t, self.render(t)

    def describe(self) -> dict[str, Any]:
        """JSON-ready description (kind and parameters)."""
        d = {"kind": self.kind, "duration_s": self.duration_s}
        for k, v in self.__dict__.items():
            if not k.startswith("_"):
                d[k] = v.tolist() if isinstance(v, np.ndarray) else v
        return d


def _check_level(name: str, x: float) -> float:
    if not -1.0 <= x <= 1.0:
        raise ValueError(f"{name}: {x:g} is outside the relative command range -1 .. 1")
    return float(x)


@dataclass
class Hold(Waveform):
    """Constant command ``level`` for ``duration_s``."""

    level: float
    duration_s: float
    kind: str = field(default="hold", init=False, repr=False)

    def __post_init__(self) -> None:
        _check_level("level", self.level)
        if self.duration_s <= 0:
            raise ValueError("duration_s must be positive")

    def _value(self, t: np.ndarray) -> np.ndarray:
        return np.full_like(t, self.level)


@dataclass
class Ramp(Waveform):
    """Piecewise-linear command through ``points`` [(t_s, level), ...], starting at t=0."""

    points: Sequence[tuple[float, float]]
    kind: str = field(default="ramp", init=False, repr=False)

    def __post_init__(self) -> None:
        self.points = [(float(t), _check_level("level", v)) for t, v in self.points]
        ts = [p[0] for p in self.points]
        if len(ts) < 2 or ts[0] != 0.0 or any(b <= a for a, b in itertools.pairwise(ts)):
            raise ValueError("ramp points must start at t=0 and increase strictly in time")

    @property
    def duration_s(self) -> float:  # type: ignore[override]
        return self.points[-1][0]

    def _value(self, t: np.ndarray) -> np.ndarray:
        ts, vs = zip(*self.points, strict=True)
        return np.asarray(np.interp(t, ts, vs), dtype=float)


def triangle(amplitude: float, ramp_time_s: float, cycles: int = 1, offset: float = 0.0) -> Ramp:
    """Triangle from ``offset`` to +A, down to −A and back to ``offset``, ``cycles`` times.

    ``ramp_time_s`` is the time of one full sweep between −A and +A, so one cycle lasts
    2·ramp_time_s and the rate is 2A/ramp_time_s.
    """
    if cycles < 1 or int(cycles) != cycles:
        raise ValueError("cycles must be a whole number >= 1")
    q = ramp_time_s / 2
    pts = [(0.0, offset)]
    for c in range(int(cycles)):
        t0 = c * 4 * q
        pts += [
            (t0 + q, offset + amplitude),
            (t0 + 3 * q, offset - amplitude),
            (t0 + 4 * q, offset),
        ]
    return Ramp(pts)


def closed_cycles(
    amplitude: float, ramp_time_s: float, cycles: int = 1, approach_s: float = 1.0
) -> Ramp:
    """Whole slow cycles of a loop: from 0 to +A in ``approach_s`` (sets the valve's play on
    the loop), then +A → −A → +A ``cycles`` times at the slow rate (``ramp_time_s`` a sweep
    between −A and +A), then back to 0 in ``approach_s``. The slow part runs from
    ``approach_s`` for 2·cycles·ramp_time_s: every branch of it crosses the whole range in
    the loop's steady state (a cycle begun at rest at 0 is not yet on its loop)."""
    if cycles < 1 or int(cycles) != cycles:
        raise ValueError("cycles must be a whole number >= 1")
    if not approach_s > 0:
        raise ValueError("approach_s must be positive")
    pts = [(0.0, 0.0), (approach_s, amplitude)]
    t = approach_s
    for _ in range(int(cycles)):
        pts += [(t + ramp_time_s, -amplitude), (t + 2 * ramp_time_s, amplitude)]
        t += 2 * ramp_time_s
    pts.append((t + approach_s, 0.0))
    return Ramp(pts)


@dataclass
class Steps(Waveform):
    """Piecewise-constant command: ``levels[i]`` held for ``hold_s`` each."""

    levels: Sequence[float]
    hold_s: float
    kind: str = field(default="steps", init=False, repr=False)

    def __post_init__(self) -> None:
        self.levels = [_check_level("levels", v) for v in self.levels]
        if not self.levels or self.hold_s <= 0:
            raise ValueError("steps need at least one level and a positive hold_s")

    @property
    def duration_s(self) -> float:  # type: ignore[override]
        return len(self.levels) * self.hold_s

    def _value(self, t: np.ndarray) -> np.ndarray:
        i = np.minimum((t / self.hold_s + 1e-9).astype(int), len(self.levels) - 1)
        return np.asarray(np.asarray(self.levels)[i], dtype=float)


@dataclass
class Sine(Waveform):
    """``offset + amplitude·sin(2πft)`` over a whole number of ``periods``."""

    amplitude: float
    frequency_hz: float
    periods: int
    offset: float = 0.0
    kind: str = field(default="sine", init=False, repr=False)

    def __post_init__(self) -> None:
        if int(self.periods) != self.periods or self.periods < 1:
            raise ValueError("a sine runs a whole number of periods (>= 1)")
        if self.frequency_hz <= 0:
            raise ValueError("frequency_hz must be positive")
        _check_level("offset ± amplitude", abs(self.offset) + abs(self.amplitude))
        self.periods = int(self.periods)

    @property
    def duration_s(self) -> float:  # type: ignore[override]
        return self.periods / self.frequency_hz

    def _value(self, t: np.ndarray) -> np.ndarray:
        value: np.ndarray = self.offset + self.amplitude * np.sin(2 * np.pi * self.frequency_hz * t)
        return value


@dataclass
class Chirp(Waveform):
    """Swept sine from ``f_start_hz`` to ``f_stop_hz`` over ``duration_s`` (scipy chirp)."""

    amplitude: float
    f_start_hz: float
    f_stop_hz: float
    duration_s: float
    method: str = "logarithmic"
    kind: str = field(default="chirp", init=False, repr=False)

    def __post_init__(self) -> None:
        _check_level("amplitude", self.amplitude)
        if self.duration_s <= 0 or self.f_start_hz <= 0 or self.f_stop_hz <= 0:
            raise ValueError("chirp duration and frequencies must be positive")

    def _value(self, t: np.ndarray) -> np.ndarray:
        from scipy.signal import chirp  # scipy loads only where a chirp is played

        return self.amplitude * chirp(  # type: ignore[no-any-return]
            t, self.f_start_hz, self.duration_s, self.f_stop_hz, method=self.method, phi=-90
        )


@dataclass
class Arbitrary(Waveform):
    """Given samples at ``sample_rate_hz`` (first at t=0), joined linearly between them.
    A device plays sample k at k/rate and holds it (a DAC), so only the samples reach the
    valve when it plays this at its own rate."""

    values: np.ndarray
    sample_rate_hz: float
    kind: str = field(default="arbitrary", init=False, repr=False)

    def __post_init__(self) -> None:
        self.values = np.asarray(self.values, dtype=float)
        if self.values.size < 2:
            raise ValueError("arbitrary waveform needs at least two samples")
        if np.max(np.abs(self.values)) > 1.0:
            raise ValueError("arbitrary samples must lie within -1 .. 1")

    @property
    def duration_s(self) -> float:  # type: ignore[override]
        return (self.values.size - 1) / self.sample_rate_hz

    def _value(self, t: np.ndarray) -> np.ndarray:
        # in sample periods; an instant within 1e-6 of a sample's is that sample's, exactly
        # (k·(1/rate) and k/rate differ in their last bits: a DAC puts the sample out)
        pos = np.asarray(t, dtype=float) * self.sample_rate_hz
        near = np.rint(pos)
        pos = np.where(np.abs(pos - near) < 1e-6, near, pos)
        return np.asarray(np.interp(pos, np.arange(self.values.size), self.values), dtype=float)
