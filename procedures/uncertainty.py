"""The measurement uncertainty of a step's characteristics: Monte Carlo through the
procedure's own evaluation (JCGM 101:2008, propagation of distributions).

Each trial re-evaluates the step's recordings as the rig might have recorded them:

- every channel with a stated accuracy (:class:`core.sensors.Accuracy`; the command
  output too) gets one draw of its systematic errors — a gain error within
  ± ``pct_reading`` and an offset within ± ``pct_fs`` of the span and ± ``offset``, each
  rectangular — applied to the whole record, ``x·(1 + gain) + offset``;
- every recorded channel gets fresh white noise of the noise the data itself shows
  (:func:`noise_rms`): the repeatability of the evaluation on that record (a parametric
  bootstrap: the spread of the regressions, the loops, the phasors under noise as large
  as the record's).

The characteristic's standard uncertainty is the standard deviation of its trial values;
U = k·u with k = 2 (≈ 95 % for the near-normal outcomes here); what the evaluation knows of
its own method (``Result.method_u``: the interpolation between swept frequencies) adds in
quadrature as ``interpolation``. An evaluation that noise
biases (a maximum over noisy values — the hysteresis, the largest width of a loop — reads
high by an amount b proportional to the noise) shows it: BIAS_TRIALS more trials at
LOUDER² = nine times the record's noise variance read (3 − √2)·b above the main ones (at
twice it) — the record's own draw of the noise does not enter. Where that difference exceeds
two of its standard errors, |b| is added to U (not corrected: the value stays what its
definition gives; Synek's SUMU, an uncorrected bias stated within U) and named in the
budget as ``noise bias``.

Trials run in batches of BATCH until every U changes by less than STABLE (5 %) from one
batch to the next, or by less than the resolution the value is stated to (JCGM 101 §7.9,
adaptive), at most MAX_TRIALS. The budget: each
channel's contribution is k times the standard deviation of the part of the trial
values that the channel's drawn errors explain (least squares of the trial values on all
drawn errors), the rest is the repeatability's. Needs only the recordings, the plan and
the rig's sensor description: a real rig's records are evaluated as a twin's are.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from core.sensors import Accuracy, Sensor
from devices.base import Recording

from .base import Plan, Procedure, ValveInfo

log = logging.getLogger(__name__)

#: coverage factor of the expanded uncertainty
K = 2.0
#: trials per batch, the fewest and the most trials
BATCH = 10
MIN_TRIALS = 20
MAX_TRIALS = 50
#: the adaptive stop: every U within this share of its value a batch earlier
STABLE = 0.05
#: trials at a louder noise, for the bias noise gives an evaluation, and their noise (its
#: standard deviation, in the record's): three times sets the two means (3 − √2)·b apart,
#: and half the trials at it find a bias b as surely as twenty at twice the variance
BIAS_TRIALS = 10
LOUDER = 3.0
#: the budget's names for the record's own scatter and the bias noise gives an evaluation
REPEATABILITY = "repeatability"
NOISE_BIAS = "noise bias"
#: and for what the evaluation states of its own method (Result.method_u)
METHOD = "interpolation"
#: the noise estimate: residual of a Savitzky–Golay smoothing (window, order); its central
#: weight is 1/3, so white noise keeps 1 − 1/3 of its variance in the residual
SG_WINDOW, SG_ORDER = 7, 3
SG_KEEP = 1.0 - 1.0 / 3.0


@dataclass
class StepUncertainty:
    """The expanded uncertainties (k = 2) of one step's characteristics, same unit as the
    value (None: not determined in enough trials), with each one's budget (contributions,
    each k times a standard deviation, largest first) and the trials run."""

    expanded: dict[str, float | None] = field(default_factory=dict)
    budget: dict[str, dict[str, float]] = field(default_factory=dict)
    trials: int = 0
    notes: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "expanded": self.expanded,
            "budget": self.budget,
            "trials": self.trials,
            "k": K,
            **({"notes": self.notes} if self.notes else {}),
        }


def noise_rms(x: np.ndarray) -> float:
    """The white noise of a record [its unit]: the robust spread (1.4826·MAD) of the
    residual of a local cubic smoothing over 7 samples, scaled for the share of the noise
    the residual keeps; signals well below a seventh of the sample rate (ramps, steps
    apart from their edges, sines to ~fs/20) leave no residual of their own."""
    x = np.asarray(x, dtype=float)
    if x.size < 4 * SG_WINDOW or not np.all(np.isfinite(x)):
        return 0.0
    res = x - savgol_filter(x, SG_WINDOW, SG_ORDER, mode="interp")
    mad = float(np.median(np.abs(res - np.median(res)))) * 1.4826
    if mad == 0.0:  # quantised at rest: the residual is mostly zeros
        mad = float(np.std(res))
    return mad / math.sqrt(SG_KEEP)


def channel_errors(
    sensors: Mapping[str, Sensor], command: Sensor | None, channels: Sequence[str]
) -> dict[str, tuple[Accuracy, float]]:
    """The stated accuracy and span of each of ``channels`` (the command's from
    ``command``); channels without a stated accuracy are left out."""
    out = {}
    for name in channels:
        s = command if name == "command" else sensors.get(name)
        if s is not None and s.accuracy is not None and s.accuracy.stated:
            out[name] = (s.accuracy, s.span)
    return out


def step_uncertainty(
    proc: Procedure,
    recordings: Sequence[Recording],
    plan: Plan,
    valve: ValveInfo,
    values: Mapping[str, float | None],
    sensors: Mapping[str, Sensor],
    command: Sensor | None = None,
    *,
    seed: int = 0,
    max_trials: int = MAX_TRIALS,
    min_trials: int = MIN_TRIALS,
    method: Mapping[str, float] | None = None,
) -> StepUncertainty:
    """U of every characteristic in ``values`` (the step's own evaluation) by Monte Carlo
    through ``proc.evaluate`` (see the module). Deterministic for a seed."""
    out = StepUncertainty()
    described = {n: proc.describe(n, plan.params) for n in values}
    # a sign or a place (polarity, where a loop is widest) has no uncertainty
    carries = {n: c is None or c.has_uncertainty for n, c in described.items()}
    names = [n for n, v in values.items() if v is not None and math.isfinite(v) and carries[n]]
    if not names or not recordings:
        return out
    # a change of U finer than the value is stated to does not keep the trials going
    floors = {n: (c.resolution if (c := described[n]) else 0.0) / K for n in names}
    recordings = proc.evaluated(recordings, plan.params)  # what the evaluation reads
    read = set(proc.channels_read(plan.params))
    channels = sorted({c for r in recordings for c in r.data} & read)
    errors = channel_errors(sensors, command, channels)
    noise = [{c: noise_rms(r.data[c]) for c in r.data if c in read} for r in recordings]
    draws: list[list[float]] = []  # per trial: each error channel's (gain, offset)
    trials: dict[str, list[float]] = {n: [] for n in names}
    previous: dict[str, float] | None = None
    before: dict[str, float] | None = None

    def trial(
        seed_: np.random.SeedSequence, noise_factor: float
    ) -> tuple[dict[str, tuple[float, float]], dict[str, Any]]:
        """One trial, with its own generator (the same draws on any thread)."""
        g = np.random.default_rng(seed_)
        drawn = {c: acc.draw(span, g) for c, (acc, span) in errors.items()}
        recs = [
            _perturbed(r, drawn, {c: noise_factor * s for c, s in n.items()}, g)
            for r, n in zip(recordings, noise, strict=True)
        ]
        try:
            return drawn, proc.evaluate(recs, plan, valve).characteristics
        except Exception:  # an evaluation that breaks on a trial: that trial is lost
            log.exception("uncertainty: %s trial failed", proc.name)
            return drawn, {}

    seeds = np.random.SeedSequence(seed)

    def batch(count: int, noise_factor: float) -> list[Any]:
        return [trial(sq, noise_factor) for sq in seeds.spawn(count)]

    while len(draws) < max_trials:
        for drawn, got in batch(BATCH, 1.0):
            draws.append([v for c in errors for v in drawn[c]])
            for n in names:
                trials[n].append(_number(got.get(n)))
        current = {n: _spread(trials[n]) for n in names}
        stable = previous is not None and _stable(previous, current, floors)
        if len(draws) >= min_trials and stable:
            break
        before, previous = previous, current
    # the bias noise gives: trials at LOUDER·σ in all (the record's σ² plus
    # (LOUDER² − 1)·σ² added) against the main ones (√2·σ in all) — b ∝ σ reads
    # (LOUDER − √2)·b apart, without the record's own draw of it
    louder: dict[str, list[float]] = {n: [] for n in names}
    if any(_shifted(trials[n], values[n]) for n in names):  # else no bias to look for
        for _, got in batch(BIAS_TRIALS, math.sqrt(LOUDER**2 - 1.0)):
            for n in names:
                louder[n].append(_number(got.get(n)))
    out.trials = len(draws) + len(next(iter(louder.values()), []))
    if len(draws) >= max_trials and before is not None and previous is not None:
        changes = [
            abs(previous[n] - before[n]) / max(previous[n], 1e-300)
            for n in names
            if math.isfinite(previous[n]) and math.isfinite(before[n])
        ]
        worst = max(changes, default=0.0)
        out.notes[""] = f"{len(draws)} trials: U stable to {100 * worst:.0f} % (not 5 %)"
    x = np.array(draws, dtype=float).reshape(len(draws), 2 * len(errors))
    for n in names:
        y = np.array(trials[n])
        ok = np.isfinite(y)
        if ok.sum() < max(MIN_TRIALS // 2, 0.8 * y.size):
            out.expanded[n] = None
            out.notes[n] = f"determined in {int(ok.sum())} of {y.size} trials"
            continue
        u = float(np.std(y[ok], ddof=1))
        budget = _budget(x[ok], y[ok], list(errors))
        bias = _noise_bias(y[ok], np.array(louder[n]))
        if bias:
            budget = dict(sorted({**budget, NOISE_BIAS: bias}.items(), key=lambda kv: -kv[1]))
        u_method = float((method or {}).get(n, 0.0))
        if u_method > 0:
            budget = dict(sorted({**budget, METHOD: K * u_method}.items(), key=lambda kv: -kv[1]))
        out.expanded[n] = K * math.hypot(u, u_method) + bias
        out.budget[n] = budget
    return out


def _shifted(trials: list[float], value: float | None) -> bool:
    """Whether the trials' mean lies more than two standard errors from the value (a sign
    that noise biases the evaluation: then the louder trials look for it)."""
    y = np.array(trials)
    y = y[np.isfinite(y)]
    if value is None or y.size < 5:
        return False
    return abs(float(np.mean(y)) - value) > 2 * float(np.std(y, ddof=1)) / math.sqrt(y.size)


def _number(v: Any) -> float:
    return float(v) if v is not None and math.isfinite(v) else math.nan


def _noise_bias(main: np.ndarray, louder: np.ndarray) -> float:
    """The bias noise gives the value, |b|, from the trials at LOUDER times the record's
    noise against those at √2 times it ((LOUDER − √2)·b apart for b ∝ σ); 0 where the
    difference is within two of its standard errors."""
    louder = louder[np.isfinite(louder)]
    if louder.size < 5 or main.size < 5:
        return 0.0
    diff = float(np.mean(louder) - np.mean(main))
    se = math.sqrt(
        float(np.var(louder, ddof=1)) / louder.size + float(np.var(main, ddof=1)) / main.size
    )
    return abs(diff) / (LOUDER - math.sqrt(2.0)) if abs(diff) > 2 * se else 0.0


def _perturbed(
    rec: Recording,
    drawn: Mapping[str, tuple[float, float]],
    noise: Mapping[str, float],
    rng: np.random.Generator,
) -> Recording:
    """The recording with one draw of each channel's systematic errors and fresh noise
    (only the channels in ``noise``: those the evaluation reads; the rest as recorded)."""
    data = dict(rec.data)
    for c, s in noise.items():
        x = np.asarray(rec.data[c], dtype=float)
        gain, offset = drawn.get(c, (0.0, 0.0))
        if s > 0:  # one new array: the noise, then the reading added into it
            y = rng.standard_normal(x.size)
            y *= s
            y += x
        elif gain or offset:
            y = x.copy()
        else:
            continue
        if gain:
            y += gain * x
        if offset:
            y += offset
        data[c] = y
    return dataclasses.replace(rec, data=data)


def _spread(values: list[float]) -> float:
    y = np.array(values)
    y = y[np.isfinite(y)]
    return float(np.std(y, ddof=1)) if y.size > 1 else math.nan


def _stable(
    previous: Mapping[str, float], current: Mapping[str, float], floors: Mapping[str, float]
) -> bool:
    """Every standard uncertainty within STABLE of its value a batch earlier, or its
    change below its floor (the characteristic's resolution, as a standard
    uncertainty)."""
    for n, u in current.items():
        p = previous.get(n, math.nan)
        if not (math.isfinite(u) and math.isfinite(p)):
            return False
        if abs(u - p) > max(STABLE * u, floors.get(n, 0.0)):
            return False
    return True


def _budget(x: np.ndarray, y: np.ndarray, channels: list[str]) -> dict[str, float]:
    """Each channel's contribution (k·standard deviation of the part of ``y`` its two
    drawn errors explain, from a least-squares fit on every drawn error) and the rest as
    the repeatability; largest first."""
    contrib: dict[str, float] = {}
    resid = y - y.mean()
    if channels and x.shape[0] > x.shape[1] + 2:
        xc = x - x.mean(axis=0)
        coef, *_ = np.linalg.lstsq(xc, resid, rcond=None)
        for i, c in enumerate(channels):
            part = xc[:, 2 * i : 2 * i + 2] @ coef[2 * i : 2 * i + 2]
            contrib[c] = K * float(np.std(part, ddof=1))
        resid = resid - xc @ coef
    contrib[REPEATABILITY] = K * float(np.std(resid, ddof=1)) if y.size > 1 else 0.0
    return dict(sorted(contrib.items(), key=lambda kv: -kv[1]))
