"""A small SVG plotting layer for the QA report: axes, nice ticks, grid, points, steps, bars, lines, legends.

Why not matplotlib: the report draws about a dozen simple charts, and with matplotlib the report stage took
7.7 CPU-seconds whatever the recording's length, 72 % of it drawing and PNG-encoding figures (README, "How
fast"). Writing the SVG text straight from numpy takes milliseconds per figure, and the browser draws it sharp
at any zoom.

Everything is deterministic: coordinates are printed with one decimal, ids are counters, nothing depends on
the clock, the machine or the installed fonts (the browser picks the font; layout uses a fixed estimate of
text width). Text is XML-escaped. The document is meant for ``<img src="data:image/svg+xml;base64,...">``:
self-contained, no scripts, no external references.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

FONT = "DejaVu Sans,Helvetica,Arial,sans-serif"
# Sizes. A chart is drawn WIDTH_PX wide and the page shows it at most that wide, scaled down to fit a narrower
# column: at 700 px the column is NARROW_COLUMN_PX (the page's 8 px side padding), so text drawn at FONT_PX (the
# smallest any chart uses) is shown at FONT_PX * 684 / 860 = 10.3 px there, above MIN_SHOWN_TEXT_PX. (Drawn
# 1100 wide with 11-12 px text, as before, it read at 6.8-7.5 px.)
WIDTH_PX = 860
NARROW_COLUMN_PX = 684
MIN_SHOWN_TEXT_PX = 10.0
FONT_PX = 13.0  # tick labels, axis labels, legends, notes: the smallest text
TITLE_PX = 14.0
LEGEND_PX = FONT_PX
CHAR_EM = 0.6  # estimated mean glyph advance of the UI font, in em (DejaVu Sans is ~0.55-0.62)
GRID = "#b0b0b0"
TEXT = "#222222"
MINUS = "\u2212"
# matplotlib's default colour cycle ("tab10"), for series that have no meaning-bound colour
CYCLE = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)


def text_width(text: str, size_px: float = FONT_PX) -> float:
    """Estimated width of ``text`` in pixels (the browser's font is not known here; this errs wide)."""
    return len(text) * size_px * CHAR_EM


def short_text(text: str, max_chars: int = 40) -> str:
    """``text`` shortened in the middle to at most ``max_chars`` characters (long recording names)."""
    if len(text) > max_chars:
        keep = (max_chars - 1) // 2
        text = text[:keep] + "…" + text[-keep:]
    return text


def _esc(text: str) -> str:
    """XML-escaped text (xml.sax.saxutils would import urllib.request, ~20 ms, for three replacements)."""
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;")


def _f(value: float) -> str:
    """A coordinate with one decimal ("-0.0" printed as "0.0")."""
    text = f"{value:.1f}"
    return "0.0" if text == "-0.0" else text


def _rounded(values: np.ndarray) -> list[float]:
    """Coordinates rounded to 0.1 px as Python floats, without negative zeros (so "{:.1f}" never prints "-0.0")."""
    return (np.round(np.asarray(values, dtype=float), 1) + 0.0).tolist()


def _joined(template: str, *columns: np.ndarray, sep: str = "") -> str:
    """``template`` (with ``{:.1f}`` fields) filled from the columns row by row, joined: one C-level format call
    per row instead of one Python call per number (a 6000-point scatter in a few milliseconds)."""
    return sep.join(map(template.format, *(_rounded(c) for c in columns)))


def nice_ticks(lo: float, hi: float, target: int = 6) -> np.ndarray:
    """Round tick positions (steps 1, 2, 2.5 or 5 times a power of ten) inside [lo, hi], at most ``target``+1."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return np.array([lo]) if math.isfinite(lo) else np.zeros(0)
    raw = (hi - lo) / max(target, 1)
    magnitude = 10.0 ** math.floor(math.log10(raw))
    step = magnitude
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        step = m * magnitude
        if (hi - lo) / step <= target:
            break
    first = math.ceil(lo / step - 1e-9)
    last = math.floor(hi / step + 1e-9)
    return np.arange(first, last + 1) * step


def tick_labels(ticks: np.ndarray) -> list[str]:
    """Labels with as many decimals as the step needs (the same for every tick), a real minus sign."""
    if ticks.size == 0:
        return []
    step = float(np.min(np.diff(ticks))) if ticks.size > 1 else abs(float(ticks[0])) or 1.0
    decimals = 0
    while decimals < 8 and abs(round(step, decimals) - step) > 1e-9 * max(step, 1e-300):
        decimals += 1
    out = []
    for t in ticks:
        text = f"{t:.{decimals}f}"
        if float(text) == 0.0:
            text = text.lstrip("-")
        out.append(text.replace("-", MINUS))
    return out


def padded(lo: float, hi: float, margin: float = 0.05) -> tuple[float, float]:
    """Data limits widened by ``margin`` of their span on each side (a point-sized span if they are equal)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return 0.0, 1.0
    if hi <= lo:
        half = max(abs(lo) * 0.05, 0.05)
        return lo - half, hi + half
    pad = (hi - lo) * margin
    return lo - pad, hi + pad


def spread(n: int, cap: int) -> np.ndarray:
    """At most ``cap`` indices into ``n`` items, evenly spread and always the same (points drawn of a big set)."""
    if n <= cap:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, cap).round().astype(np.int64))


