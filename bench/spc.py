"""Process capability of one characteristic across runs (``bench spc``): from the check
rows of a results database (:meth:`RunIndex.checks` under a :class:`RunFilter`, every
bench's), the sample statistics, Cp and Cpk with confidence intervals, an individuals
control chart's limits and the points its Western Electric run rules flag, the
moving-range chart's limits, the first-pass yield of the runs' serials and a Pareto of
their failing checks; and, where the measurement's own uncertainty is a large share of
the tolerance, Cp and Cpk with it removed from the observed spread.

Formulas (n values x₁ … xₙ in the order measured, x̄ their mean, s their sample standard
deviation, ``ddof = 1``; LSL/USL the runs' limits — the newest check's):

* Cp = (USL − LSL) / 6s; Cpk = min(USL − x̄, x̄ − LSL) / 3s (one-sided when only one
  limit is given: Cp is then undefined).
* Confidence interval of Cp (chi-square, 1 − α): Cp·√(χ²_{α/2, n−1} / (n−1)) …
  Cp·√(χ²_{1−α/2, n−1} / (n−1)).
* Confidence interval of Cpk (Bissell's normal approximation, 1 − α):
  Cpk ∓ z_{1−α/2}·√(1/(9n) + Cpk² / (2(n−1))).
* Individuals chart: centre x̄, MR̄ the mean moving range |xᵢ − xᵢ₋₁|, limits
  x̄ ± 2.66·MR̄ (2.66 = 3/d₂, d₂ = 1.128 for ranges of two, as the tables round it).
* Moving-range chart: centre MR̄, UCL = 3.267·MR̄ (D₄ for ranges of two), LCL = 0; a
  moving range above its UCL is flagged.
* Run rules (the Western Electric rules, Western Electric Statistical Quality Control
  Handbook, 1956) with σ̂ = MR̄/d₂ = MR̄/1.128 the short-term sigma of the individuals,
  zones at x̄ ± 1σ̂ and ± 2σ̂; a point is flagged where it completes the pattern (so a
  pattern is named once, at the point where it is first seen, and again at each later
  point that continues it), each flag naming its rule:

  1. one point beyond the control limits (x̄ ± 2.66·MR̄, i.e. 3σ̂);
  2. two of three successive points beyond 2σ̂ on the same side — the flagged point
     itself among them;
  3. four of five successive points beyond 1σ̂ on the same side — the flagged point
     itself among them;
  4. eight successive points on the same side of the centre line (a point on it
     breaks the run).

  Rules 2–4 need their whole window (the 3rd, 5th, 8th point on): no flag before.
* First-pass yield: the share of serial numbers whose first run (the earliest started)
  passed.
* Measurement uncertainty: Ū the mean expanded uncertainty of the values; where
  Ū/(USL − LSL) > 0.1 the observed spread holds a notable share of measurement spread,
  and s_corr = √max(0, s² − (Ū/k)²) (k = 2, the coverage factor U is stated with) gives
  Cp and Cpk as a second figure.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

#: the share of the tolerance above which the mean U is said to be large
U_SHARE = 0.1
#: the coverage factor the recorded U is expanded with
K = 2.0
#: 3/d₂ for moving ranges of two
E2 = 2.66
#: the confidence level of the intervals
CONFIDENCE = 0.95
#: d₂ for moving ranges of two: σ̂ = MR̄/d₂
D2 = 1.128
#: D₄ for moving ranges of two: the moving-range chart's UCL = D₄·MR̄
D4 = 3.267
#: the Western Electric rules: number → what it flags
RULES = {
    1: "one point beyond the control limits (3σ)",
    2: "2 of 3 successive points beyond 2σ on the same side",
    3: "4 of 5 successive points beyond 1σ on the same side",
    4: "8 successive points on the same side of the centre line",
}
#: the rules of zones: rule → (window length, points needed, zone in σ)
_ZONE_RULES = {2: (3, 2, 2.0), 3: (5, 4, 1.0)}
#: the run rule's length
RUN = 8


@dataclass(frozen=True)
class Capability:
    """What ``bench spc`` reports of one characteristic."""

    characteristic: str
    n: int
    mean: float | None
    s: float | None
    lsl: float | None
    usl: float | None
    cp: float | None
    cpk: float | None
    cp_ci: tuple[float, float] | None
    cpk_ci: tuple[float, float] | None
    chart: dict[str, Any]
    uncertainty: dict[str, Any]
    first_pass_yield: dict[str, Any] = field(default_factory=dict)
    pareto: list[dict[str, Any]] = field(default_factory=list)
    unit: str = ""
    limits_varied: bool = False
    #: the values charted, in the order measured: (run id, value, time [epoch s])
    points: tuple[tuple[str, float, float], ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {
            "characteristic": self.characteristic,
            "unit": self.unit,
            "n": self.n,
            "mean": self.mean,
            "s": self.s,
            "lsl": self.lsl,
            "usl": self.usl,
            "limits_varied": self.limits_varied,
            "cp": self.cp,
            "cpk": self.cpk,
            "confidence": CONFIDENCE,
            "cp_ci": list(self.cp_ci) if self.cp_ci else None,
            "cpk_ci": list(self.cpk_ci) if self.cpk_ci else None,
            "chart": self.chart,
            "uncertainty": self.uncertainty,
            "first_pass_yield": self.first_pass_yield,
            "pareto": self.pareto,
        }


def _num(v: Any) -> float | None:
    if v is None or isinstance(v, bool) or not isinstance(v, int | float):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def cp_cpk(
    mean: float, s: float, lsl: float | None, usl: float | None
) -> tuple[float | None, float | None]:
    """(Cp, Cpk) of a process of ``mean`` and spread ``s`` within ``lsl`` … ``usl``
    (None where it is undefined: no spread, or a limit missing for Cp)."""
    if s <= 0:
        return None, None
    cp = (usl - lsl) / (6 * s) if lsl is not None and usl is not None else None
    sides = [
        d
        for d in (None if usl is None else usl - mean, None if lsl is None else mean - lsl)
        if d is not None
    ]
    cpk = min(sides) / (3 * s) if sides else None
    return cp, cpk


def cp_interval(cp: float, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The chi-square interval of Cp: Cp·√(χ²_{α/2,n−1}/(n−1)) … Cp·√(χ²_{1−α/2,n−1}/(n−1))."""
    from scipy.stats import chi2

    a = 1 - confidence
    nu = n - 1
    return (
        cp * math.sqrt(float(chi2.ppf(a / 2, nu)) / nu),
        cp * math.sqrt(float(chi2.ppf(1 - a / 2, nu)) / nu),
    )


