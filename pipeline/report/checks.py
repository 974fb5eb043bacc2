"""The verdict's checks, apart from the page: :func:`qa_reasons` turns the summary, the figures measured on the
samples (:class:`SampleStats`, from :func:`sample_stats`) and the ``qa:`` thresholds into the reasons the
dataset needs attention, in the order the verdict lists them. That is the only place the verdict is decided:
the consistency findings (summary counts that disagree with samples.parquet, unknown statuses, empty splits,
split labels on the wrong rows, constant joints) are :func:`consistency_reasons` of the same records, not
something a section notes while it renders (pipeline.report.page runs these before any section, and the
sections cannot add a reason). The sections only render; the predicates they colour cells with
(:func:`is_systematic`, :func:`weak_split`, :func:`is_constant_joint`, :func:`low_accepted_share`) are the ones
the checks use.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.io.summary import BatchSummary
from pipeline.io.tables import JOINT_COLUMNS, SPLITS, STATUSES
from pipeline.report.common import column, fmt, fmt_int, num, pct, plural
from pipeline.report.context import RESIDUAL_STATUSES, Context
from pipeline.report.qa import QaParams, Reason


@dataclass(frozen=True)
class SplitFigures:
    name: str
    frames: int  # accepted frames in the split
    trajectories: int | None  # None: samples have no trajectory_id
    wanted: float | None  # split.fractions[name] as the run recorded it


@dataclass(frozen=True)
class SampleStats:
    """What the checks need from samples.parquet, measured once (before any section renders)."""

    recordings: tuple[str, ...] = ()  # summary's and samples' recordings, sorted
    frames: int = 0
    accepted: int = 0
    gated: int = 0  # frames that reached the gate with an RMSE (accepted, rmse_above_gate)
    near_gate: int = 0  # of those, gate < RMSE <= gate + qa.gate_margin_m
    gate_mm: float | None = None
    residuals: dict[str, tuple[tuple[float, float], ...]] = field(default_factory=dict)  # rec -> (mean, std) x, y, z
    splits: tuple[SplitFigures, ...] = ()
    counts: dict[str, dict[str, int]] = field(default_factory=dict)  # recording -> status -> frames (non-zero)
    unknown_statuses: tuple[str, ...] = ()  # status values outside STATUSES, sorted
    accepted_without_split: int = 0  # counted where the splits are (FK positions present), like ``splits``
    rejected_with_split: int = 0
    joint_std: dict[str, float | None] = field(default_factory=dict)  # joint -> std (rad), accepted; None: no values


def is_systematic(mean: float, std: float, qa: QaParams) -> bool:
    """A residual mean large against its spread: an offset calibration removes."""
    return abs(mean) >= qa.offset_min_m * 1000.0 and abs(mean) >= qa.offset_min_ratio * std


def weak_split(split: SplitFigures, total_accepted: int, qa: QaParams) -> tuple[bool, bool]:
    """(too few frames, too few trajectories) for a split that was asked for (its fraction is not 0)."""
    wanted = split.wanted != 0.0
    frames = bool(total_accepted) and split.frames < qa.min_split_frames and wanted
    traj = split.trajectories is not None and bool(total_accepted) and split.trajectories < qa.min_split_trajectories
    return frames, traj and wanted


def low_accepted_share(accepted: int, frames: int, qa: QaParams) -> bool:
    """Fewer of ``frames`` accepted than qa.min_accepted_share asks (never for no frames)."""
    return bool(frames) and accepted / frames < qa.min_accepted_share


def is_constant_joint(std: float, qa: QaParams) -> bool:
    """A joint that (nearly) never moved over the accepted frames: a model cannot learn it."""
    return std < qa.constant_joint_std_rad


def residual_stats(values: np.ndarray) -> tuple[int, float, float]:
    v = values[np.isfinite(values)]
    return (int(v.size), float(v.mean()), float(v.std())) if v.size else (0, float("nan"), float("nan"))


def sample_stats(ctx: Context) -> SampleStats:
    """The figures of :class:`SampleStats` from a report context's samples."""
    status = ctx.status
    accepted = status == "accepted"
    gated = near = 0
    rmse = column(ctx.samples, "rmse")
    if rmse is not None and ctx.gate_mm is not None:
        rmse_mm = rmse * 1000.0
        g = rmse_mm[np.isfinite(rmse_mm) & np.isin(status, RESIDUAL_STATUSES)]
        gated = int(g.size)
        near = int(np.count_nonzero((g > ctx.gate_mm) & (g <= ctx.gate_mm + ctx.qa.gate_margin_m * 1000.0)))
    residuals: dict[str, tuple[tuple[float, float], ...]] = {}
    cols = [column(ctx.samples, f"{k}_{a}") for k in ("depth_3D", "end_effector") for a in "xyz"]
    if all(c is not None for c in cols) and len(ctx.samples):
        residual_mm = (np.column_stack(cols[:3]) - np.column_stack(cols[3:])) * 1000.0
        use = np.isin(status, RESIDUAL_STATUSES) & np.isfinite(residual_mm).all(axis=1)
        for name in ctx.recordings_with_frames:
            mine = use & (ctx.rec == name)
            if mine.any():
                residuals[name] = tuple(residual_stats(residual_mm[mine, k])[1:] for k in range(3))
    counts = {
        str(name): {str(s): int(n) for s, n in row.items() if n}
        for name, row in ((name, ctx.counts.row(name)) for name in ctx.counts.index)
    }
    without, wrong = _split_labels(ctx, accepted)
    return SampleStats(
        recordings=tuple(ctx.recordings),
        frames=len(ctx.samples),
        accepted=int(np.count_nonzero(accepted)),
        gated=gated,
        near_gate=near,
        gate_mm=ctx.gate_mm,
        residuals=residuals,
        splits=_split_figures(ctx, accepted),
        counts=counts,
        unknown_statuses=tuple(s for s in ctx.statuses if s not in STATUSES),
        accepted_without_split=without,
        rejected_with_split=wrong,
        joint_std=_joint_std(ctx, accepted),
    )


