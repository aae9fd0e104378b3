"""A small braille scatter plot for the terminal (2×4 dots a character cell)."""

from __future__ import annotations

import numpy as np
from rich.text import Text

# braille dot bits for (column, row) within a cell
_BITS = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))


def braille(
    series: list[tuple[np.ndarray, np.ndarray, str]],
    width: int,
    height: int,
    logx: bool = False,
    title: str = "",
    xlabel: str | None = None,
) -> Text:
    """Plot ``(x, y, colour)`` series into ``width``×``height`` cells; axis ranges printed
    (``xlabel``: what to print for the x axis instead of its range)."""
    width, height = max(width, 10), max(height, 3)
    pts = [(np.asarray(x, float), np.asarray(y, float), c) for x, y, c in series]
    pts = [(np.log10(x) if logx else x, y, c) for x, y, c in pts if len(x)]
    text = Text(title + "\n" if title else "")
    if not pts:
        return text + Text("(no data yet)", style="dim")
    allx = np.concatenate([p[0] for p in pts])
    ally = np.concatenate([p[1] for p in pts])
    good = np.isfinite(allx) & np.isfinite(ally)
    if not good.any():
        return text + Text("(no data yet)", style="dim")
    x0, x1 = float(allx[good].min()), float(allx[good].max())
    y0, y1 = float(ally[good].min()), float(ally[good].max())
    x1, y1 = (x1 if x1 > x0 else x0 + 1), (y1 if y1 > y0 else y0 + 1)
    cells = np.zeros((height, width), dtype=int)
    colour = np.full((height, width), "", dtype=object)
    for x, y, c in pts:
        ok = np.isfinite(x) & np.isfinite(y)
        cx = np.clip(((x[ok] - x0) / (x1 - x0) * (2 * width - 1)).astype(int), 0, 2 * width - 1)
        cy = np.clip(((y1 - y[ok]) / (y1 - y0) * (4 * height - 1)).astype(int), 0, 4 * height - 1)
        for px, py in zip(cx, cy, strict=True):
            r, col = py // 4, px // 2
            cells[r, col] |= _BITS[px % 2][py % 4]
            colour[r, col] = c
    for r in range(height):
        for col in range(width):
            text.append(
                chr(0x2800 + cells[r, col]) if cells[r, col] else " ", style=colour[r, col] or ""
            )
        text.append("\n")
    fx = (lambda v: f"{10**v:.3g}") if logx else (lambda v: f"{v:.3g}")
    xs = xlabel if xlabel is not None else f"x {fx(x0)} … {fx(x1)}"
    text.append(f"{xs}   y {y0:.3g} … {y1:.3g}", style="dim")
    return text
