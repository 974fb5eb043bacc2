"""Figures for the QA report: charts as SVG written straight from numpy (pipeline.report.svg), images as PNG (cv2).

Every chart function takes plain arrays and returns SVG bytes; the contact-sheet images (thumbnail, crop, depth
window) are PNG bytes. Same inputs give the same bytes: fixed sizes, coordinates printed with one decimal, no
timestamps. Dense point sets are thinned to an even, deterministic selection (``MAX_POINTS`` per series); every
count printed in a legend is the full one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from pipeline.errors import DataError
from pipeline.io.tables import SPLITS, STATUSES
from pipeline.report.svg import (
    CYCLE,
    FONT_PX,
    TITLE_PX,
    WIDTH_PX,
    Canvas,
    LegendEntry,
    legend_width,
    padded,
    short_text,
    spread,
    text_width,
)

# One colour per status, the same in every figure, legend chip and contact-sheet frame (Okabe-Ito, colour-blind safe).
STATUS_COLOURS: dict[str, str] = {
    "led_not_found": "#8c8c8c",
    "depth_invalid": "#0072B2",
    "no_joint_state": "#56B4E9",
    "x_out_of_range": "#CC79A7",
    "rmse_above_gate": "#E69F00",
    "accepted": "#009E73",
}
UNKNOWN_STATUS_COLOUR = "#444444"
SPLIT_COLOURS: dict[str, str] = {"train": "#332288", "val": "#DDAA33", "test": "#CC3311"}
NO_SPLIT_COLOUR = "#bbbbbb"
REJECTED_COLOUR = "#c44e52"
FLAG_COLOUR = "#CC3311"  # titles of constant joints and systematic axes
MARKER_COLOUR = "#D55E00"  # the gate and other thresholds
BLUE = "#4477AA"
# every chart is WIDTH_PX wide (pipeline.report.svg: why that width and those font sizes)
MAX_POINTS = 6000  # per series in a scatter: beyond this an even selection is drawn


def status_colour(status: str) -> str:
    return STATUS_COLOURS.get(status, UNKNOWN_STATUS_COLOUR)


def _legend_rows(canvas: Canvas, entries: Sequence[LegendEntry], x: float, y: float) -> float:
    """A legend from (x, y); returns the y below its last row."""
    return canvas.legend(entries, x, y) + 12 if entries else y


def status_bars_svg(shares: np.ndarray, labels: Sequence[str], statuses: Sequence[str], totals: np.ndarray) -> bytes:
    """Stacked horizontal bars: ``shares[i, j]`` is the fraction of row ``labels[i]``'s frames with ``statuses[j]``."""
    n = len(labels)
    names = [short_text(lb) for lb in labels]
    left = max(80.0, 20 + max((text_width(s) for s in names), default=0.0))
    canvas = Canvas(WIDTH_PX, 1)
    top = _legend_rows(canvas, [LegendEntry(s, status_colour(s)) for s in statuses], left, 14) + 4
    row_px = 30.0
    height = row_px * max(n, 1)
    canvas.height = int(top + height + 48)
    y = np.arange(n)[::-1].astype(float)
    ax = canvas.axes(
        (left, top, WIDTH_PX - left - 14, height),
        (0.0, 112.0),
        (-0.5, max(n, 1) - 0.5),
        xticks=np.arange(0, 101, 20),
        yticks=y,
        ytick_labels=names,
        xlabel="share of frames (%)",
        grid="x",
    )
    base = np.zeros(n)
    for j, status in enumerate(statuses):
        share = shares[:, j] * 100.0
        ax.rects(base, base + share, y - 0.35, y + 0.35, status_colour(status))
        base = base + share
    for yi, total in zip(y, totals, strict=True):
        ax.data_text(100.8, float(yi), f"{int(total)} frames")
    return canvas.tobytes()


def _clipped_bins(values: np.ndarray, upper: float, bins: int) -> tuple[np.ndarray, int]:
    edges = np.linspace(0.0, upper, bins + 1)
    return edges, int(np.count_nonzero(values > upper))


