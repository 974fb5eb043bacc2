"""Dwell averaging: one averaged sample per stationary dwell, ``dwells.parquet``.

Why: the lab's manual practice before armpipe was to hold the arm still, average the camera's LED position
over a second or so, and keep one good sample per pose. One frame's camera-derived position carries the depth
sensor's noise (about a millimetre at the LED) and the detector's; n frames of one still pose average that to
about 1/sqrt(n) of it, while the joints (encoders) are already good per frame. A dwell therefore gives a
measurement of the LED that one frame cannot, and its scatter says how good that measurement is.

What a dwell is: a trajectory of the split's segmentation (pipeline.split.trajectories) where the fastest joint
is slower than ``split.dwell_velocity_rad_s``, so dwells and the split files agree frame for frame, and a
dwell's split is its trajectory's.

Which frames are averaged: the dwell's accepted frames (the dataset's own notion of good), less outliers: a
frame farther from the dwell's per-axis median camera position than ``dwells.outlier_sigmas`` robust sigmas
(1.4826 x the median absolute deviation, at least :data:`OUTLIER_FLOOR_M`) on any axis is left out (a wrong
detection or a depth edge, which the gate may have let through with the nominal arm's wide allow_rmse).

What is kept, per dwell: the mean joints, FK position and camera position, the FK orientation's circular mean,
their sample standard deviations, the frame counts and ``spread_m`` = sqrt((std_x^2 + std_y^2 + std_z^2) / 3) of
the camera position (one frame's scatter, in the gate's RMSE form). ``status``: ``too_few_frames`` (fewer than
``dwells.min_frames`` used), else ``spread_above_gate`` (``spread_m`` above ``dwells.max_spread_m``: the arm or
the LED was not still), else ``ok``.

Measured on the simulator (bench/bench_dwells.py, seeds 11-14: 24 s, 640x480, 0.5 mrad encoder noise before
the 12-bit quantisation): the ok dwells' averaged camera position is 0.055 mm from the true LED (median over
seeds; one accepted frame: 0.120 mm), 2.2x closer (1.5x to 4.6x per session); the averaged joints are 0.076
mrad from the encoder signal (one frame: 0.22 mrad), 2.9x closer. Not the 1/sqrt(n) of independent noise: what
a dwell's frames share stays (a servo's slow wiggle about its reading, the depth's bias at that pixel), and so
does a camera pose or an arm model that is off, which moves every frame of a dwell alike (that is
calibration's, pipeline.calibration); a still encoder without noise reads the same quantised value every frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.io.frame import Frame, as_frame, notnull
from pipeline.io.tables import CAMERA_COLUMNS, JOINT_COLUMNS, empty_frame, load_schema, write_parquet
from pipeline.params import DwellParams, SplitParams
from pipeline.split.groups import group_median
from pipeline.split.trajectories import _pair_codes, _require_columns, _texts, segment_trajectories

DWELLS_FILE = "dwells.parquet"
DWELL_STATUSES = ("too_few_frames", "spread_above_gate", "ok")  # precedence: the first that holds wins
# A robust sigma below this (m) is taken as this: a dwell whose frames agree to the micrometre keeps them all.
OUTLIER_FLOOR_M = 1e-4
# frame_weights' clip: no dwell counts more than 4x or less than 1/4 of the median dwell (per residual)
WEIGHT_RANGE = (0.25, 4.0)
FK_POSITION_COLUMNS = ("end_effector_x", "end_effector_y", "end_effector_z")
FK_ANGLE_COLUMNS = ("end_effector_roll", "end_effector_pitch", "end_effector_yaw")
REQUIRED_COLUMNS = (
    "recording", "stamp_ns", "status", *JOINT_COLUMNS, *FK_POSITION_COLUMNS, *FK_ANGLE_COLUMNS, *CAMERA_COLUMNS
)  # fmt: skip


def _group_median(values: np.ndarray, code: np.ndarray, n_groups: int) -> np.ndarray:
    """Per-group, per-column median of ``values`` [N, K] (NaN for a group without rows)."""
    return group_median(values, code, n_groups)


def _group_mean_std(
    values: np.ndarray, code: np.ndarray, count: np.ndarray, n_groups: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per-group mean and sample std (ddof 1) of ``values`` [N, K]; NaN where a group has too few rows."""
    k = values.shape[1]
    total = np.stack([np.bincount(code, weights=values[:, j], minlength=n_groups) for j in range(k)], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count[:, None] > 0, total / np.maximum(count, 1)[:, None], np.nan)
        dev2 = (values - mean[code]) ** 2
        ss = np.stack([np.bincount(code, weights=dev2[:, j], minlength=n_groups) for j in range(k)], axis=1)
        std = np.where(count[:, None] > 1, np.sqrt(ss / np.maximum(count - 1, 1)[:, None]), np.nan)
    return mean, std


