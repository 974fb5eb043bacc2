"""The data sections of the report: inventory, status counts, time lines, trajectories, RMSE, residuals,
splits, joints, sync, detection and the online node. Each returns a :class:`Section` of view blocks and only
renders: every check behind the verdict, the consistency findings included, is pipeline.report.checks'."""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import SimpleNamespace
from typing import Any

import numpy as np

from pipeline.io.frame import Frame, objects
from pipeline.io.summary import Histogram, Inventory, Topic
from pipeline.io.tables import JOINT_COLUMNS, SPLITS
from pipeline.report.checks import (
    SplitFigures,
    camera_sources,
    is_constant_joint,
    is_systematic,
    low_accepted_share,
    residual_stats,
    weak_split,
)
from pipeline.report.common import (
    NA,
    Block,
    Cell,
    Row,
    Section,
    Table,
    cells,
    column,
    fig,
    fixed,
    fmt,
    fmt_int,
    na,
    num,
    numeric,
    p,
    pct,
    quantiles,
    status_class,
    table,
    tbl,
)
from pipeline.report.context import RESIDUAL_STATUSES, Context
from pipeline.report.figures import STATUS_COLOURS as _STATUS_COLOURS
from pipeline.report.figures import (
    joint_histograms_svg,
    latency_histograms_svg,
    residuals_svg,
    rmse_histogram_svg,
    status_bars_svg,
    timeline_svg,
    value_histogram_svg,
    workspace_svg,
)
from pipeline.split.groups import factorize

# (id, heading) in page order; "calibration" appears only when a calibration is given.
SECTIONS: tuple[tuple[str, str], ...] = (
    ("verdict", "Verdict"),
    ("inventory", "Inventory"),
    ("status-counts", "Status counts"),
    ("timeline", "Status and RMSE over time"),
    ("trajectories", "Trajectories"),
    ("dwells", "Dwells (averaged samples)"),
    ("rmse", "RMSE and the gate"),
    ("residuals", "Camera minus FK residuals"),
    ("workspace", "Workspace coverage and splits"),
    ("joints", "Joint ranges"),
    ("sync", "Sync latency"),
    ("detection", "LED detection"),
    ("online", "Online vs offline LED position"),
    ("contact-sheet", "Contact sheet"),
    ("calibration", "Calibration"),
    ("model", "Model metrics"),
    ("problems", "Problems"),
)
TITLES = dict(SECTIONS)
MAX_TIMELINES = 24  # recordings drawn on their own time line; the rest are listed in the trajectory table


def section(ident: str, blocks: list[Block]) -> Section:
    return Section(ident, TITLES[ident], blocks)


# ----------------------------------------------------------------------------------------------------------
# inventory


def camera_source(ctx: Context, name: str) -> str | None:
    """Where a recording's camera pose came from: tf_static, params or calibrated (None: not said)."""
    return camera_sources(ctx.summary, [name])[name]


def _rate_text(topic: Topic) -> str:
    rate = num(topic.median_rate_hz)
    if rate is not None:
        return f"{rate:.2f}"
    count = num(topic.count) or 0
    return "not measured (not read)" if count >= 2 else "single message"


def inventory(ctx: Context) -> Section:
    if not ctx.recordings:
        return section("inventory", [na("Recordings")])
    rows = []
    details = []
    from_params = []
    for name in ctx.recordings:
        entry = ctx.summary_recording(name)
        inv = entry.inventory or Inventory()
        ok = entry.ok
        state = "read" if ok is True else ("FAILED" if ok is False else NA)
        size = num(inv.size_bytes)
        source = camera_source(ctx, name)
        if source == "params":
            from_params.append(name)
        rows.append(
            Row(
                [
                    Cell(name),
                    Cell(str(entry.format or NA)),
                    Cell(state, css="bad" if ok is False else ""),
                    Cell(fmt(inv.duration_s, ".1f")),
                    Cell(NA if size is None else f"{size / 1e6:.1f}"),
                    Cell(str(ctx.counts.total(name))),
                    Cell(source or NA, css="bad" if source == "params" else ""),
                    Cell(str(entry.path or NA), code=True),
                ]
            )
        )
        topics = inv.topics
        if topics:
            topic_rows = [
                [
                    Cell(str(t.name or NA), code=True),
                    Cell(str(t.type or NA), code=True),
                    fmt_int(t.count),
                    Cell(_rate_text(t), numeric=True),
                ]
                for t in topics
            ]
            body: Block = tbl(table(["topic", "type", "messages", "median rate (Hz)"], topic_rows))
        else:
            body = na("Topics")
        details.append(Block("details", text=f"Topics of {name}", items=(body,), open=len(ctx.recordings) <= 3))
    headers = ["recording", "format", "state", "duration (s)", "size (MB)", "frames", "camera pose", "path"]
    overview = Table(cells(headers), rows, "inventory-table")
    blocks = [tbl(overview), *details]
    return section("inventory", blocks)


