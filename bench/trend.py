"""The trend of one characteristic across runs, computed once for ``bench trend`` and the
dashboard's ``/trend/<characteristic>``: its rows (:class:`TrendRow`: when, which run,
bench, serial and valve, the value ± U, the run's limits, decision and rule), the SVG
(values against their dates with ± U error bars, one series per bench, each run's limits
as steps) and the terminal plot (run by run, the axis labelled with the runs' dates).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from core.validate import did_you_mean

from .limits import Limit, value_with_u
from .record.filters import RunFilter

if TYPE_CHECKING:
    from rich.text import Text

    from .record.protocols import RunIndex

log = logging.getLogger(__name__)

_plot_lock = threading.Lock()  # matplotlib's pyplot is not thread-safe (the dashboard)


class UnknownCharacteristic(LookupError):
    """A name no check in the database has; the message lists the known names (with a
    did-you-mean)."""

    def __init__(self, name: str, known: Sequence[str]) -> None:
        self.name = name
        self.known = list(known)
        if not known:
            hint = "; no characteristic is recorded yet"
        else:
            hint = did_you_mean(name, known, "recorded characteristics")
            if hint.startswith(" (did you mean"):
                hint += f"; recorded characteristics: {', '.join(known)}"
        super().__init__(f"no characteristic {name!r} is recorded{hint}")

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass(frozen=True)
class TrendRow:
    """One recorded value of the characteristic: a check of one run."""

    time: float
    run_id: str
    bench: str
    serial: str
    valve: str
    procedure: str
    unit: str
    value: float | None
    uncertainty: float | None
    min: float | None
    max: float | None
    nominal: float | None
    passed: bool
    decision: str
    rule: str | None

    @classmethod
    def from_check(cls, r: Mapping[str, Any]) -> TrendRow:
        """The row of an index's check row. A row an older version wrote holds no
        decision nor rule (its record may: a sync writes them): its verdict, the rule
        not recorded."""
        passed = bool(r.get("passed"))
        return cls(
            time=float(r["time"]),
            run_id=str(r["run_id"]),
            bench=str(r.get("bench") or ""),
            serial=str(r.get("serial") or ""),
            valve=str(r.get("valve") or ""),
            procedure=str(r.get("procedure") or ""),
            unit=str(r.get("unit") or ""),
            value=_number(r.get("value")),
            uncertainty=_number(r.get("uncertainty")),
            min=_number(r.get("min")),
            max=_number(r.get("max")),
            nominal=_number(r.get("nominal")),
            passed=passed,
            decision=str(r.get("decision") or ("pass" if passed else "fail")),
            rule=str(r["rule"]) if r.get("rule") else None,
        )

    @property
    def date(self) -> str:
        """When it was measured, local time."""
        return time.strftime("%Y-%m-%d %H:%M", time.localtime(self.time))

    @property
    def limit(self) -> str:
        return str(Limit(self.min, self.max))

    @property
    def result(self) -> str:
        """The decision as the report states it: ``pass``, else the decision in capitals."""
        return "pass" if self.passed else self.decision.upper()

    def as_dict(self) -> dict[str, Any]:
        """The row for ``--json``."""
        return {
            "time": self.time,
            "date": self.date,
            "run_id": self.run_id,
            "bench": self.bench,
            "serial": self.serial,
            "valve": self.valve,
            "procedure": self.procedure,
            "unit": self.unit,
            "value": self.value,
            "min": self.min,
            "max": self.max,
            "nominal": self.nominal,
            "passed": self.passed,
            "uncertainty": self.uncertainty,
            "decision": self.decision,
            "rule": self.rule,
        }


def _number(v: Any) -> float | None:
    if v is None or isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v)


@dataclass(frozen=True)
class Trend:
    """The recorded values of one characteristic, oldest first, with what the
    procedures say of it (its readable title, unit and resolution)."""

    characteristic: str
    rows: tuple[TrendRow, ...]
    title: str
    unit: str
    resolution: float | None = None

    def value_text(self, row: TrendRow) -> str:
        """``value ± U`` at the characteristic's resolution."""
        return value_with_u(row.value, row.uncertainty, self.resolution)

    def as_dict(self, where: RunFilter | None = None) -> dict[str, Any]:
        """The trend for ``--json``: the characteristic, its title and unit, the filter's
        valve and serial, and ``values``."""
        return {
            "characteristic": self.characteristic,
            "title": self.title,
            "unit": self.unit,
            "valve": where.valve if where else None,
            "serial": where.serial if where else None,
            "values": [r.as_dict() for r in self.rows],
        }


