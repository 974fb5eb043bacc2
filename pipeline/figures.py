"""Figures for the QA report: matplotlib (Agg, object API, no pyplot state) rendered to deterministic PNG bytes.

Every function takes plain arrays and returns PNG bytes. Same inputs give the same bytes: fixed figure sizes
and dpi, the fonts matplotlib ships, and no ``Software`` chunk in the PNG (Agg writes no timestamp).
"""

from __future__ import annotations

import io
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import cv2
import matplotlib
import matplotlib.patches
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pipeline.errors import DataError
from pipeline.schema import SPLITS, STATUSES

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
DPI = 100
FIGURE_WIDTH_IN = 11.0
_STYLE = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "svg.hashsalt": "armpipe",  # only matters if a figure is ever saved as SVG
    "text.usetex": False,
}


def status_colour(status: str) -> str:
    return STATUS_COLOURS.get(status, UNKNOWN_STATUS_COLOUR)


def mpl_text(text: str, max_chars: int = 40) -> str:
    """A label matplotlib draws literally: ``$`` would start mathtext; long names are shortened in the middle."""
    if len(text) > max_chars:
        keep = (max_chars - 1) // 2
        text = text[:keep] + "…" + text[-keep:]
    return text.replace("$", r"\$")


@contextmanager
def _figure(width_in: float, height_in: float, margins: Mapping[str, float] | None = None) -> Iterator[Figure]:
    """A figure in the report's style: fixed ``margins`` (fast) for figures whose labels are fixed, else
    constrained layout (about 40 % slower) for those with data-dependent labels such as recording names."""
    with matplotlib.rc_context(_STYLE):
        fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout=None if margins else "constrained")
        if margins:
            fig.subplots_adjust(**margins)
        FigureCanvasAgg(fig)
        yield fig