def cpk_interval(cpk: float, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Bissell's interval of Cpk: Cpk ∓ z_{1−α/2}·√(1/(9n) + Cpk²/(2(n−1)))."""
    from scipy.stats import norm

    z = float(norm.ppf(1 - (1 - confidence) / 2))
    half = z * math.sqrt(1 / (9 * n) + cpk**2 / (2 * (n - 1)))
    return cpk - half, cpk + half


def run_rules(
    values: Sequence[float], center: float, sigma: float, ucl: float, lcl: float
) -> dict[int, list[int]]:
    """The indices each Western Electric rule (:data:`RULES`) flags in ``values`` (in the
    order measured) about ``center`` with short-term sigma ``sigma`` and control limits
    ``lcl`` … ``ucl``; see the module for where a point is flagged."""
    side = [1 if v > center else -1 if v < center else 0 for v in values]
    out: dict[int, list[int]] = {1: [i for i, v in enumerate(values) if v > ucl or v < lcl]}
    for rule, (window, needed, k) in _ZONE_RULES.items():
        beyond = [
            s if abs(v - center) > k * sigma else 0 for v, s in zip(values, side, strict=True)
        ]
        out[rule] = [
            i
            for i in range(window - 1, len(values))
            if beyond[i] != 0 and beyond[i - window + 1 : i + 1].count(beyond[i]) >= needed
        ]
    out[4] = [
        i
        for i in range(RUN - 1, len(values))
        if side[i] != 0 and all(s == side[i] for s in side[i - RUN + 1 : i + 1])
    ]
    return out


def individuals_chart(values: Sequence[float], run_ids: Sequence[str]) -> dict[str, Any]:
    """The individuals chart of the values in the order measured: centre, MR̄, the
    limits x̄ ± 2.66·MR̄, σ̂ = MR̄/1.128, the points each run rule flags (``rules``: per
    rule its description and indices; ``violations``: per flagged point its rules;
    ``rule1``: the points beyond the limits, as before) and the moving-range chart
    (centre MR̄, UCL 3.267·MR̄, LCL 0, the ranges above it)."""
    n = len(values)
    if n < 2:
        center0 = values[0] if values else None
        return {
            "center": center0,
            "mr_bar": None,
            "ucl": None,
            "lcl": None,
            "sigma": None,
            "sigma_estimate": "MR̄/1.128",
            "rule1": [],
            "rules": [],
            "violations": [],
            "moving_range": None,
        }
    center = sum(values) / n
    mrs = [abs(values[i] - values[i - 1]) for i in range(1, n)]
    mr_bar = sum(mrs) / (n - 1)
    ucl, lcl = center + E2 * mr_bar, center - E2 * mr_bar
    sigma = mr_bar / D2
    flagged = run_rules(values, center, sigma, ucl, lcl) if mr_bar > 0 else {r: [] for r in RULES}
    rule1 = [
        {
            "index": i,
            "run_id": run_ids[i],
            "value": values[i],
            "side": "above" if values[i] > ucl else "below",
        }
        for i in flagged[1]
    ]
    by_point: dict[int, list[int]] = {}
    for rule, idx in flagged.items():
        for i in idx:
            by_point.setdefault(i, []).append(rule)
    violations = [
        {
            "index": i,
            "run_id": run_ids[i],
            "value": values[i],
            "side": "above" if values[i] > center else "below",
            "rules": sorted(by_point[i]),
        }
        for i in sorted(by_point)
    ]
    mr_ucl = D4 * mr_bar
    return {
        "center": center,
        "mr_bar": mr_bar,
        "ucl": ucl,
        "lcl": lcl,
        "sigma": sigma,
        "sigma_estimate": "MR̄/1.128",
        "rule1": rule1,
        "rules": [
            {"rule": r, "description": RULES[r], "indices": flagged[r]} for r in sorted(RULES)
        ],
        "violations": violations,
        "moving_range": {
            "center": mr_bar,
            "ucl": mr_ucl,
            "lcl": 0.0,
            "values": mrs,
            # the range between value i−1 and value i is numbered i
            "beyond": [i + 1 for i, m in enumerate(mrs) if m > mr_ucl],
        },
    }


def first_pass_yield(runs: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """The share of serials whose first run (the earliest started) passed; runs without
    a serial are not counted (``unserialised`` says how many)."""
    first: dict[str, Mapping[str, Any]] = {}
    blank = 0
    for r in runs:
        serial = str(r.get("serial") or "")
        if not serial:
            blank += 1
            continue
        if serial not in first or float(r["started"]) < float(first[serial]["started"]):
            first[serial] = r
    passed = sum(1 for r in first.values() if r.get("status") == "passed")
    return {
        "serials": len(first),
        "passed_first": passed,
        "fpy": passed / len(first) if first else None,
        "unserialised": blank,
    }


def pareto(checks: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The failing checks by procedure and characteristic, most frequent first, with each
    one's share of all failures and the cumulative share."""
    counts = Counter(
        (str(c.get("procedure") or ""), str(c["characteristic"]))
        for c in checks
        if not c.get("passed")
    )
    total = sum(counts.values())
    out, cum = [], 0
    for (proc, name), k in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])):
        cum += k
        out.append(
            {
                "procedure": proc,
                "characteristic": name,
                "failures": k,
                "share": k / total,
                "cumulative": cum / total,
            }
        )
    return out