def trend(name: str, checks: Iterable[Mapping[str, Any]]) -> Trend:
    """The trend of ``name`` from its check rows (oldest first)."""
    rows = tuple(TrendRow.from_check(r) for r in checks)
    procedure = rows[0].procedure if rows else None
    title, unit, resolution = describe(name, procedure)
    return Trend(name, rows, title, unit or (rows[0].unit if rows else ""), resolution)


def describe(name: str, procedure: str | None) -> tuple[str, str, float | None]:
    """(readable title, unit, resolution) of characteristic ``name`` as ``procedure``
    (else the first procedure that knows it) describes it; the name itself if none
    does."""
    from procedures import PROCEDURES

    order = [PROCEDURES[procedure]] if procedure in PROCEDURES else []
    for proc in [*order, *PROCEDURES.values()]:
        try:
            d = proc.describe(name)
        except (ValueError, KeyError, TypeError):  # parameters this name does not fit
            d = None
        if d is not None:
            return d.title, d.unit, d.resolution
    return name, "", None


def load(db: RunIndex | None, where: RunFilter) -> Trend:
    """The trend of ``where.characteristic`` under the rest of ``where`` from ``db``
    (None: an empty database). UnknownCharacteristic when no check of that name is
    recorded at all (an empty trend when there is, but none under the filter)."""
    name = where.characteristic
    if not name:
        raise ValueError("a trend needs a characteristic")
    rows = db.checks(where) if db is not None else []
    if not rows:
        known = db.characteristics() if db is not None else []
        if name not in known and not (
            db is not None and db.checks(RunFilter(characteristic=name, limit=1))
        ):
            raise UnknownCharacteristic(name, known)
    return trend(name, rows)


# ---- plots ---------------------------------------------------------------------------
def svg(t: Trend) -> str:
    """The values against their dates, ± U as error bars, one series per bench; each
    run's limits as steps (held from a run until the next one). Empty without values."""
    import datetime

    import numpy as np

    from procedures import plots

    if not t.rows:
        return ""
    plt = plots.pyplot()
    import matplotlib.dates as mdates

    when = np.array([mdates.date2num(datetime.datetime.fromtimestamp(r.time)) for r in t.rows])
    nan = float("nan")
    with _plot_lock:
        fig, ax = plt.subplots(figsize=(7.5, 4))
        for bench in sorted({r.bench for r in t.rows}):
            pick = [i for i, r in enumerate(t.rows) if r.bench == bench]
            ys = np.array([nan if t.rows[i].value is None else t.rows[i].value for i in pick])
            us = np.array(
                [0.0 if t.rows[i].uncertainty is None else t.rows[i].uncertainty for i in pick]
            )
            ax.errorbar(
                when[pick],
                ys,
                yerr=us if us.any() else None,
                fmt="o-",
                lw=0.8,
                ms=4,
                capsize=3,
                label=bench or t.characteristic,
            )
        for key, label in (("min", "lower limit"), ("max", "upper limit")):
            values = [getattr(r, key) for r in t.rows]
            if all(v is None for v in values):
                continue
            ys = np.array([nan if v is None else v for v in values])
            ax.step(when, ys, where="post", ls="--", lw=0.9, color="tab:red", label=label)
        locator = mdates.AutoDateLocator(minticks=3, maxticks=8)
        ax.xaxis.set_major_locator(locator)
        ax.xaxis.set_major_formatter(mdates.ConciseDateFormatter(locator))
        ax.set_xlabel("date (local time)")
        ax.set_ylabel(f"{t.title} [{t.unit}]" if t.unit else t.title)
        ax.set_title(f"Trend of {t.title}")
        ax.grid(True, lw=0.4)
        ax.legend()
        return plots.to_svg(fig)


def terminal_plot(t: Trend, width: int = 70, height: int = 10) -> Text:
    """The values run by run as a braille plot, its axis labelled with the first and
    last run's number and date."""
    import numpy as np

    from .ui.plot import braille

    xs = np.arange(1, len(t.rows) + 1, dtype=float)
    ys = np.array([np.nan if r.value is None else r.value for r in t.rows])
    first, last = (t.rows[0], t.rows[-1]) if t.rows else (None, None)
    xlabel = (
        f"run 1 ({first.date[:10]}) … run {len(t.rows)} ({last.date[:10]})"
        if first and last
        else None
    )
    return braille([(xs, ys, "cyan")], width, height, title=f"{t.title}, run by run", xlabel=xlabel)