def _split_values(ctx) -> np.ndarray:
    raw = np.asarray(ctx.samples["split"], dtype=object) if "split" in ctx.samples.columns else None
    if raw is None:
        return np.full(len(ctx.samples), None, dtype=object)
    return np.array([s if isinstance(s, str) else None for s in raw], dtype=object)


def _has_fk(ctx) -> bool:
    names = ("end_effector_x", "end_effector_y", "end_effector_z")
    return bool(len(ctx.samples)) and all(column(ctx.samples, n) is not None for n in names)


def _split_labels(ctx, accepted: np.ndarray) -> tuple[int, int]:
    """(accepted frames without a split, frames not accepted that carry one), where the splits are checked."""
    if not _has_fk(ctx):
        return 0, 0
    labelled = np.array([s is not None for s in _split_values(ctx)], dtype=bool)
    return int(np.count_nonzero(accepted & ~labelled)), int(np.count_nonzero(~accepted & labelled))


def _joint_std(ctx, accepted: np.ndarray) -> dict[str, float | None]:
    """Each joint column's std over the accepted frames (None: no finite value); empty without accepted frames."""
    out: dict[str, float | None] = {}
    if not accepted.any():
        return out
    for name in JOINT_COLUMNS:
        values = column(ctx.samples, name)
        if values is None:
            continue
        values = values[accepted]
        values = values[np.isfinite(values)]
        out[name] = float(values.std()) if values.size else None
    return out


def _split_figures(ctx, accepted: np.ndarray) -> tuple[SplitFigures, ...]:
    if not _has_fk(ctx):
        return ()  # the workspace section (and its check) needs FK positions
    split = _split_values(ctx)
    trajectory = ctx.trajectory_of_rows()
    fractions = ctx.summary.param("split", "fractions") or {}
    out = []
    for name in SPLITS:
        mask = accepted & (split == name)
        n_traj = None if trajectory is None else int(np.unique(trajectory[mask & (trajectory >= 0)]).size)
        wanted = num(fractions.get(name)) if isinstance(fractions, dict) else None
        out.append(SplitFigures(name, int(np.count_nonzero(mask)), n_traj, wanted))
    return tuple(out)


def camera_sources(summary: BatchSummary | None, names: Sequence[str]) -> dict[str, str | None]:
    """Where each recording's camera pose came from (tf_static, params, calibrated; None: not said)."""
    out: dict[str, str | None] = {}
    for name in names:
        entry = summary.recording(name) if summary is not None else None
        camera, detection = (entry.camera, entry.detection) if entry is not None else (None, None)
        source = (camera.source if camera is not None else None) or (
            detection.camera_transform_source if detection is not None else None
        )
        out[name] = str(source) if source is not None else None
    return out