def png_from_figure(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()


def status_bars_png(shares: np.ndarray, labels: Sequence[str], statuses: Sequence[str], totals: np.ndarray) -> bytes:
    """Stacked horizontal bars: ``shares[i, j]`` is the fraction of row ``labels[i]``'s frames with ``statuses[j]``."""
    n = len(labels)
    with _figure(FIGURE_WIDTH_IN, 0.9 + 0.32 * max(n, 1)) as fig:
        ax = fig.add_subplot()
        y = np.arange(n)[::-1]
        left = np.zeros(n)
        for j, status in enumerate(statuses):
            ax.barh(
                y,
                shares[:, j] * 100.0,
                left=left * 100.0,
                color=status_colour(status),
                label=status,
                height=0.7,
            )
            left = left + shares[:, j]
        for yi, total in zip(y, totals, strict=True):
            ax.text(100.5, yi, f"{int(total)} frames", va="center", fontsize=8)
        ax.set_yticks(y, [mpl_text(lb) for lb in labels])
        ax.set_xlim(0, 112)
        ax.set_xticks(np.arange(0, 101, 20))
        ax.set_xlabel("share of frames (%)")
        ax.grid(axis="y", visible=False)
        ax.legend(ncols=len(statuses), loc="lower left", bbox_to_anchor=(0.0, 1.0), frameon=False)
        return png_from_figure(fig)


def _clipped_bins(values: np.ndarray, upper: float, bins: int) -> tuple[np.ndarray, int]:
    edges = np.linspace(0.0, upper, bins + 1)
    return edges, int(np.count_nonzero(values > upper))


def _stacked_stairs(ax: Any, groups: Mapping[str, np.ndarray], edges: np.ndarray, colours: Mapping[str, str]) -> None:
    """A stacked histogram drawn as one filled step artist per group (much faster than ``hist``'s bar patches)."""
    baseline = np.zeros(edges.size - 1)
    upper = edges[-1]
    for name, values in groups.items():
        if not values.size:
            continue
        counts, _ = np.histogram(np.clip(values, edges[0], upper), bins=edges)
        top = baseline + counts
        ax.stairs(top, edges, baseline=baseline, fill=True, color=colours[name], label=f"{name} ({values.size})")
        baseline = top


def rmse_histogram_png(rmse_mm_by_status: Mapping[str, np.ndarray], gate_mm: float | None) -> bytes:
    """Stacked RMSE histogram per status; values past the axis are piled into the last bin (and counted)."""
    everything = np.concatenate([v for v in rmse_mm_by_status.values()] or [np.zeros(0)])
    upper = float(np.percentile(everything, 99.0)) if everything.size else 1.0
    if gate_mm is not None:
        upper = max(upper, 2.0 * gate_mm)
    upper = max(upper, 1e-3)
    return value_histogram_png(
        rmse_mm_by_status,
        {s: status_colour(s) for s in rmse_mm_by_status},
        "RMSE between FK and camera position (mm)",
        marker=gate_mm,
        marker_label=f"gate {gate_mm:g} mm" if gate_mm is not None else "",
        upper=upper,
        unit="mm",
        bins=60,
    )


_PROJECTIONS = ((0, 1, "x", "y"), (0, 2, "x", "z"), (1, 2, "y", "z"))
_HISTOGRAM_MARGINS = {"left": 0.06, "right": 0.99, "bottom": 0.15, "top": 0.84}
_WORKSPACE_MARGINS = {"left": 0.06, "right": 0.99, "bottom": 0.07, "top": 0.96, "wspace": 0.28, "hspace": 0.3}
_JOINT_MARGINS = {"left": 0.04, "right": 0.99, "bottom": 0.25, "top": 0.88, "wspace": 0.3}


def workspace_png(xyz_m: np.ndarray, accepted: np.ndarray, split: np.ndarray) -> bytes:
    """Three projections of the LED positions; top row accepted vs rejected, bottom row accepted per split.

    ``xyz_m`` is [N, 3] (rows with NaN are dropped), ``accepted`` bool [N], ``split`` object [N] (None: no split).
    """
    finite = np.isfinite(xyz_m).all(axis=1)
    xyz_m, accepted, split = xyz_m[finite], accepted[finite], split[finite]
    rejected = ~accepted
    with _figure(FIGURE_WIDTH_IN, 7.6, _WORKSPACE_MARGINS) as fig:
        axes = fig.subplots(2, 3)
        for col, (i, j, ni, nj) in enumerate(_PROJECTIONS):
            top, bottom = axes[0, col], axes[1, col]
            # accepted underneath, rejected on top: where rejections cluster is what a reviewer looks for
            top.scatter(
                xyz_m[accepted, i],
                xyz_m[accepted, j],
                s=3,
                linewidths=0,
                color=STATUS_COLOURS["accepted"],
                alpha=0.5,
                label=f"accepted ({int(accepted.sum())})",
            )
            top.scatter(
                xyz_m[rejected, i],
                xyz_m[rejected, j],
                s=4,
                linewidths=0,
                color="#c44e52",
                alpha=0.6,
                label=f"rejected ({int(rejected.sum())})",
            )
            no_split = accepted & np.array([s not in SPLITS for s in split], dtype=bool)
            if no_split.any():
                bottom.scatter(
                    xyz_m[no_split, i],
                    xyz_m[no_split, j],
                    s=3,
                    linewidths=0,
                    color=NO_SPLIT_COLOUR,
                    label=f"no split ({int(no_split.sum())})",
                )
            for name in SPLITS:
                mask = accepted & (split == name)
                bottom.scatter(
                    xyz_m[mask, i],
                    xyz_m[mask, j],
                    s=3,
                    linewidths=0,
                    color=SPLIT_COLOURS[name],
                    alpha=0.7,
                    label=f"{name} ({int(mask.sum())})",
                )
            for ax in (top, bottom):
                ax.set_xlabel(f"{ni} (m)")
                ax.set_ylabel(f"{nj} (m)")
                ax.set_aspect("equal", adjustable="datalim")
            top.set_title(f"{ni}-{nj}: accepted vs rejected")
            bottom.set_title(f"{ni}-{nj}: accepted per split")
            if col == 0:
                top.legend(loc="best", markerscale=4)
                bottom.legend(loc="best", markerscale=4)
        return png_from_figure(fig)


def joint_histograms_png(joints_rad: np.ndarray, names: Sequence[str], constant: Sequence[bool]) -> bytes:
    """One histogram per joint (accepted frames), constant joints titled in red."""
    n = len(names)
    with _figure(FIGURE_WIDTH_IN, 2.4, _JOINT_MARGINS) as fig:
        axes = np.atleast_1d(fig.subplots(1, n))
        for k, ax in enumerate(axes):
            values = joints_rad[:, k]
            values = values[np.isfinite(values)]
            if constant[k] and values.size:
                ax.text(
                    0.5,
                    0.5,
                    f"constant\nat {values.mean() + 0.0:.4f} rad",
                    transform=ax.transAxes,
                    ha="center",
                    va="center",
                    color="#CC3311",
                    fontsize=10,
                )
                ax.set_xticks([])
                ax.set_yticks([])
            elif values.size:
                counts, edges = np.histogram(values, bins=40)
                ax.stairs(counts, edges, fill=True, color="#4477AA")
            ax.set_title(
                mpl_text(names[k]) + (" CONSTANT" if constant[k] else ""),
                color="#CC3311" if constant[k] else "black",
            )
            ax.set_xlabel("rad")
            ax.tick_params(axis="x", labelrotation=30)
        return png_from_figure(fig)


def latency_histograms_png(hists: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]]) -> bytes:
    """Per topic, one step histogram per recording: ``hists[topic][recording] = (edges_ms, counts)``."""
    topics = list(hists)
    ncols = min(3, max(len(topics), 1))
    nrows = int(np.ceil(len(topics) / ncols))
    with _figure(FIGURE_WIDTH_IN, 2.6 * nrows + 0.3) as fig:
        axes = np.atleast_1d(fig.subplots(nrows, ncols)).ravel()
        recordings = sorted({r for per in hists.values() for r in per})
        cycle = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
        colour = {r: cycle[i % len(cycle)] for i, r in enumerate(recordings)}  # the same in every panel
        for ax, topic in zip(axes, topics, strict=False):
            per_recording = hists[topic]
            for recording, (edges, counts) in per_recording.items():
                ax.stairs(counts, edges, label=mpl_text(recording, 24), linewidth=1.3, color=colour[recording])
            ax.set_title(mpl_text(topic, 60))
            ax.set_xlabel("latency (ms)")
            ax.set_ylabel("messages")
        for ax in axes[len(topics) :]:
            ax.set_visible(False)
        labels: dict[str, Any] = {}
        for ax in axes[: len(topics)]:
            handles, names = ax.get_legend_handles_labels()
            labels.update(zip(names, handles, strict=True))
        if 1 <= len(labels) <= 12:  # one legend above the panels, never over the steps
            fig.legend(labels.values(), labels.keys(), loc="outside upper center", ncols=min(len(labels), 6))
        return png_from_figure(fig)


