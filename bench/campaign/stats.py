"""A campaign's statistics (docs/architecture.md §10).

Per characteristic, over the members that completed (passed or failed) and have both a
truth and a measurement, the error e = measured − true: ``n``, ``bias`` = mean(e),
``sd`` = its standard deviation (n − 1), and ``u95`` = 2·√(bias² + sd²), the expanded
uncertainty of the measurement against the truth with k = 2, bias included. Where the
members state their own U (each run's Monte Carlo, ``uncertainty.<col>``): ``coverage``,
the share of members whose measured ± U holds the true value, and ``u_median``, the
median of their U (against ``u95``: whether the stated U is realistic). A member whose
result is stated as a coverage interval (``uncertainty_interval``: a folded or censored
result, its U then None; columns ``interval_low.<col>``, ``interval_high.<col>``) counts
in ``coverage`` when its interval holds the true value; ``coverage_intervals`` says how
many of ``coverage_n`` were intervals.

Per check, the confusion matrix of the true verdict (the truth against the recipe's
limit) and the bench's (the measurement against it): true pass / bench pass, false
reject (true pass, bench fail), false accept (true fail, bench pass), true fail / bench
fail. ``false_accept_rate`` = false accepts over the truly bad members, and
``false_reject_rate`` = false rejects over the truly good ones, each with a 95 % Wilson
score interval. The guard band is U95; the guarded limit moves each bound inward by it
(ISO 14253-1: accept only what lies inside the limit less the uncertainty), and the
matrix is given again with it applied.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ..limits import Limit
from ..outcome import Outcome
from .member import CheckRef

COMPLETED = (Outcome.PASSED.value, Outcome.FAILED.value)
Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float | None, float | None]:
    """The Wilson score interval of a proportion k/n (None for n = 0)."""
    if n == 0:
        return None, None
    p = k / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def error_stats(errors: Sequence[float]) -> dict[str, float | int | None]:
    e = np.asarray(errors, dtype=float)
    n = int(e.size)
    if n == 0:
        return {"n": 0, "bias": None, "sd": None, "u95": None}
    bias = float(e.mean())
    sd = float(e.std(ddof=1)) if n > 1 else 0.0
    return {"n": n, "bias": bias, "sd": sd, "u95": 2 * math.sqrt(bias * bias + sd * sd)}


def guarded(limit: Limit, band: float) -> Limit:
    """The limit with each bound moved inward by ``band``."""
    lo = None if limit.min is None else limit.min + band
    hi = None if limit.max is None else limit.max - band
    return Limit(lo, hi)


def matrix(pairs: Iterable[tuple[bool, bool]]) -> dict[str, Any]:
    """Confusion counts and rates of (true verdict, bench verdict) pairs."""
    tp = fr = fa = tf = 0
    for truth, bench in pairs:
        if truth and bench:
            tp += 1
        elif truth:
            fr += 1
        elif bench:
            fa += 1
        else:
            tf += 1
    far_ci, frr_ci = wilson(fa, fa + tf), wilson(fr, tp + fr)
    return {
        "true_pass_bench_pass": tp,
        "false_reject": fr,
        "false_accept": fa,
        "true_fail_bench_fail": tf,
        "false_accept_rate": fa / (fa + tf) if fa + tf else None,
        "false_accept_rate_ci95": list(far_ci),
        "false_reject_rate": fr / (tp + fr) if tp + fr else None,
        "false_reject_rate_ci95": list(frr_ci),
    }


def holds(row: Mapping[str, Any], col: str) -> tuple[bool, bool] | None:
    """(whether the member's stated uncertainty holds its true value, whether it was
    stated as an interval), None without a truth or a stated uncertainty: a coverage
    interval ``[interval_low, interval_high]`` where the member states one (a folded or
    censored result), else measured ± U."""
    true = row.get(f"true.{col}")
    if true is None:
        return None
    lo, hi = row.get(f"interval_low.{col}"), row.get(f"interval_high.{col}")
    if lo is not None and hi is not None:
        return bool(lo <= true <= hi), True
    measured, u = row.get(f"measured.{col}"), row.get(f"uncertainty.{col}")
    if measured is None or u is None:
        return None
    return bool(abs(measured - true) <= u), False


def summarise(rows: Sequence[Mapping[str, Any]], checks: Sequence[CheckRef]) -> dict[str, Any]:
    """``characteristics`` and ``checks`` of the summary (see the module text)."""
    done = [r for r in rows if r.get("status") in COMPLETED]
    chars: dict[str, Any] = {}
    out_checks: dict[str, Any] = {}
    for c in checks:
        col = c.column
        both = [
            (r[f"true.{col}"], r[f"measured.{col}"])
            for r in done
            if r.get(f"true.{col}") is not None and r.get(f"measured.{col}") is not None
        ]
        stats = error_stats([m - t for t, m in both])
        held_by = [h for h in (holds(r, col) for r in done) if h is not None]
        stated = [
            float(r[f"uncertainty.{col}"])
            for r in done
            if holds(r, col) is not None and r.get(f"uncertainty.{col}") is not None
        ]
        if held_by:
            stats = {
                **stats,
                "coverage": sum(held for held, _ in held_by) / len(held_by),
                "coverage_n": len(held_by),
                "coverage_intervals": sum(iv for _, iv in held_by),
                "u_median": float(np.median(stated)) if stated else None,
            }
        chars[col] = stats
        judged = [r for r in done if r.get(f"true.{col}") is not None]
        pairs = [(bool(r[f"truth_pass.{col}"]), bool(r[f"bench_pass.{col}"])) for r in judged]
        entry: dict[str, Any] = {
            "limit": str(c.limit),
            "limit_min": c.limit.min,
            "limit_max": c.limit.max,
            **matrix(pairs),
        }
        band = stats["u95"]
        if band is not None:
            g = guarded(c.limit, band)
            entry["guard_band"] = band
            entry["guarded_limit"] = {
                k: v for k, v in (("min", g.min), ("max", g.max)) if v is not None
            }
            entry["guarded"] = matrix(
                (
                    bool(r[f"truth_pass.{col}"]),
                    g.passes(r.get(f"measured.{col}")),
                )
                for r in judged
            )
        else:
            entry["guard_band"] = None
            entry["guarded_limit"] = None
        out_checks[col] = entry
    return {"characteristics": chars, "checks": out_checks}