@dataclass(frozen=True)
class _DwellFrames:
    """The frames of a table's dwell trajectories, grouped: which rows, which dwell, which are averaged."""

    rows: np.ndarray  # row positions (in the table) of frames in dwell trajectories
    code: np.ndarray  # dwell index per such row
    recording: np.ndarray  # per dwell
    trajectory: np.ndarray  # per dwell (int64)
    candidate: np.ndarray  # per row: its status is one averaged, with a camera position
    used: np.ndarray  # per row: a candidate within the outlier cut
    camera: np.ndarray  # per row [n, 3]
    n_used: np.ndarray  # per dwell
    camera_mean: np.ndarray  # per dwell [k, 3]
    camera_std: np.ndarray  # per dwell [k, 3]

    @property
    def spread_m(self) -> np.ndarray:
        return np.sqrt((self.camera_std**2).sum(axis=1) / 3.0)


def _dwell_frames(
    samples: Frame, split: SplitParams, params: DwellParams, statuses: tuple[str, ...]
) -> _DwellFrames | None:
    """Group the dwell trajectories' frames and apply the outlier cut (None: no dwell)."""
    if not len(samples):
        return None
    trajectory, dwell = segment_trajectories(samples, split)
    rows = np.flatnonzero(dwell)
    if not len(rows):
        return None
    code, group_recording, group_trajectory = _pair_codes(_texts(samples["recording"])[rows], trajectory[rows])
    n = len(group_trajectory)
    camera = samples.values(CAMERA_COLUMNS, np.float64)[rows]
    candidate = np.isin(np.asarray(samples["status"], dtype=object), np.asarray(statuses, dtype=object))[rows]
    candidate &= np.isfinite(camera).all(axis=1)
    # the outlier cut: per axis, within outlier_sigmas robust sigmas of the dwell's median candidate position
    cand_code = code[candidate]
    median = _group_median(camera[candidate], cand_code, n)
    dev = np.abs(camera - median[code])
    mad = _group_median(dev[candidate], cand_code, n)
    sigma = np.maximum(1.4826 * np.nan_to_num(mad, nan=0.0), OUTLIER_FLOOR_M)
    used = candidate & (dev <= params.outlier_sigmas * sigma[code]).all(axis=1)
    n_used = np.bincount(code[used], minlength=n)
    cam_mean, cam_std = _group_mean_std(camera[used], code[used], n_used, n)
    return _DwellFrames(
        rows, code, group_recording, group_trajectory.astype(np.int64), candidate, used, camera, n_used, cam_mean,
        cam_std,
    )  # fmt: skip


def average_dwells(samples: Frame, split: SplitParams, params: DwellParams) -> Frame:
    """One row per dwell trajectory of ``samples`` (schemas/dwells.yaml), by recording then start stamp.

    ``samples``: samples.parquet's rows (every frame, any status); ``split`` gives the segmentation (the split
    stage's), ``split`` column values (when present) give each dwell its trajectory's split.
    """
    samples = as_frame(samples)
    _require_columns(samples, REQUIRED_COLUMNS, "average_dwells")
    schema = load_schema("dwells")
    grouped = _dwell_frames(samples, split, params, ("accepted",))
    if grouped is None:
        return empty_frame("dwells")
    rows, code, used, n_used = grouped.rows, grouped.code, grouped.used, grouped.n_used
    n = len(grouped.trajectory)
    stamps = np.asarray(samples["stamp_ns"], np.int64)[rows]
    start = np.full(n, np.iinfo(np.int64).max)
    end = np.full(n, np.iinfo(np.int64).min)
    np.minimum.at(start, code, stamps)
    np.maximum.at(end, code, stamps)
    ucode = code[used]
    out: dict[str, object] = {
        "recording": grouped.recording,
        "trajectory_id": grouped.trajectory,
        "start_stamp_ns": start,
        "end_stamp_ns": end,
        "frames": np.bincount(code, minlength=n).astype(np.int32),
        "frames_accepted": np.bincount(code, weights=grouped.candidate, minlength=n).astype(np.int32),
        "frames_used": n_used.astype(np.int32),
    }
    joints_mean, joints_std = _group_mean_std(samples.values(JOINT_COLUMNS, np.float64)[rows][used], ucode,
                                              n_used, n)  # fmt: skip
    fk_mean, _ = _group_mean_std(samples.values(FK_POSITION_COLUMNS, np.float64)[rows][used], ucode, n_used, n)
    angles = samples.values(FK_ANGLE_COLUMNS, np.float64)[rows][used]
    sin_mean, _ = _group_mean_std(np.sin(angles), ucode, n_used, n)
    cos_mean, _ = _group_mean_std(np.cos(angles), ucode, n_used, n)
    cam_mean, cam_std = grouped.camera_mean, grouped.camera_std
    for j, col in enumerate(JOINT_COLUMNS):
        out[col] = joints_mean[:, j]
        out[f"{col}_std"] = joints_std[:, j]
    for j, col in enumerate(FK_POSITION_COLUMNS):
        out[col] = fk_mean[:, j]
    for j, col in enumerate(FK_ANGLE_COLUMNS):
        out[col] = np.arctan2(sin_mean[:, j], cos_mean[:, j])
    for j, col in enumerate(CAMERA_COLUMNS):
        out[col] = cam_mean[:, j]
        out[f"{col}_std"] = cam_std[:, j]
    spread = grouped.spread_m
    out["spread_m"] = spread
    out["rmse"] = np.sqrt(((fk_mean - cam_mean) ** 2).sum(axis=1) / 3.0)
    status = np.where(
        n_used < params.min_frames,
        "too_few_frames",
        np.where(np.nan_to_num(spread, nan=0.0) > params.max_spread_m, "spread_above_gate", "ok"),
    )
    out["status"] = status.astype(object)
    out["split"] = _group_split(samples, rows, code, n)
    frame = Frame(out, length=n)
    order = np.lexsort((np.asarray(frame["start_stamp_ns"]), np.asarray(frame["recording"]).astype(str)))
    return frame.take(order)[schema.names]