# ----------------------------------------------------------------------------------------------------------
# status counts


def status_counts(ctx: Context) -> Section:
    if not len(ctx.samples) or "status" not in ctx.samples:
        return section("status-counts", [na("Frame status counts (samples are empty)")])
    counts = ctx.counts
    labels = ["all recordings", *counts.index]
    matrix = np.vstack([counts.matrix.sum(axis=0, keepdims=True), counts.matrix]).astype(float)
    totals = matrix.sum(axis=1)
    shares = np.divide(matrix, totals[:, None], out=np.zeros_like(matrix), where=totals[:, None] > 0)
    figure = ctx.figure(status_bars_svg(shares, labels, ctx.statuses, totals), "frame status share per recording")
    accepted_col = ctx.statuses.index("accepted")
    headers = [
        Cell("recording"),
        *(Cell(s, chip=status_class(s)) for s in ctx.statuses),
        Cell("total"),
        Cell("accepted"),
    ]
    rows = []
    for label, row, total in zip(labels, matrix, totals, strict=True):
        is_total = label == "all recordings"
        rows.append(
            Row(
                [
                    Cell(label),
                    *(
                        Cell(str(int(v)), numeric=True, attrs={"data-status": s})
                        for s, v in zip(ctx.statuses, row, strict=True)
                    ),
                    Cell(str(int(total)), numeric=True, attrs={"data-status": "total"}),
                    Cell(pct(row[accepted_col], total), numeric=True),
                ],
                css="total" if is_total else "",
                attrs={} if is_total else {"data-recording": label},
            )
        )
    return section("status-counts", [fig(figure), tbl(Table(headers, rows, "status-table"))])


# ----------------------------------------------------------------------------------------------------------
# where and when: time lines, trajectories


def _split_param(ctx: Context, key: str, default: float) -> float:
    value = num(ctx.summary.param("split", key))
    return default if value is None else value


def frame_speed(ctx: Context) -> np.ndarray:
    """Fastest joint's speed (rad/s) per frame, by a centred difference over +-window frames of its recording
    in stamp order (NaN where joints or stamps are missing)."""
    n = len(ctx.samples)
    out = np.full(n, np.nan)
    present = [j for j in JOINT_COLUMNS if j in ctx.samples.columns]
    stamps = column(ctx.samples, "stamp_ns")
    if len(present) != len(JOINT_COLUMNS) or stamps is None or not n:
        return out
    q = np.column_stack([column(ctx.samples, j) for j in JOINT_COLUMNS])
    window = max(1, int(_split_param(ctx, "velocity_window_frames", 2)))
    for name in dict.fromkeys(ctx.rec.tolist()):
        rows = np.flatnonzero(ctx.rec == name)
        rows = rows[np.isfinite(q[rows]).all(axis=1) & np.isfinite(stamps[rows])]
        if rows.size < 2:
            continue
        rows = rows[np.argsort(stamps[rows], kind="stable")]
        t = stamps[rows] * 1e-9
        idx = np.arange(rows.size)
        lo, hi = np.maximum(idx - window, 0), np.minimum(idx + window, rows.size - 1)
        dt = t[hi] - t[lo]
        dq = np.abs(q[rows][hi] - q[rows][lo]).max(axis=1)
        out[rows] = np.where(dt > 0, dq / np.where(dt > 0, dt, 1.0), 0.0)
    return out


