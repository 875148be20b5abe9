"""Benchmark and experiment figures: one name, value, unit and target each.

Shared by every ``fremen-nav bench`` and ``fremen-nav experiment`` command so that they
print the same table and write the same JSON (one object per figure), show the same
progress bar and draw the same plots. Imports nothing heavy (Pillow only when a plot is
drawn), so a pure experiment can use it without pulling in Zenoh.
"""

from __future__ import annotations

import io
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TextIO

from fremen.storage import atomic_write_bytes


@dataclass(frozen=True)
class Figure:
    """One reported figure; ``target`` is ``"<= x"``, ``">= x"`` or ``"-"`` (none)."""

    name: str
    value: float
    unit: str
    target: str

    def met(self) -> bool | None:
        t = self.target.strip()
        if not t or t == "-":
            return None
        op, num = t.split()[0], float(t.split()[1])
        return self.value <= num if op == "<=" else self.value >= num


def format_table(title: str, figures: Sequence[Figure]) -> str:
    width = max([44, *(len(f.name) + 2 for f in figures)])
    lines = [title, f"{'figure':<{width}}{'value':>12}  {'unit':<8}{'target':>10}  ok"]
    for f in figures:
        ok = f.met()
        mark = "" if ok is None else ("yes" if ok else "NO")
        val = f"{f.value:.0f}" if float(f.value).is_integer() and abs(f.value) >= 10 else f"{f.value:.4g}"
        lines.append(f"{f.name:<{width}}{val:>12}  {f.unit:<8}{f.target:>10}  {mark}")
    return "\n".join(lines)


def write_json(path: str | Path, kind: str, figures: Sequence[Figure],
               meta: dict[str, Any] | None = None) -> None:
    """``{"name": kind, ...meta, "figures": [{name, value, unit, target, met}, ...]}``."""
    doc: dict[str, Any] = {"name": kind, **(meta or {}),
                           "figures": [asdict(f) | {"met": f.met()} for f in figures]}
    atomic_write_bytes(path, json.dumps(doc, indent=2).encode())


def report(title: str, kind: str, figures: Sequence[Figure], json_path: str | None,
           meta: dict[str, Any] | None = None) -> int:
    """Print the table and, if asked, write the JSON; the exit status of a command."""
    print(format_table(title, figures))
    if json_path:
        write_json(json_path, kind, figures, meta)
        print(f"wrote {json_path}")
    return 0


def report_experiment(name: str, title: str, figures: Sequence[Figure], table_md: str,
                      json_path: str | None, plot: Callable[[str], object],
                      plot_path: str | None, seed: int, quick: bool,
                      extra: dict[str, Any] | None = None) -> int:
    """The end of a §V experiment command: its own table, the plot if asked, then the
    figures (and the JSON, with the seed, the mode and the command that reruns it)."""
    print(table_md)
    if plot_path:
        plot(plot_path)
        print(f"wrote {plot_path}")
    meta = {"seed": seed, "quick": quick, **(extra or {}),
            "command": f"fremen-nav experiment {name}" + (" --quick" if quick else "")
            + f" --seed {seed}", "table_md": table_md}
    return report(title, f"experiment-{name}", figures, json_path, meta)


class Progress:
    """A progress bar on stderr for long experiments.

    On a terminal it redraws one line; otherwise (CI logs, pipes) it writes a line only
    at each quarter, so a log gets five lines, not one per step.

    Use as ``with Progress(total, "door: cross-validation") as bar: ... bar.step()``.
    """

    def __init__(self, total: int, label: str, stream: TextIO | None = None,
                 width: int = 30) -> None:
        self.total = max(1, int(total))
        self.label = label
        self.done = 0
        self._stream = stream if stream is not None else sys.stderr
        self._tty = bool(getattr(self._stream, "isatty", lambda: False)())
        self._width = width
        self._t0 = time.perf_counter()
        self._quarter = -1
        self._printed = -1

    def __enter__(self) -> Progress:
        self._draw()
        return self

    def __exit__(self, *exc: object) -> None:
        self.done = max(self.done, self.total) if exc[0] is None else self.done
        self._draw(final=True)

    def step(self, n: int = 1, note: str = "") -> None:
        self.done = min(self.total, self.done + n)
        self._draw(note=note)

    def _draw(self, note: str = "", final: bool = False) -> None:
        frac = self.done / self.total
        elapsed = time.perf_counter() - self._t0
        if self._tty:
            fill = round(frac * self._width)
            bar = "#" * fill + "-" * (self._width - fill)
            line = f"\r{self.label} [{bar}] {self.done}/{self.total} {elapsed:5.1f} s {note}"
            self._stream.write(line[:120].ljust(100) + ("\n" if final else ""))
            self._stream.flush()
            return
        quarter = int(frac * 4)
        if quarter > self._quarter or (final and self._printed != self.done):
            self._quarter = quarter
            self._printed = self.done
            self._stream.write(f"{self.label}: {self.done}/{self.total} ({frac:.0%}), "
                               f"{elapsed:.1f} s\n")
            self._stream.flush()