def _group_split(samples: Frame, rows: np.ndarray, code: np.ndarray, n: int) -> np.ndarray:
    """Each dwell's split: its accepted frames' (one per trajectory), None where it has none."""
    out = np.full(n, None, dtype=object)
    if "split" not in samples.columns:
        return out
    split = np.asarray(samples["split"], object)[rows]
    has = notnull(split)
    out[code[has]] = split[has]  # a trajectory has one split: any of its frames' will do
    return out


def frame_weights(samples: Frame, split: SplitParams, params: DwellParams, statuses: tuple[str, ...]) -> np.ndarray:
    """A least-squares weight per row of ``samples`` (calibration's ``dwells.calibrate_weights``): 1 / the spread
    of its dwell, relative to the median dwell's, for the averaged frames of dwells with at least
    ``dwells.min_frames`` of them; 1 for every other frame (moving frames, outliers, short dwells).

    Frames of ``statuses`` with a camera position are the dwell's (calibration passes the statuses it fits). The
    weight multiplies a frame's residual, so a dwell twice as noisy as the median counts a quarter as much in
    the squared cost (inverse-variance weighting); it is clipped to :data:`WEIGHT_RANGE`, because a spread
    measured from a handful of frames is itself uncertain.
    """
    samples = as_frame(samples)
    _require_columns(samples, ("recording", "stamp_ns", "status", *JOINT_COLUMNS, *CAMERA_COLUMNS), "frame_weights")
    weights = np.ones(len(samples))
    grouped = _dwell_frames(samples, split, params, statuses)
    if grouped is None:
        return weights
    spread = grouped.spread_m
    measured = (grouped.n_used >= max(params.min_frames, 2)) & np.isfinite(spread)
    if not measured.any():
        return weights
    reference = float(np.median(spread[measured]))
    per_dwell = np.ones(len(spread))
    per_dwell[measured] = reference / np.maximum(spread[measured], OUTLIER_FLOOR_M * 1e-3)
    per_dwell = np.clip(per_dwell, *WEIGHT_RANGE)
    rows = grouped.used & measured[grouped.code]
    weights[grouped.rows[rows]] = per_dwell[grouped.code[rows]]
    return weights


def write_dwells(
    samples: Frame,
    split: SplitParams,
    params: DwellParams,
    out_dir: str | Path,
    dwells: Frame | None = None,
) -> Path:
    """``out_dir/dwells.parquet`` (schema "dwells") from the split samples, atomically; ``dwells``: their
    :func:`average_dwells`, when the caller has it already (``armpipe run`` gives the report the same rows)."""
    rows = average_dwells(samples, split, params) if dwells is None else dwells
    return write_parquet(rows, Path(out_dir) / DWELLS_FILE, "dwells")


__all__ = [
    "DWELLS_FILE", "DWELL_STATUSES", "REQUIRED_COLUMNS", "WEIGHT_RANGE", "average_dwells", "frame_weights",
    "write_dwells",
]  # fmt: skip
