"""Model metrics as split x metric tables (against the labels, and against the camera positions where the
metrics have them), and the calibration section (issue 11) when a calibration.json is given."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.io.tables import SPLITS
from pipeline.report.common import (
    NA,
    Block,
    Cell,
    Row,
    Table,
    cells,
    fig,
    figure_from_png,
    fmt,
    get,
    h3,
    na,
    num,
    p,
    table,
    tbl,
)
from pipeline.report.context import Context
from pipeline.report.figures import calibration_residuals_svg, offset_curves_svg
from pipeline.report.sections import section

IMAGE_TYPES = {".png": "image/png", ".svg": "image/svg+xml", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}
STAT_KEYS = ("median", "p95", "mean", "max")
_KIND_TITLES = {"fk": "FK model", "ik": "IK model"}
# Column order of the metric tables, whatever order the metrics arrive in: ``armpipe run`` hands the report
# evaluate.py's dict (insertion order), ``dvc repro`` reads metrics.json back (keys sorted). Metrics not named
# here follow, sorted.
METRIC_ORDER = (
    "position_error_mm",
    "orientation_error_deg",
    "nominal_fk_position_error_mm",
    "fk_of_ik_position_error_mm",
    "fk_of_ik_orientation_error_deg",
    "joint_error_deg",
    "fk_model_of_ik_position_error_mm",
    "seed_mae",
    "camera_position_error_mm",
    "labels_vs_camera_position_error_mm",
)
KIND_ORDER = ("fk", "ik")


def _ordered(keys: Sequence[str], known: Sequence[str]) -> list[str]:
    """``keys`` with the ``known`` ones first in that order, the rest sorted: the same list for any order."""
    present = set(keys)
    return [k for k in known if k in present] + sorted(present - set(known))


def _is_stats(value: Any) -> bool:
    return isinstance(value, Mapping) and any(k in value for k in STAT_KEYS)


def _label(metric: str) -> str:
    """position_error_mm -> "position error (mm)"."""
    if metric == "seed_mae":
        return "seed MAE (raw outputs)"
    words = metric.split("_")
    unit = words[-1] if words[-1] in ("mm", "deg", "m", "rad", "s") else ""
    name = " ".join(words[:-1] if unit else words).replace("fk of ik", "FK(IK)").replace("ik", "IK")
    name = name.replace("fk", "FK")
    return f"{name} ({unit})" if unit else name


def _stat_cell(value: Any) -> Cell:
    if _is_stats(value):
        median, p95 = num(get(value, "median")), num(get(value, "p95"))
        if median is None:
            return Cell(NA, numeric=True)
        return Cell(f"{median:.3g} / {p95:.3g}" if p95 is not None else f"{median:.3g}", numeric=True)
    number = num(value)
    if number is not None:
        return Cell(f"{number:.4g}" if not isinstance(value, int) else str(value), numeric=True)
    return Cell(str(value) if value is not None else NA)


def _split_tables(kind: str, per_split: Mapping[str, Any]) -> list[Block]:
    """One table per group (labels / camera) with a row per split and a column per metric."""
    splits = [s for s in (*SPLITS, *sorted(set(per_split) - set(SPLITS))) if isinstance(per_split.get(s), Mapping)]
    metrics = _ordered([str(k) for s in splits for k in per_split[s] if k != "rows"], METRIC_ORDER)
    groups = {
        "against the labels": [m for m in metrics if "camera" not in m],
        "against the camera positions": [m for m in metrics if "camera" in m],
    }
    blocks: list[Block] = []
    for group, names in groups.items():
        if not names:
            continue
        headers = [Cell("split"), Cell("rows"), *(Cell(_label(m)) for m in names)]
        rows = [
            Row(
                [
                    Cell(s, chip=f"sp-{s}" if s in SPLITS else ""),
                    _stat_cell(get(per_split[s], "rows")),
                    *(_stat_cell(get(per_split[s], m)) for m in names),
                ],
                attrs={"data-split": s},
            )
            for s in splits
        ]
        ident = f"metrics-{kind}-{'camera' if 'camera' in group else 'labels'}"
        blocks.append(h3(f"{_KIND_TITLES.get(kind, kind)}, {group}"))
        blocks.append(tbl(Table(headers, rows, ident)))
    return blocks


def _flatten(prefix: str, value: Any, out: list[tuple[str, str]]) -> None:
    if isinstance(value, Mapping):
        for key, inner in sorted(value.items(), key=lambda kv: str(kv[0])):  # metrics.json's order either way
            _flatten(f"{prefix}.{key}" if prefix else str(key), inner, out)
    elif isinstance(value, list | tuple):
        number_list = all(num(v) is not None for v in value)
        text = ", ".join(fmt(v, ".4g") for v in value) if number_list else ", ".join(str(v) for v in value)
        out.append((prefix, f"[{text}]"))
    else:
        number = num(value)
        out.append((prefix, format(number, ".6g") if number is not None and not isinstance(value, int) else str(value)))


def model(ctx: Context, metrics: Mapping[str, Any] | None, figures: Sequence[Path]) -> Any:
    metrics = metrics if metrics is not None else ctx.summary.metrics
    blocks: list[Block] = []
    if isinstance(metrics, Mapping) and metrics:
        other: list[tuple[str, str]] = []
        tables: list[Block] = []
        for key in _ordered([str(k) for k in metrics], KIND_ORDER):
            value = metrics[key]
            per_split = value if isinstance(value, Mapping) else None
            if per_split and any(s in per_split and isinstance(per_split[s], Mapping) for s in SPLITS):
                tables += _split_tables(str(key), per_split)
            else:
                _flatten(str(key), value, other)
        if tables:
            blocks.append(
                p(
                    "Cells read median / p95 over the split's rows. Position errors are Euclidean (mm), orientation "
                    "errors geodesic (deg); IK is scored by FK(IK(pose)) against the pose."
                )
            )
            blocks += tables
        if other:
            blocks.append(tbl(table(["metric", "value"], other, "metrics-table")))
    else:
        blocks.append(na("Model metrics (no model trained)"))
    for path in figures:
        path = Path(path)
        mime = IMAGE_TYPES.get(path.suffix.lower())
        if mime is None or not path.is_file():
            blocks.append(na(f"Evaluation figure {path.name}"))
            continue
        ctx.figures += 1
        blocks.append(fig(figure_from_png(path.read_bytes(), path.name, caption=path.name, mime=mime)))
    return section("model", blocks)


# ----------------------------------------------------------------------------------------------------------
# calibration


def _axis_stats(stats: Any) -> tuple[list[float], list[float]]:
    means, stds = [], []
    for axis in "xyz":
        means.append(num(get(stats, "per_axis_mm", axis, "mean")) or np.nan)
        stds.append(num(get(stats, "per_axis_mm", axis, "std")) or np.nan)
    return means, stds


def calibration(ctx: Context, cal: Mapping[str, Any]) -> Any:
    blocks: list[Block] = [
        p(
            "From calibration.json (armpipe calibrate): the fitted camera pose, camera time offsets and DH "
            "parameters against nominal, with their standard deviations, and the residuals per axis before "
            "(nominal) and after (calibrated) on the fitted frames and on held-out trajectories never fitted."
        )
    ]
    if isinstance(cal.get("adopted"), Mapping):
        from pipeline.calibration.adopt import summary_block

        used = getattr(ctx.summary, "calibration", None)  # what the run used (its pinned switches included)
        used = used if isinstance(used, Mapping) and "fit_to_train" in used else summary_block(cal)
        offsets_used = ", ".join(f"{k}: {v}" for k, v in sorted(used["time_offsets"].items())) or NA
        gate = used["gate"]
        blocks.append(
            p(
                f"Used by this run: {used['status']} (camera {used['camera']}, arm {used['arm']}, time offsets "
                f"{offsets_used}); gate allow_rmse {fmt(num(gate.get('allow_rmse_m')), '.2f', 1000.0)} mm "
                f"({gate.get('rule', NA)}). {_neighbour_text(ctx)} Fit to train on: "
                f"{'yes' if used['fit_to_train']['ok'] else 'no'}, {used['fit_to_train']['why']}."
            )
        )
    params = cal.get("parameters")
    if isinstance(params, list) and params:
        rows = []
        for entry in params:
            nominal, value, std = num(get(entry, "nominal")), num(get(entry, "value")), num(get(entry, "std"))
            change = None if nominal is None or value is None else value - nominal
            sigmas = "" if change is None or not std else f"{abs(change) / std:.1f}"
            rows.append(
                [
                    str(get(entry, "name") or NA),
                    str(get(entry, "unit") or ""),
                    fmt(nominal, ".5g"),
                    fmt(value, ".5g"),
                    f"{fmt(change, '+.3g')} ± {fmt(std, '.2g')}",
                    sigmas or NA,
                    str(get(entry, "treatment") or NA),
                ]
            )
        t = table(["parameter", "unit", "nominal", "calibrated", "change ± std", "change / std", "treatment"], rows)
        t = Table(t.headers, t.rows, "calibration-parameters")
        blocks.append(Block("details", text=f"Parameters ({len(rows)})", items=(tbl(t),), open=len(rows) <= 20))
    offsets = cal.get("camera_time_offset_s")
    if isinstance(offsets, Mapping) and offsets:
        blocks.append(
            tbl(
                table(
                    ["recording", "camera time offset (ms)"], [[k, fmt(v, "+.1f", 1000.0)] for k, v in offsets.items()]
                )
            )
        )
    blocks += _camera_moves(cal.get("camera_moves"))
    sets = {name: cal.get(name) for name in ("fitted", "holdout")}
    rows = []
    before_after: dict[str, tuple[list[float], list[float], list[float], list[float]]] = {}
    for name, scored in sets.items():
        if not isinstance(scored, Mapping):
            continue
        pair = []
        for when in ("before", "after"):
            stats = get(scored, when)
            means, stds = _axis_stats(stats)
            pair.append((means, stds))
            rows.append(
                [
                    "held out" if name == "holdout" else "fitted",
                    when,
                    fmt(get(stats, "frames"), ".0f"),
                    *(f"{m:+.1f} ± {s:.1f}" if np.isfinite(m) else NA for m, s in zip(means, stds, strict=True)),
                    fmt(get(stats, "gate_rmse_mm", "median"), ".2f"),
                ]
            )
        before_after[name] = (pair[0][0], pair[0][1], pair[1][0], pair[1][1])
    if rows:
        headers = ["frames of", "model", "frames", "x (mm)", "y (mm)", "z (mm)", "median RMSE (mm)"]
        frame = get(cal, "holdout", "frame") or get(cal, "fitted", "frame")
        blocks.append(h3("Residual per axis, before and after"))
        blocks.append(p(f"As calibration.json states them: {frame}." if frame else "As calibration.json states them."))
        blocks.append(tbl(Table(cells(headers), table(headers, rows).rows, "calibration-residuals")))
        blocks.append(fig(ctx.figure(calibration_residuals_svg(before_after), "calibration residuals per axis")))
    curves = cal.get("time_offset_curves")
    if isinstance(curves, Mapping) and curves:
        usable = {
            str(k): (np.asarray(get(v, "offsets_s") or [], float), np.asarray(get(v, "inlier_rmse_mm") or [], float))
            for k, v in curves.items()
            if isinstance(v, Mapping)
        }
        usable = {k: v for k, v in usable.items() if v[0].size and v[0].shape == v[1].shape}
        chosen = {str(k): num(v) for k, v in offsets.items()} if isinstance(offsets, Mapping) else {}
        if usable:
            svg = offset_curves_svg(usable, chosen)
            blocks.append(h3("Time offset scan"))
            blocks.append(fig(ctx.figure(svg, "calibration time offset curves")))
    return section("calibration", blocks)


_MOVE_KINDS = {  # pipeline/calibration/moves.py: CameraMove.kind
    "dwell": "a step while the arm held still",
    "motion": "a jump while the arm moved",
    "between": "a shift between dwells",
}


def _camera_moves(moves: Any) -> list[Block]:
    """The camera moves calibration.json lists and the pose of each segment between them (none: nothing)."""
    if not isinstance(moves, Mapping) or not moves.get("moves"):
        return []
    rows = [
        [
            str(get(m, "recording") or NA),
            fmt(get(m, "time_s"), ".2f"),
            fmt(get(m, "shift_mm"), ".2f"),
            f"{fmt(get(m, 'step_mm'), '.2f')} / {fmt(get(m, 'step_deg'), '.3f')}",
            f"{fmt(get(m, 'statistic'), '.0f')} > {fmt(get(m, 'threshold'), '.0f')}",
            _MOVE_KINDS.get(str(get(m, "kind") or "between"), str(get(m, "kind"))),
        ]
        for m in moves["moves"]
    ]
    headers = ["recording", "time (s)", "LED shift (mm)", "pose step (mm / deg)", "statistic", "found as"]
    segments = [
        [
            fmt(get(sg, "index"), ".0f"),
            f"{get(sg, 'first_recording') or NA} .. {get(sg, 'last_recording') or NA}",
            fmt(get(sg, "frames"), ".0f"),
            ", ".join(fmt(v, ".4f") for v in (get(sg, "world_to_camera_link", "xyz") or [])),
            ", ".join(fmt(v, ".4f") for v in (get(sg, "world_to_camera_link", "rpy") or [])),
        ]
        for sg in moves.get("segments") or []
    ]
    return [
        h3("Camera moves"),
        p(
            "The calibrated model's residuals step where the camera was knocked (pipeline/calibration/moves.py): "
            "each segment between moves has its own camera pose, and the gate takes each frame through its "
            "segment's pose when camera.source is calibrated."
        ),
        tbl(Table(cells(headers), table(headers, rows).rows, "camera-moves")),
        tbl(table(["segment", "recordings", "usable frames", "camera_link xyz (m)", "rpy (rad)"], segments)),
    ]


__all__ = ["calibration", "model"]


def _neighbour_text(ctx: Any) -> str:
    """One sentence on the gate's neighbour check (pipeline/gate/checks.py): its thresholds and what it took."""
    applied = [r.calibration_applied for r in (ctx.summary.recordings or {}).values() if r.calibration_applied]
    ran = [a for a in applied if num(a.neighbour_allow_rmse_m) is not None]
    if not ran:
        return "Neighbour check: off."
    limits = sorted({fmt(num(a.neighbour_allow_rmse_m), ".2f", 1000.0) for a in ran})
    off = sum(int(a.off_neighbours_frames or 0) for a in ran)
    return (
        f"Neighbour check: residuals off their neighbours' by more than {' / '.join(limits)} mm RMSE "
        f"(max(5 x sigma, 1.5 mm) per recording) rejected, {off} frames (rmse_above_gate, off_neighbours)."
    )