#: Line colours of :func:`line_plot` and :func:`bar_plot`, in order.
PALETTE = ((31, 119, 180), (214, 39, 40), (44, 160, 44), (255, 127, 14), (148, 103, 189),
           (140, 86, 75), (127, 127, 127))


@dataclass(frozen=True)
class Series:
    """One line of a :func:`line_plot`: x and y values (same length) and a legend label."""

    label: str
    x: Sequence[float]
    y: Sequence[float]
    colour: tuple[int, int, int] | None = None


@dataclass(frozen=True)
class Panel:
    """One plot of a figure: a title, axis labels and either lines or labelled bars."""

    title: str
    xlabel: str = ""
    ylabel: str = ""
    lines: tuple[Series, ...] = ()
    bars: tuple[tuple[str, float], ...] = ()
    ylim: tuple[float, float] | None = None


def write_plot(path: str | os.PathLike[str], panels: Sequence[Panel], title: str = "",
               panel_size: tuple[int, int] = (900, 300)) -> None:
    """Draw panels stacked vertically into a PNG (Pillow; no plotting library needed)."""
    from PIL import Image, ImageDraw

    w, h = panel_size
    top = 24 if title else 0
    img = Image.new("RGB", (w, top + h * len(panels)), "white")
    draw = ImageDraw.Draw(img)
    if title:
        _text(draw, (10, 6), title, fill="black")
    for i, panel in enumerate(panels):
        _draw_panel(draw, panel, (0, top + i * h, w, top + (i + 1) * h))
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())


#: Pillow's built-in font has no Greek or mathematical signs.
_ASCII = str.maketrans({"Ω": "Omega", "κ": "kappa", "·": "*", "∞": "inf", "μ": "mu",
                        "σ": "sigma", "≤": "<=", "≥": ">=", "×": "x", "°": " deg", "–": "-"})


def _text(draw: Any, xy: tuple[float, float], text: str, fill: Any) -> None:
    draw.text(xy, text.translate(_ASCII), fill=fill)


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    span = hi - lo if hi > lo else 1.0
    raw = span / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=10 * mag)
    first = math.ceil(lo / step) * step
    return [first + k * step for k in range(int((hi - first) / step + 1e-9) + 1)]


def _draw_panel(draw: Any, panel: Panel, box: tuple[int, int, int, int]) -> None:
    x0, y0, x1, y1 = box
    left, right, top, bottom = x0 + 70, x1 - 20, y0 + 26, y1 - 40
    _text(draw, (x0 + 70, y0 + 6), panel.title, fill="black")
    draw.rectangle((left, top, right, bottom), outline="black")
    if panel.bars:
        values = [v for _, v in panel.bars]
        ylo, yhi = panel.ylim or (0.0, max(max(values), 1e-12) * 1.1)
    else:
        ys = [v for s in panel.lines for v in s.y if math.isfinite(v)]
        ylo, yhi = panel.ylim or ((min(ys), max(ys)) if ys else (0.0, 1.0))
    if yhi <= ylo:
        yhi = ylo + 1.0

    def py(v: float) -> float:
        return bottom - (min(max(v, ylo), yhi) - ylo) / (yhi - ylo) * (bottom - top)

    for tick in _nice_ticks(ylo, yhi):
        draw.line((left - 4, py(tick), left, py(tick)), fill="black")
        _text(draw, (x0 + 8, py(tick) - 6), f"{tick:.4g}", fill="black")
    if panel.ylabel:
        _text(draw, (x0 + 8, top - 14), panel.ylabel, fill="black")
    if panel.xlabel:
        _text(draw, ((left + right) // 2 - 3 * len(panel.xlabel), bottom + 22), panel.xlabel,
                  fill="black")
    if panel.bars:
        n = len(panel.bars)
        slot = (right - left) / n
        for k, (label, v) in enumerate(panel.bars):
            bx = left + k * slot
            draw.rectangle((bx + 0.15 * slot, py(v), bx + 0.85 * slot, bottom),
                           fill=PALETTE[k % len(PALETTE)])
            _text(draw, (bx + 0.15 * slot, py(v) - 12), f"{v:.4g}", fill="black")
            _text(draw, (bx + 0.1 * slot, bottom + 6), label[: max(4, int(slot / 6))], fill="black")
        return
    xs = [v for s in panel.lines for v in s.x]
    xlo, xhi = (min(xs), max(xs)) if xs else (0.0, 1.0)
    if xhi <= xlo:
        xhi = xlo + 1.0

    def px(v: float) -> float:
        return left + (v - xlo) / (xhi - xlo) * (right - left)

    for tick in _nice_ticks(xlo, xhi, 8):
        draw.line((px(tick), bottom, px(tick), bottom + 4), fill="black")
        _text(draw, (px(tick) - 10, bottom + 6), f"{tick:.4g}", fill="black")
    for k, s in enumerate(panel.lines):
        colour = s.colour or PALETTE[k % len(PALETTE)]
        pts = [(px(a), py(b)) for a, b in zip(s.x, s.y, strict=True) if math.isfinite(b)]
        if len(pts) > 1:
            draw.line(pts, fill=colour, width=1)
        _text(draw, (right - 200, top + 6 + 14 * k), s.label, fill=colour)
