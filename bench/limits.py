"""Limits on characteristics, and the checks they give — printed as readable limits
(``≤ 1``, ``40 ± 10 %``, ``0.1 … 0.3``), in the spirit of openhtf's validators."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

#: how a check decides (ILAC G8:09/2019 §4): ``simple`` — simple acceptance (§4.2.1,
#: guard band w = 0: the value against the limit, U stated, not used); ``guarded`` —
#: G8's non-binary statement with guard band w = U (§4.2.3: pass, conditional pass,
#: conditional fail, fail; a conditional result is not a pass); ``guarded_binary`` —
#: binary guarded acceptance with w = U (§4.2.2: accept only when the value lies within
#: the limits shrunk by U, else reject). A result stated as an interval (a bound) is
#: judged by its interval in place of value ± U
RULES = ("simple", "guarded", "guarded_binary")
GUARDED = ("guarded", "guarded_binary")
#: the names the rules go by in ILAC G8 (for reports and certificates)
RULE_NAMES = {
    "simple": "simple acceptance (ILAC G8 §4.2.1, w = 0)",
    "guarded": "non-binary statement with guard band w = U (ILAC G8 §4.2.3)",
    "guarded_binary": "binary guarded acceptance, w = U (ILAC G8 §4.2.2)",
}
PASS, FAIL = "pass", "fail"
CONDITIONAL_PASS, CONDITIONAL_FAIL = "conditional pass", "conditional fail"
#: a guarded rule on a check without U (or interval): no decision can be made
UNDETERMINED = "undetermined"


def decimals(resolution: float | None) -> int:
    """Decimal places that show a value to ``resolution`` (0.01 → 2, 5 → 0)."""
    if not resolution or resolution <= 0:
        return 4
    return max(0, -math.floor(math.log10(resolution) + 1e-9))


def value_with_u(
    value: Any,
    u: float | None,
    resolution: float | None,
    k: float | None = None,
    interval: Sequence[float] | None = None,
) -> str:
    """``value ± U`` at the characteristic's resolution (finer where U needs two
    significant digits), ``(k = 2.3)`` where k is given and not 2; a result stated as an
    interval as ``≤ high`` (from 0) or ``[low, high]``; the value alone without U, ``—``
    without a value."""
    if value is None:
        return "—"
    if isinstance(value, bool) or not isinstance(value, int | float):
        return str(value)
    digits = decimals(resolution) if resolution else 4
    if interval is not None and len(interval) == 2:
        lo, hi = (float(v) for v in interval)
        if hi > lo:
            digits = max(digits, -math.floor(math.log10(hi - lo)) + 1)
        if lo == 0.0:
            return f"≤ {hi:.{digits}f}"
        return f"[{lo:.{digits}f}, {hi:.{digits}f}]"
    if u is None:
        return f"{value:.{digits}f}" if resolution else f"{value:.4g}"
    if u > 0:
        digits = max(digits, -math.floor(math.log10(u)) + 1)
    kk = f" (k = {k:.2f})" if k is not None and abs(k - 2.0) > 0.005 else ""
    return f"{value:.{digits}f} ± {u:.{digits}f}{kk}"


@dataclass(frozen=True)
class Limit:
    """``min ≤ value ≤ max`` (either side optional). A ``nominal ± tolerance`` limit is
    stored resolved to min/max, with the nominal kept for printing."""

    min: float | None = None
    max: float | None = None
    nominal: float | None = None
    tolerance: float | None = None
    tolerance_pct: float | None = None
    #: the decision rule (RULES)
    rule: str = "simple"

    def with_rule(self, rule: str) -> Limit:
        return dataclasses.replace(self, rule=rule)

    @classmethod
    def nominal_with(
        cls, nominal: float, tolerance: float | None = None, tolerance_pct: float | None = None
    ) -> Limit:
        tol = tolerance if tolerance is not None else abs(nominal) * (tolerance_pct or 0) / 100
        return cls(nominal - tol, nominal + tol, nominal, tolerance, tolerance_pct)

    def margin(self, value: float | None) -> float | None:
        """Distance of ``value`` to the nearest bound, in its unit: positive inside the
        limit, negative outside (None without a value or a bound)."""
        if value is None:
            return None
        d = [
            b
            for b in (
                None if self.min is None else value - self.min,
                None if self.max is None else self.max - value,
            )
            if b is not None
        ]
        return min(d) if d else None

    def passes(self, value: float | None) -> bool:
        if value is None:
            return False
        return (self.min is None or value >= self.min) and (self.max is None or value <= self.max)

    def decide(
        self,
        value: float | None,
        uncertainty: float | None,
        interval: Sequence[float] | None = None,
    ) -> str:
        """The decision on ``value`` with expanded uncertainty ``uncertainty`` (or, for a
        result stated as an interval, ``interval`` [low, high] in its place) under the
        limit's rule (:data:`RULES`): ``simple``: ``pass``/``fail``; ``guarded``: also
        ``conditional pass`` (the value inside, its interval crossing a limit) /
        ``conditional fail`` (outside, crossing); ``guarded_binary``: ``pass`` only when
        the whole interval lies inside, else ``fail``. No value: fail. A guarded rule
        without U or interval: ``undetermined`` (not a pass: a guard band of unknown
        width cannot be applied)."""
        inside = self.passes(value)
        if self.rule not in GUARDED or value is None:
            return PASS if inside else FAIL
        if interval is not None and len(interval) == 2:
            lo, hi = (float(v) for v in interval)
        elif uncertainty is not None and math.isfinite(uncertainty):
            lo, hi = value - abs(uncertainty), value + abs(uncertainty)
        else:
            return UNDETERMINED
        all_in = self.passes(lo) and self.passes(hi)
        if self.rule == "guarded_binary":
            return PASS if all_in else FAIL
        all_out = (self.min is not None and hi < self.min) or (
            self.max is not None and lo > self.max
        )
        if inside:
            return PASS if all_in else CONDITIONAL_PASS
        return FAIL if all_out else CONDITIONAL_FAIL

    def __str__(self) -> str:
        if self.nominal is not None:
            if self.tolerance_pct is not None:
                return f"{self.nominal:g} ± {self.tolerance_pct:g} %"
            return f"{self.nominal:g} ± {self.tolerance:g}"
        if self.min is not None and self.max is not None:
            return f"{self.min:g} … {self.max:g}"
        if self.min is not None:
            return f"≥ {self.min:g}"
        if self.max is not None:
            return f"≤ {self.max:g}"
        return "any"


@dataclass(frozen=True)
class Check:
    """One characteristic against its limit (docs/architecture.md §8 ``checks`` entries)."""

    name: str
    value: float | None
    limit: Limit
    note: str = ""
    #: the value's expanded uncertainty U, same unit; None: not determined, or the
    #: result is stated as an interval
    uncertainty: float | None = None
    #: the coverage interval [low, high] of a result that is not symmetric (a bound)
    interval: tuple[float, float] | None = None
    #: the coverage factor of U
    k: float | None = None

    @property
    def decision(self) -> str:
        """``pass``, ``fail``, ``conditional pass``, ``conditional fail`` or
        ``undetermined`` (the limit's rule: :meth:`Limit.decide`)."""
        return self.limit.decide(self.value, self.uncertainty, self.interval)

    @property
    def passed(self) -> bool:
        """Only a pass passes: a conditional result under ``guarded`` does not."""
        return self.decision == PASS

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "value": self.value,
            "uncertainty": self.uncertainty,
            **({"uncertainty_interval": list(self.interval)} if self.interval else {}),
            **({"coverage_factor": self.k} if self.k is not None else {}),
            "min": self.limit.min,
            "max": self.limit.max,
            "nominal": self.limit.nominal,
            "passed": self.passed,
            "decision": self.decision,
            "rule": self.limit.rule,
            "limit": str(self.limit),
            **({"note": self.note} if self.note else {}),
        }
