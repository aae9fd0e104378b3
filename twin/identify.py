"""Identifying a valve's spool dynamics on the twin's own model — the one identification
core (:func:`identify`): f_n, ξ and stroke time by least squares in their logarithms,
within one set of bounds, with standard uncertainties from the Jacobian. Two uses: the
catalogue twin, fitted to the figures a data sheet states (:func:`twin.catalogue.
fit_dynamics`), and the twin of one valve, fitted to its measured responses
(:func:`fit_dynamics` here).

Measured responses: f_n, ξ and the velocity limit (stroke time) by least squares, the recorded
commands simulated through the same equations (:func:`twin.model.spool_only`, the input
side included) and compared with what the bench measured.

Data: step acquisitions (time, command, spool position as recorded) and frequency
responses (per amplitude: frequency, amplitude ratio in dB normalised to the lowest
frequency, phase in degrees — what the frequency procedure reports). Residuals: the step
response in % of the step's amplitude, every 10th sample; the Bode magnitude in dB × 5
and the phase in degrees / 2 (so that 0.2 dB and 2° weigh as 1 % of a step), at the
frequencies from a tenth of the current f_n up. The standard uncertainty of each
parameter is from the Jacobian at the solution and the residuals' variance,
``cov = s²·(JᵀJ)⁻¹``, ``s² = Σr²/(m − n)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from core.channels import Circuit

from . import model as m
from .params import ValveParams
from .response import gain_phase, spool_frequency_response

DYNAMICS = ("natural_frequency_hz", "damping", "stroke_time_ms")
#: bounds of every search (inside the ValveParams ranges)
BOUNDS = {
    "natural_frequency_hz": (0.5, 1000.0),
    "damping": (0.05, 4.9),
    "stroke_time_ms": (0.05, 999.0),
}
LOWER = np.log([BOUNDS[n][0] for n in DYNAMICS])
UPPER = np.log([BOUNDS[n][1] for n in DYNAMICS])
#: model step of the step simulations [s]
STEP_DT = 1e-5
DB_WEIGHT, DEG_WEIGHT = 5.0, 0.5


@dataclass
class StepData:
    """One step acquisition: samples at ``t`` [s] of the relative command and spool."""

    t: np.ndarray
    command: np.ndarray
    spool: np.ndarray
    amplitude: float
    label: str = ""


@dataclass
class BodeData:
    """One amplitude's frequency response: ``f_hz``, ``magnitude_db`` (normalised to the
    lowest frequency), ``phase_deg``; ``amplitude`` relative."""

    amplitude: float
    f_hz: np.ndarray
    magnitude_db: np.ndarray
    phase_deg: np.ndarray
    label: str = ""


@dataclass
class DynamicsFit:
    """The fitted dynamics, their standard uncertainties, the strongly correlated
    pairs, RMS residuals per curve, and which parameters the data did not inform."""

    values: dict[str, float]
    uncertainty: dict[str, float]
    correlations: dict[str, float] = field(default_factory=dict)
    residuals: dict[str, float] = field(default_factory=dict)
    kept: list[str] = field(default_factory=list)
    evaluations: int = 0


@dataclass
class Identified:
    """A least-squares identification of some of the spool dynamics: the twin with them
    (``params``), the values, their standard uncertainties and correlations (from
    ``cov = s²·(JᵀJ)⁻¹`` in the logarithms, ``s² = Σr²/(m − n)``), the final residuals,
    and the model evaluations it took."""

    params: ValveParams
    values: dict[str, float]
    uncertainty: dict[str, float]
    correlations: dict[str, float]
    residuals: np.ndarray
    evaluations: int


def identify(
    base: ValveParams,
    residuals: Callable[[ValveParams], np.ndarray],
    free: Sequence[str],
    start: Mapping[str, float] | None = None,
    *,
    diff_step: float = 1e-3,
    tol: float = 1e-8,
) -> Identified:
    """The values of the dynamics ``free`` (a subset of :data:`DYNAMICS`) that minimise
    ``residuals(twin)``, searched in their logarithms within :data:`BOUNDS` from
    ``start`` (default: ``base``'s); the others stay as ``base`` has them."""
    x0 = np.log([float((start or {}).get(n, getattr(base, n))) for n in DYNAMICS])
    idx = [i for i, n in enumerate(DYNAMICS) if n in free]
    names = [DYNAMICS[i] for i in idx]
    counter = {"n": 0}

    def params(xs: np.ndarray) -> ValveParams:
        x = x0.copy()
        x[idx] = xs
        return base.replace(**{n: float(v) for n, v in zip(DYNAMICS, np.exp(x), strict=True)})

    def fun(xs: np.ndarray) -> np.ndarray:
        counter["n"] += 1
        return np.asarray(residuals(params(xs)), dtype=float)

    if not idx:
        twin = params(np.empty(0))
        return Identified(twin, {}, {}, {}, fun(np.empty(0)), counter["n"])
    from scipy.optimize import least_squares  # 0.6 s to import: with the first fit

    sol = least_squares(
        fun,
        np.clip(x0[idx], LOWER[idx], UPPER[idx]),
        bounds=(LOWER[idx], UPPER[idx]),
        diff_step=diff_step,
        x_scale=1.0,
        xtol=tol,
        ftol=tol,
    )
    fitted = params(sol.x)
    values = {n: float(getattr(fitted, n)) for n in names}
    r = sol.fun
    dof = max(1, r.size - len(idx))
    s2 = float(r @ r) / dof
    J = sol.jac
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((len(idx), len(idx)), np.nan)
    sd_log = np.sqrt(np.abs(np.diag(cov)))
    uncertainty = {n: values[n] * float(sd_log[k]) for k, n in enumerate(names)}
    corr = {}
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            rho = cov[a, b] / (sd_log[a] * sd_log[b]) if sd_log[a] and sd_log[b] else np.nan
            if np.isfinite(rho):
                corr[f"{names[a]}~{names[b]}"] = float(rho)
    return Identified(fitted, values, uncertainty, corr, r, counter["n"])


def _simulate_step(P: np.ndarray, d: StepData) -> np.ndarray:
    """The spool's response to the recorded command as the DAC put it out: each sample
    held from its instant to the next (the kernel's hold mode, steps of STEP_DT; a step
    that starts within a hair after a sample instant takes that sample)."""
    t_end = float(d.t[-1])
    n = max(2, round(t_end / STEP_DT))
    fine = np.arange(1, n + 1) * STEP_DT
    held = np.searchsorted(d.t, fine - STEP_DT + 1e-3 * STEP_DT, side="right") - 1
    u = np.ascontiguousarray(d.command[np.clip(held, 0, d.t.size - 1)], dtype=float)
    P = P.copy()
    P[m.HOLD] = 1.0
    S = np.zeros(m.NS)
    S[m.UC] = d.command[0]
    S[m.Z] = d.command[0] - P[m.BIAS]
    S[m.UE] = S[m.Z]
    S[m.Y] = min(max(S[m.UE], -1.0), 1.0)
    out = np.empty((n, 1))
    m.spool_only(P, S, u, STEP_DT, 1, out)
    return np.interp(d.t, np.concatenate([[0.0], fine]), np.concatenate([[S[m.Y]], out[:, 0]]))


def _bode(P: np.ndarray, d: BodeData, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = [spool_frequency_response(P, d.amplitude, float(f)) for f in d.f_hz]
    mag = np.array([20 * math.log10(max(abs(x), 1e-12)) for x in h])
    phase = np.degrees(np.unwrap([math.atan2(x.imag, x.real) for x in h]))
    phase -= 360 * round(phase[0] / 360)
    mag -= mag[0]
    return mag[keep], phase[keep]


def fit_dynamics(
    base: ValveParams,
    steps: Sequence[StepData] = (),
    bodes: Sequence[BodeData] = (),
) -> DynamicsFit:
    """f_n, ξ, stroke time of ``base`` (its input side and everything else held) that
    reproduce the measured ``steps`` and ``bodes`` best; see the module text."""
    free = [True, True, True]
    large = any(s.amplitude >= 0.5 for s in steps) or any(b.amplitude >= 0.5 for b in bodes)
    if not steps and not bodes:
        free = [False, False, False]
    elif not large:
        free[2] = False  # nothing large enough to meet the velocity limit
    names = [n for n, f in zip(DYNAMICS, free, strict=True) if f]
    kept = [n for n, f in zip(DYNAMICS, free, strict=True) if not f]
    if not names:
        return DynamicsFit(
            {n: float(getattr(base, n)) for n in DYNAMICS}, {}, kept=kept, evaluations=0
        )
    keeps = [b.f_hz >= 0.1 * base.natural_frequency_hz for b in bodes]

    def parts(twin: ValveParams) -> list[np.ndarray]:
        P = m.pack(twin, Circuit.FLOW)
        out = []
        for s in steps:
            y = _simulate_step(P, s)
            out.append(((y - s.spool) / s.amplitude * 100)[::10])
        for b, keep in zip(bodes, keeps, strict=True):
            mag, ph = _bode(P, b, keep)
            out.append((mag - b.magnitude_db[keep]) * DB_WEIGHT)
            out.append((ph - b.phase_deg[keep]) * DEG_WEIGHT)
        return out

    found = identify(base, lambda twin: np.concatenate(parts(twin)), names)
    values = {n: float(getattr(found.params, n)) for n in DYNAMICS}
    uncertainty, corr = found.uncertainty, found.correlations
    per_curve = {}
    final = parts(found.params)
    k = 0
    for s in steps:
        per_curve[s.label or f"step {s.amplitude * 100:g} %"] = _rms(final[k])
        k += 1
    for b in bodes:
        per_curve[(b.label or f"bode {b.amplitude * 100:g} %") + " magnitude_db"] = _rms(
            final[k] / DB_WEIGHT
        )
        per_curve[(b.label or f"bode {b.amplitude * 100:g} %") + " phase_deg"] = _rms(
            final[k + 1] / DEG_WEIGHT
        )
        k += 2
    return DynamicsFit(values, uncertainty, corr, per_curve, kept, found.evaluations)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else 0.0


def strong(correlations: dict[str, float], above: float = 0.8) -> dict[str, float]:
    """The pairs whose correlation exceeds ``above`` in magnitude."""
    return {k: v for k, v in correlations.items() if abs(v) > above}


__all__ = ["BodeData", "DynamicsFit", "StepData", "fit_dynamics", "gain_phase", "strong"]