def rmse_histogram_svg(rmse_mm_by_status: Mapping[str, np.ndarray], gate_mm: float | None) -> bytes:
    """Stacked RMSE histogram per status; values past the axis are piled into the last bin (and counted)."""
    everything = np.concatenate([v for v in rmse_mm_by_status.values()] or [np.zeros(0)])
    upper = float(np.percentile(everything, 99.0)) if everything.size else 1.0
    if gate_mm is not None:
        upper = max(upper, 2.0 * gate_mm)
    upper = max(upper, 1e-3)
    return value_histogram_svg(
        rmse_mm_by_status,
        {s: status_colour(s) for s in rmse_mm_by_status},
        "RMSE between FK and camera position (mm)",
        marker=gate_mm,
        marker_label=f"gate {gate_mm:.3g} mm" if gate_mm is not None else "",
        upper=upper,
        unit="mm",
        bins=60,
    )


def value_histogram_svg(
    values: Mapping[str, np.ndarray],
    colours: Mapping[str, str],
    xlabel: str,
    marker: float | None = None,
    marker_label: str = "",
    upper: float | None = None,
    unit: str = "",
    bins: int = 50,
) -> bytes:
    """Stacked histogram of a few labelled groups (e.g. detection confidence found / not found); values past
    ``upper`` are piled into the last bin and counted."""
    everything = np.concatenate([v for v in values.values()] or [np.zeros(0)])
    if upper is None:
        upper = float(everything.max()) if everything.size else 1.0
    upper = max(upper, 1e-9)
    edges, overflow = _clipped_bins(everything, upper, bins)
    stacked: list[tuple[str, np.ndarray, np.ndarray]] = []
    baseline = np.zeros(bins)
    for name, v in values.items():
        if not v.size:
            continue
        counts, _ = np.histogram(np.clip(v, edges[0], upper), bins=edges)
        stacked.append((name, baseline, baseline + counts))
        baseline = baseline + counts
    entries = [LegendEntry(f"{name} ({values[name].size})", colours[name]) for name, _, _ in stacked]
    if marker is not None:
        entries.append(LegendEntry(marker_label, MARKER_COLOUR, "dash"))
    canvas = Canvas(WIDTH_PX, 1)
    left = 70.0
    top = _legend_rows(canvas, entries, left, 14) + 6
    canvas.height = int(top + 210 + 50)
    ymax = float(baseline.max()) if baseline.size and baseline.max() > 0 else 1.0
    ax = canvas.axes(
        (left, top, WIDTH_PX - left - 14, 210), (0.0, upper), (0.0, ymax * 1.05), xlabel=xlabel, ylabel="frames"
    )
    for name, low, high in stacked:
        ax.stairs(high, edges, colours[name], baseline=low)
    if marker is not None:
        ax.vline(marker, MARKER_COLOUR, 2.0, dash="7 4")
    if overflow:
        ax.text(0.99, 0.93, f"{overflow} above {upper:.3g} {unit}\npiled in last bin", anchor="end", size_px=FONT_PX)
    return canvas.tobytes()


_PROJECTIONS = ((0, 1, "x", "y"), (0, 2, "x", "z"), (1, 2, "y", "z"))


def _panel_columns(n: int, left: float, gap: float, right: float = 14.0) -> tuple[list[float], float]:
    width = (WIDTH_PX - left - right - gap * (n - 1)) / max(n, 1)
    return [left + k * (width + gap) for k in range(n)], width


