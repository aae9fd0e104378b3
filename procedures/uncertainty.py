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

A batch's trials run on the executor the caller passes (``executor``: a process pool
from :func:`worker_pool`, whose workers import the procedures once; the step's recordings
go to each worker once, as a temporary file): the evaluations are Python and numpy in
about equal parts, so threads would share one core. The caller owns the executor — it
starts it, may start its processes early (:func:`start_workers`) and shuts it down; this
module keeps none. Each trial has its own seed, so an executor gives the same U as one
process; without one (the default: a run computes its uncertainty in its own process), for
a step too small to be worth the hand-over, or once the executor fails, the trials run in
the calling process.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import multiprocessing
import os
import pickle
import signal
import tempfile
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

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
    from scipy.signal import savgol_filter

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


#: one trial's outcome: each error channel's drawn (gain, offset), the characteristics
TrialResult = tuple[dict[str, tuple[float, float]], dict[str, Any]]


@dataclass(frozen=True)
class _Trials:
    """What every trial of one step needs — sent once to each worker process."""

    procedure: str
    recordings: list[Recording]
    plan: Plan
    valve: ValveInfo
    errors: Mapping[str, tuple[Accuracy, float]]
    noise: list[dict[str, float]]

    def run(self, seed: np.random.SeedSequence, noise_factor: float) -> TrialResult:
        """One trial, with its own generator (the same draws in any process)."""
        from procedures import PROCEDURES

        proc = PROCEDURES[self.procedure]
        g = np.random.default_rng(seed)
        drawn = {c: acc.draw(span, g) for c, (acc, span) in self.errors.items()}
        recs = [
            _perturbed(r, drawn, {c: noise_factor * s for c, s in n.items()}, g)
            for r, n in zip(self.recordings, self.noise, strict=True)
        ]
        try:
            return drawn, proc.evaluate(recs, self.plan, self.valve).characteristics
        except Exception:  # an evaluation that breaks on a trial: that trial is lost
            log.exception("uncertainty: %s trial failed", self.procedure)
            return drawn, {}


#: in a worker: the step whose trials it runs (the latest only), by its file
_LOADED: dict[str, _Trials] = {}


def _worker_started() -> None:
    """A worker leaves Ctrl-C to the bench (which aborts the run and ends it safe)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


#: the least work (samples × channels the evaluation reads, in all) worth an executor:
#: below it a step's trials take less than the hand-over to its workers costs
POOL_MIN_SAMPLES = 100_000


def worker_pool(workers: int | None = None) -> ProcessPoolExecutor | None:
    """A new pool of ``workers`` processes (None: one per core) for
    :func:`step_uncertainty`, forked from a server that has the procedures imported;
    None where a pool is of no use: fewer than two workers or cores, or a process that is
    itself a worker (a campaign's members are the parallelism there) — or where it cannot
    start (logged). The caller owns it and shuts it down."""
    n = workers or os.cpu_count() or 1
    if n < 2 or (os.cpu_count() or 1) < 2 or multiprocessing.parent_process() is not None:
        return None
    try:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["procedures"])
        return ProcessPoolExecutor(n, mp_context=ctx, initializer=_worker_started)
    except Exception as e:  # a pool that cannot start: the trials run in the caller
        log.warning("uncertainty: no worker processes (%s); trials run in this one", e)
        return None


def start_workers(executor: Executor, count: int | None = None) -> threading.Thread:
    """Start the processes of ``executor`` now, on a thread of their own (one task a
    worker: a process pool starts one process a task), so that the first step's trials
    do not wait for them; the thread is returned, already started. A run does not: starting
    them during its first acquisition took the CPU from a real-time device on two cores.
    A pool that cannot start is logged; the trials then run in the caller."""

    def start() -> None:
        try:
            for f in [executor.submit(os.getpid) for _ in range(count or os.cpu_count() or 1)]:
                f.result()
        except Exception as e:
            log.warning("uncertainty: the worker processes failed to start (%s)", e)

    thread = threading.Thread(target=start, name="uncertainty-workers", daemon=True)
    thread.start()
    return thread


def _remote_trial(path: str, seed: np.random.SeedSequence, noise_factor: float) -> TrialResult:
    """One trial in a worker process, the step read from ``path`` once."""
    state = _LOADED.get(path)
    if state is None:
        with open(path, "rb") as f:
            state = pickle.load(f)
        _LOADED.clear()
        _LOADED[path] = state
    return state.run(seed, noise_factor)


@contextmanager
def _batches(
    state: _Trials, executor: Executor | None
) -> Iterator[Callable[[list[np.random.SeedSequence], float], list[TrialResult]]]:
    """A runner of trials (their seeds, a noise factor → their results, in order): on
    ``executor`` where the step is worth it (POOL_MIN_SAMPLES), else (or once it fails)
    in this process. The step's file for the workers is removed on leaving; the executor
    is the caller's and stays open."""
    # the work: samples × channels the evaluation reads (the channels with a noise level)
    work = sum(len(r) * len(n) for r, n in zip(state.recordings, state.noise, strict=True))
    pool = executor if work >= POOL_MIN_SAMPLES else None
    path: str | None = None
    if pool is not None:
        try:
            fd, path = tempfile.mkstemp(prefix="valvebench-trials-", suffix=".pickle")
            with os.fdopen(fd, "wb") as f:
                pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)
        except (OSError, pickle.PicklingError, TypeError, AttributeError) as e:
            log.warning("uncertainty: the step cannot go to the workers (%s)", e)
            pool = None

    def run(seeds: list[np.random.SeedSequence], noise_factor: float) -> list[TrialResult]:
        nonlocal pool
        if pool is not None:
            try:
                n = len(seeds)
                return list(pool.map(_remote_trial, [path] * n, seeds, [noise_factor] * n))
            except Exception as e:  # a worker killed, the pool broken: go on here
                log.warning("uncertainty: the worker processes failed (%s); trials run here", e)
                pool = None
        return [state.run(sq, noise_factor) for sq in seeds]

    try:
        yield run
    finally:
        if path is not None:
            try:
                os.unlink(path)
            except OSError:
                pass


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
    executor: Executor | None = None,
) -> StepUncertainty:
    """U of every characteristic in ``values`` (the step's own evaluation) by Monte Carlo
    through ``proc.evaluate`` (see the module), the trials on ``executor`` (the caller's,
    e.g. :func:`worker_pool`; left open) where the step is worth it, else in this
    process. Deterministic for a seed, on any number of processes."""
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
    seeds = np.random.SeedSequence(seed)
    state = _Trials(proc.name, list(recordings), plan, valve, errors, noise)
    with _batches(state, executor) as run:

        def batch(count: int, noise_factor: float) -> list[TrialResult]:
            return run(seeds.spawn(count), noise_factor)

        return _analyse(out, values, names, floors, errors, batch, max_trials, min_trials, method)


def _analyse(
    out: StepUncertainty,
    values: Mapping[str, float | None],
    names: list[str],
    floors: Mapping[str, float],
    errors: Mapping[str, tuple[Accuracy, float]],
    batch: Callable[[int, float], list[TrialResult]],
    max_trials: int,
    min_trials: int,
    method: Mapping[str, float] | None,
) -> StepUncertainty:
    """The adaptive trials (``batch``: that many trials at a noise factor) and U, its
    budget, the noise bias and the notes from them (see the module)."""
    draws: list[list[float]] = []  # per trial: each error channel's (gain, offset)
    trials: dict[str, list[float]] = {n: [] for n in names}
    previous: dict[str, float] | None = None
    before: dict[str, float] | None = None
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