@dataclass
class Axes:
    """A plot area at pixels (left, top, width, height) showing data ``xlim`` x ``ylim``."""

    left: float
    top: float
    width: float
    height: float
    xlim: tuple[float, float]
    ylim: tuple[float, float]
    clip_id: str
    body: list[str] = field(default_factory=list)  # data, clipped to the area
    over: list[str] = field(default_factory=list)  # frame, ticks, labels (drawn after the data)
    under: list[str] = field(default_factory=list)  # grid

    def x(self, values: np.ndarray | float) -> np.ndarray:
        x0, x1 = self.xlim
        return self.left + (np.asarray(values, dtype=float) - x0) * (self.width / (x1 - x0))

    def y(self, values: np.ndarray | float) -> np.ndarray:
        y0, y1 = self.ylim
        return self.top + self.height - (np.asarray(values, dtype=float) - y0) * (self.height / (y1 - y0))

    # --- data --------------------------------------------------------------------------------------------

    def points(self, x: np.ndarray, y: np.ndarray, colour: str, size_px: float = 3.0, alpha: float = 1.0) -> None:
        """Round dots of diameter ``size_px`` (one path of zero-length strokes: small and fast to draw)."""
        keep = np.isfinite(x) & np.isfinite(y)
        if not keep.any():
            return
        px, py = self.x(x[keep]), self.y(y[keep])
        d = _joined("M{:.1f} {:.1f}h0", px, py)
        opacity = f' stroke-opacity="{alpha:g}"' if alpha < 1.0 else ""
        self.body.append(
            f'<path d="{d}" stroke="{colour}" stroke-width="{size_px:g}" stroke-linecap="round"{opacity} fill="none"/>'
        )

    def polyline(
        self, x: np.ndarray, y: np.ndarray, colour: str, width_px: float = 1.3, dash: str = "", alpha: float = 1.0
    ) -> None:
        keep = np.isfinite(x) & np.isfinite(y)
        if keep.sum() < 2:
            return
        px, py = self.x(x[keep]), self.y(y[keep])
        d = "M" + _joined("{:.1f} {:.1f}", px, py, sep="L")
        extra = (f' stroke-dasharray="{dash}"' if dash else "") + (f' stroke-opacity="{alpha:g}"' if alpha < 1 else "")
        self.body.append(
            f'<path d="{d}" stroke="{colour}" stroke-width="{width_px:g}" fill="none" stroke-linejoin="round"{extra}/>'
        )

    def stairs(
        self,
        top: np.ndarray,
        edges: np.ndarray,
        colour: str,
        baseline: np.ndarray | float = 0.0,
        fill: bool = True,
        width_px: float = 1.3,
    ) -> None:
        """A step histogram: ``top[i]`` over [edges[i], edges[i+1]), filled down to ``baseline`` or outlined."""
        top = np.asarray(top, dtype=float)
        base = np.broadcast_to(np.asarray(baseline, dtype=float), top.shape)
        xs = np.repeat(np.asarray(edges, dtype=float), 2)[1:-1]
        px = self.x(xs)
        upper = self.y(np.repeat(top, 2))
        if fill:
            lower = self.y(np.repeat(base, 2))
            pts = np.r_[px, px[::-1]], np.r_[upper, lower[::-1]]
            d = "M" + _joined("{:.1f} {:.1f}", *pts, sep="L")
            self.body.append(f'<path d="{d}Z" fill="{colour}" stroke="none"/>')
        else:
            d = "M" + _joined("{:.1f} {:.1f}", px, upper, sep="L")
            self.body.append(
                f'<path d="{d}" stroke="{colour}" stroke-width="{width_px:g}" fill="none" stroke-linejoin="round"/>'
            )

    def rects(
        self, x0: np.ndarray, x1: np.ndarray, y0: np.ndarray, y1: np.ndarray, colour: str, alpha: float = 1.0
    ) -> None:
        """Filled rectangles between data corners (bars, spans, strip runs) as one path."""
        ax0, ax1 = self.x(np.asarray(x0, dtype=float)), self.x(np.asarray(x1, dtype=float))
        ay0, ay1 = self.y(np.asarray(y0, dtype=float)), self.y(np.asarray(y1, dtype=float))
        ax0, ax1, ay0, ay1 = (a.ravel() for a in np.broadcast_arrays(ax0, ax1, ay0, ay1))
        left, right = np.minimum(ax0, ax1), np.maximum(ax0, ax1)
        high, low = np.minimum(ay0, ay1), np.maximum(ay0, ay1)
        keep = (right - left > 0) & (low - high > 0)  # False for NaN too
        if keep.any():
            left, right, high, low = left[keep], right[keep], high[keep], low[keep]
            d = _joined("M{:.1f} {:.1f}H{:.1f}V{:.1f}H{:.1f}Z", left, high, right, low, left)
            opacity = f' fill-opacity="{alpha:g}"' if alpha < 1.0 else ""
            self.body.append(f'<path d="{d}" fill="{colour}"{opacity}/>')

    def hline(self, value: float, colour: str, width_px: float = 1.0, dash: str = "") -> None:
        if math.isfinite(value) and self.ylim[0] <= value <= self.ylim[1]:
            y = _f(float(self.y(value)))
            extra = f' stroke-dasharray="{dash}"' if dash else ""
            self.body.append(
                f'<path d="M{_f(self.left)} {y}H{_f(self.left + self.width)}" stroke="{colour}" '
                f'stroke-width="{width_px:g}"{extra}/>'
            )

    def vline(self, value: float, colour: str, width_px: float = 1.0, dash: str = "") -> None:
        if math.isfinite(value) and self.xlim[0] <= value <= self.xlim[1]:
            x = _f(float(self.x(value)))
            extra = f' stroke-dasharray="{dash}"' if dash else ""
            self.body.append(
                f'<path d="M{x} {_f(self.top)}V{_f(self.top + self.height)}" stroke="{colour}" '
                f'stroke-width="{width_px:g}"{extra}/>'
            )

    def error_bars(self, x: np.ndarray, y: np.ndarray, err: np.ndarray, colour: str = "#222222") -> None:
        parts = []
        values = (np.asarray(x, float).tolist(), np.asarray(y, float).tolist(), np.asarray(err, float).tolist())
        for xi, yi, ei in zip(*values, strict=True):
            if not (math.isfinite(xi) and math.isfinite(yi) and math.isfinite(ei)):
                continue
            px, lo, hi = float(self.x(xi)), float(self.y(yi - ei)), float(self.y(yi + ei))
            parts.append(f"M{_f(px)} {_f(lo)}V{_f(hi)}M{_f(px - 3)} {_f(lo)}h6M{_f(px - 3)} {_f(hi)}h6")
        if parts:
            self.body.append(f'<path d="{"".join(parts)}" stroke="{colour}" stroke-width="1" fill="none"/>')

    def text(
        self,
        fx: float,
        fy: float,
        text: str,
        size_px: float = FONT_PX,
        colour: str = TEXT,
        anchor: str = "middle",
        weight: str = "",
    ) -> None:
        """Text at a fraction (0..1) of the axes area, (0, 0) its lower left corner; ``\\n`` breaks lines."""
        x = self.left + fx * self.width
        y = self.top + (1.0 - fy) * self.height
        lines = text.split("\n")
        y0 = y - (len(lines) - 1) * size_px * 0.6
        for k, line in enumerate(lines):
            self.over.append(_text(x, y0 + k * size_px * 1.2, line, size_px, colour, anchor, weight, middle=True))

    def data_text(self, x: float, y: float, text: str, size_px: float = LEGEND_PX, anchor: str = "start") -> None:
        """Text at data coordinates, vertically centred (not clipped)."""
        self.over.append(_text(float(self.x(x)), float(self.y(y)), text, size_px, TEXT, anchor, "", middle=True))