def value_histogram_png(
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
    with _figure(FIGURE_WIDTH_IN, 3.2, _HISTOGRAM_MARGINS) as fig:
        ax = fig.add_subplot()
        _stacked_stairs(ax, values, edges, colours)
        if marker is not None:
            ax.axvline(marker, color="#D55E00", linewidth=2.0, linestyle="--", label=marker_label)
        if overflow:
            ax.annotate(
                f"{overflow} above {upper:.3g} {unit}\npiled in last bin",
                xy=(0.99, 0.95),
                xycoords="axes fraction",
                ha="right",
                va="top",
                fontsize=8,
            )
        ax.set_xlim(0.0, upper)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("frames")
        handles = ax.get_legend_handles_labels()[0]
        # above the axes, so it never hides a bar
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.01), ncols=max(len(handles), 1), frameon=False)
        return png_from_figure(fig)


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
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise DataError("contact-sheet crop could not be PNG-encoded")
    return encoded.tobytes()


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


_TIMELINE_MARGINS = {"left": 0.07, "right": 0.99, "bottom": 0.17, "top": 0.83, "hspace": 0.12}


def timeline_png(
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
    with _figure(FIGURE_WIDTH_IN, 2.9, _TIMELINE_MARGINS) as fig:
        strip, ax = fig.subplots(2, 1, sharex=True, height_ratios=(1, 4))
        starts, ends = _runs(status)
        for name in dict.fromkeys(status.tolist()):
            spans = [(edges[a], edges[b] - edges[a]) for a, b in zip(starts, ends, strict=True) if status[a] == name]
            strip.broken_barh(spans, (0, 1), facecolors=status_colour(name), label=name)
        strip.set_ylim(0, 1)
        strip.set_yticks([])
        strip.grid(False)
        strip.set_title(mpl_text(title, 80), loc="left")
        d_starts, d_ends = _runs(dwell)
        for a, b in zip(d_starts, d_ends, strict=True):
            if dwell[a]:
                ax.axvspan(edges[a], edges[b], color="#000000", alpha=0.08, linewidth=0)
        finite = np.isfinite(rmse_mm)
        upper = float(np.percentile(rmse_mm[finite], 99.0)) * 1.1 if finite.any() else 1.0
        if gate_mm is not None:
            upper = max(upper, 1.6 * gate_mm)
        for name in dict.fromkeys(status[finite].tolist()):
            mask = finite & (status == name)
            ax.scatter(
                t_s[mask], np.minimum(rmse_mm[mask], upper), s=5, linewidths=0, color=status_colour(name), zorder=3
            )
        if gate_mm is not None:
            ax.axhline(gate_mm, color="#D55E00", linestyle="--", linewidth=1.2, zorder=2)
        ax.set_ylim(0, upper)
        ax.set_xlim(edges[0], edges[-1])
        ax.set_ylabel("RMSE (mm)")
        ax.set_xlabel("time since the first frame (s); grey: arm dwelling, white: moving; dashed: gate")
        handles = [
            matplotlib.patches.Patch(color=status_colour(n), label=f"{n} ({int(np.count_nonzero(status == n))})")
            for n in dict.fromkeys(status.tolist())
        ]
        strip.legend(handles=handles, loc="lower right", bbox_to_anchor=(1.0, 1.05), ncols=len(handles), frameon=False)
        return png_from_figure(fig)


_RESIDUAL_MARGINS = {"left": 0.06, "right": 0.99, "bottom": 0.1, "top": 0.93, "wspace": 0.25, "hspace": 0.45}


def residuals_png(t_s: np.ndarray, residual_mm: np.ndarray, systematic: Sequence[bool]) -> bytes:
    """Camera minus FK per axis: over time (top row) and as histograms (bottom row), mean and zero marked.

    ``t_s`` [N] seconds (per recording, concatenated), ``residual_mm`` [N, 3]; an axis flagged in
    ``systematic`` is titled in red.
    """
    with _figure(FIGURE_WIDTH_IN, 5.0, _RESIDUAL_MARGINS) as fig:
        axes = fig.subplots(2, 3)
        for k, axis in enumerate("xyz"):
            values = residual_mm[:, k]
            finite = np.isfinite(values)
            v = values[finite]
            top, bottom = axes[0, k], axes[1, k]
            colour = "#CC3311" if systematic[k] else "black"
            if not v.size:
                top.set_title(f"{axis}: no values")
                continue
            mean, std = float(v.mean()), float(v.std())
            lo, hi = np.percentile(v, [0.5, 99.5])
            pad = max(0.1 * (hi - lo), 1.0)
            lo, hi = min(lo - pad, 0.0 - pad), max(hi + pad, 0.0 + pad)
            top.scatter(t_s[finite], np.clip(v, lo, hi), s=3, linewidths=0, color="#4477AA")
            top.axhline(0.0, color="black", linewidth=0.8)
            top.axhline(mean, color="#CC3311", linewidth=1.4, linestyle="--")
            top.set_ylim(lo, hi)
            top.set_xlabel("time (s)")
            top.set_ylabel(f"{axis} residual (mm)")
            label = " SYSTEMATIC" if systematic[k] else ""
            top.set_title(f"{axis}: mean {mean:+.1f} mm, std {std:.1f} mm{label}", color=colour)
            counts, bin_edges = np.histogram(np.clip(v, lo, hi), bins=40, range=(lo, hi))
            bottom.stairs(counts, bin_edges, fill=True, color="#4477AA")
            bottom.axvline(0.0, color="black", linewidth=0.8)
            bottom.axvline(mean, color="#CC3311", linewidth=1.4, linestyle="--")
            bottom.set_xlim(lo, hi)
            bottom.set_xlabel(f"{axis} residual (mm); dashed: mean, solid: 0")
            bottom.set_ylabel("frames")
        return png_from_figure(fig)


def _upscaled(rgb: np.ndarray, width_px: int) -> tuple[np.ndarray, float]:
    factor = max(1, int(np.rint(width_px / max(rgb.shape[1], 1))))
    return cv2.resize(rgb, None, fx=factor, fy=factor, interpolation=cv2.INTER_NEAREST), float(factor)


def _png(rgb: np.ndarray, what: str) -> bytes:
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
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


def depth_window_png(depth_m: np.ndarray, lo_m: float, hi_m: float, width_px: int = 96) -> bytes:
    """The depth window around the LED in a perceptual colour map over [lo_m, hi_m]; invalid (NaN or zero)
    pixels are drawn in a magenta/black checker, so an empty window is visibly empty."""
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2 or depth.size == 0:
        raise DataError(f"depth window must be a 2-D array, got shape {depth.shape}")
    valid = np.isfinite(depth) & (depth > 0)
    span = max(hi_m - lo_m, 1e-6)
    unit = np.clip((np.where(valid, depth, lo_m) - lo_m) / span, 0.0, 1.0)
    lut = (matplotlib.colormaps["viridis"](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)
    rgb = lut[(unit * 255).astype(np.int64)]
    checker = ((np.indices(depth.shape).sum(axis=0) % 2) == 0)[..., None]
    invalid_rgb = np.where(checker, np.uint8(200), np.uint8(40)) * np.array([1, 0, 1], np.uint8)
    rgb = np.where(valid[..., None], rgb, invalid_rgb)
    rgb, _ = _upscaled(rgb.astype(np.uint8), width_px)
    return _png(rgb, "depth window")


def calibration_residuals_png(
    sets: Mapping[str, tuple[Sequence[float], Sequence[float], Sequence[float], Sequence[float]]],
) -> bytes:
    """Per frame set (fitted, holdout), the residual's mean per axis before and after calibration as bars,
    the standard deviation as error bars: ``sets[name] = (mean_before, std_before, mean_after, std_after)``."""
    names = list(sets)
    with _figure(FIGURE_WIDTH_IN, 3.0, {"left": 0.07, "right": 0.99, "bottom": 0.12, "top": 0.8, "wspace": 0.2}) as fig:
        axes = np.atleast_1d(fig.subplots(1, max(len(names), 1)))
        for ax, name in zip(axes, names, strict=False):
            mb, sb, ma, sa = (np.asarray(v, dtype=float) for v in sets[name])
            x = np.arange(3)
            ax.bar(x - 0.2, mb, 0.38, yerr=sb, color="#BBBBBB", label="before (nominal)", capsize=3)
            ax.bar(x + 0.2, ma, 0.38, yerr=sa, color="#4477AA", label="after (calibrated)", capsize=3)
            ax.axhline(0.0, color="black", linewidth=0.8)
            ax.set_xticks(x, ["x", "y", "z"])
            ax.set_ylabel("residual (mm)")
            ax.set_title("held-out frames" if name == "holdout" else f"{name} frames")
        axes[0].legend(loc="lower left", bbox_to_anchor=(0.0, 1.1), ncols=2, frameon=False)
        return png_from_figure(fig)


def offset_curves_png(curves: Mapping[str, tuple[np.ndarray, np.ndarray]], chosen: Mapping[str, float | None]) -> bytes:
    """Inlier RMSE (mm) against the camera time offset (ms) per recording, the chosen offset marked."""
    with _figure(FIGURE_WIDTH_IN, 3.0) as fig:
        ax = fig.add_subplot()
        for name, (offsets_s, rmse_mm) in curves.items():
            (line,) = ax.plot(offsets_s * 1000.0, rmse_mm, linewidth=1.3, label=mpl_text(name, 30))
            best = chosen.get(name)
            if best is not None:
                ax.axvline(best * 1000.0, color=line.get_color(), linestyle="--", linewidth=1.0)
        ax.set_xlabel("camera time offset (ms); dashed: the calibrated offset")
        ax.set_ylabel("inlier RMSE (mm)")
        if 1 <= len(curves) <= 10:
            ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.01), ncols=min(len(curves), 5), frameon=False)
        return png_from_figure(fig)


__all__ = [
    "DPI",
    "SPLIT_COLOURS",
    "STATUSES",
    "STATUS_COLOURS",
    "calibration_residuals_png",
    "crop_png",
    "depth_window_png",
    "joint_histograms_png",
    "latency_histograms_png",
    "mpl_text",
    "offset_curves_png",
    "png_from_figure",
    "residuals_png",
    "rgb_from_crop",
    "rmse_histogram_png",
    "status_bars_png",
    "status_colour",
    "thumbnail_png",
    "timeline_png",
    "value_histogram_png",
    "workspace_png",
]
