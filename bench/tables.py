"""Tables that stay readable at any width (80 columns in a pipe, a narrow terminal): a
rich :class:`~rich.table.Table` when every column fits at its natural width (prose columns
may wrap at word boundaries), else *stacked records* — one ``key: value`` block per row —
so that nothing a user acts on (a run id, a valve id, a path) is cut, folded mid-word or
ellipsised. The choice is made when the table is rendered, at the console's width.

Print it with ``crop=False`` (or use :func:`print_fitted`): a value longer than the whole
width (a deep path) then stays one line, which a terminal wraps but a copy keeps whole."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rich.cells import cell_len
from rich.console import Console, ConsoleOptions, RenderResult
from rich.table import Table
from rich.text import Text

Cell = str | Text


@dataclass(frozen=True)
class Col:
    """A column: ``wrap`` for prose that may break between words (a summary, a reason);
    every other column is shown whole or not as a table at all."""

    name: str
    justify: str = "left"
    wrap: bool = False


def _col(c: Col | str) -> Col:
    return c if isinstance(c, Col) else Col(c)


def _text(cell: Cell) -> Text:
    return cell.copy() if isinstance(cell, Text) else Text(str(cell))


def _width(cell: Cell) -> int:
    return max((cell_len(line) for line in _text(cell).plain.splitlines()), default=0)


def _word(cell: Cell) -> int:
    return max((cell_len(w) for w in _text(cell).plain.split()), default=0)


class Fitted:
    """The rows as a table at a width where they fit, else as stacked records."""

    def __init__(
        self,
        columns: Sequence[Col | str],
        rows: Sequence[Sequence[Cell]],
        title: str | Text | None = None,
    ) -> None:
        self.columns = [_col(c) for c in columns]
        self.rows = [list(r) for r in rows]
        self.title = title

    def table_width(self) -> int:
        """The fewest columns the table takes: whole cells, prose at its longest word."""
        total = 1 + 3 * len(self.columns)  # the box's edges, separators and padding
        for i, c in enumerate(self.columns):
            cells = [r[i] for r in self.rows]
            measure = _word if c.wrap else _width
            total += max([cell_len(c.name), *(measure(x) for x in cells)])
        return total

    def fits(self, width: int) -> bool:
        return self.table_width() <= width

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        width = options.max_width
        if self.title is not None:
            title = _text(self.title)
            title.stylize("bold")
            title.no_wrap, title.overflow = True, "ignore"
            yield title
        if self.fits(width):
            t = Table()
            for c in self.columns:
                t.add_column(
                    c.name,
                    justify=c.justify,  # type: ignore[arg-type]
                    no_wrap=not c.wrap,
                    overflow="fold" if c.wrap else "ignore",
                )
            for r in self.rows:
                t.add_row(*r)
            yield t
            return
        yield from self._records(console, width)

    def _records(self, console: Console, width: int) -> RenderResult:
        key_w = max((cell_len(c.name) for c in self.columns), default=0) + 2
        for n, r in enumerate(self.rows):
            if n:
                yield Text("")
            for c, cell in zip(self.columns, r, strict=True):
                value = _text(cell)
                if not value.plain.strip():
                    continue
                key = Text(f"{c.name}:".ljust(key_w), "dim")
                room = width - key_w
                if c.wrap and _width(value) > room and room >= 20:
                    lines = value.wrap(console, room)
                    for i, line in enumerate(lines):
                        yield Text.assemble(key if i == 0 else " " * key_w, line)
                    continue
                if _width(value) > room:  # a long id or path: whole, on a line of its own
                    yield key
                    value.no_wrap, value.overflow = True, "ignore"
                    yield value
                    continue
                for i, part in enumerate(value.split("\n")):
                    line = Text.assemble(key if i == 0 else " " * key_w, part)
                    line.no_wrap, line.overflow = True, "ignore"
                    yield line


def fitted(
    columns: Sequence[Col | str],
    rows: Sequence[Sequence[Cell]],
    title: str | Text | None = None,
) -> Fitted:
    """The one way a command shows rows: see :class:`Fitted`."""
    return Fitted(columns, rows, title)


def print_fitted(console: Console, table: Any) -> None:
    """Print ``table`` without cropping what runs past the width (a path stays whole)."""
    console.print(table, crop=False)