def qa_reasons(summary: BatchSummary | None, stats: SampleStats, qa: QaParams) -> list[Reason]:
    """Every reason the dataset needs attention (empty: verdict OK), in the verdict's order."""
    names = stats.recordings
    failed = [n for n in names if summary is not None and summary.recording(n).ok is False]
    reasons: list[Reason] = []
    if summary is None:
        reasons.append(
            Reason(
                "qa/summary.json is not available: inventory, sync and reader problems were not checked",
                section="inventory",
            )
        )
    if len(failed) > qa.max_failed_recordings:
        reasons.append(
            Reason(
                f"{len(failed)} of {len(names)} recordings failed: {', '.join(failed)}",
                figure=plural(len(failed), "failed recording"),
                threshold=f"<= {qa.max_failed_recordings} (qa.max_failed_recordings)",
                section="problems",
                advice="see each recording's error",
            )
        )
    if stats.frames and not stats.accepted:
        reasons.append(Reason("no frame was accepted", section="status-counts"))
    if not stats.frames:
        reasons.append(Reason("no frames at all", section="inventory"))
    reported = pipeline_problems(summary, names)
    if reported:
        reasons.append(Reason(f"{plural(reported, 'problem')} reported by the pipeline", section="problems"))
    reasons += calibration_reasons(summary)
    reasons += _threshold_reasons(summary, stats, qa)
    return reasons + consistency_reasons(summary, stats, qa)


def calibration_reasons(summary: BatchSummary | None) -> list[Reason]:
    """One reason per calibration fallback (pipeline.calibration.adopt): what stayed nominal, why, what to do."""
    cal = summary.calibration if summary is not None else None
    lines = cal.get("fallbacks") if isinstance(cal, Mapping) else None
    return [Reason(f"calibration: {line}", section="calibration") for line in lines or () if isinstance(line, str)]


def consistency_reasons(summary: BatchSummary | None, stats: SampleStats, qa: QaParams) -> list[Reason]:
    """What the report finds itself, each a verdict reason (and listed under Problems): unknown statuses,
    summary counts that differ from samples.parquet, empty or mislabelled splits, constant joints."""
    out: list[Reason] = []
    if stats.unknown_statuses:
        unknown = list(stats.unknown_statuses)
        out.append(Reason(f"samples have unknown status values {unknown}", section="status-counts"))
    statuses = [*STATUSES, *stats.unknown_statuses]
    for name in stats.recordings:
        reported = summary.recording(name).counts if summary is not None else None
        if not isinstance(reported, Mapping):
            continue
        actual = stats.counts.get(name, {})
        differ = [
            f"{s} {int(num(reported.get(s)) or 0)} vs {actual.get(s, 0)}"
            for s in statuses
            if int(num(reported.get(s)) or 0) != actual.get(s, 0)
        ]
        if differ:
            text = f"{name}: summary counts differ from samples.parquet ({', '.join(differ)})"
            out.append(Reason(text, section="status-counts"))
    for split in stats.splits:
        if split.frames == 0 and stats.accepted and split.wanted != 0.0:
            out.append(Reason(f"split {split.name} is empty", section="workspace"))
    if stats.accepted_without_split:
        out.append(Reason(f"{stats.accepted_without_split} accepted frames have no split", section="workspace"))
    if stats.rejected_with_split:
        text = f"{stats.rejected_with_split} frames that are not accepted carry a split"
        out.append(Reason(text, section="workspace"))
    for name, std in stats.joint_std.items():
        if std is not None and is_constant_joint(std, qa):
            out.append(
                Reason(
                    f"{name} is (near-)constant over accepted frames: a model cannot learn it and a scaler fitted on "
                    "it divides by almost zero",
                    figure=f"std {std:.2g} rad",
                    threshold=f">= {qa.constant_joint_std_rad:g} rad (qa.constant_joint_std_rad)",
                    section="joints",
                    advice="record motion of this joint",
                )
            )
    return out


def joint_gap_notes(summary: BatchSummary | None, names: Sequence[str]) -> list[Reason]:
    """joint_states gaps per recording, for the Problems list (not verdict reasons: their frames already carry
    no_joint_state, which the accepted share counts)."""
    out: list[Reason] = []
    if summary is None:
        return out
    max_gap = num(summary.param("sync", "max_joint_gap_s"))
    for name in names:
        s = summary.recording(name).sync
        gaps = num(s.joint_gaps) if s is not None else None
        if not gaps:
            continue
        longest = num(s.longest_joint_gap_s)
        too_long = ""
        if max_gap is not None and longest is not None and longest > max_gap:
            too_long = f"; longer than sync.max_joint_gap_s {max_gap:g} s"
        out.append(
            Reason(
                f"{name}: joint_states has {plural(int(gaps), 'gap')} longer than 5x its median period "
                f"(longest {fmt(longest, '.2f')} s{too_long}); {fmt_int(s.frames_without_joints)} frames have no "
                "joint state",
                section="sync",
            )
        )
    return out


def _moved_but_one_pose(summary: BatchSummary, name: str) -> bool:
    """The recording saw more than one camera pose (a camera move) and the gate did not use them."""
    applied = summary.recording(name).calibration_applied
    segments = (applied.camera_segments if applied is not None else None) or ()
    return len(segments) > 1 and not all(bool(s.used) for s in segments)