def workspace_svg(xyz_m: np.ndarray, accepted: np.ndarray, split: np.ndarray) -> bytes:
    """Three projections of the LED positions; top row accepted vs rejected, bottom row accepted per split.

    ``xyz_m`` is [N, 3] (rows with NaN are dropped), ``accepted`` bool [N], ``split`` object [N] (None: no split).
    The same limits (metres, equal aspect) in both rows of a column.
    """
    finite = np.isfinite(xyz_m).all(axis=1)
    xyz_m, accepted, split = xyz_m[finite], accepted[finite], split[finite]
    rejected = ~accepted
    no_split = accepted & np.array([s not in SPLITS for s in split], dtype=bool)
    per_split = {name: accepted & (split == name) for name in SPLITS}
    top_series = [
        (f"accepted ({int(accepted.sum())})", accepted, STATUS_COLOURS["accepted"], 2.6, 0.5),
        (f"rejected ({int(rejected.sum())})", rejected, REJECTED_COLOUR, 3.0, 0.6),
    ]
    bottom_series = (
        [(f"no split ({int(no_split.sum())})", no_split, NO_SPLIT_COLOUR, 2.6, 1.0)] if no_split.any() else []
    )
    bottom_series += [
        (f"{name} ({int(mask.sum())})", mask, SPLIT_COLOURS[name], 2.6, 0.7) for name, mask in per_split.items()
    ]
    canvas = Canvas(WIDTH_PX, 1)
    lefts, width = _panel_columns(3, 66.0, 78.0)
    height = 260.0
    y = 14.0
    for row, (series, what) in enumerate(((top_series, "accepted vs rejected"), (bottom_series, "accepted per split"))):
        y = _legend_rows(canvas, [LegendEntry(s[0], s[2], "dot") for s in series], lefts[0], y) + 22
        for col, (i, j, ni, nj) in enumerate(_PROJECTIONS):
            xs, ys = xyz_m[:, i], xyz_m[:, j]
            xlim = padded(float(xs.min()), float(xs.max())) if xs.size else (0.0, 1.0)
            ylim = padded(float(ys.min()), float(ys.max())) if ys.size else (0.0, 1.0)
            ax = canvas.axes(
                (lefts[col], y, width, height),
                xlim,
                ylim,
                xlabel=f"{ni} (m)",
                ylabel=f"{nj} (m)",
                title=f"{ni}-{nj}: {what}",
                equal=True,
                nticks=5,
            )
            for _, mask, colour, size, alpha in series:
                rows = np.flatnonzero(mask)[spread(int(mask.sum()), MAX_POINTS)]
                ax.points(xs[rows], ys[rows], colour, size, alpha)
        y += height + 56
        if row == 0:
            y += 4
    canvas.height = int(y - 6)
    return canvas.tobytes()


