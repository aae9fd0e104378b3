"""A digital valve's frequency response: the sine it was sent as the staircase it held
(each setpoint from the instant it took it, for about a SYNC period), its spool at its
own answers (``Recording.native``). Used by :mod:`procedures.frequency`.

Two things part such a reading from the valve's response H(f), and both are handled
here rather than left in the figure:

- **A disturbed stream.** Where the bench's setpoint stream paused, the stairs wait and
  then catch up: the valve held no sine there, and its spool's answer to that stretch is
  no phasor of the sine's. :func:`undisturbed` keeps the samples where it held the sine
  (and not those within its settling after a disturbance, :func:`settling_s`).
- **The stairs' images.** A staircase of period T has images at n·f_s ± f (f_s = 1/T),
  f/(n·f_s ± f) of its fundamental; the spool answers them and, sampled every T, their
  answer aliases onto f: ``(f/(f_s−f))·|H(f_s−f)|/|H(f)|`` of the reading and more
  where the samples come unevenly (:func:`alias_share`: its bound for even ones). The
  reading's bias is computed by replaying the very staircase the valve held, at the
  very instants it answered, through a second-order fit of the corrected curve
  (:class:`SecondOrder`, :func:`corrected`) and divided out; the images reach the
  response where the fit's own error (a valve of higher order) has a share of their
  few per cent.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from devices.base import Recording

from .analysis import crossing_log, harmonics
from .base import ValveInfo

#: a digital valve's held setpoint is off the recipe's sine at its instant when it
#: differs by more than the sine moves in this time [s]: on an undisturbed stream the
#: setpoint is computed for its send, and held from it, within 0.05 ms
HELD_DATING_S = 0.2e-3
#: ... or by more than this (relative: 0.02 % of rated signal, three counts of a CiA 408
#: valve's 16384 for 100 %)
HELD_RESOLUTION = 2e-4
#: the least share of a sine's measured samples left once the disturbed stretches are
#: left out, for its point to count as measured
MIN_UNDISTURBED = 0.25
#: the spool's settling after a disturbed stretch, in its envelope's time constants
#: 1/(ξ·ω_n): e^−8, 0.03 % of the disturbance is left (a catch-up of the stream moves
#: the setpoint by up to the sine's amplitude; 2 % of that, at e^−4, is a degree of phase)
SETTLING_TIME_CONSTANTS = 8.0
#: the settling time [s] when the catalogue states no Bode figures: a spool of
#: f_n ≥ 45 Hz at ξ ≥ 0.7 settles to e^−8 within it
SETTLING_S = 0.04
#: the replay's passes at most: fit, correct, fit the corrected curve again, … (each
#: pass halves the fit's distance from the valve's curve, about)
PASSES = 16
#: ... until a pass moves the fit's f_n and ξ by less than this (relative)
CONVERGED = 1e-4


def settling_s(valve: ValveInfo) -> float:
    """How long [s] the spool takes to settle after a disturbance of its command:
    :data:`SETTLING_TIME_CONSTANTS` × 1/(ξ·ω_n) of the catalogue's second-order term
    (:meth:`ValveInfo.second_order`); :data:`SETTLING_S` without."""
    term = valve.second_order()
    if term is None:
        return SETTLING_S
    f90, xi = term
    return SETTLING_TIME_CONSTANTS / (xi * 2 * math.pi * f90)


def undisturbed(
    t: np.ndarray,
    held: np.ndarray,
    waveform: Mapping[str, Any],
    settle_s: float,
    lag: np.ndarray | None = None,
) -> np.ndarray:
    """Which of a digital valve's samples (at ``t``, holding the setpoints ``held``) lie
    where it held the recipe's sine: false for a sample whose setpoint was held off its
    time, and for every sample up to ``settle_s`` after it — the spool's response to
    the disturbance (the stair before it, which ends at it, is out with it: a stretch
    of the staircase counts where both its ends are kept). Off its time: off the sine
    at its instant by more than the sine moves in :data:`HELD_DATING_S`, and
    :data:`HELD_RESOLUTION` — by what its ``lag`` beyond the median lag moved it (how
    long after the waveform's time it was computed for the valve held it; NaN: not
    known, off; a steady delay is no disturbance), or without lags by its value (less
    the median of those differences: an offset of the whole is none, a steady delay is
    seen there)."""
    w = 2 * math.pi * float(waveform["frequency_hz"])
    amp = float(waveform["amplitude"])
    if lag is not None and np.shape(lag) == np.shape(t) and np.isfinite(lag).any():
        # what the setpoint's lag moved it by off the sine (free of the noise and the
        # offsets a re-evaluation adds to the held values)
        steady = float(np.nanmedian(lag))
        late = np.asarray(lag, float) - steady
        d = amp * (np.sin(w * (t - steady - late)) - np.sin(w * (t - steady)))
    else:
        d = held - (float(waveform.get("offset", 0.0)) + amp * np.sin(w * t))
        d -= np.median(d)
    off = ~(np.abs(d) <= HELD_RESOLUTION + abs(amp) * w * HELD_DATING_S)
    bad = np.flatnonzero(off)
    # each sample's count of the stretches [t_bad, t_bad + settle_s] that cover it
    cover = np.zeros(t.size + 1, int)
    np.add.at(cover, bad, 1)
    np.add.at(cover, np.searchsorted(t, t[bad] + settle_s, side="right"), -1)
    keep: np.ndarray = np.cumsum(cover)[:-1] == 0
    return keep


@dataclass(frozen=True)
class SecondOrder:
    """``H(s) = gain·ω_n²/(s² + 2ξω_n·s + ω_n²)·e^(−s·delay_s)``, ω_n = 2π·fn_hz."""

    fn_hz: float
    xi: float
    delay_s: float
    gain: float

    @property
    def _xi(self) -> float:
        """ξ as both :meth:`h` and :meth:`held` use it: kept 1e-3 off 1 (two distinct
        poles for the modes of :meth:`held`; 0.1 % of ξ moves |H| by less than 1e-3)."""
        if abs(self.xi - 1.0) > 1e-3:
            return self.xi
        return 1.0 - 1e-3 if self.xi < 1.0 else 1.0 + 1e-3

    def h(self, f_hz: np.ndarray | float) -> np.ndarray:
        """H(j2πf)."""
        s = 2j * math.pi * np.asarray(f_hz, float)
        wn = 2 * math.pi * self.fn_hz
        out: np.ndarray = self.gain * wn**2 / (s**2 + 2 * self._xi * wn * s + wn**2)
        return out * np.exp(-s * self.delay_s)

    def held(self, t_steps: np.ndarray, u_steps: np.ndarray, t_out: np.ndarray) -> np.ndarray:
        """The output at ``t_out`` [s] from rest at t = 0, for an input held at
        ``u_steps[j]`` from ``t_steps[j]`` (0 before the first): exact, mode by mode
        (partial fractions of the two poles λ: x' = λx + u over each stair gives
        x ← e^(λh)·x + (e^(λh) − 1)/λ·u), the delay shifting the stairs."""
        import cmath

        wn = 2 * math.pi * self.fn_hz
        xi = self._xi
        root = cmath.sqrt(xi * xi - 1.0)
        l1, l2 = -xi * wn + wn * root, -xi * wn - wn * root
        c = self.gain * wn**2 / (l1 - l2)  # y = c·(x1 − x2)
        starts = np.asarray(t_steps, float) + self.delay_s
        times = np.concatenate([starts, np.asarray(t_out, float)])
        kinds = np.concatenate([np.arange(starts.size), -1 - np.arange(len(t_out))])
        order = np.lexsort((kinds >= 0, times))  # at one instant the sample first
        x1 = x2 = 0j
        u, now = 0.0, 0.0
        out = np.empty(len(t_out))
        for when, kind in zip(
            np.maximum(times[order], 0.0).tolist(), kinds[order].tolist(), strict=True
        ):
            h = when - now
            if h > 0:
                e1, e2 = cmath.exp(l1 * h), cmath.exp(l2 * h)
                x1 = e1 * x1 + (e1 - 1.0) / l1 * u
                x2 = e2 * x2 + (e2 - 1.0) / l2 * u
                now = when
            if kind >= 0:
                u = float(u_steps[kind])
            else:
                out[-1 - kind] = (c * (x1 - x2)).real
        return out


def fit_second_order(f_hz: np.ndarray, h: np.ndarray) -> SecondOrder | None:
    """The :class:`SecondOrder` closest to the complex ratios ``h`` at ``f_hz`` in
    relative terms (least squares of Re, Im of H_fit/h − 1); None where there are
    fewer than four points or the fit fails."""
    from scipy.optimize import least_squares

    f = np.asarray(f_hz, float)
    h = np.asarray(h, complex)
    ok = np.isfinite(h) & (np.abs(h) > 0)
    f, h = f[ok], h[ok]
    if f.size < 4:
        return None
    phase = np.degrees(np.unwrap(np.angle(h)))
    f90 = crossing_log(f, phase - phase[0], -90.0)
    fn0 = f90 if f90 is not None else 2.0 * float(f[-1])

    def residual(p: np.ndarray) -> np.ndarray:
        r = SecondOrder(math.exp(p[0]), p[1], p[2], abs(h[0]) * math.exp(p[3])).h(f) / h - 1
        return np.concatenate([r.real, r.imag])

    try:
        got = least_squares(
            residual,
            [math.log(fn0), 0.7, 0.0, 0.0],
            bounds=([math.log(f[0] / 10), 0.05, -0.01, -2.0], [math.log(f[-1] * 100), 5, 0.01, 2]),
        )
    except (ValueError, np.linalg.LinAlgError):
        return None
    if not got.success:
        return None
    p = got.x
    return SecondOrder(math.exp(p[0]), float(p[1]), float(p[2]), abs(h[0]) * math.exp(p[3]))


@dataclass
class Sampled:
    """One sine's recording of a digital valve, ready for its phasors: the valve's own
    samples ``t``, ``y`` (the output channel) and ``u`` (the setpoint held from each
    instant), ``keep`` (:func:`undisturbed`, within the measured periods), and the
    staircase on a grid far finer than its stairs where both its ends are kept."""

    f_hz: float
    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    keep: np.ndarray
    grid: np.ndarray
    grid_u: np.ndarray

    def __post_init__(self) -> None:
        (command,) = harmonics(self.grid, self.grid_u[:, None], self.f_hz)
        self.command = complex(command)  # the kept staircase's phasor

    def ratio(self, y: np.ndarray | None = None) -> complex:
        """Output/command phasor ratio at ``f_hz``: the output fitted through the kept
        samples (``y``, else the recorded output), the command over the kept staircase."""
        y = self.y if y is None else y
        (out,) = harmonics(self.t[self.keep], np.asarray(y)[self.keep, None], self.f_hz)
        return complex(out) / self.command

    def bias(self, model: SecondOrder) -> complex:
        """What :meth:`ratio` reads of ``model`` over H(f) of it: the model driven by the
        staircase held, sampled at the valve's instants, as this recording's."""
        replay = model.held(self.t, self.u, self.t)
        return self.ratio(replay) / complex(model.h(self.f_hz))


def sampled(rec: Recording, channel: str, settle_s: float) -> Sampled | str:
    """The recording's :class:`Sampled`, or why its point is not measured: fewer than
    eight of the valve's samples, ``f`` at or above half their rate (their median
    spacing), or fewer than :data:`MIN_UNDISTURBED` of the measured samples kept."""
    from .frequency import periods_for

    f = float(rec.waveform["frequency_hz"])
    tn, yn = (np.asarray(x, float) for x in rec.native[channel])
    if tn.size < 8:
        return f"{tn.size} samples of the valve's own"
    held = rec.native.get("command")
    if held is not None and np.shape(held[0]) == tn.shape:
        un = np.asarray(held[1], float)
    else:  # the recorded command where each sample was taken (it holds it from there)
        j = np.clip(np.searchsorted(rec.t, tn - 1e-9), 0, rec.t.size - 1)
        un = np.asarray(rec["command"], float)[j]
    spacing = float(np.median(np.diff(tn)))
    if f >= 0.5 / spacing:
        return (
            f"above half the valve's sample rate ({0.5 / spacing:.3g} Hz: its samples "
            f"{spacing * 1e3:.3g} ms apart)"
        )
    settle, _ = periods_for(f)
    t0, t1 = settle / f - 1e-12, float(rec.t[-1])
    window = (tn >= t0) & (tn <= t1)
    lag = rec.native.get("command_lag")
    lags = np.asarray(lag[1], float) if lag is not None and np.shape(lag[0]) == tn.shape else None
    keep = undisturbed(tn, un, rec.waveform, settle_s, lags) & window
    share = keep.sum() / max(1, window.sum())
    if share < MIN_UNDISTURBED:
        return (
            f"the valve held the sine undisturbed at {share:.0%} of its samples (the "
            f"setpoint stream paused: its held setpoints off the sine), less than "
            f"{MIN_UNDISTURBED:.0%}"
        )
    grid = np.arange(t0, t1, min(spacing, 1 / f) / 50)
    k = np.searchsorted(tn, grid, side="right") - 1
    inside = (k >= 0) & (k + 1 < tn.size)
    grid, k = grid[inside], k[inside]
    on = keep[k] & keep[k + 1]
    return Sampled(f, tn, yn, un, keep, grid[on], un[k[on]])


def corrected(
    points: Sequence[Sampled],
) -> tuple[np.ndarray, np.ndarray, SecondOrder | None]:
    """The points' ratios with the replayed bias (:meth:`Sampled.bias`) of a
    second-order fit of the corrected curve divided out: the fixed point h = read /
    bias(fit(h)), which a second-order valve's own curve is, found by passes (at most
    :data:`PASSES`, until :data:`CONVERGED`). (corrected, read, the fit); the ratios
    as read for both, and None, where no fit is found."""
    f = np.array([p.f_hz for p in points])
    read = np.array([p.ratio() for p in points])
    h, model = read, None
    for _ in range(PASSES):
        fitted = fit_second_order(f, h)
        if fitted is None:  # the last pass's correction stands, or none
            return (read, read, None) if model is None else (h, read, model)
        h = read / np.array([p.bias(fitted) for p in points])
        done = model is not None and (
            abs(fitted.fn_hz / model.fn_hz - 1) < CONVERGED
            and abs(fitted.xi / model.xi - 1) < CONVERGED
        )
        model = fitted
        if done:
            break
    return h, read, model


def alias_share(
    f_hz: np.ndarray, mag_db: np.ndarray, sample_rate_hz: float, images: int = 2
) -> np.ndarray:
    """At each frequency of a Bode curve (``f_hz``, ``mag_db``), the share of a
    digital valve's reading there that is not its response at f, for samples every
    T = 1/``sample_rate_hz`` of a staircase of that period (module docstring):

        ε(f) = Σ_n Σ_± (f / |n·f_s ± f|) · |H(n·f_s ± f)| / |H(f)|,   n = 1 … ``images``.

    |H| is the curve's, interpolated linearly in log f; beyond its last point it falls
    on at the slope of its last two points (a response of second order or more steepens
    past them: a bound). The reading's magnitude is then within 20·log10(1 ± ε) dB of
    the response's, its phase within asin(ε)."""
    lf = np.log10(np.asarray(f_hz, float))
    mag = np.asarray(mag_db, float)
    slope = (mag[-1] - mag[-2]) / (lf[-1] - lf[-2]) if lf.size > 1 else 0.0

    def level_db(x: np.ndarray) -> np.ndarray:
        lx = np.log10(x)
        inside = np.interp(lx, lf, mag)
        return np.where(lx > lf[-1], mag[-1] + min(slope, 0.0) * (lx - lf[-1]), inside)

    f = np.asarray(f_hz, float)
    share = np.zeros_like(f)
    for n in range(1, images + 1):
        for image in (n * sample_rate_hz - f, n * sample_rate_hz + f):
            share += f / image * 10 ** ((level_db(image) - mag) / 20)
    return share


def alias_bounds(
    f_hz: np.ndarray, mag_db: np.ndarray, phase_deg: np.ndarray, sample_rate_hz: float
) -> dict[str, tuple[float | None, float | None]]:
    """The range of each Bode figure (f_−3dB, f_−90°) a digital valve sampled at
    ``sample_rate_hz`` may read for the curve given, uncorrected: the crossings of the
    curve moved by the :func:`alias_share` bound at every point, down and up."""
    eps = np.minimum(alias_share(f_hz, mag_db, sample_rate_hz), 0.99)
    d_db = 20 * np.log10(1 + eps), 20 * np.log10(1 - eps)
    d_deg = np.degrees(np.arcsin(eps))
    return {
        "f_minus3db_hz": (
            crossing_log(f_hz, mag_db + d_db[1], -3.0),
            crossing_log(f_hz, mag_db + d_db[0], -3.0),
        ),
        "f_minus90deg_hz": (
            crossing_log(f_hz, phase_deg - d_deg, -90.0),
            crossing_log(f_hz, phase_deg + d_deg, -90.0),
        ),
    }