def pipeline_problems(summary: BatchSummary | None, names: Sequence[str]) -> int:
    """Problem lines the pipeline itself wrote: each recording's, then the batch's."""
    if summary is None:
        return 0
    per_recording = sum(len(summary.recording(n).problems or ()) for n in names)
    return per_recording + len(summary.problems or ())


def _threshold_reasons(summary: BatchSummary | None, stats: SampleStats, qa: QaParams) -> list[Reason]:
    out: list[Reason] = []
    if stats.recordings:
        from_params = [n for n, s in camera_sources(summary, stats.recordings).items() if s == "params"]
        if from_params and not qa.allow_camera_from_params:
            out.append(
                Reason(
                    "camera pose taken from params (camera.world_to_camera_link), not /tf_static: "
                    + ", ".join(from_params),
                    figure=f"{len(from_params)} of {len(stats.recordings)} recordings",
                    threshold="none allowed (qa.allow_camera_from_params: false)",
                    section="inventory",
                    advice="check the camera mounting or calibrate (armpipe calibrate)",
                )
            )
    unused = [n for n in stats.recordings if summary is not None and _moved_but_one_pose(summary, n)]
    if unused:
        out.append(
            Reason(
                "the camera moved during the batch but the gate took one camera pose: " + ", ".join(unused),
                figure=f"{len(unused)} of {len(stats.recordings)} recordings",
                threshold="each camera segment gated with its own pose",
                section="calibration",
                advice="set camera.source: calibrated (the calibration's per-segment poses)",
            )
        )
    if low_accepted_share(stats.accepted, stats.frames, qa):
        out.append(
            Reason(
                "low accepted share",
                figure=f"{pct(stats.accepted, stats.frames)} of {stats.frames} frames accepted",
                threshold=f">= {100 * qa.min_accepted_share:g} % (qa.min_accepted_share)",
                section="status-counts",
                advice="see which status takes the frames, then the time lines and the contact sheet",
            )
        )
    margin_mm = qa.gate_margin_m * 1000.0
    if stats.gate_mm is not None and stats.gated and stats.near_gate / stats.gated > qa.max_near_gate_share:
        share = stats.near_gate / stats.gated
        out.append(
            Reason(
                f"many frames just above the gate ({stats.gate_mm:.3g} < RMSE <= {stats.gate_mm + margin_mm:.3g} mm)",
                figure=f"{stats.near_gate} of {stats.gated} gated frames ({100 * share:.1f} %)",
                threshold=(
                    f"<= {100 * qa.max_near_gate_share:g} % (qa.max_near_gate_share, "
                    f"margin qa.gate_margin_m = {margin_mm:g} mm)"
                ),
                section="rmse",
                advice="the gate cuts through the bulk of the errors: look at the residuals for an offset",
            )
        )
    flagged = []
    for name, axes in stats.residuals.items():
        text = [
            f"{axis} {mean:+.1f} mm ({abs(mean) / max(std, 1e-9):.1f} std)"
            for axis, (mean, std) in zip("xyz", axes, strict=True)
            if is_systematic(mean, std, qa)
        ]
        if text:
            flagged.append(f"{name}: {', '.join(text)}")
    if flagged:
        out.append(
            Reason(
                "systematic offset: calibrate (camera minus FK has a mean large against its spread)",
                figure="; ".join(flagged),
                threshold=(
                    f"|mean| >= {qa.offset_min_m * 1000:g} mm (qa.offset_min_m) and >= {qa.offset_min_ratio:g} std "
                    "(qa.offset_min_ratio)"
                ),
                section="residuals",
                advice="calibrate: keep camera.source and gate.model calibrated (Calibration says what fell back)",
            )
        )
    total_accepted = stats.accepted
    small = [
        f"{s.name}: {plural(s.frames, 'frame')}, {plural(s.trajectories or 0, 'trajectory', 'trajectories')}"
        for s in stats.splits
        if any(weak_split(s, total_accepted, qa))
    ]
    if small:
        out.append(
            Reason(
                "splits too small to measure a model on",
                figure="; ".join(small),
                threshold=(
                    f">= {qa.min_split_frames} frames (qa.min_split_frames) and >= {qa.min_split_trajectories} "
                    "trajectories (qa.min_split_trajectories) per split"
                ),
                section="workspace",
                advice="record more trajectories or change split.fractions",
            )
        )
    return out


__all__ = [
    "RESIDUAL_STATUSES",
    "SampleStats",
    "SplitFigures",
    "camera_sources",
    "consistency_reasons",
    "is_constant_joint",
    "is_systematic",
    "joint_gap_notes",
    "low_accepted_share",
    "pipeline_problems",
    "qa_reasons",
    "sample_stats",
    "weak_split",
]