def joint_histograms_svg(joints_rad: np.ndarray, names: Sequence[str], constant: Sequence[bool]) -> bytes:
    """One histogram per joint (accepted frames), three to a row, constant joints titled in red."""
    n = len(names)
    ncols = min(3, max(n, 1))
    lefts, width = _panel_columns(ncols, 66.0, 70.0)
    top0, height, pitch = 30.0, 150.0, 150.0 + 78.0
    canvas = Canvas(WIDTH_PX, int(top0 + pitch * max(1, -(-n // ncols)) - 24))
    max_chars = max(8, int(width / (TITLE_PX * 0.6)))
    for k in range(n):
        values = joints_rad[:, k]
        values = values[np.isfinite(values)]
        title = short_text(names[k] + (" CONSTANT" if constant[k] else ""), max_chars)
        colour = FLAG_COLOUR if constant[k] else "#222222"
        row, col = divmod(k, ncols)
        rect = (lefts[col], top0 + row * pitch, width, height)
        if constant[k] and values.size:
            ax = canvas.axes(
                rect,
                (0, 1),
                (0, 1),
                xticks=np.zeros(0),
                yticks=np.zeros(0),
                grid="",
                title=title,
                title_colour=colour,
                xlabel="rad",
            )
            ax.text(0.5, 0.5, f"constant\nat {values.mean() + 0.0:.4f} rad", size_px=TITLE_PX, colour=FLAG_COLOUR)
            continue
        if not values.size:
            canvas.axes(rect, (0, 1), (0, 1), title=title, title_colour=colour, xlabel="rad", nticks=3)
            continue
        counts, edges = np.histogram(values, bins=40)
        ax = canvas.axes(
            rect,
            (float(edges[0]), float(edges[-1])),
            (0.0, float(counts.max()) * 1.05),
            title=title,
            title_colour=colour,
            xlabel="rad",
            nticks=3,
        )
        ax.stairs(counts, edges, BLUE)
    return canvas.tobytes()


def latency_histograms_svg(hists: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]]) -> bytes:
    """Per topic, one step histogram per recording: ``hists[topic][recording] = (edges_ms, counts)``; one colour
    per recording in every panel and one legend above the panels."""
    topics = list(hists)
    ncols = min(3, max(len(topics), 1))
    nrows = int(np.ceil(len(topics) / ncols))
    recordings = sorted({r for per in hists.values() for r in per})
    colour = {r: CYCLE[i % len(CYCLE)] for i, r in enumerate(recordings)}
    canvas = Canvas(WIDTH_PX, 1)
    lefts, width = _panel_columns(ncols, 66.0, 70.0)
    y = 14.0
    if 1 <= len(recordings) <= 12:
        y = _legend_rows(canvas, [LegendEntry(short_text(r, 24), colour[r], "line") for r in recordings], lefts[0], y)
    y += 22
    height = 170.0
    max_chars = max(10, int(width / (TITLE_PX * 0.6)))
    for k, topic in enumerate(topics):
        row, col = divmod(k, ncols)
        per_recording = hists[topic]
        lo = min(float(e[0]) for e, _ in per_recording.values())
        hi = max(float(e[-1]) for e, _ in per_recording.values())
        top = max(float(np.max(c)) for _, c in per_recording.values())
        ax = canvas.axes(
            (lefts[col], y + row * (height + 78), width, height),
            (lo, hi),
            (0.0, max(top, 1.0) * 1.05),
            title=short_text(topic, max_chars),
            xlabel="latency (ms)",
            ylabel="messages",
            nticks=5,
        )
        for recording, (edges, counts) in per_recording.items():
            ax.stairs(counts, edges, colour[recording], fill=False)
    canvas.height = int(y + nrows * (height + 78) - 20)
    return canvas.tobytes()


def _runs(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start indices and (exclusive) end indices of runs of equal values."""
    if not values.size:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    starts = np.flatnonzero(np.r_[True, values[1:] != values[:-1]])
    return starts, np.r_[starts[1:], values.size]


def _frame_edges(t_s: np.ndarray) -> np.ndarray:
    """Time edges around each frame (half-way to its neighbours), so runs of frames tile the time axis."""
    if t_s.size == 1:
        return np.array([t_s[0] - 0.5, t_s[0] + 0.5])
    mid = (t_s[1:] + t_s[:-1]) / 2.0
    return np.r_[t_s[0] - (mid[0] - t_s[0]), mid, t_s[-1] + (t_s[-1] - mid[-1])]


def timeline_svg(
    t_s: np.ndarray,
    status: np.ndarray,
    rmse_mm: np.ndarray,
    dwell: np.ndarray,
    gate_mm: float | None,
    title: str,
) -> bytes:
    """One recording along its time: a status strip (one colour per frame's status) over the RMSE of each
    frame (dots coloured by status, the gate dashed), dwell stretches shaded grey, moves left white.

    ``t_s`` seconds from the recording's first frame, sorted; ``dwell`` bool per frame.
    """
    edges = _frame_edges(t_s) if t_s.size else np.zeros(2)
    tlim = (float(edges[0]), float(edges[-1]))
    if not tlim[1] > tlim[0]:  # every frame at one stamp: a second around it (the strip's runs have no width)
        tlim = (tlim[0] - 0.5, tlim[0] + 0.5)
    present = list(dict.fromkeys(status.tolist()))
    entries = [LegendEntry(f"{n} ({int(np.count_nonzero(status == n))})", status_colour(n)) for n in present]
    canvas = Canvas(WIDTH_PX, 1)
    left, right = 70.0, WIDTH_PX - 14.0
    wide = legend_width(entries)
    if wide <= right - left - text_width(short_text(title, 80), TITLE_PX) - 20:
        canvas.legend(entries, right - wide, 16)
        below = 30.0
    else:
        below = _legend_rows(canvas, entries, left, 34)
    canvas.text(left, 16, short_text(title, 80), TITLE_PX)
    strip_top = below + 6
    strip = canvas.axes(
        (left, strip_top, right - left, 34),
        tlim,
        (0.0, 1.0),
        xticks=np.zeros(0),
        yticks=np.zeros(0),
        grid="",
    )
    starts, ends = _runs(status)
    for name in present:
        mine = np.flatnonzero(status[starts] == name)
        strip.rects(edges[starts[mine]], edges[ends[mine]], 0.0, 1.0, status_colour(name))
    finite = np.isfinite(rmse_mm)
    upper = float(np.percentile(rmse_mm[finite], 99.0)) * 1.1 if finite.any() else 1.0
    if gate_mm is not None:
        upper = max(upper, 1.6 * gate_mm)
    upper = max(upper, 1e-6)
    main_top = strip_top + 34 + 8
    ax = canvas.axes(
        (left, main_top, right - left, 160),
        tlim,
        (0.0, upper),
        ylabel="RMSE (mm)",
        xlabel="time since the first frame (s); grey: arm dwelling, white: moving; dashed: gate",
        nticks=10,
    )
    d_starts, d_ends = _runs(dwell)
    keep = dwell[d_starts] if d_starts.size else np.zeros(0, bool)
    ax.rects(edges[d_starts[keep]], edges[d_ends[keep]], 0.0, upper, "#000000", alpha=0.08)
    if gate_mm is not None:
        ax.hline(gate_mm, MARKER_COLOUR, 1.2, dash="6 4")
    for name in dict.fromkeys(status[finite].tolist()):
        rows = np.flatnonzero(finite & (status == name))
        rows = rows[spread(rows.size, MAX_POINTS)]
        ax.points(t_s[rows], np.minimum(rmse_mm[rows], upper), status_colour(name), 3.4)
    canvas.height = int(main_top + 160 + 48)
    return canvas.tobytes()


def residuals_svg(t_s: np.ndarray, residual_mm: np.ndarray, systematic: Sequence[bool]) -> bytes:
    """Camera minus FK per axis: over time (top row) and as histograms (bottom row), mean and zero marked.

    ``t_s`` [N] seconds (per recording, concatenated), ``residual_mm`` [N, 3]; an axis flagged in
    ``systematic`` is titled in red.
    """
    canvas = Canvas(WIDTH_PX, 540)
    lefts, width = _panel_columns(3, 66.0, 76.0)
    height = 170.0
    tops = (50.0, 50.0 + height + 86)
    canvas.legend([LegendEntry("mean", FLAG_COLOUR, "dash"), LegendEntry("zero", "#000000", "line")], lefts[0], 12)
    for k, axis in enumerate("xyz"):
        values = residual_mm[:, k]
        finite = np.isfinite(values)
        v = values[finite]
        colour = FLAG_COLOUR if systematic[k] else "#222222"
        if not v.size:
            canvas.axes((lefts[k], tops[0], width, height), (0, 1), (0, 1), title=f"{axis}: no values")
            continue
        mean, std = float(v.mean()), float(v.std())
        lo, hi = np.percentile(v, [0.5, 99.5])
        pad = max(0.1 * (hi - lo), 1.0)
        lo, hi = float(min(lo - pad, 0.0 - pad)), float(max(hi + pad, 0.0 + pad))
        t = t_s[finite]
        tlim = padded(float(np.nanmin(t)), float(np.nanmax(t)), 0.02) if np.isfinite(t).any() else (0.0, 1.0)
        label = " SYSTEMATIC" if systematic[k] else ""
        top = canvas.axes(
            (lefts[k], tops[0], width, height),
            tlim,
            (lo, hi),
            title=f"{axis}: {mean:+.1f} ± {std:.1f} mm{label}",
            title_colour=colour,
            xlabel="time (s)",
            ylabel=f"{axis} residual (mm)",
            nticks=5,
        )
        rows = spread(v.size, MAX_POINTS)
        top.points(t[rows], np.clip(v[rows], lo, hi), BLUE, 2.6)
        top.hline(0.0, "#000000", 0.8)
        top.hline(mean, FLAG_COLOUR, 1.4, dash="6 4")
        counts, bin_edges = np.histogram(np.clip(v, lo, hi), bins=40, range=(lo, hi))
        bottom = canvas.axes(
            (lefts[k], tops[1], width, height),
            (lo, hi),
            (0.0, float(counts.max()) * 1.05),
            xlabel=f"{axis} residual (mm)",
            ylabel="frames",
            nticks=5,
        )
        bottom.stairs(counts, bin_edges, BLUE)
        bottom.vline(0.0, "#000000", 0.8)
        bottom.vline(mean, FLAG_COLOUR, 1.4, dash="6 4")
    return canvas.tobytes()


def calibration_residuals_svg(
    sets: Mapping[str, tuple[Sequence[float], Sequence[float], Sequence[float], Sequence[float]]],
) -> bytes:
    """Per frame set (fitted, holdout), the residual's mean per axis before and after calibration as bars,
    the standard deviation as error bars: ``sets[name] = (mean_before, std_before, mean_after, std_after)``."""
    names = list(sets)
    canvas = Canvas(WIDTH_PX, 1)
    lefts, width = _panel_columns(max(len(names), 1), 70.0, 80.0)
    entries = [LegendEntry("before (nominal)", "#BBBBBB"), LegendEntry("after (calibrated)", BLUE)]
    y = _legend_rows(canvas, entries, lefts[0], 14) + 22
    height = 190.0
    for left, name in zip(lefts, names, strict=False):
        mb, sb, ma, sa = (np.asarray(v, dtype=float) for v in sets[name])
        ends = np.r_[mb - sb, mb + sb, ma - sa, ma + sa, mb, ma, 0.0]
        ends = ends[np.isfinite(ends)]
        ax = canvas.axes(
            (left, y, width, height),
            (-0.6, 2.6),
            padded(float(ends.min()), float(ends.max()), 0.08),
            xticks=np.arange(3),
            xtick_labels=["x", "y", "z"],
            ylabel="residual (mm)",
            title="held-out frames" if name == "holdout" else f"{name} frames",
            grid="y",
        )
        x = np.arange(3, dtype=float)
        for offset, mean, std, colour in ((-0.2, mb, sb, "#BBBBBB"), (0.2, ma, sa, BLUE)):
            ax.rects(x + offset - 0.19, x + offset + 0.19, np.zeros(3), np.nan_to_num(mean), colour)
            ax.error_bars(x + offset, mean, std)
        ax.hline(0.0, "#000000", 0.8)
    canvas.height = int(y + height + 48)
    return canvas.tobytes()


def offset_curves_svg(curves: Mapping[str, tuple[np.ndarray, np.ndarray]], chosen: Mapping[str, float | None]) -> bytes:
    """Inlier RMSE (mm) against the camera time offset (ms) per recording, the chosen offset marked."""
    names = list(curves)
    colour = {name: CYCLE[i % len(CYCLE)] for i, name in enumerate(names)}
    canvas = Canvas(WIDTH_PX, 1)
    left = 70.0
    y = 14.0
    if 1 <= len(names) <= 10:
        y = _legend_rows(canvas, [LegendEntry(short_text(n, 30), colour[n], "line") for n in names], left, y)
    y += 10
    xs = np.concatenate([c[0] for c in curves.values()]) * 1000.0
    ys = np.concatenate([c[1] for c in curves.values()])
    xs, ys = xs[np.isfinite(xs)], ys[np.isfinite(ys)]
    xlim = (float(xs.min()), float(xs.max())) if xs.size else (0.0, 1.0)
    ylim = padded(float(ys.min()), float(ys.max())) if ys.size else (0.0, 1.0)
    ax = canvas.axes(
        (left, y, WIDTH_PX - left - 14, 200),
        xlim,
        ylim,
        xlabel="camera time offset (ms); dashed: the calibrated offset",
        ylabel="inlier RMSE (mm)",
        nticks=10,
    )
    for name, (offsets_s, rmse_mm) in curves.items():
        ax.polyline(offsets_s * 1000.0, rmse_mm, colour[name])
        best = chosen.get(name)
        if best is not None:
            ax.vline(best * 1000.0, colour[name], 1.0, dash="5 3")
    canvas.height = int(y + 200 + 48)
    return canvas.tobytes()


# zlib's "filtered" strategy: on the contact sheet's enlarged frames about half the time and 40 % smaller than
# OpenCV's default (RLE); lossless like any PNG
_PNG_FAST = [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_FILTERED]  # (naming a level would reset it)


def rgb_from_crop(crop: np.ndarray) -> np.ndarray:
    """An RGB uint8 [H, W, 3] view of a crop given as gray [H, W], [H, W, 1], RGB or RGBA (uint8)."""
    arr = np.asarray(crop)
    if arr.dtype != np.uint8:
        raise DataError(f"contact-sheet crop must be uint8, got {arr.dtype}")
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] not in (1, 3, 4) or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise DataError(f"contact-sheet crop must be [H, W], [H, W, 1|3|4], got shape {arr.shape}")
    if arr.shape[2] == 1:
        arr = np.repeat(arr, 3, axis=2)
    return arr[:, :, :3]


def crop_png(crop: np.ndarray, mark_centre: bool) -> bytes:
    """The crop as PNG at its own resolution (the page enlarges it), with a cyan cross around its centre pixel.

    The cross has a gap in the middle so the LED itself stays visible.
    """
    rgb = rgb_from_crop(crop).copy()
    if mark_centre:
        h, w = rgb.shape[:2]
        cy, cx = h // 2, w // 2
        gap, arm = max(3, min(h, w) // 12), max(6, min(h, w) // 5)
        cross = np.array([0, 255, 255], dtype=np.uint8)
        for lo, hi in ((cx - arm, cx - gap), (cx + gap + 1, cx + arm + 1)):
            rgb[cy, max(lo, 0) : max(min(hi, w), 0)] = cross
        for lo, hi in ((cy - arm, cy - gap), (cy + gap + 1, cy + arm + 1)):
            rgb[max(lo, 0) : max(min(hi, h), 0), cx] = cross
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), _PNG_FAST)
    if not ok:
        raise DataError("contact-sheet crop could not be PNG-encoded")
    return encoded.tobytes()


def _upscaled(rgb: np.ndarray, width_px: int) -> tuple[np.ndarray, float]:
    factor = max(1, int(np.rint(width_px / max(rgb.shape[1], 1))))
    return cv2.resize(rgb, None, fx=factor, fy=factor, interpolation=cv2.INTER_NEAREST), float(factor)


def _png(rgb: np.ndarray, what: str) -> bytes:
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR), _PNG_FAST)
    if not ok:
        raise DataError(f"{what} could not be PNG-encoded")
    return encoded.tobytes()


DETECTION_RGB = (0, 255, 255)  # cyan: where the detector found the LED
PREDICTION_RGB = (255, 0, 255)  # magenta: where forward kinematics puts it


def thumbnail_png(
    thumbnail: np.ndarray,
    detection_px: tuple[float, float] | None,
    prediction_px: tuple[float, float] | None,
    width_px: int = 240,
) -> bytes:
    """The downscaled frame, enlarged (nearest) to about ``width_px``, with the detection as a cyan circle and
    the FK prediction as a magenta cross; both given in thumbnail pixels (None: not drawn)."""
    rgb, factor = _upscaled(rgb_from_crop(thumbnail).copy(), width_px)
    h, w = rgb.shape[:2]
    if detection_px is not None and all(np.isfinite(detection_px)):
        u, v = (int(np.rint((c + 0.5) * factor - 0.5)) for c in detection_px)
        cv2.circle(rgb, (u, v), max(5, w // 30), DETECTION_RGB, 1, cv2.LINE_8)
    if prediction_px is not None and all(np.isfinite(prediction_px)):
        u, v = (int(np.rint((c + 0.5) * factor - 0.5)) for c in prediction_px)
        if -w <= u <= 2 * w and -h <= v <= 2 * h:
            cv2.drawMarker(rgb, (u, v), PREDICTION_RGB, cv2.MARKER_TILTED_CROSS, max(9, w // 18), 1, cv2.LINE_8)
    return _png(rgb, "contact-sheet thumbnail")


# viridis (perceptual, colour-blind safe) as 256 RGB entries, from OpenCV's table (no matplotlib needed)
_VIRIDIS_RGB = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)[:, 0, ::-1].copy()


DECISION_RGB = (255, 255, 255)  # white: the square of the depth window the depth_invalid decision used


def depth_window_png(
    depth_m: np.ndarray,
    lo_m: float,
    hi_m: float,
    width_px: int = 96,
    square: tuple[int, int, int, int] | None = None,
) -> bytes:
    """The depth window around the LED in a perceptual colour map over [lo_m, hi_m]; invalid (NaN or zero)
    pixels are drawn in a magenta/black checker, so an empty window is visibly empty. ``square`` (first column,
    first row, last column, last row, window pixels, inclusive) is outlined in white just outside those pixels:
    the part of the window the depth decision used."""
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2 or depth.size == 0:
        raise DataError(f"depth window must be a 2-D array, got shape {depth.shape}")
    valid = np.isfinite(depth) & (depth > 0)
    span = max(hi_m - lo_m, 1e-6)
    unit = np.clip((np.where(valid, depth, lo_m) - lo_m) / span, 0.0, 1.0)
    rgb = _VIRIDIS_RGB[(unit * 255).astype(np.int64)]
    checker = ((np.indices(depth.shape).sum(axis=0) % 2) == 0)[..., None]
    invalid_rgb = np.where(checker, np.uint8(200), np.uint8(40)) * np.array([1, 0, 1], np.uint8)
    rgb = np.where(valid[..., None], rgb, invalid_rgb)
    rgb, factor = _upscaled(rgb.astype(np.uint8), width_px)
    if square is not None:
        f = int(factor)
        c0, r0, c1, r1 = (max(0, min(v, n - 1)) for v, n in zip(square, depth.shape[::-1] * 2, strict=True))
        padded_rgb = np.zeros((rgb.shape[0] + 2, rgb.shape[1] + 2, 3), np.uint8)  # room for the outline
        padded_rgb[1:-1, 1:-1] = rgb
        cv2.rectangle(padded_rgb, (c0 * f, r0 * f), ((c1 + 1) * f + 1, (r1 + 1) * f + 1), DECISION_RGB, 1)
        rgb = padded_rgb
    return _png(rgb, "depth window")


__all__ = [
    "MAX_POINTS",
    "SPLIT_COLOURS",
    "STATUSES",
    "STATUS_COLOURS",
    "calibration_residuals_svg",
    "crop_png",
    "depth_window_png",
    "joint_histograms_svg",
    "latency_histograms_svg",
    "offset_curves_svg",
    "residuals_svg",
    "rgb_from_crop",
    "rmse_histogram_svg",
    "status_bars_svg",
    "status_colour",
    "thumbnail_png",
    "timeline_svg",
    "value_histogram_svg",
    "workspace_svg",
]