def capability(
    name: str,
    checks: Sequence[Mapping[str, Any]],
    runs: Sequence[Mapping[str, Any]] = (),
    all_checks: Sequence[Mapping[str, Any]] = (),
) -> Capability:
    """The capability of ``name`` from its check rows (oldest first), the first-pass yield
    of ``runs`` and the Pareto of the failing ones of ``all_checks`` (those of ``runs``)."""
    rows = [c for c in checks if _num(c.get("value")) is not None]
    values = [float(c["value"]) for c in rows]
    ids = [str(c.get("run_id") or "") for c in rows]
    n = len(values)
    newest = rows[-1] if rows else {}
    lsl, usl = _num(newest.get("min")), _num(newest.get("max"))
    varied = len({(_num(c.get("min")), _num(c.get("max"))) for c in rows}) > 1
    mean = sum(values) / n if n else None
    s = None
    if n >= 2 and mean is not None:
        s = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    cp = cpk = None
    cp_ci = cpk_ci = None
    if mean is not None and s is not None:
        cp, cpk = cp_cpk(mean, s, lsl, usl)
        if cp is not None:
            cp_ci = cp_interval(cp, n)
        if cpk is not None:
            cpk_ci = cpk_interval(cpk, n)
    us = [u for u in (_num(c.get("uncertainty")) for c in rows) if u is not None]
    u_mean = sum(us) / len(us) if us else None
    unc: dict[str, Any] = {"mean_u": u_mean, "k": K, "share": None, "large": False}
    if u_mean is not None and lsl is not None and usl is not None and usl > lsl:
        unc["share"] = u_mean / (usl - lsl)
        unc["large"] = unc["share"] > U_SHARE
        if unc["large"] and s is not None and mean is not None:
            s_corr = math.sqrt(max(0.0, s**2 - (u_mean / K) ** 2))
            cpc, cpkc = cp_cpk(mean, s_corr, lsl, usl)
            unc.update(
                s_corr=s_corr,
                cp_corr=cpc,
                cpk_corr=cpkc,
                note=f"the mean U is {100 * unc['share']:.0f} % of the tolerance (> "
                f"{100 * U_SHARE:.0f} %): the observed spread holds measurement spread; "
                "cp_corr/cpk_corr take U/k out of it",
            )
    ran = {str(r.get("id") or r.get("run_id")) for r in runs}
    return Capability(
        characteristic=name,
        n=n,
        mean=mean,
        s=s,
        lsl=lsl,
        usl=usl,
        cp=cp,
        cpk=cpk,
        cp_ci=cp_ci,
        cpk_ci=cpk_ci,
        chart=individuals_chart(values, ids),
        uncertainty=unc,
        first_pass_yield=first_pass_yield(runs),
        pareto=pareto(c for c in all_checks if str(c.get("run_id")) in ran),
        unit=str(newest.get("unit") or ""),
        limits_varied=varied,
        points=tuple(
            (i, v, float(_num(c.get("time")) or 0.0))
            for i, v, c in zip(ids, values, rows, strict=True)
        ),
    )


def load(db: Any, where: Any) -> Capability:
    """The capability of ``where.characteristic`` under the rest of ``where`` from the
    results database ``db`` (a :class:`~bench.record.protocols.RunIndex`, or None: an
    empty one); :class:`bench.trend.UnknownCharacteristic` for a name never recorded."""
    from . import trend

    name = where.characteristic
    checks = trend.load(db, where.replace(limit=0)).rows if db is not None else ()
    if db is None:
        trend.load(None, where)  # raises UnknownCharacteristic
    rows = [r.as_dict() for r in checks]
    runs = db.rows(where.replace(limit=0)) if db is not None else []
    every = db.checks(where.replace(characteristic=None, procedure=None, limit=0)) if db else []
    return capability(name, rows, runs, every)