def trajectory_frame(ctx: Context) -> Frame | None:
    """One row per (recording, trajectory): short label, hash, kind (dwell/move), start, frames, accepted share,
    median RMSE, split. Kind: the median fastest-joint speed of its frames against split.dwell_velocity_rad_s."""
    groups = ctx.trajectory_groups()
    if groups is None or not len(ctx.samples) or not groups.starts.size:
        return None
    threshold = _split_param(ctx, "dwell_velocity_rad_s", 0.05)
    rows = groups.rows
    rmse = column(ctx.samples, "rmse")
    rmse_mm = rmse[rows] * 1000.0 if rmse is not None else np.full(rows.size, np.nan)
    t = ctx.time_s()[rows]
    speed = frame_speed(ctx)[rows]
    accepted = (ctx.status == "accepted")[rows]
    split = (
        np.asarray(ctx.samples["split"], dtype=object)[rows]
        if "split" in ctx.samples.columns
        else np.full(rows.size, None, dtype=object)
    )
    starts, ends = groups.starts, groups.ends
    t_missing = np.isnan(t)
    start_s = np.fmin.reduceat(np.where(t_missing, np.inf, t), starts)
    end_s = np.fmax.reduceat(np.where(t_missing, -np.inf, t), starts)
    no_time = np.isinf(start_s)
    start_s[no_time], end_s[no_time] = np.nan, np.nan
    group = np.repeat(np.arange(starts.size), ends - starts)
    medians = _group_medians(speed, group, starts.size)
    splits = _group_names(split, group, starts.size)
    labels = ctx.trajectory_labels()
    out = Frame(
        {
            "rec": groups.rec,
            "tid": groups.tid,
            "start_s": start_s,
            "end_s": end_s,
            "frames": ends - starts,
            "accepted": np.add.reduceat(accepted.astype(np.int64), starts),
            "rmse_median_mm": _group_medians(rmse_mm, group, starts.size),
            "speed": medians,
            "split": splits,
            "kind": np.where(np.isnan(medians), "n/a", np.where(medians < threshold, "dwell", "move")),
            "label": objects(
                [labels.get((r, int(i)), "?") for r, i in zip(groups.rec.tolist(), groups.tid.tolist(), strict=True)]
            ),
        },
        length=starts.size,
    )
    rec_rank = np.unique(np.asarray(out["rec"], dtype=object), return_inverse=True)[1].reshape(-1)
    return out.take(np.lexsort((out["tid"], out["start_s"], rec_rank)))


def _records(frame: Frame) -> list[SimpleNamespace]:
    """A frame's rows as records (attribute per column, Python scalars), in order."""
    names = frame.columns
    values = [np.asarray(frame[k]).tolist() for k in names]
    return [SimpleNamespace(**dict(zip(names, row, strict=True))) for row in zip(*values, strict=True)]


def _group_medians(values: np.ndarray, group: np.ndarray, groups: int) -> np.ndarray:
    """Median of the finite ``values`` of each group (NaN for a group without any), as np.median computes it,
    from one sort instead of a call per group."""
    finite = np.isfinite(values)
    v, g = values[finite], group[finite]
    order = np.lexsort((v, g))
    v = v[order]
    counts = np.bincount(g, minlength=groups)
    first = np.r_[0, np.cumsum(counts)[:-1]]
    out = np.full(groups, np.nan)
    has = counts > 0
    lo, hi = first[has] + (counts[has] - 1) // 2, first[has] + counts[has] // 2
    out[has] = (v[lo] + v[hi]) / 2.0
    return out


