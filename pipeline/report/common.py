"""What every report section shares: a tolerant reader of metrics.json and calibration.json (the summary is
typed: pipeline.io.summary), number formatting, and the small view records (tables, figures, paragraphs) the
Jinja templates render. No HTML is written here."""

from __future__ import annotations

import base64
import contextlib
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.io.frame import isnull
from pipeline.io.tables import STATUSES
from pipeline.stats import stats

NOT_AVAILABLE = "not available"
NA = "n/a"


def get(mapping: Any, *keys: str) -> Any:
    """``mapping[k1][k2]...`` or None when any level is missing or not a mapping."""
    for key in keys:
        if not isinstance(mapping, Mapping) or key not in mapping:
            return None
        mapping = mapping[key]
    return mapping


def num(value: Any) -> float | None:
    """A finite float, or None (bools, None, text and NaN are not numbers here)."""
    if isinstance(value, bool) or value is None:
        return None
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if math.isfinite(out) else None


def fmt(value: Any, spec: str = ".1f", scale: float = 1.0) -> str:
    number = num(value)
    return NA if number is None else format(number * scale, spec)


def fmt_int(value: Any) -> str:
    number = num(value)
    return NA if number is None else str(int(number))


def fixed(value: float, digits: int = 4) -> str:
    """Fixed-point text without a misleading "-0.0000" for values that round to zero."""
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def pct(part: float, whole: float) -> str:
    return NA if whole <= 0 else f"{100.0 * part / whole:.1f} %"


def plural(n: int, word: str, many: str | None = None) -> str:
    return f"{n} {word if n == 1 else (many or word + 's')}"


def status_class(status: str) -> str:
    """CSS class of a status (colours live in the stylesheet; the CSP forbids inline style attributes)."""
    return f"st-{status}" if status in STATUSES else "st-unknown"


def numeric(values: Any) -> np.ndarray:
    """Values as float64: NaN where missing or not a number (text that reads as one is one)."""
    if isinstance(values, np.ma.MaskedArray):
        return np.ma.filled(values.astype(np.float64), np.nan)
    arr = np.asarray(values)
    if arr.dtype.kind in "fiub":
        return arr.astype(np.float64)
    out = np.full(len(arr), np.nan)
    for i, v in enumerate(arr.tolist()):
        if v is None or isinstance(v, bytes):
            continue
        with contextlib.suppress(TypeError, ValueError):
            out[i] = float(v)
    return out


def column(samples: Any, name: str) -> np.ndarray | None:
    """A numeric column as float64 (NaN where missing), or None when the column is absent."""
    if name not in samples.columns:
        return None
    return numeric(samples[name])


def text_column(samples: Any, name: str, n: int, missing: str = "(missing)") -> np.ndarray:
    """A string column as str values; missing values (or a missing column) read ``missing``."""
    if name not in samples.columns:
        return np.full(n, missing, dtype=object)
    col = samples[name]
    null = isnull(col)
    out = np.empty(len(col), dtype=object)
    out[:] = [missing if gone else str(v) for v, gone in zip(np.asarray(col, dtype=object).tolist(), null, strict=True)]
    return out


def quantiles(values: np.ndarray) -> tuple[int, float | None, float | None, float | None]:
    """n, median, p95 and max of the finite values (None each when there are none)."""
    s = stats(values)
    return s["n"], s.get("median"), s.get("p95"), s.get("max")


def png_size(png: bytes) -> tuple[int, int]:
    if png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) >= 24:
        return int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    return 0, 0


# ----------------------------------------------------------------------------------------------------------
# view records


_NUMERIC = re.compile(r"^(n/a|[-+]?\d[\d.,e+-]*( ?%| \(.*\)| ?±.*| / .*)?)$")


@dataclass(frozen=True)
class Cell:
    text: str
    numeric: bool | None = None  # None: decided from the text
    chip: str = ""  # a status/split CSS class: a colour chip before the text
    css: str = ""  # extra class (e.g. "bad")
    code: bool = False
    attrs: Mapping[str, str] = field(default_factory=dict)  # e.g. data-status

    @property
    def is_numeric(self) -> bool:
        return bool(_NUMERIC.match(self.text)) if self.numeric is None else self.numeric


@dataclass(frozen=True)
class Row:
    cells: Sequence[Cell]
    css: str = ""
    attrs: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Table:
    headers: Sequence[Cell]
    rows: Sequence[Row]
    ident: str = ""
    caption: str = ""
    css: str = ""  # e.g. "wide" for tables that may scroll inside their box


def cells(values: Sequence[str | Cell]) -> list[Cell]:
    return [v if isinstance(v, Cell) else Cell(str(v)) for v in values]


def table(
    headers: Sequence[str | Cell], rows: Sequence[Sequence[str | Cell]], ident: str = "", caption: str = ""
) -> Table:
    return Table(cells(headers), [Row(cells(r)) for r in rows], ident, caption)


@dataclass(frozen=True)
class Figure:
    src: str  # data: URI
    alt: str
    width: int = 0
    height: int = 0
    caption: str = ""
    css: str = "figure"


def svg_size(svg: bytes) -> tuple[int, int]:
    """Width and height (px) from the root element of an SVG document (0, 0 when they are not plain numbers)."""
    match = _SVG_SIZE.search(svg[:400])
    return (int(match.group(1)), int(match.group(2))) if match else (0, 0)


_SVG_SIZE = re.compile(rb'<svg[^>]*? width="(\d+)" height="(\d+)"')


def figure_from_png(png: bytes, alt: str, caption: str = "", css: str = "figure", mime: str = "image/png") -> Figure:
    """A figure from PNG or SVG bytes (an SVG document is recognised by its first bytes whatever ``mime`` says)."""
    if png[:4] == b"<svg":
        mime = "image/svg+xml"
    width, height = png_size(png) if mime == "image/png" else svg_size(png) if mime == "image/svg+xml" else (0, 0)
    src = f"data:{mime};base64,{base64.b64encode(png).decode('ascii')}"
    return Figure(src, alt, width, height, caption, css)


@dataclass(frozen=True)
class Block:
    """One piece of a section: ``kind`` picks the template macro (p, na, note, h3, table, figure, list,
    details, sheet, reasons, facts, trajectory)."""

    kind: str
    text: str = ""
    items: Sequence[Any] = ()
    table: Table | None = None
    figure: Figure | None = None
    css: str = ""
    chip: str = ""
    open: bool = False


def p(text: str, css: str = "") -> Block:
    return Block("p", text=text, css=css)


def na(what: str) -> Block:
    return Block("na", text=f"{what}: {NOT_AVAILABLE}.")


def h3(text: str, chip: str = "", note: str = "") -> Block:
    return Block("h3", text=text, chip=chip, items=(note,) if note else ())


def tbl(t: Table) -> Block:
    return Block("table", table=t)


def fig(f: Figure) -> Block:
    return Block("figure", figure=f)


@dataclass
class Section:
    ident: str
    title: str
    blocks: list[Block] = field(default_factory=list)
    number: int = 0


__all__ = [
    "NA",
    "NOT_AVAILABLE",
    "Block",
    "Cell",
    "Figure",
    "Row",
    "Section",
    "Table",
    "cells",
    "column",
    "fig",
    "figure_from_png",
    "fixed",
    "fmt",
    "fmt_int",
    "get",
    "h3",
    "na",
    "num",
    "p",
    "pct",
    "plural",
    "png_size",
    "quantiles",
    "status_class",
    "svg_size",
    "table",
    "tbl",
    "text_column",
]