def _text(
    x: float,
    y: float,
    text: str,
    size_px: float,
    colour: str,
    anchor: str,
    weight: str = "",
    middle: bool = False,
    rotate: bool = False,
) -> str:
    attrs = f'x="{_f(x)}" y="{_f(y)}" font-size="{size_px:g}"'
    if anchor != "start":
        attrs += f' text-anchor="{anchor}"'
    if colour != TEXT:
        attrs += f' fill="{colour}"'
    if weight:
        attrs += f' font-weight="{weight}"'
    if middle:
        attrs += ' dy="0.35em"'
    if rotate:
        attrs += f' transform="rotate(-90 {_f(x)} {_f(y)})"'
    return f"<text {attrs}>{_esc(text)}</text>"


@dataclass(frozen=True)
class LegendEntry:
    label: str
    colour: str
    kind: str = "box"  # box, dot, line, dash


class Canvas:
    """One SVG figure of ``width`` x ``height`` pixels, holding axes and free text."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = int(width), int(height)
        self._axes: list[Axes] = []
        self._free: list[str] = []

    def axes(
        self,
        rect: tuple[float, float, float, float],
        xlim: tuple[float, float],
        ylim: tuple[float, float],
        *,
        xticks: np.ndarray | None = None,
        yticks: np.ndarray | None = None,
        xtick_labels: Sequence[str] | None = None,
        ytick_labels: Sequence[str] | None = None,
        xlabel: str = "",
        ylabel: str = "",
        title: str = "",
        title_colour: str = TEXT,
        title_left: bool = False,
        grid: str = "xy",
        equal: bool = False,
        nticks: int = 6,
        spines: bool = True,
    ) -> Axes:
        """A plot area at pixel ``rect`` (left, top, width, height); ticks default to round numbers in the limits.

        ``equal``: widen one of the limits so a metre is as long across as up (matplotlib's "datalim" aspect).
        """
        left, top, width, height = rect
        xlim, ylim = _limits(xlim), _limits(ylim)
        if equal:
            xlim, ylim = _equal(xlim, ylim, width, height)
        ax = Axes(left, top, width, height, xlim, ylim, f"c{len(self._axes)}")
        xt = nice_ticks(*xlim, target=nticks) if xticks is None else np.asarray(xticks, dtype=float)
        yt = nice_ticks(*ylim, target=max(3, nticks - 1)) if yticks is None else np.asarray(yticks, dtype=float)
        xt = xt[(xt >= xlim[0] - 1e-12) & (xt <= xlim[1] + 1e-12)] if xtick_labels is None else xt
        yt = yt[(yt >= ylim[0] - 1e-12) & (yt <= ylim[1] + 1e-12)] if ytick_labels is None else yt
        xl = list(xtick_labels) if xtick_labels is not None else tick_labels(xt)
        yl = list(ytick_labels) if ytick_labels is not None else tick_labels(yt)
        px, py = ax.x(xt), ax.y(yt)
        grid_d = ""
        if "x" in grid:
            grid_d += _joined("M{:.1f} " + f"{_f(top)}V{_f(top + height)}", px)
        if "y" in grid:
            grid_d += _joined(f"M{_f(left)} " + "{:.1f}" + f"H{_f(left + width)}", py)
        if grid_d:
            ax.under.append(f'<path d="{grid_d}" stroke="{GRID}" stroke-opacity="0.45" stroke-width="0.8"/>')
        bottom = top + height
        ticks_d = _joined("M{:.1f} " + f"{_f(bottom)}v4", px) + _joined(f"M{_f(left)} " + "{:.1f}h-4", py)
        frame = f"M{_f(left)} {_f(top)}V{_f(bottom)}H{_f(left + width)}" if spines else ""
        ax.over.append(f'<path d="{frame}{ticks_d}" stroke="{TEXT}" stroke-width="0.9" fill="none"/>')
        for v, label in zip(px.tolist(), xl, strict=True):
            ax.over.append(_text(v, bottom + 7 + FONT_PX * 0.5, label, FONT_PX, TEXT, "middle", middle=True))
        for v, label in zip(py.tolist(), yl, strict=True):
            ax.over.append(_text(left - 7, v, label, FONT_PX, TEXT, "end", middle=True))
        if xlabel:
            ax.over.append(
                _text(left + width / 2, bottom + 7 + FONT_PX * 1.9, xlabel, FONT_PX, TEXT, "middle", middle=True)
            )
        if ylabel:
            widest = max((text_width(s) for s in yl), default=0.0)
            x = left - 12 - widest - FONT_PX * 0.6
            ax.over.append(_text(x, top + height / 2, ylabel, FONT_PX, TEXT, "middle", middle=True, rotate=True))
        if title:
            tx, anchor = (left, "start") if title_left else (left + width / 2, "middle")
            ax.over.append(_text(tx, top - 8, title, TITLE_PX, title_colour, anchor))
        self._axes.append(ax)
        return ax

    def text(self, x: float, y: float, text: str, size_px: float = FONT_PX, anchor: str = "start") -> None:
        self._free.append(_text(x, y, text, size_px, TEXT, anchor, middle=True))

    def legend(self, entries: Sequence[LegendEntry], x: float, y: float, max_width: float | None = None) -> float:
        """Entries in rows from (x, y) (the first row's vertical centre), wrapping at ``max_width``; returns the
        y of the last row's centre."""
        limit = (self.width - x - 4) if max_width is None else max_width
        cx, cy = x, y
        for entry in entries:
            w = 18 + text_width(entry.label, LEGEND_PX) + 14
            if cx > x and cx - x + w > limit:
                cx, cy = x, cy + LEGEND_PX * 1.55
            self._free.append(_swatch(entry, cx, cy))
            self._free.append(_text(cx + 18, cy, entry.label, LEGEND_PX, TEXT, "start", middle=True))
            cx += w
        return cy

    def tobytes(self) -> bytes:
        out = [
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{self.width}" height="{self.height}" '
            f'viewBox="0 0 {self.width} {self.height}" font-family="{FONT}" font-size="{FONT_PX:g}" fill="{TEXT}">',
            f'<rect width="{self.width}" height="{self.height}" fill="#ffffff"/>',
            "<defs>",
        ]
        for ax in self._axes:
            out.append(
                f'<clipPath id="{ax.clip_id}"><rect x="{_f(ax.left)}" y="{_f(ax.top)}" width="{_f(ax.width)}" '
                f'height="{_f(ax.height)}"/></clipPath>'
            )
        out.append("</defs>")
        for ax in self._axes:
            out += ax.under
            out.append(f'<g clip-path="url(#{ax.clip_id})">')
            out += ax.body
            out.append("</g>")
            out += ax.over
        out += self._free
        out.append("</svg>\n")
        return "\n".join(out).encode("utf-8")


def legend_width(entries: Sequence[LegendEntry]) -> float:
    return sum(18 + text_width(e.label, LEGEND_PX) + 14 for e in entries)


def _swatch(entry: LegendEntry, x: float, y: float) -> str:
    if entry.kind == "dot":
        return f'<circle cx="{_f(x + 7)}" cy="{_f(y)}" r="4" fill="{entry.colour}"/>'
    if entry.kind in ("line", "dash"):
        dash = ' stroke-dasharray="5 3"' if entry.kind == "dash" else ""
        return f'<path d="M{_f(x)} {_f(y)}h14" stroke="{entry.colour}" stroke-width="2"{dash}/>'
    return f'<rect x="{_f(x)}" y="{_f(y - 5)}" width="14" height="10" fill="{entry.colour}"/>'


def _limits(lim: tuple[float, float]) -> tuple[float, float]:
    lo, hi = float(lim[0]), float(lim[1])
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return 0.0, 1.0
    if hi <= lo:
        return padded(lo, hi)
    return lo, hi


def _equal(
    xlim: tuple[float, float], ylim: tuple[float, float], width: float, height: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    scale = max((xlim[1] - xlim[0]) / width, (ylim[1] - ylim[0]) / height)
    cx, cy = (xlim[0] + xlim[1]) / 2, (ylim[0] + ylim[1]) / 2
    hx, hy = scale * width / 2, scale * height / 2
    return (cx - hx, cx + hx), (cy - hy, cy + hy)


__all__ = [
    "CYCLE",
    "FONT_PX",
    "LEGEND_PX",
    "MIN_SHOWN_TEXT_PX",
    "NARROW_COLUMN_PX",
    "TITLE_PX",
    "WIDTH_PX",
    "Axes",
    "Canvas",
    "LegendEntry",
    "legend_width",
    "nice_ticks",
    "padded",
    "short_text",
    "spread",
    "text_width",
    "tick_labels",
]