def _group_names(values: np.ndarray, group: np.ndarray, groups: int) -> list[str]:
    """Per group, its distinct non-empty text values sorted and joined with ", " ("" when none)."""
    text = np.array([v if isinstance(v, str) else "" for v in values.tolist()], dtype=object)
    codes, names = factorize(text, sort=True)
    pairs = np.unique(group.astype(np.int64) * (len(names) + 1) + codes) if group.size else np.zeros(0, np.int64)
    out: list[list[str]] = [[] for _ in range(groups)]
    for g, c in zip((pairs // (len(names) + 1)).tolist(), (pairs % (len(names) + 1)).tolist(), strict=True):
        if names[c]:
            out[g].append(str(names[c]))
    return [", ".join(sorted(v)) for v in out]


def timeline(ctx: Context, trajectories: Frame | None) -> Section:
    t = ctx.time_s()
    if not len(ctx.samples) or not np.isfinite(t).any():
        return section("timeline", [na("Frame stamps (stamp_ns)")])
    rmse = column(ctx.samples, "rmse")
    rmse_mm = rmse * 1000.0 if rmse is not None else np.full(len(ctx.samples), np.nan)
    dwell = np.zeros(len(ctx.samples), dtype=bool)
    groups = ctx.trajectory_groups()
    if trajectories is not None and groups is not None:
        keys = zip(trajectories["rec"], trajectories["tid"], trajectories["kind"], strict=True)
        kinds = {(r, int(i)): k for r, i, k in keys}
        for g, key in enumerate(zip(groups.rec.tolist(), groups.tid.tolist(), strict=True)):
            if kinds.get(key) == "dwell":
                dwell[groups.rows[groups.starts[g] : groups.ends[g]]] = True
    blocks = [
        p(
            "Per recording, the status of each frame (strip) above its RMSE between FK and camera (dots, coloured "
            "by status; dashed: the gate). Grey stretches are trajectories where the arm dwells, white ones where "
            "it moves: rejections that cluster in moves point at timing (camera time offset), ones that persist "
            "in dwells at geometry (calibration)."
        )
    ]
    names = ctx.recordings_with_frames
    for name in names[:MAX_TIMELINES]:
        rows = np.flatnonzero((ctx.rec == name) & np.isfinite(t))
        rows = rows[np.argsort(t[rows], kind="stable")]
        svg = timeline_svg(t[rows], ctx.status[rows], rmse_mm[rows], dwell[rows], ctx.gate_mm, name)
        blocks.append(fig(ctx.figure(svg, f"status and RMSE over time: {name}")))
    if len(names) > MAX_TIMELINES:
        blocks.append(p(f"{len(names) - MAX_TIMELINES} more recordings are not drawn; see the trajectory table."))
    return section("timeline", blocks)


def trajectories_section(ctx: Context, trajectories: Frame | None) -> Section:
    if trajectories is None:
        return section("trajectories", [na("Trajectories (trajectory_id)")])
    rows = []
    for r in _records(trajectories):
        share = r.accepted / r.frames if r.frames else 0.0
        rows.append(
            Row(
                [
                    Cell(f"{r.rec}:{r.label}"),
                    Cell(str(int(r.tid)), code=True, numeric=False),
                    Cell(r.kind),
                    Cell(f"{r.start_s:.1f}–{r.end_s:.1f}", numeric=True),
                    Cell(str(int(r.frames))),
                    Cell(f"{100 * share:.0f} %", css="bad" if low_accepted_share(r.accepted, r.frames, ctx.qa) else ""),
                    Cell(fmt(r.rmse_median_mm, ".1f")),
                    Cell(r.split or "—", chip=f"sp-{r.split}" if r.split in SPLITS else ""),
                ],
                attrs={"data-trajectory": str(int(r.tid))},
            )
        )
    headers = ["trajectory", "stable id (trajectory_id)", "kind", "time (s)", "frames", "accepted", "median RMSE (mm)"]
    t = Table(cells([*headers, "split"]), rows, "trajectory-table")
    note = p(
        "Short ids (recording:T01, T02, ... in time order) are local to this report; the stable id is the "
        "trajectory_id column of samples.parquet. Kind: the median fastest-joint speed of the trajectory's frames "
        "against split.dwell_velocity_rad_s. Accepted shares below qa.min_accepted_share are red."
    )
    body: list[Block] = [note]
    if len(rows) > 40:
        body.append(Block("details", text=f"All {len(rows)} trajectories", items=(tbl(t),)))
    else:
        body.append(tbl(t))
    return section("trajectories", body)


def dwells_section(ctx: Context, dwells: Frame | None) -> Section:
    """dwells.parquet in short: per recording, how many dwells, how many frames each averages, their spread."""
    if dwells is None:
        return section("dwells", [na("Dwells (dwells.parquet)")])
    note = p(
        "One averaged sample per dwell trajectory (dwells.parquet): its accepted frames within dwells.outlier_sigmas "
        "robust sigmas of its median camera position, averaged. Spread: sqrt((std_x² + std_y² + std_z²) / 3) of "
        "the camera-derived position, one frame's scatter about the dwell's mean; the averaged position's own "
        "error is about spread / sqrt(frames used). ok: at least dwells.min_frames frames used and spread within "
        "dwells.max_spread_m."
    )
    if not len(dwells):
        return section("dwells", [note, p("No dwell trajectory in these recordings.")])
    rows = []
    status = np.asarray(dwells["status"], dtype=object)
    used = np.asarray(dwells["frames_used"], dtype=np.int64)
    spread_mm = numeric(dwells["spread_m"]) * 1000.0
    rec = np.asarray([str(r) for r in np.asarray(dwells["recording"], dtype=object).tolist()], dtype=object)
    names = sorted(set(rec.tolist()))
    for name in [*names, None] if len(names) > 1 else names:
        mine = rec == name if name is not None else np.ones(len(rec), dtype=bool)
        ok = mine & (status == "ok")
        _, _, _, largest = quantiles(spread_mm[ok])
        frames = used[ok]
        rows.append(
            [
                name if name is not None else "all",
                str(int(mine.sum())),
                str(int(ok.sum())),
                str(int((mine & (status == "too_few_frames")).sum())),
                str(int((mine & (status == "spread_above_gate")).sum())),
                f"{int(np.median(frames))} ({int(frames.min())}–{int(frames.max())})" if frames.size else NA,
                fmt(float(np.median(spread_mm[ok])) if ok.any() else None, ".3f"),
                fmt(largest, ".3f"),
            ]
        )
    headers = [
        "recording",
        "dwells",
        "ok",
        "too few frames",
        "spread above gate",
        "frames used per ok dwell, median (range)",
        "spread, median (mm)",
        "spread, max (mm)",
    ]
    return section("dwells", [note, tbl(table(headers, rows, "dwells-table"))])


# ----------------------------------------------------------------------------------------------------------
# RMSE, residuals


def rmse_section(ctx: Context) -> Section:
    rmse = column(ctx.samples, "rmse")
    gate_text = f"gate allow_rmse = {ctx.gate_mm:.3g} mm" if ctx.gate_mm is not None else "gate: not available"
    if rmse is None or not np.isfinite(rmse).any():
        return section("rmse", [p(gate_text + "."), na("RMSE values")])
    rmse_mm = rmse * 1000.0
    finite = np.isfinite(rmse_mm)
    by_status = {s: rmse_mm[finite & (ctx.status == s)] for s in ctx.statuses}
    by_status = {s: v for s, v in by_status.items() if v.size}
    figure = ctx.figure(rmse_histogram_svg(by_status, ctx.gate_mm), "RMSE histogram with the gate")
    margin_mm = ctx.qa.gate_margin_m * 1000.0
    gated = finite & np.isin(ctx.status, RESIDUAL_STATUSES)
    rows = []
    for name in ctx.recordings_with_frames:
        mine = finite & (ctx.rec == name)
        values = rmse_mm[mine]
        n, median, p95, largest = quantiles(values)
        above = int(np.count_nonzero(values > ctx.gate_mm)) if ctx.gate_mm is not None else None
        near = None
        if ctx.gate_mm is not None:
            g = rmse_mm[gated & (ctx.rec == name)]
            near = int(np.count_nonzero((g > ctx.gate_mm) & (g <= ctx.gate_mm + margin_mm)))
        rows.append(
            [
                name,
                str(n),
                fmt(median, ".2f"),
                fmt(p95, ".2f"),
                fmt(largest, ".1f"),
                NA if above is None else f"{above} ({pct(above, n)})",
                NA if near is None else f"{near} ({pct(near, n)})",
            ]
        )
    headers = [
        "recording",
        "frames with RMSE",
        "median (mm)",
        "p95 (mm)",
        "max (mm)",
        "above gate",
        f"just above (≤ +{margin_mm:g} mm)",
    ]
    note = p(
        "RMSE = sqrt((dx² + dy² + dz²) / 3) between the FK and the camera-derived LED position, for frames that "
        f"reached the gate; {gate_text} (dashed line). Just above: frames that passed every other check with "
        f"the gate < RMSE <= gate + qa.gate_margin_m."
    )
    return section("rmse", [note, fig(figure), tbl(table(headers, rows, "rmse-table"))])


def residuals(ctx: Context) -> Section:
    names = [f"{k}_{a}" for k in ("depth_3D", "end_effector") for a in "xyz"]
    cols = [column(ctx.samples, n) for n in names]
    if any(c is None for c in cols) or not len(ctx.samples):
        return section("residuals", [na("Camera and FK positions (depth_3D_*, end_effector_*)")])
    camera, fk = np.column_stack(cols[:3]), np.column_stack(cols[3:])
    residual_mm = (camera - fk) * 1000.0
    use = np.isin(ctx.status, RESIDUAL_STATUSES) & np.isfinite(residual_mm).all(axis=1)
    if not use.any():
        return section("residuals", [na("Frames with both positions (accepted or rmse_above_gate)")])
    qa = ctx.qa
    t = ctx.time_s()
    rows = []
    pooled_flags = [False, False, False]
    for name in [*ctx.recordings_with_frames, None]:
        mine = use & (ctx.rec == name) if name is not None else use
        if not mine.any():
            continue
        cells_ = [Cell(name or "all recordings")]
        n = int(np.count_nonzero(mine))
        for k in range(3):
            _, mean, std = residual_stats(residual_mm[mine, k])
            systematic = is_systematic(mean, std, qa)
            if name is None:
                pooled_flags[k] = systematic
            cells_.append(Cell(f"{mean:+.1f} ± {std:.1f}", numeric=True, css="bad" if systematic else ""))
        norm = float(np.linalg.norm(residual_mm[mine].mean(axis=0)))
        cells_ += [Cell(f"{norm:.1f}"), Cell(str(n))]
        diagnosis = "systematic offset: calibrate" if any(c.css == "bad" for c in cells_) else "no systematic offset"
        cells_.append(Cell(diagnosis, css="bad" if diagnosis.startswith("systematic") else "good"))
        rows.append(
            Row(cells_, css="total" if name is None else "", attrs={} if name is None else {"data-recording": name})
        )
    svg = residuals_svg(t[use], residual_mm[use], pooled_flags)
    headers = ["recording", "x (mm)", "y (mm)", "z (mm)", "|mean| (mm)", "frames", "diagnosis"]
    note = p(
        "Camera minus FK (depth_3D_* − end_effector_*, world frame) over frames that reached the gate (accepted "
        "and rmse_above_gate), as mean ± std per axis. Noise scatters around zero; a mean that is large against the "
        "spread is a systematic offset (camera pose, kinematics or a time offset), which calibration removes and a "
        "wider gate only hides."
    )
    return section(
        "residuals",
        [note, tbl(Table(cells(headers), rows, "residual-table")), fig(ctx.figure(svg, "camera minus FK per axis"))],
    )


# ----------------------------------------------------------------------------------------------------------
# workspace and splits


def workspace(ctx: Context) -> Section:
    names = ("end_effector_x", "end_effector_y", "end_effector_z")
    columns = [column(ctx.samples, n) for n in names]
    if any(c is None for c in columns) or not len(ctx.samples):
        return section("workspace", [na("FK positions (end_effector_x/y/z)")])
    xyz = np.column_stack(columns)
    accepted = ctx.status == "accepted"
    split_raw = np.asarray(ctx.samples["split"], dtype=object) if "split" in ctx.samples.columns else None
    split = (
        np.array([s if isinstance(s, str) else None for s in split_raw], dtype=object)
        if split_raw is not None
        else np.full(len(ctx.samples), None, dtype=object)
    )
    finite = np.isfinite(xyz).all(axis=1)
    blocks: list[Block] = [
        p(
            f"Tool (LED) positions from forward kinematics, world frame. {int(np.count_nonzero(~finite))} frames "
            "without FK (no joint state) are not drawn."
        )
    ]
    if finite.any():
        blocks.append(fig(ctx.figure(workspace_svg(xyz, accepted, split), "workspace coverage projections")))
    trajectory = ctx.trajectory_of_rows()
    fractions = ctx.summary.param("split", "fractions")
    rows = []
    total_accepted = int(np.count_nonzero(accepted))
    qa = ctx.qa
    for name in (*SPLITS, None):
        mask = accepted & (split == name) if name else accepted & np.array([s is None for s in split], dtype=bool)
        count = int(np.count_nonzero(mask))
        if name is None and count == 0:
            continue
        n_traj = None
        if trajectory is not None:
            n_traj = int(np.unique(trajectory[mask & (trajectory >= 0)]).size)
        ranges = []
        for k in range(3):
            values = xyz[mask, k]
            values = values[np.isfinite(values)]
            ranges.append(f"{values.min():.3f} … {values.max():.3f}" if values.size else NA)
        wanted = num(fractions.get(name)) if name and isinstance(fractions, Mapping) else None
        weak_frames, weak_traj = (
            weak_split(SplitFigures(name, count, n_traj, wanted), total_accepted, qa) if name else (False, False)
        )
        rows.append(
            Row(
                [
                    Cell(name or "accepted, no split", chip=f"sp-{name}" if name else "sp-none"),
                    Cell(str(count), css="bad" if weak_frames else ""),
                    Cell(pct(count, total_accepted)),
                    Cell(NA if n_traj is None else str(n_traj), css="bad" if weak_traj else ""),
                    Cell(str(len(set(ctx.rec[mask].tolist())))),
                    *(Cell(r, numeric=True) for r in ranges),
                ]
            )
        )
    headers = ["split", "frames", "share", "trajectories", "recordings", "x (m)", "y (m)", "z (m)"]
    blocks.append(tbl(Table(cells(headers), rows, "split-table")))
    return section("workspace", blocks)


# ----------------------------------------------------------------------------------------------------------
# joints


def joints(ctx: Context) -> Section:
    present = [j for j in JOINT_COLUMNS if j in ctx.samples.columns]
    accepted = ctx.status == "accepted"
    if not present or not accepted.any():
        return section("joints", [na("Joint ranges over accepted frames")])
    values_all = np.column_stack([column(ctx.samples, j) for j in present])[accepted]
    rows = []
    constant = []
    for k, name in enumerate(present):
        values = values_all[:, k]
        values = values[np.isfinite(values)]
        if not values.size:
            constant.append(False)
            rows.append([name, NA, NA, NA, NA, Cell("no values", css="bad")])
            continue
        std = float(values.std())
        is_constant = is_constant_joint(std, ctx.qa)
        constant.append(is_constant)
        check = Cell(f"WARNING: (near-)constant, std {std:.2g} rad", css="bad") if is_constant else Cell("OK")
        span = float(values.max() - values.min())
        rows.append(
            [
                name,
                fixed(float(values.min())),
                fixed(float(values.max())),
                f"{span:.4f} ({math.degrees(span):.1f}°)",
                f"{std:.4g}",
                check,
            ]
        )
    figure = ctx.figure(joint_histograms_svg(values_all, present, constant), "joint histograms over accepted frames")
    missing = [j for j in JOINT_COLUMNS if j not in present]
    blocks = [p(f"Over {int(accepted.sum())} accepted frames.")]
    if missing:
        blocks.append(na(f"Columns {', '.join(missing)}"))
    headers = ["joint", "min (rad)", "max (rad)", "range", "std (rad)", "check"]
    blocks += [tbl(table(headers, rows, "joint-table")), fig(figure)]
    return section("joints", blocks)


# ----------------------------------------------------------------------------------------------------------
# sync


def _is_histogram(edges: np.ndarray, counts: np.ndarray) -> bool:
    shaped = edges.ndim == 1 and counts.ndim == 1 and counts.size > 0 and edges.size == counts.size + 1
    return shaped and bool(np.isfinite(edges).all() and np.isfinite(counts).all() and (np.diff(edges) > 0).all())


def _per_stream(value: Any) -> str:
    """A per-stream counter ({stream: n}) or a plain number as one cell: "0", or "color 2 · depth 1"."""
    if isinstance(value, Mapping):
        numbers = {str(k): num(v) for k, v in value.items()}
        if not numbers or any(v is None for v in numbers.values()):
            return NA
        nonzero = [f"{k} {int(v)}" for k, v in sorted(numbers.items()) if v]
        return " · ".join(nonzero) if nonzero else "0"
    return fmt_int(value)


def sync(ctx: Context) -> Section:
    hists: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    counter_rows = []
    latency_rows = []
    for name in ctx.recordings:
        s = ctx.summary_recording(name).sync
        if s is None:
            continue
        gaps = num(s.joint_gaps)
        longest = num(s.longest_joint_gap_s)
        without = num(s.frames_without_joints)
        counter_rows.append(
            [
                name,
                fmt_int(s.depth_paired),
                fmt_int(s.depth_missing),
                fmt_int(gaps),
                fmt(longest, ".2f"),
                fmt_int(without),
                Cell(_per_stream(s.duplicate_stamps), numeric=True),
                Cell(_per_stream(s.backward_stamps), numeric=True),
            ]
        )
        for topic, stats in (s.latency_ms or {}).items():
            latency_rows.append([name, str(topic)] + [fmt(v, ".1f") for v in (stats.median, stats.p95, stats.max)])
            hist = stats.hist or Histogram()
            edges = np.asarray(hist.edges or [], dtype=float)
            counts = np.asarray(hist.counts or [], dtype=float)
            if _is_histogram(edges, counts):
                hists.setdefault(str(topic), {})[name] = (edges, counts)
    if not counter_rows:
        return section("sync", [na("Sync figures (summary has no sync section)")])
    blocks = [p("Latency = log time − header stamp: how late each message reached the recorder.")]
    if hists:
        blocks.append(fig(ctx.figure(latency_histograms_svg(hists), "latency histograms per topic")))
    else:
        blocks.append(na("Latency histograms"))
    if latency_rows:
        blocks.append(tbl(table(["recording", "stream", "median (ms)", "p95 (ms)", "max (ms)"], latency_rows)))
    else:
        blocks.append(na("Latency statistics"))
    headers = [
        "recording",
        "depth paired",
        "depth missing",
        "joint gaps",
        "longest joint gap (s)",
        "frames without joints",
        "duplicate stamps",
        "backward stamps",
    ]
    blocks.append(tbl(table(headers, counter_rows, "sync-table")))
    return section("sync", blocks)


# ----------------------------------------------------------------------------------------------------------
# detection, online


def detection(ctx: Context) -> Section:
    confidence = column(ctx.samples, "led_confidence")
    if confidence is None or not len(ctx.samples):
        return section("detection", [na("Detection confidence (led_confidence)")])
    found = ctx.status != "led_not_found"
    finite = np.isfinite(confidence)
    min_confidence = num(ctx.summary.param("detect", "min_confidence"))
    groups = {"LED found": confidence[finite & found], "led_not_found": confidence[finite & ~found]}
    colours = {"LED found": _STATUS_COLOURS["accepted"], "led_not_found": _STATUS_COLOURS["led_not_found"]}
    blocks: list[Block] = []
    if finite.any():
        svg = value_histogram_svg(
            groups,
            colours,
            "detector confidence",
            marker=min_confidence,
            marker_label=f"min_confidence {min_confidence:g}" if min_confidence is not None else "",
            upper=1.0,
            bins=40,
        )
        blocks.append(fig(ctx.figure(svg, "detection confidence histogram")))
    else:
        blocks.append(na("Confidence values"))
    flags = {
        name: np.asarray(np.asarray(ctx.samples[name], dtype=object) == True, dtype=bool)  # noqa: E712 (None, NaN: no)
        for name in ("led_occluded", "led_jump")
        if name in ctx.samples.columns
    }
    rows = []
    for name in ctx.recordings_with_frames:
        mine = ctx.rec == name
        frames = int(np.count_nonzero(mine))
        hits = int(np.count_nonzero(mine & found))
        _, median, _, _ = quantiles(confidence[mine & found])
        marked = [str(int(np.count_nonzero(mine & flag))) for flag in flags.values()]
        rows.append([name, str(frames), str(hits), pct(hits, frames), fmt(median, ".3f"), *marked])
    labels = {"led_occluded": "marked occluded", "led_jump": "marked jumps"}
    headers = ["recording", "frames", "LED found", "found rate", "median confidence (found)"]
    headers += [labels[n] for n in flags]
    blocks.append(tbl(table(headers, rows, "detection-table")))
    return section("detection", blocks)


def online(ctx: Context) -> Section:
    distance = column(ctx.samples, "online_distance_m")
    if distance is None or not np.isfinite(distance).any():
        return section("online", [na("Online node positions (online_distance_m)")])
    distance_mm = distance * 1000.0
    finite = np.isfinite(distance_mm)
    upper = float(np.percentile(distance_mm[finite], 99.0)) * 1.05
    svg = value_histogram_svg(
        {"frames": distance_mm[finite]},
        {"frames": "#4477AA"},
        "distance offline − online LED position (mm)",
        upper=upper,
        unit="mm",
        bins=40,
    )
    rows = []
    for name in ctx.recordings_with_frames:
        n, median, p95, largest = quantiles(distance_mm[ctx.rec == name])
        rows.append([name, str(n), fmt(median, ".1f"), fmt(p95, ".1f"), fmt(largest, ".1f")])
    note = p(
        "Distance between this pipeline's camera-derived LED position and the online node's "
        "/camera/deprojection_position at the same stamp."
    )
    headers = ["recording", "n", "median (mm)", "p95 (mm)", "max (mm)"]
    return section(
        "online",
        [note, fig(ctx.figure(svg, "online vs offline distance histogram")), tbl(table(headers, rows, "online-table"))],
    )


__all__ = [
    "MAX_TIMELINES",
    "SECTIONS",
    "TITLES",
    "camera_source",
    "detection",
    "dwells_section",
    "frame_speed",
    "inventory",
    "joints",
    "online",
    "residuals",
    "rmse_section",
    "section",
    "status_counts",
    "sync",
    "timeline",
    "trajectories_section",
    "trajectory_frame",
    "workspace",
]
