"""The measurement uncertainty of a step's characteristics, evaluated as the GUM does
(JCGM 100:2008 §5, the law of propagation of uncertainty, and annex G, the effective
degrees of freedom), through the procedure's own evaluation.

The measurement model is the evaluation itself, ``y = f(recordings)``, with the
recordings read through each transducer as ``x·(1 + gain) + offset``. Its inputs:

- **Type B, the transducers** (JCGM 100 §4.3.7): each channel the evaluation reads
  (:meth:`Procedure.channels_read`, the command output included) with a stated accuracy
  (:class:`core.sensors.Accuracy`) has a gain error within ± ``pct_reading`` and an offset
  within ± ``pct_fs``·span and ± ``offset``, each rectangular, ``u = a/√3`` (the two
  offsets add, ``u = √(a_fs² + a_off²)/√3``); ν = ∞.
- **Type B, the method**: what the evaluation states of its own method
  (``Result.method_u``: the interpolation between swept frequencies); ν = ∞.
- **Type A, the repeatability** (JCGM 100 §4.2): the record's own noise
  (:func:`noise_rms`) drawn afresh REPEATS times (seeded) and the step re-evaluated; the
  standard deviation s of those values is the repeatability of one evaluation on that
  record, ν = REPEATS − 1.

Sensitivity coefficients are central finite differences of the evaluation, one input at a
time, each perturbed by ± its standard uncertainty: the contribution
``c_i·u_i = (f(x_i + u_i) − f(x_i − u_i))/2`` (signed). ``u_c = √Σ(c_i·u_i)²``
(JCGM 100 eq. 10, the inputs uncorrelated), ν_eff by Welch–Satterthwaite (G.4.1), k the
t-distribution's 97.725 % point at ν_eff (G.3, a 95.45 % coverage; 2 for ν_eff = ∞), and
U = k·u_c. The budget is the signed contributions ``c_i·u_i``, keyed by input, so that
``k·√Σ budget² = U``.

**Known bias** (JCGM 100 §3.2.4: corrected): a maximum over noisy values — the hysteresis,
the widest point of a loop (:attr:`Procedure.noise_biased`) — reads high by b ∝ σ. Where
the repeatability trials' mean lies more than two standard errors from the value, REPEATS
more at LOUDER times the record's noise find it: the two means lie (LOUDER − √2)·b
apart. For a quantity the procedure names noise-biased, a significant b (beyond two of its
standard uncertainties) is corrected in the value (−b) and ``u(b)`` (its
Welch–Satterthwaite ν) enters u_c as ``noise bias correction``. Any other shift found —
not significant, or of a quantity not known to be biased — is not corrected (the value
stays what its definition gives); it enters u_c as a bound, ``√(b² + u(b)²)``.

**Results that are not symmetric** are stated as a coverage interval, never ± U:

- discrete or censored ones (a threshold read as the first increment tested that moved
  the output; the smallest one tested when the first moved it): the procedure's
  :meth:`Procedure.tested_interval`, widened to cover what the repeatability trials gave;
- folded ones (:attr:`Procedure.folded`: an absolute value, a maximum bounded by 0; near
  the fold both finite differences of an input move the value the same way, and the
  larger one-sided change is that input's contribution): where y − U < 0, the interval
  [0, y + U].

Cost: 2 evaluations a Type B input, REPEATS for the repeatability (and REPEATS more where
a bias is looked for). Deterministic: every noise draw has its own seed, spawned from the
step's. The evaluations may run on an executor the caller owns (``executor``); the
module keeps no process pool.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import multiprocessing
import os
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.sensors import Accuracy, Sensor
from devices.base import Recording

from .base import Plan, Procedure, ValveInfo, has_command_dac

log = logging.getLogger(__name__)

#: coverage probability of the expanded uncertainty (JCGM 100 G.3: k = 2 for ν = ∞)
COVERAGE = 0.9545
#: the t quantile for it: two-sided 95.45 %, i.e. the 97.725 % point
T_QUANTILE = 0.97725
#: the coverage factor for infinite degrees of freedom
K_INFINITE = 2.0
#: re-evaluations with fresh noise for the repeatability (ν = REPEATS − 1)
REPEATS = 10
#: the louder noise (its standard deviation, in the record's) the noise bias is read at
LOUDER = 3.0
#: the budget's names for the record's scatter and the correction of the noise bias
REPEATABILITY = "repeatability"
NOISE_BIAS = "noise bias correction"
#: and for what the evaluation states of its own method (Result.method_u)
METHOD = "interpolation"
#: the noise estimate: residual of a Savitzky–Golay smoothing (window, order); its central
#: weight is 1/3, so white noise keeps 1 − 1/3 of its variance in the residual
SG_WINDOW, SG_ORDER = 7, 3
SG_KEEP = 1.0 - 1.0 / 3.0


@dataclass(frozen=True)
class Input:
    """One input quantity of the measurement model: a transducer error of ``channel``
    (``kind`` ``gain``: relative; ``offset``: in the channel's unit) with standard
    uncertainty ``u`` (rectangular: half-width/√3) and infinite degrees of freedom."""

    name: str
    channel: str
    kind: str
    u: float


@dataclass
class StepUncertainty:
    """The uncertainty of one step's characteristics (same unit as each value).

    ``expanded``: U = k·u_c (None: not determined, or a result stated as an interval —
    then ``interval`` holds it); ``coverage_factor``: k; ``dof``: ν_eff (math.inf for
    infinite); ``budget``: the signed contributions c_i·u_i by input, largest magnitude
    first, with k·√Σ c_i·u_i² = U; ``interval``: [low, high] of a result that is not
    symmetric; ``corrections``: the correction added to a value (−b of a noise bias);
    ``trials``: the evaluations it took."""

    expanded: dict[str, float | None] = field(default_factory=dict)
    coverage_factor: dict[str, float] = field(default_factory=dict)
    dof: dict[str, float] = field(default_factory=dict)
    budget: dict[str, dict[str, float]] = field(default_factory=dict)
    interval: dict[str, tuple[float, float]] = field(default_factory=dict)
    corrections: dict[str, float] = field(default_factory=dict)
    trials: int = 0
    notes: dict[str, str] = field(default_factory=dict)

    def dominant(self, name: str) -> str | None:
        """The input with the largest contribution to ``name``'s u_c."""
        b = self.budget.get(name)
        return max(b, key=lambda k: abs(b[k])) if b else None

    def as_dict(self) -> dict[str, Any]:
        return {
            "expanded": self.expanded,
            "coverage_factor": self.coverage_factor,
            "dof": {n: (None if math.isinf(v) else v) for n, v in self.dof.items()},
            "budget": self.budget,
            "interval": {n: list(v) for n, v in self.interval.items()},
            "corrections": self.corrections,
            "trials": self.trials,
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
    from scipy.signal import savgol_filter  # loads with the first evaluation of U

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


def type_b_inputs(errors: Mapping[str, tuple[Accuracy, float]]) -> list[Input]:
    """The transducers' errors as GUM inputs (JCGM 100 §4.3.7, rectangular: u = a/√3):
    a gain error of half-width ``pct_reading`` %, an offset of half-widths ``pct_fs`` %
    of the span and ``offset`` (two rectangular errors of one sensitivity, combined)."""
    out = []
    for c, (acc, span) in errors.items():
        if acc.pct_reading:
            out.append(Input(f"{c} gain", c, "gain", acc.pct_reading / 100 / math.sqrt(3)))
        a_fs, a_off = acc.pct_fs / 100 * span, acc.offset
        if a_fs or a_off:
            out.append(Input(f"{c} offset", c, "offset", math.hypot(a_fs, a_off) / math.sqrt(3)))
    return out


def welch_satterthwaite(contributions: Sequence[float], dofs: Sequence[float]) -> float:
    """ν_eff = u_c⁴ / Σ (c_i·u_i)⁴/ν_i (JCGM 100 G.4.1, eq. G.2b); math.inf where every
    ν_i is infinite (or u_c is 0)."""
    uc2 = sum(c * c for c in contributions)
    den = sum(c**4 / v for c, v in zip(contributions, dofs, strict=True) if math.isfinite(v))
    if den <= 0 or uc2 <= 0:
        return math.inf
    return uc2**2 / den


def coverage_factor(dof: float) -> float:
    """k for a 95.45 % coverage interval: the t-distribution's 97.725 % point at ``dof``
    (JCGM 100 G.3.4, G.6.4), 2 at ν = ∞."""
    if math.isinf(dof):
        return K_INFINITE
    from scipy import stats

    return float(stats.t.ppf(T_QUANTILE, dof))


# ---- the evaluations ---------------------------------------------------------------------


#: one re-evaluation: ("shift", channel, gain, offset) or ("noise", seed, factor)
Job = tuple[Any, ...]


@dataclass(frozen=True)
class Evaluations:
    """What every re-evaluation of one step needs (picklable: sent to an executor's
    workers)."""

    procedure: str
    recordings: list[Recording]
    plan: Plan
    valve: ValveInfo
    noise: list[dict[str, float]]

    def evaluate(self, job: Job) -> dict[str, Any]:
        """The step's characteristics with one input perturbed (``shift``: a channel's
        gain and offset) or with fresh noise (``noise``: seed, factor of the record's σ);
        {} where the evaluation breaks."""
        from procedures import PROCEDURES

        if job[0] == "shift":
            _, c, gain, offset = job
            recs = [shifted(r, c, gain, offset) for r in self.recordings]
        else:
            _, seed, factor = job
            g = np.random.default_rng(seed)
            recs = [
                noisy(r, {c: factor * s for c, s in n.items()}, g)
                for r, n in zip(self.recordings, self.noise, strict=True)
            ]
        try:
            return PROCEDURES[self.procedure].evaluate(recs, self.plan, self.valve).characteristics
        except Exception:  # an evaluation that breaks on a perturbed record
            log.exception("uncertainty: %s re-evaluation %s failed", self.procedure, job[0])
            return {}


def _evaluate_all(state: Evaluations, jobs: Sequence[Job]) -> list[dict[str, Any]]:
    return [state.evaluate(j) for j in jobs]


def run_jobs(
    state: Evaluations, jobs: Sequence[Job], executor: Executor | None = None
) -> list[dict[str, Any]]:
    """The re-evaluations ``jobs`` in order: in this process, or in chunks on
    ``executor`` (the caller's: a process pool gives the same values)."""
    if executor is None or len(jobs) < 2:
        return _evaluate_all(state, jobs)
    n = max(1, min(len(jobs), 8))
    chunks = [list(jobs[i::n]) for i in range(n)]
    got = list(executor.map(_evaluate_all, [state] * n, chunks))
    out: list[dict[str, Any]] = [{}] * len(jobs)
    for i, part in enumerate(got):
        for j, v in enumerate(part):
            out[i + j * n] = v
    return out


def shifted(rec: Recording, channel: str, gain: float, offset: float) -> Recording:
    """The recording with ``channel`` read as ``x·(1 + gain) + offset`` (its device's own
    samples of it, :attr:`Recording.native`, too)."""
    if channel not in rec.data:
        return rec
    x = np.asarray(rec.data[channel], dtype=float)
    return dataclasses.replace(
        rec,
        data={**rec.data, channel: x * (1.0 + gain) + offset},
        native=perturbed_native(rec.native, {channel: (gain, offset)}),
    )


def noisy(rec: Recording, noise: Mapping[str, float], rng: np.random.Generator) -> Recording:
    """The recording with fresh white noise of standard deviation ``noise[c]`` added to
    each channel c (drawn in the order of ``noise``), then to the device's own samples
    of it (:attr:`Recording.native`)."""
    data = dict(rec.data)
    for c, s in noise.items():
        if s > 0 and c in data:
            data[c] = np.asarray(data[c], dtype=float) + s * rng.standard_normal(len(rec))
    return dataclasses.replace(rec, data=data, native=perturbed_native(rec.native, {}, noise, rng))


def perturbed_native(
    native: Mapping[str, tuple[np.ndarray, np.ndarray]],
    errors: Mapping[str, tuple[float, float]],
    noise: Mapping[str, float] | None = None,
    rng: np.random.Generator | None = None,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A device's own samples per channel (a digital valve's spool at its time stamps)
    read as its transducer's channel is in a re-evaluation: ``x·(1 + gain) + offset``
    by ``errors[c]``, plus fresh white noise of ``noise[c]`` from ``rng`` (drawn in the
    order of the channels' names), so an evaluation that reads them sees the errors
    its DAQ channel gets."""
    out = dict(native)
    for c in sorted(native):
        t, v = native[c]
        gain, offset = errors.get(c, (0.0, 0.0))
        y = np.asarray(v, dtype=float) * (1.0 + gain) + offset
        s = (noise or {}).get(c, 0.0)
        if s > 0 and rng is not None:
            y = y + s * rng.standard_normal(y.size)
        out[c] = (t, y)
    return out


def _number(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else math.nan


def prepared(
    proc: Procedure,
    recordings: Sequence[Recording],
    plan: Plan,
    valve: ValveInfo,
    sensors: Mapping[str, Sensor],
    command: Sensor | None,
) -> tuple[Evaluations, dict[str, tuple[Accuracy, float]]]:
    """The step reduced to what its evaluation reads, its noise levels, and the stated
    accuracies of the channels it reads (shared by the GUM and the Monte Carlo)."""
    recs = proc.evaluated(recordings, plan.params)
    read = set(proc.channels_read(plan.params))
    channels = sorted({c for r in recs for c in r.data} & read)
    errors = channel_errors(sensors, command, channels)
    noise = [
        {c: noise_rms(r.data[c]) for c in sorted(r.data) if c in read and not digital_command(r, c)}
        for r in recs
    ]
    return Evaluations(proc.name, list(recs), plan, valve, noise), errors


def digital_command(rec: Recording, channel: str) -> bool:
    """Whether ``channel`` is a digital valve's command — the setpoint it held, a
    number sent over its bus and reported back, without noise of its own: the residual
    :func:`noise_rms` reads of its stairs is no noise, and noise drawn to it would move
    the instants the valve took its setpoints (``procedures.base.held_edge``)."""
    return channel in ("command", "command_signal") and not has_command_dac(rec)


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
    repeats: int = REPEATS,
    method: Mapping[str, float] | None = None,
    executor: Executor | None = None,
) -> StepUncertainty:
    """U of every characteristic in ``values`` (the step's own evaluation) by the law of
    propagation of uncertainty (JCGM 100 §5.1) through ``proc.evaluate``, see the
    module. Deterministic for a seed, on any executor."""
    out = StepUncertainty()
    described = {n: proc.describe(n, plan.params) for n in values}
    carries = {n: c is None or c.has_uncertainty for n, c in described.items()}
    names = [n for n, v in values.items() if math.isfinite(_number(v)) and carries[n]]
    if not names or not recordings:
        return out
    state, errors = prepared(proc, recordings, plan, valve, sensors, command)
    inputs = type_b_inputs(errors)
    seeds = np.random.SeedSequence(seed).spawn(2 * repeats)
    jobs: list[Job] = []
    for i in inputs:
        for sign in (+1.0, -1.0):
            d = sign * i.u
            gain, offset = (d, 0.0) if i.kind == "gain" else (0.0, d)
            jobs.append(("shift", i.channel, gain, offset))
    jobs += [("noise", s, 1.0) for s in seeds[:repeats]]
    got = run_jobs(state, jobs, executor)
    out.trials = len(jobs)
    fd, rep = got[: 2 * len(inputs)], got[2 * len(inputs) :]
    reps = {n: np.array([_number(g.get(n)) for g in rep]) for n in names}
    # the noise bias where the repeatability trials' mean sits off the value
    louder: dict[str, np.ndarray] = {}
    if any(_shifted(reps[n], _number(values[n])) for n in names):
        extra = run_jobs(
            state, [("noise", s, math.sqrt(LOUDER**2 - 1.0)) for s in seeds[repeats:]], executor
        )
        out.trials += len(extra)
        louder = {n: np.array([_number(g.get(n)) for g in extra]) for n in names}
    for n in names:
        _combine(out, proc, plan, n, _number(values[n]), inputs, fd, reps[n], louder.get(n), method)
    return out


def _combine(
    out: StepUncertainty,
    proc: Procedure,
    plan: Plan,
    name: str,
    y: float,
    inputs: Sequence[Input],
    fd: Sequence[Mapping[str, Any]],
    reps: np.ndarray,
    louder: np.ndarray | None,
    method: Mapping[str, float] | None,
) -> None:
    """One characteristic's u_c, ν_eff, k, U, budget, correction or interval."""
    contrib: dict[str, float] = {}
    dofs: dict[str, float] = {}
    described = proc.describe(name, plan.params)
    key = described.quantity if described and described.quantity else name
    can_fold, biased = key in proc.folded, key in proc.noise_biased
    tested = proc.tested_interval(name, y, plan.params)
    for j, i in enumerate(inputs):
        hi, lo = _number(fd[2 * j].get(name)), _number(fd[2 * j + 1].get(name))
        if not (math.isfinite(hi) and math.isfinite(lo)):
            out.expanded[name] = None
            out.notes[name] = f"not determined with {i.name} perturbed by ± its u"
            return
        c = (hi - lo) / 2
        one_sided = max(abs(hi - y), abs(lo - y))
        if can_fold and (hi - y) * (lo - y) > 0 and abs(c) < 0.5 * one_sided:
            c = one_sided  # at the fold: both one way
        if c != 0.0:
            contrib[i.name], dofs[i.name] = c, math.inf
    ok = reps[np.isfinite(reps)]
    if ok.size < max(3, 0.8 * reps.size):
        out.expanded[name] = None
        out.notes[name] = f"determined in {ok.size} of {reps.size} repeatability trials"
        return
    s = float(np.std(ok, ddof=1))
    contrib[REPEATABILITY], dofs[REPEATABILITY] = s, float(ok.size - 1)
    u_method = float((method or {}).get(name, 0.0))
    if u_method > 0:
        contrib[METHOD], dofs[METHOD] = u_method, math.inf
    if louder is not None:
        b, u_b, nu_b = _noise_bias(ok, louder[np.isfinite(louder)])
        if math.isfinite(b):
            if biased and tested is None and abs(b) > 2 * u_b:
                out.corrections[name] = -b
                y -= b
                contrib[NOISE_BIAS], dofs[NOISE_BIAS] = u_b, nu_b
            else:  # not significant: left in, bounded in u_c
                contrib[NOISE_BIAS], dofs[NOISE_BIAS] = math.hypot(b, u_b), nu_b
    budget = dict(sorted(contrib.items(), key=lambda kv: -abs(kv[1])))
    u_c = math.sqrt(sum(v * v for v in budget.values()))
    nu = welch_satterthwaite(list(budget.values()), [dofs[k] for k in budget])
    k = coverage_factor(nu)
    out.budget[name], out.dof[name], out.coverage_factor[name] = budget, nu, k
    U = k * u_c
    if tested is not None:  # discrete / censored: the increments tested, and the trials
        lows = [tested[0]]
        highs = [tested[1]]
        for v in ok:
            t = proc.tested_interval(name, float(v), plan.params)
            if t is not None:
                lows.append(t[0])
                highs.append(t[1])
        out.interval[name] = (min(lows), max(highs))
        out.expanded[name] = None
        out.notes[name] = "a value from the increments tested: stated as an interval"
    elif can_fold and y - U < 0 <= y:
        out.interval[name] = (0.0, y + U)
        out.expanded[name] = None
        out.notes[name] = "folded at zero (an absolute value): stated as a bound"
    else:
        out.expanded[name] = U


def _shifted(reps: np.ndarray, value: float) -> bool:
    """Whether the repeatability trials' mean lies more than two standard errors from the
    value (a sign that noise biases the evaluation: then the louder trials look for it)."""
    y = reps[np.isfinite(reps)]
    if not math.isfinite(value) or y.size < 5:
        return False
    s = float(np.std(y, ddof=1))
    return s > 0 and abs(float(np.mean(y)) - value) > 2 * s / math.sqrt(y.size)


def _noise_bias(main: np.ndarray, louder: np.ndarray) -> tuple[float, float, float]:
    """The bias b the record's noise gives the value, its standard uncertainty and
    degrees of freedom (Welch–Satterthwaite of the two means): the trials at LOUDER times
    the record's noise read (LOUDER − √2)·b above those at √2 times it (b ∝ σ)."""
    if louder.size < 3 or main.size < 3:
        return math.nan, math.nan, math.nan
    gap = LOUDER - math.sqrt(2.0)
    b = float(np.mean(louder) - np.mean(main)) / gap
    v1 = float(np.var(louder, ddof=1)) / louder.size
    v2 = float(np.var(main, ddof=1)) / main.size
    u_b = math.sqrt(v1 + v2) / gap
    den = v1**2 / (louder.size - 1) + v2**2 / (main.size - 1)
    nu = (v1 + v2) ** 2 / den if den > 0 else math.inf
    return b, u_b, nu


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
        return ProcessPoolExecutor(n, mp_context=ctx)
    except Exception as e:  # a pool that cannot start: the evaluations run in the caller
        log.warning("uncertainty: no worker processes (%s); evaluations run in this one", e)
        return None
