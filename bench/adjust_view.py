"""The live view of ``bench adjust`` on a terminal: one table of the figures — value ± U,
the recipe's window, green inside and red outside — and the suggested direction of
adjustment, redrawn with every reading (rich ``Live``); in a pipe, one line a second."""

from __future__ import annotations

from collections.abc import Mapping
from types import TracebackType

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from .adjust import FIGURES, UNITS, Reading
from .limits import Limit, value_with_u

LABELS = {
    "null_bias_pct": "null bias",
    "flow_gain_lpm_per_pct": "flow gain near null (mean)",
    "flow_gain_pos_lpm_per_pct": "flow gain, + side",
    "flow_gain_neg_lpm_per_pct": "flow gain, − side",
    "symmetry_pct": "symmetry error",
    "hysteresis_pct": "hysteresis",
}
#: the resolution each figure is shown to (and U, where finer)
RESOLUTION = {
    "null_bias_pct": 0.001,
    "flow_gain_lpm_per_pct": 0.001,
    "flow_gain_pos_lpm_per_pct": 0.001,
    "flow_gain_neg_lpm_per_pct": 0.001,
    "symmetry_pct": 0.01,
    "hysteresis_pct": 0.001,
}


def table(reading: Reading | None, windows: Mapping[str, Limit], title: str) -> Table:
    """The figures of ``reading`` (blank before the first) as a table."""
    t = Table(title=title, title_justify="left", expand=False)
    for col, justify in (("figure", "left"), ("value ± U", "right"), ("unit", "left")):
        t.add_column(col, justify=justify)  # type: ignore[arg-type]
    t.add_column("window", justify="right")
    t.add_column("", justify="left")
    for name in FIGURES:
        lim = windows.get(name)
        v = reading.values.get(name) if reading else None
        u = reading.u.get(name) if reading else None
        inside = reading.inside.get(name) if reading else None
        mark = (
            Text("")
            if inside is None
            else Text("inside", "bold green")
            if inside
            else Text("OUTSIDE", "bold red")
        )
        value = value_with_u(v, u, RESOLUTION[name])
        style = "" if inside is None else ("green" if inside else "red")
        t.add_row(
            LABELS[name],
            Text(value, style),
            UNITS[name],
            str(lim) if lim is not None else "—",
            mark,
        )
    return t


class LiveView:
    """The live table on ``console`` (``live``: redrawn in place; else a line a second)."""

    def __init__(
        self, console: Console, title: str, windows: Mapping[str, Limit], live: bool = True
    ) -> None:
        self.console, self.title, self.windows = console, title, dict(windows)
        self.live = Live(console=console, auto_refresh=False) if live else None
        self.last: Reading | None = None
        self._printed = 0.0
        self._times: list[float] = []
        #: the embedded twin's null adjuster is on + and - (said under the table)
        self.nudge = False

    def render(self) -> Group:
        r = self.last
        rate = ""
        if len(self._times) >= 2 and self._times[-1] > self._times[0]:
            rate = f"{(len(self._times) - 1) / (self._times[-1] - self._times[0]):.1f} readings/s"
        head = Text(
            f"t = {r.t:.1f} s · {rate}" if r else "waiting for the first whole period …",
            "dim",
        )
        hint = Text(r.suggest.text if r else "", "bold yellow")
        u_note = Text(
            "U: k = 2 on the fits of this period"
            + (" and the transducers (GUM, Type B)" if r and r.u_type_b else ""),
            "dim",
        )
        keys = Text(
            ("+ / − turn the twin's null adjuster · " if self.nudge else "")
            + "q or Ctrl-C ends (safe state), then the normal run follows",
            "dim",
        )
        return Group(head, table(r, self.windows, self.title), hint, u_note, keys)

    def update(self, reading: Reading) -> None:
        self.last = reading
        self._times = [*self._times[-19:], reading.t]
        if self.live is not None:
            self.live.update(self.render(), refresh=True)
        elif reading.t - self._printed >= 1.0:
            self._printed = reading.t
            v = reading.values
            self.console.print(
                f"t={reading.t:6.1f} s  "
                + "  ".join(
                    f"{k}={value_with_u(v.get(k), reading.u.get(k), RESOLUTION[k])}"
                    for k in ("null_bias_pct", "flow_gain_lpm_per_pct", "symmetry_pct")
                )
                + f"  hysteresis_pct={v.get('hysteresis_pct')!s:.6}  {reading.suggest.text}",
                soft_wrap=True,
            )

    def __enter__(self) -> LiveView:
        if self.live is not None:
            self.live.start()
            self.live.update(self.render(), refresh=True)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self.live is not None:
            self.live.stop()


__all__ = ["LiveView", "table"]
