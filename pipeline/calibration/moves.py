"""Camera moves: a bumped tripod found in the calibrated model's residuals, and one camera pose per segment.

Why: the calibration fits one camera pose to a batch. When the camera is knocked by a few mm or tenths of a
degree between two recordings or inside one, that single pose is wrong for part of the frames by the step, the
fitted arm absorbs some of it, and the gate measures the knock instead of the detection.

Detection (a step, not drift noise) on the calibrated model's 3-D residuals (predicted - measured LED, optical
frame) of every usable frame, recordings in time order (by their first frame):

- *Units.* The settled frames of each dwell (the split's trajectories, the model's LED still); one robust value
  per dwell (the median residual, clipped to ``CLIP_SIGMA`` unit noises). Inside a unit the per-frame noise is the
  depth camera's (~0.1 mm); from one unit to the next the arm's unmodelled pose error changes (the
  simulator's servo wiggle: 0.5-2 mm after calibration), so units are the independent samples.
- *A sharp step inside a dwell.* In each settled dwell (the model's LED still for ``SETTLE_S``) the best
  two-segment split of its frames, scored with the frames' noise: a camera knock while the arm holds still
  is a clean step from one level to another, which nothing else in a dwell makes. It counts when it is far
  out of that noise (``SHARP_T``), at least ``MIN_STEP_M``, and both sides sit at their level within
  ``LEVEL_SIGMA`` frame noises, once the frames off their neighbours' running median (wrong detections) are
  left out (a glitch of a few frames, a drift or a wobble does not). The dwells after
  it are not asked to show the step: with a few seconds after a move the fitted arm absorbs most of it.
- *A jump while the arm moves*: the model's LED is smooth in time, so the fitted arm cannot absorb a jump of
  the residual between two frames, where it absorbs most of a shift of the later dwells. Each side's
  ``MOTION_WINDOW`` frames fitted with a line in time; the jump between the lines at the midpoint over the
  larger side's RMS about its line (scaled by how well the lines know their value there) counts at
  ``MOTION_RATIO`` (``MOTION_RATIO_NOMINAL_ARM`` with the arm held at nominal), or with the arm fitted at
  ``MOTION_RATIO_DOMINANT`` when it is ``MOTION_DOMINANCE`` times the batch's largest other jump (all set from
  the simulator's fixed cameras, where the servos' error bends the residual at the kinks of moves;
  docs/calibration.md), at least ``MOTION_MIN_STEP_M``, unless a jump back comes within ``MOTION_RETURN_S``
  before or after it (a burst of wrong detections). Frames with a second light near the LED are left out.
- *A shift between units* (a knock while the arm moves, or between two recordings): the largest
  ``T = sum over axes (mean_before - mean_after)^2 / sigma_axis^2 * n1 n2 / (n1 + n2)`` over the splits
  between units with ``MIN_UNITS`` on each side, ``sigma`` the units' noise from the robust spread of
  successive differences; it counts above ``calibrate.move_threshold`` (set from the simulator's fixed
  cameras, docs/calibration.md). Weaker than the sharp test: the fitted arm absorbs part of a step.

Moves are found one at a time, up to ``MAX_MOVES`` (a step in a dwell first, then a jump while moving, then a
shift between units); before each further search the frames after the moves found are brought into the first
segment's camera. The time of a step or a jump is midway between the two frames around it; that of a shift
between dwells, midway between them (the start of the next recording across two).

Per-segment extrinsics: each segment's camera pose is registered (robust Gauss-Newton with Cauchy weights at
``f_scale_m`` and a weak prior about the batch's pose) between the calibrated arm's LED in the world and the
LED the camera measured; the measured LEDs of every segment are then expressed in the first segment's camera,
the whole calibration is fitted again (so the arm is not bent by the step), and the segments registered once
more against that arm. The gate takes each frame's camera pose from its segment
(pipeline.stages.gate.apply_calibration).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.calibration.adopt import KINEMATIC_GROUPS
from pipeline.calibration.fit import (
    Calibration,
    RecordingObservations,
    calibrate,
    joints_at_stamps,
)
from pipeline.geometry.robot import Robot
from pipeline.geometry.transforms import (
    FloatArray,
    invert_transform,
    optical2link_transform,
    rpy_from_matrix,
    skew,
    transform_from_xyz_rpy,
)
from pipeline.params import CalibrateParams

log = logging.getLogger(__name__)

MIN_UNITS = 3  # dwells on each side of a shift between dwells, at least
MIN_UNIT_FRAMES = 3  # a dwell with fewer settled usable frames is not a unit
MAX_MOVES = 4  # moves found per batch, at most
SIGMA_FLOOR_M = 0.0002  # the units' noise is taken as at least this (a sub-0.2 mm camera change is not a move)
FRAME_SIGMA_FLOOR_M = 0.0001  # the frames' noise inside a dwell, at least
CLIP_SIGMA = 4.0  # unit values are clipped to the median +- this many unit noises
MIN_SIDE_FRAMES = 4  # settled dwell frames on each side of a split inside a dwell
STILL_STEP_M = 0.0003  # the model's LED moving less than this between frames: the arm dwells
SETTLE_S = 0.3  # a dwell's first frames ring after the move: not used for a split inside it
MIN_STEP_M = 0.0008  # a step inside a dwell smaller than this is no candidate
SHARP_T = 400.0  # a step inside a dwell this far out of the frames' noise (T with the frame noise) ...
OUTLIER_WINDOW = 5  # a dwell's frames off the running median of this many by more than ...
OUTLIER_SIGMA = 5.0  # ... this many frame noises (or OUTLIER_M) are left out of its step test
OUTLIER_M = 0.0005
LEVEL_SIGMA = 3.0  # ... with each side within this many frame noises of its level: a move (the arm holds still)
SHARP_MIN_UNITS = 1  # dwells on each side of a dwell with a sharp step, at least (each segment needs some)
BETWEEN_CANDIDATES = 1  # splits between units tried per search
MOTION_WINDOW = 8  # frames on each side of a jump while the arm moves, each side fitted with a line in time
MOTION_MAX_GAP_S = 0.3  # ... with no gap between its frames longer than this (else no jump is judged there)
MOTION_MAX_JUMP_GAP_S = 0.3  # ... nor between the two sides
MOTION_RATIO = 10.0  # a jump this many times the larger side's RMS about its line (fixed cameras: at most 7.3
# over 48 batches, the arm fitted) ...
MOTION_RATIO_NOMINAL_ARM = 14.0  # ... with the arm held at nominal (its error bends faster: at most 9.4) ...
MOTION_RATIO_DOMINANT = 8.0  # ... or, the arm fitted, this much and ...
MOTION_DOMINANCE = 2.5  # ... this many times the batch's largest other jump (fixed cameras: at most 1.98)
MOTION_MIN_STEP_M = 0.001  # ... and at least this (a fixed camera's jumps at the kinks of moves reach 1.9 mm)
MOTION_OUTLIER_M = 0.005  # a frame this far off its neighbours' running median is left out (the arm moves)
MOTION_RETURN_S = 3.0  # a jump with one back this soon before or after it (wrong detections) is no move ...
MOTION_RETURN_SHARE = 0.5  # ... one back undoing at least this share of it ...
MOTION_RETURN_MIN_M = 0.0015  # ... and this much (a fixed camera's jumps reach 1.9 mm at the kinks of moves)
GN_ITERATIONS = 20
PRIOR_RAD = 0.01  # a segment's pose prior about the batch's calibrated camera: 0.6 degree ...
PRIOR_M = 0.01  # ... and 10 mm (weak against a few hundred frames; holds what the LED's spread cannot show)


# ---------------------------------------------------------------------------------------------- records


@dataclass(frozen=True)
class CameraMove:
    """A step of the camera pose: where it happened and how large it was.

    ``stamp_ns`` is the header stamp of the first frame seen by the new pose, ``time_s`` the move's time after
    the recording's first frame (midway between the last frame before and the first after; 0: before the
    recording), ``shift_mm`` the move's size at the LED (a move inside a dwell: the step the still arm's LED
    made; else the median distance by which the old pose would misplace the LED around the move),
    ``step_mm`` / ``step_deg`` the translation and rotation angle of the new camera_link pose relative to the
    one before (a segment whose LED spans little trades one against the other), ``statistic`` the detection's
    statistic and ``threshold`` its bar, by ``kind``: ``dwell`` (T with the frames' noise against ``SHARP_T``),
    ``motion`` (the jump over the local lines' RMS against the bar it passed) or ``between`` (T with the
    units' noise against ``calibrate.move_threshold``)."""

    recording: str
    stamp_ns: int
    time_s: float
    shift_mm: float
    step_mm: float
    step_deg: float
    statistic: float
    threshold: float
    kind: str = "between"  # how it was found: dwell (a step while the arm held still), motion, between (dwells)


@dataclass(frozen=True)
class CameraSegment:
    """Frames seen by one camera pose: from (``first_recording``, ``first_stamp_ns``) to
    (``last_recording``, ``last_stamp_ns``) in the batch's time order, with its world -> camera_link pose."""

    index: int
    first_recording: str
    first_stamp_ns: int
    last_recording: str
    last_stamp_ns: int
    frames: int
    world_to_camera_link: Mapping[str, list[float]]

    @property
    def camera_link2world(self) -> FloatArray:
        return transform_from_xyz_rpy(self.world_to_camera_link["xyz"], self.world_to_camera_link["rpy"])

    @property
    def optical2world(self) -> FloatArray:
        return self.camera_link2world @ optical2link_transform()


@dataclass(frozen=True)
class CameraMoves:
    """What the move detection found: the moves, the segments between them, and the recordings' time order."""

    moves: tuple[CameraMove, ...]
    segments: tuple[CameraSegment, ...]
    recording_order: tuple[str, ...]
    noise_mm: tuple[float, float, float]  # the units' noise per optical axis (x, y, z)
    units: int

    def segment_index(self, recording: str, stamp_ns: NDArray[np.int64]) -> NDArray[np.int64]:
        """Which segment each frame of ``recording`` (header stamps [N]) belongs to."""
        order = {name: i for i, name in enumerate(self.recording_order)}
        rank = order.get(recording, -1)
        stamps = np.asarray(stamp_ns, dtype=np.int64)
        index = np.zeros(len(stamps), dtype=np.int64)
        for move in self.moves:
            at = order.get(move.recording, -1)
            if rank > at:
                index += 1
            elif rank == at:
                index += (stamps >= move.stamp_ns).astype(np.int64)
        return index

    def for_recording(self, recording: str) -> tuple[tuple[CameraMove, ...], tuple[CameraSegment, ...]]:
        """The moves inside ``recording`` (or at its start) and the segments that see some of its time."""
        order = {name: i for i, name in enumerate(self.recording_order)}
        rank = order.get(recording, -1)
        moves = tuple(m for m in self.moves if m.recording == recording)
        segments = tuple(
            s
            for s in self.segments
            if order.get(s.first_recording, -1) <= rank <= order.get(s.last_recording, -1)
            and not (s.last_recording == recording and s.frames == 0)
        )
        return moves, segments

    def to_dict(self) -> dict[str, Any]:
        return {
            "moves": [dataclasses.asdict(m) for m in self.moves],
            "segments": [
                {**dataclasses.asdict(s), "world_to_camera_link": dict(s.world_to_camera_link)} for s in self.segments
            ],
            "recording_order": list(self.recording_order),
            "noise_mm": list(self.noise_mm),
            "units": self.units,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CameraMoves:
        return cls(
            moves=tuple(CameraMove(**m) for m in data["moves"]),
            segments=tuple(
                CameraSegment(
                    **{k: v for k, v in s.items() if k != "world_to_camera_link"},
                    world_to_camera_link={k: [float(x) for x in v] for k, v in s["world_to_camera_link"].items()},
                )
                for s in data["segments"]
            ),
            recording_order=tuple(str(r) for r in data["recording_order"]),
            noise_mm=tuple(float(v) for v in data["noise_mm"]),  # type: ignore[arg-type]
            units=int(data["units"]),
        )


# ---------------------------------------------------------------------------------------------- detection


@dataclass(frozen=True)
class _Frames:
    """Every usable frame of the batch in time order (recordings by their first frame)."""

    recording: NDArray[np.int64]  # index into names
    stamp_ns: NDArray[np.int64]
    unit: NDArray[np.int64]  # trajectory unit, increasing in time
    observed: FloatArray  # [N, 3] measured LED, optical frame of the recording's initial pose
    names: tuple[str, ...]
    obs_index: NDArray[np.int64]  # which observation (recording) each frame came from
    row: NDArray[np.int64]  # its row in that recording's observation arrays
    two_lights: NDArray[np.bool_]  # a second light was seen near the LED (left out of the jump test)


def _usable_frames(
    observations: Sequence[RecordingObservations],
    params: CalibrateParams,
    two_lights: Mapping[str, NDArray[np.bool_]] | None = None,
) -> _Frames:
    from pipeline.calibration.fit import frame_masks

    usable, _, traj = frame_masks(tuple(observations), params)
    first = [
        int(o.frame_stamp_ns[u][0]) if u.any() else int(np.iinfo(np.int64).max)
        for o, u in zip(observations, usable, strict=True)
    ]
    order = sorted(range(len(observations)), key=lambda r: (first[r], observations[r].recording))
    rec, stamps, units, obs, oidx, rows, twos = [], [], [], [], [], [], []
    next_unit = 0
    for rank, r in enumerate(order):
        o, u = observations[r], usable[r]
        idx = np.flatnonzero(u)
        idx = idx[np.argsort(np.asarray(o.frame_stamp_ns)[idx], kind="stable")]
        t = np.asarray(traj[r])[idx]
        local = np.r_[0, np.cumsum(np.diff(t) != 0)] if len(t) else t  # runs of one trajectory id, in time order
        rec.append(np.full(len(idx), rank))
        stamps.append(np.asarray(o.frame_stamp_ns, dtype=np.int64)[idx])
        units.append(local.astype(np.int64) + next_unit)
        next_unit += int(local.max()) + 1 if len(local) else 0
        obs.append(o.led_optical_m[idx])
        oidx.append(np.full(len(idx), r))
        rows.append(idx)
        two = (two_lights or {}).get(o.recording)
        seen = two is not None and len(two) == len(u)
        twos.append(np.asarray(two, dtype=bool)[idx] if seen else np.zeros(len(idx), dtype=bool))
    cat = np.concatenate
    return _Frames(
        recording=cat(rec).astype(np.int64),
        stamp_ns=cat(stamps),
        unit=cat(units),
        observed=cat(obs),
        names=tuple(observations[r].recording for r in order),
        obs_index=cat(oidx).astype(np.int64),
        row=cat(rows).astype(np.int64),
        two_lights=cat(twos).astype(bool),
    )


def _predicted_world(cal: Calibration, observations: Sequence[RecordingObservations], frames: _Frames) -> FloatArray:
    """The calibrated arm's LED in the world [N, 3] for each frame (joints at stamp - its offset)."""
    from pipeline.geometry.kinematics import tool2world

    out = np.full((len(frames.row), 3), np.nan)
    for r, o in enumerate(observations):
        sel = frames.obs_index == r
        if not sel.any():
            continue
        offset = float(cal.camera_time_offset_s.get(o.recording, 0.0))
        q = joints_at_stamps(np.asarray(o.frame_stamp_ns)[frames.row[sel]], o.joint_stamp_ns, o.joints, offset)
        ok = np.isfinite(q).all(axis=1)
        part = np.full((len(q), 3), np.nan)
        if ok.any():
            part[ok] = tool2world(cal.robot, q[ok])[:, :3, 3]
        out[sel] = part
    return out


def _unit_values(res: FloatArray, unit: NDArray[np.int64]) -> tuple[FloatArray, NDArray[np.int64]]:
    """Per unit with enough frames: the median residual [U, 3] and its unit id [U]."""
    ids, counts = np.unique(unit, return_counts=True)
    keep = ids[counts >= MIN_UNIT_FRAMES]
    values = np.array([np.median(res[unit == k], axis=0) for k in keep]).reshape(-1, 3)
    return values, keep


def robust_noise_m(values: FloatArray, floor_m: float) -> FloatArray:
    """Per axis, the noise of a sequence [N, 3]: 1.4826 MAD of successive differences / sqrt(2), floored (a
    step or two barely change it)."""
    if len(values) < 3:
        return np.full(3, np.inf)
    return _difference_noise(np.diff(values, axis=0), floor_m)


def _difference_noise(d: FloatArray, floor_m: float) -> FloatArray:
    if len(d) < 2:
        return np.full(3, np.inf)
    mad = 1.4826 * np.median(np.abs(d - np.median(d, axis=0)), axis=0) / math.sqrt(2.0)
    return np.maximum(mad, floor_m)


def split_statistic(values: FloatArray, sigma: FloatArray) -> FloatArray:
    """T for a split after each unit k (NaN where a side has fewer than MIN_UNITS units) [U - 1]."""
    n = len(values)
    out = np.full(max(n - 1, 0), np.nan)
    if n < 2 * MIN_UNITS:
        return out
    csum = np.cumsum(values, axis=0)
    total = csum[-1]
    n1 = np.arange(1, n)
    n2 = n - n1
    mean1 = csum[:-1] / n1[:, None]
    mean2 = (total - csum[:-1]) / n2[:, None]
    t = (((mean1 - mean2) / sigma) ** 2).sum(axis=1) * n1 * n2 / n
    ok = (n1 >= MIN_UNITS) & (n2 >= MIN_UNITS)
    out[ok] = t[ok]
    return out


@dataclass(frozen=True)
class _Series:
    """The detection's input: per usable frame its residual, unit and whether it is a settled dwell frame."""

    res: FloatArray  # [N, 3] predicted - measured, calibrated optical frame (m)
    unit: NDArray[np.int64]  # [N] its settled dwell unit (-1: moving, settling, or a dwell with too few frames)
    still: NDArray[np.bool_]  # [N] inside a dwell, past its settling time
    values: FloatArray  # [U, 3] per unit median residual
    sigma_unit: FloatArray  # [3] the units' noise
    sigma_frame: FloatArray  # [3] the frames' noise inside a dwell
    index: NDArray[np.int64]  # [N] frame index into _Frames
    stamp_ns: NDArray[np.int64]  # [N]
    rec: NDArray[np.int64]  # [N] recording rank
    two_lights: NDArray[np.bool_]  # [N] a second light was seen near the LED


@dataclass(frozen=True)
class _Candidate:
    statistic: float
    first: int  # position in the series of the first frame after the move
    unit: int  # the unit it is in (a split inside it) or the first unit after it (a split between units)
    step_m: tuple[float, float, float] | None = None  # a sharp step (residual change, optical frame; m)
    kind: str = "between"  # dwell | motion | between
    dominance: float = math.inf  # a jump: its size over the largest other jump of the batch


def _series(cal: Calibration, observations: Sequence[RecordingObservations], frames: _Frames) -> _Series:
    world = _predicted_world(cal, observations, frames)
    w2o = invert_transform(cal.optical2world)
    res = world @ w2o[:3, :3].T + w2o[:3, 3] - frames.observed  # the fit's residual: predicted - measured
    ok = np.isfinite(res).all(axis=1)
    res, traj, world, stamps = res[ok], frames.unit[ok], world[ok], frames.stamp_ns[ok]
    rec = frames.recording[ok]
    # a settled dwell frame: the model's LED has not moved by STILL_STEP_M from one frame to the next for
    # SETTLE_S (so the ringing after a move is over), in the same trajectory
    step = np.r_[np.inf, np.linalg.norm(np.diff(world, axis=0), axis=1)]
    moving = (step > STILL_STEP_M) | np.r_[True, np.diff(traj) != 0]
    last_moving = np.maximum.accumulate(np.where(moving, stamps, np.iinfo(np.int64).min))
    still = ~moving & (stamps - last_moving >= SETTLE_S * 1e9)
    # the units: settled dwells (the arm's pose error is one per dwell; a move blends two dwells' errors)
    values, ids = _unit_values(res[still], traj[still])
    pos = np.full(len(traj), -1, dtype=np.int64)
    if len(ids):
        where = np.clip(np.searchsorted(ids, traj), 0, len(ids) - 1)
        hit = still & (ids[where] == traj)
        pos[hit] = where[hit]
    sigma_unit = robust_noise_m(values, SIGMA_FLOOR_M)
    if len(values):  # a dwell far off (a burst of wrong detections) counts as CLIP_SIGMA off
        centre = np.median(values, axis=0)
        values = centre + np.clip(values - centre, -CLIP_SIGMA * sigma_unit, CLIP_SIGMA * sigma_unit)
    d = np.diff(res, axis=0)
    same = (np.diff(pos) == 0) & (pos[1:] >= 0)
    sigma_frame = _difference_noise(d[same], FRAME_SIGMA_FLOOR_M)
    two = frames.two_lights[ok]
    return _Series(res, pos, still, values, sigma_unit, sigma_frame, np.flatnonzero(ok), stamps, rec, two)


def _not_outliers(x: FloatArray, sigma_frame: FloatArray, floor_m: float = OUTLIER_M) -> NDArray[np.bool_]:
    """Frames [m, 3] of a dwell within OUTLIER_SIGMA frame noises (or OUTLIER_M) of the running median of
    their OUTLIER_WINDOW neighbours: a wrong detection is off its neighbours, a step's frames are not."""
    from numpy.lib.stride_tricks import sliding_window_view

    half = OUTLIER_WINDOW // 2
    padded = np.pad(x, ((half, half), (0, 0)), mode="reflect")  # an end frame is judged by its neighbours
    med = np.median(sliding_window_view(padded, OUTLIER_WINDOW, axis=0), axis=-1)
    return (np.abs(x - med) <= np.maximum(OUTLIER_SIGMA * sigma_frame, floor_m)).all(axis=1)


def _two_levels(x: FloatArray, j: int, sigma_frame: FloatArray) -> bool:
    """Frames [m, 3] of a dwell sit at one level before frame j and at another from it on, each within the
    frames' noise (a step; not a glitch of a few frames, a drift or a wobble, which leave a side spread out)."""
    for part in (x[:j], x[j:]):
        spread = 1.4826 * np.median(np.abs(part - np.median(part, axis=0)), axis=0)
        if (spread > LEVEL_SIGMA * sigma_frame).any():
            return False
    return True


def _first_after_units(series: _Series, k: int) -> int:
    """The first frame of the new pose for a move between dwell units k and k + 1: midway between them in
    one recording, the start of the next recording otherwise."""
    last = int(np.flatnonzero(series.unit == k)[-1])
    nxt = int(np.flatnonzero(series.unit == k + 1)[0])
    if series.rec[last] != series.rec[nxt]:
        return int(np.flatnonzero(series.rec == series.rec[nxt])[0])
    mid = (int(series.stamp_ns[last]) + int(series.stamp_ns[nxt])) // 2
    return last + 1 + int(np.searchsorted(series.stamp_ns[last + 1 : nxt + 1], mid))


def _candidates(series: _Series) -> list[_Candidate]:
    """The splits worth a refit: the largest step inside a settled dwell (frame noise; a move there is sharp)
    and the largest shift between units (unit noise; a move during a motion or between recordings)."""
    out = []
    values = series.values
    n = len(values)
    t_between = split_statistic(values, series.sigma_unit)
    between = []
    for k in np.argsort(-np.nan_to_num(t_between, nan=-1.0)):  # the largest few, at least 2 units apart
        if not np.isfinite(t_between[k]) or len(between) == BETWEEN_CANDIDATES:
            break
        if all(abs(int(k) - c.unit + 1) >= 2 for c in between):
            between.append(_Candidate(float(t_between[k]), _first_after_units(series, int(k)), int(k) + 1))
    best: _Candidate | None = None
    for k in range(SHARP_MIN_UNITS, n - SHARP_MIN_UNITS):
        rows = np.flatnonzero((series.unit == k) & series.still)
        if len(rows) < 2 * MIN_SIDE_FRAMES:
            continue
        keep = _not_outliers(series.res[rows], series.sigma_frame)  # wrong detections are no step
        rows = rows[keep]
        m = len(rows)
        if m < 2 * MIN_SIDE_FRAMES:
            continue
        x = series.res[rows]
        c = np.cumsum(x, axis=0)
        j = np.arange(MIN_SIDE_FRAMES, m - MIN_SIDE_FRAMES + 1)
        d_in = (c[-1] - c[j - 1]) / (m - j)[:, None] - c[j - 1] / j[:, None]
        t = (d_in**2 / series.sigma_frame**2).sum(axis=1) * j * (m - j) / m
        size = np.linalg.norm(d_in, axis=1)
        t[(size < MIN_STEP_M) | (t < SHARP_T)] = 0.0
        i = int(np.argmax(t))
        better = best is None or t[i] > best.statistic
        if t[i] > 0 and better and _two_levels(x, int(j[i]), series.sigma_frame):
            best = _Candidate(float(t[i]), int(rows[j[i]]), k, tuple(float(v) for v in d_in[i]), "dwell")
    if best is not None:  # a sharp step that persists comes first: its time is exact
        out.append(best)
    jump = _motion_jump(series, bar=MOTION_RATIO_DOMINANT)
    if jump is not None:
        out.append(jump)
    return out + between


def _motion_jump(series: _Series, bar: float = MOTION_RATIO) -> _Candidate | None:
    """The largest jump of the residual between two frames while the arm moves: each side's ``MOTION_WINDOW``
    frames (one recording, no gap over ``MOTION_MAX_GAP_S``) fitted with a line in time, both lines taken to
    the midpoint; the statistic is the jump over the larger side's RMS about its line, scaled by how well the
    two lines know their values there. The largest at or above ``bar`` that no jump back within
    ``MOTION_RETURN_S`` before or after it undoes (a burst of wrong detections), or None; frames off
    their neighbours and frames with a second light near the LED are left out. The fitted arm cannot absorb a
    jump (the model's LED is smooth in time), where the servos' pose error, which changes smoothly over a move,
    bends the residual as much as a knock shifts it between dwells."""
    from numpy.lib.stride_tricks import sliding_window_view

    w = MOTION_WINDOW
    if len(series.stamp_ns) < 2 * w + OUTLIER_WINDOW:
        return None
    # frames off their neighbours' running median (wrong detections) are left out; a jump's frames are not
    kept = np.flatnonzero(_not_outliers(series.res, series.sigma_frame, MOTION_OUTLIER_M) & ~series.two_lights)
    n = len(kept)
    if n < 2 * w:
        return None
    t = (series.stamp_ns[kept] - series.stamp_ns[0]).astype(np.float64) * 1e-9
    res, rec = series.res[kept], series.rec[kept]
    i = np.arange(w, n - w + 1)  # a jump between kept frames i - 1 and i
    tw = sliding_window_view(t, w)  # [n - w + 1, w]: the window starting at each frame
    rw = sliding_window_view(res, w, axis=0)  # [n - w + 1, 3, w]
    recw = sliding_window_view(rec, w)
    mid = 0.5 * (t[i - 1] + t[i])

    def side(start: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        x = tw[start] - mid[:, None]
        y = rw[start]
        dx = x - x.mean(axis=1, keepdims=True)
        ym = y.mean(axis=2)
        # frames sharing one stamp (a damaged recording) span no time: no line, and no jump judged there
        sxx = np.where((dx**2).sum(axis=1) > 0.0, (dx**2).sum(axis=1), np.inf)
        slope = (dx[:, None, :] * (y - ym[:, :, None])).sum(axis=2) / sxx[:, None]
        level = ym - slope * x.mean(axis=1)[:, None]
        rms = np.sqrt(((y - level[:, :, None] - slope[:, :, None] * x[:, None, :]) ** 2).sum(axis=1).mean(axis=1))
        # the variance of the line's value at the midpoint, per unit of noise variance (far from its frames:
        # across a gap, a side's line says less about where the residual was)
        spread = np.where(np.isfinite(sxx), 1.0 / w + x.mean(axis=1) ** 2 / sxx, np.inf)
        return level, rms, spread

    left, rms_left, spread_left = side(i - w)
    right, rms_right, spread_right = side(i)
    ok = (recw[i - w] == rec[i][:, None]).all(axis=1) & (recw[i] == rec[i][:, None]).all(axis=1)
    gaps = sliding_window_view(np.diff(t), w - 1)  # [n - w + 1, w - 1]: the gaps inside each window
    ok &= (gaps[i - w].max(axis=1) <= MOTION_MAX_GAP_S) & (gaps[i].max(axis=1) <= MOTION_MAX_GAP_S)
    ok &= t[i] - t[i - 1] <= MOTION_MAX_JUMP_GAP_S
    jump = right - left
    size = np.linalg.norm(jump, axis=1)
    noise = np.maximum(np.maximum(rms_left, rms_right), FRAME_SIGMA_FLOOR_M)
    ratio = size / (noise * np.sqrt(spread_left + spread_right))
    ratio[~ok | (size < MOTION_MIN_STEP_M)] = 0.0
    # the jump between the two lines at every boundary of one recording, gaps or not: the jumps back
    one_recording = (recw[i - w] == rec[i][:, None]).all(axis=1) & (recw[i] == rec[i][:, None]).all(axis=1)
    position = np.arange(len(i))
    for k in np.argsort(-ratio, kind="stable"):
        if ratio[k] < bar or ratio[k] <= 0.0:
            break
        # a jump the other way within MOTION_RETURN_S before or after it (in the same recording, its windows clear
        # of this one's) undoes it: the detection went onto something else and came back, not a knocked camera
        near = one_recording & (np.abs(mid - mid[k]) <= MOTION_RETURN_S) & (np.abs(position - k) >= w)
        size_k = float(size[k])
        back = -(jump[near] @ jump[k]) / size_k  # each jump's part against this one (m)
        if (back >= max(MOTION_RETURN_SHARE * size_k, MOTION_RETURN_MIN_M)).any():
            continue
        first = int(kept[i[k]])
        others = ok & (np.abs(position - k) >= w)  # how far it stands out of the batch's other jumps
        dominance = size_k / float(size[others].max()) if others.any() and size[others].max() > 0 else np.inf
        step_m = (float(jump[k, 0]), float(jump[k, 1]), float(jump[k, 2]))
        return _Candidate(float(ratio[k]), first, int(series.unit[first]), step_m, "motion", float(dominance))
    return None


# ---------------------------------------------------------------------------------------------- poses


def register_camera(
    world_m: FloatArray,
    optical_m: FloatArray,
    scale_m: float,
    start: FloatArray,
    prior_rad: float = PRIOR_RAD,
    prior_m: float = PRIOR_M,
) -> FloatArray:
    """The optical -> world pose [4, 4] that maps measured optical points [N, 3] onto the model's world points,
    robustly: Gauss-Newton on a small change of ``start`` (rotation vector and translation in the optical
    frame), iteratively re-weighted with Cauchy weights at ``scale_m``, with a weak prior (``prior_rad``,
    ``prior_m``) so a segment whose LED spans little (a few dwells) keeps the rotation it cannot see."""
    start = np.asarray(start, dtype=np.float64)
    p = np.asarray(optical_m, dtype=np.float64)
    q = np.asarray(world_m, dtype=np.float64)
    rot0, t0 = start[:3, :3], start[:3, 3]
    delta = np.zeros(6)
    prior = np.r_[np.full(3, (scale_m / prior_rad) ** 2), np.full(3, (scale_m / prior_m) ** 2)]
    for _ in range(GN_ITERATIONS):
        rot = rot0 @ _rotation(delta[:3])
        moved = p @ rot.T + t0 + rot0 @ delta[3:]
        e = moved - q  # [N, 3], world
        w = 1.0 / (1.0 + (e**2).sum(axis=1) / scale_m**2)
        # d e / d omega = -rot [p]x (right perturbation), d e / d t = rot0
        jw = -np.einsum("ij,njk->nik", rot, skew(p))
        jac = np.concatenate([jw, np.broadcast_to(rot0, (len(p), 3, 3))], axis=2)  # [N, 3, 6]
        jtj = np.einsum("n,nip,niq->pq", w, jac, jac) + np.diag(prior)
        jte = np.einsum("n,nip,ni->p", w, jac, e) + prior * delta
        step = np.linalg.solve(jtj, -jte)
        delta = delta + step
        if np.abs(step).max() < 1e-9:
            break
    out = np.eye(4)
    out[:3, :3] = rot0 @ _rotation(delta[:3])
    out[:3, 3] = t0 + rot0 @ delta[3:]
    return out


def _rotation(omega: FloatArray) -> FloatArray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(omega).as_matrix()


def _step(a_link2world: FloatArray, b_link2world: FloatArray) -> tuple[float, float]:
    """Translation (mm) and rotation angle (deg) of pose b relative to pose a (in camera_link)."""
    rel = invert_transform(a_link2world) @ b_link2world
    cos = float(np.clip((np.trace(rel[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))
    return float(np.linalg.norm(rel[:3, 3]) * 1000.0), math.degrees(math.acos(cos))


def _shift_mm(step_m: tuple[float, float, float] | None, registered_m: FloatArray) -> float:
    """A move's size at the LED: a sharp move's step as the still arm saw it, else the registered poses'
    median displacement of the LED around the move."""
    if step_m is not None:
        return float(np.linalg.norm(step_m) * 1000.0)
    return float(np.median(registered_m) * 1000.0) if len(registered_m) else 0.0


def _pose_dict(t: FloatArray) -> dict[str, list[float]]:
    return {"xyz": [float(v) for v in t[:3, 3]], "rpy": [float(v) for v in rpy_from_matrix(t[:3, :3])]}


# ---------------------------------------------------------------------------------------------- the pass


@dataclass(frozen=True)
class _Found:
    first_frames: tuple[int, ...]  # frame index (into _Frames) of each move's first frame
    statistics: tuple[float, ...]
    steps_m: tuple[tuple[float, float, float] | None, ...]  # a sharp move's step (None: found between dwells)
    kinds: tuple[str, ...]  # how each was found: dwell | motion | between
    bars: tuple[float, ...]  # the bar each one's statistic passed
    sigma: FloatArray
    units: int
    calibration: Calibration  # fitted with one camera per segment (the input when no move)
    poses: tuple[FloatArray, ...]  # each segment's optical -> world pose against that arm


def _refit(
    cal: Calibration,
    observations: Sequence[RecordingObservations],
    frames: _Frames,
    firsts: Sequence[int],
    robot: Robot,
    params: CalibrateParams,
    initial: float | Mapping[str, float],
    steps: Sequence[tuple[float, float, float] | None],
) -> tuple[Calibration, list[FloatArray]]:
    """The calibration fitted again with one camera per segment, and the segments' poses against its arm.

    A segment after a sharp move starts from the step the still arm showed (the residual's jump ``d``: the new
    camera measures ``p - d`` where the old one measured ``p``, so its pose is the old one times a translation
    by ``d``); after a move between dwells, from its pose registered against ``cal``'s arm (which has absorbed
    part of the step). The measured LEDs are brought into the first segment's camera with these, the whole
    calibration fitted again, and every segment registered against that arm."""
    registered = _segment_poses(cal, observations, frames, firsts, params.f_scale_m)
    poses = [cal.optical2world]
    for s, step in enumerate(steps, start=1):
        if step is None:
            poses.append(poses[-1] @ invert_transform(registered[s - 1]) @ registered[s])
        else:
            shift = np.eye(4)
            shift[:3, 3] = step
            poses.append(poses[-1] @ shift)
    refit = calibrate(_corrected(observations, frames, firsts, poses), robot, params, initial_time_offset_s=initial)
    held = [False] + [step is not None for step in steps]
    registered = _segment_poses(
        refit, observations, frames, firsts, params.f_scale_m, starts=poses, base=cal, held=held
    )
    return refit, registered


def _detect(
    cal: Calibration,
    observations: Sequence[RecordingObservations],
    frames: _Frames,
    robot: Robot,
    params: CalibrateParams,
    initial: float | Mapping[str, float],
) -> _Found:
    """Moves one at a time in the residuals, the moves found so far taken out (each segment's pose registered
    against the fitted arm): a sharp step inside a dwell that persists, else the largest shift between units
    above the threshold. With moves, the calibration is fitted again with one camera per segment."""
    threshold = float(params.move_threshold)
    series = _series(cal, observations, frames)
    sigma, units = series.sigma_unit, len(series.values)
    firsts: list[int] = []
    stats: list[float] = []
    steps: list[tuple[float, float, float] | None] = []
    kinds: list[str] = []
    bars: list[float] = []
    for _ in range(MAX_MOVES):
        if firsts:
            poses = _segment_poses(cal, observations, frames, firsts, params.f_scale_m)
            corrected = _corrected(observations, frames, firsts, poses)
            again = dataclasses.replace(_usable_frames(corrected, params), two_lights=frames.two_lights)
            series = _series(cal, corrected, again)
        chosen = None
        # with the arm held at nominal its error changes from one dwell to the next by more than a shift between
        # dwells is measured against (a fixed camera's T reached 40): only steps and jumps are looked for then
        arm_fitted = any(g in params.fit for g in KINEMATIC_GROUPS)
        bar = MOTION_RATIO if arm_fitted else MOTION_RATIO_NOMINAL_ARM
        for cand in _candidates(series):
            if cand.kind == "between" and not arm_fitted:
                continue
            if cand.kind == "dwell":
                passed = cand.statistic >= SHARP_T and bool(series.still[cand.first])
            elif cand.kind == "motion":
                standout = arm_fitted and cand.statistic >= MOTION_RATIO_DOMINANT and cand.dominance >= MOTION_DOMINANCE
                passed = cand.statistic >= bar or standout
            else:
                passed = cand.statistic > threshold
            if passed:
                chosen = cand
                used_bar = {"dwell": SHARP_T, "between": threshold}.get(
                    cand.kind, bar if cand.statistic >= bar else MOTION_RATIO_DOMINANT
                )
                break
        if chosen is None:
            break
        first = int(series.index[chosen.first])
        if first in firsts:
            break
        order = sorted([*firsts, first])
        stats.insert(order.index(first), chosen.statistic)
        steps.insert(order.index(first), chosen.step_m)
        kinds.insert(order.index(first), chosen.kind)
        bars.insert(order.index(first), used_bar)
        firsts = order
        log.debug("camera move at frame %d: T %.1f", first, chosen.statistic)
    if not firsts:
        return _Found((), (), (), (), (), sigma, units, cal, (cal.optical2world,))
    refit, poses = _refit(cal, observations, frames, firsts, robot, params, initial, steps)
    return _Found(
        tuple(firsts), tuple(stats), tuple(steps), tuple(kinds), tuple(bars), sigma, units, refit, tuple(poses)
    )


def largest_statistic(
    observations: Sequence[RecordingObservations], calibration: Calibration, params: CalibrateParams | None = None
) -> tuple[float, FloatArray, int]:
    """The largest between-units statistic T of ``calibration``'s residuals (no threshold: what the threshold
    is set against, bench/camera_moves.py), the units' noise (m, per axis) and the number of units."""
    params = params or CalibrateParams()
    obs = tuple(observations)
    frames = _usable_frames(obs, params)
    series = _series(calibration, obs, frames)
    t = split_statistic(series.values, series.sigma_unit)
    best = float(np.nanmax(t)) if np.isfinite(t).any() else 0.0
    return best, series.sigma_unit, len(series.values)


def largest_motion_statistic(
    observations: Sequence[RecordingObservations], calibration: Calibration, params: CalibrateParams | None = None
) -> float:
    """The largest jump statistic while the arm moves in ``calibration``'s residuals (no bar: what
    ``MOTION_RATIO`` is set against, bench/camera_moves.py); 0 when no jump can be judged."""
    params = params or CalibrateParams()
    obs = tuple(observations)
    series = _series(calibration, obs, _usable_frames(obs, params))
    found = _motion_jump(series, bar=0.0)
    return 0.0 if found is None else found.statistic


def _segment_poses(
    cal: Calibration,
    observations: Sequence[RecordingObservations],
    frames: _Frames,
    firsts: Sequence[int],
    scale_m: float,
    starts: Sequence[FloatArray] | None = None,
    base: Calibration | None = None,
    held: Sequence[bool] | None = None,
) -> list[FloatArray]:
    """Each segment's optical -> world pose, registered against ``cal``'s arm (from ``starts``, poses in the
    frame of ``base``'s camera, re-expressed in ``cal``'s; default: ``cal``'s camera for every segment). A
    ``held`` segment (its move's displacement measured: a step or a jump) is the segment before it as registered,
    moved by the step between their starts: not registered, since against an arm kept nominal each segment's
    pose would take up a different part of the arm's error (a 5 mm knock then reads as a pose step of tens of
    mm and degrees), and the LED's own displacement at the move is the better measurement."""
    world = _predicted_world(cal, observations, frames)
    seg = np.searchsorted(np.asarray(firsts), np.arange(len(frames.row)), side="right")
    poses: list[FloatArray] = []
    unchained: list[FloatArray] = []
    for s in range(len(firsts) + 1):
        sel = (seg == s) & np.isfinite(world).all(axis=1)
        start = cal.optical2world
        if starts is not None:
            ref = base.optical2world if base is not None else starts[0]
            start = cal.optical2world @ invert_transform(ref) @ starts[s]
        unchained.append(start)
        if held is not None and s > 0 and held[s]:
            poses.append(poses[-1] @ invert_transform(unchained[-2]) @ start)
            continue
        # the measured optical points of each recording are in its initial optical frame: all share one here
        # (the first recording's), as the calibration assumes one camera for the batch
        poses.append(register_camera(world[sel], frames.observed[sel], scale_m, start))
    return poses


def _corrected(
    observations: Sequence[RecordingObservations], frames: _Frames, firsts: Sequence[int], poses: Sequence[FloatArray]
) -> tuple[RecordingObservations, ...]:
    """The observations as the first segment's camera would have measured them (every frame of a recording
    after a move in it moved, the unusable ones included)."""
    out = []
    seg_of_frame = np.searchsorted(np.asarray(firsts), np.arange(len(frames.row)), side="right")
    ref_inv = invert_transform(poses[0])
    for r, o in enumerate(observations):
        sel = frames.obs_index == r
        stamps = np.asarray(o.frame_stamp_ns, dtype=np.int64)
        seg = np.zeros(len(stamps), dtype=np.int64)
        if sel.any():  # a frame takes the segment of the last usable frame at or before it (else the first's)
            usable_stamps = frames.stamp_ns[sel]
            k = np.clip(np.searchsorted(usable_stamps, stamps, side="right") - 1, 0, len(usable_stamps) - 1)
            seg = seg_of_frame[np.flatnonzero(sel)[k]]
        o2w0 = np.asarray(o.optical2world, dtype=np.float64)
        w2o0 = invert_transform(o2w0)
        led = np.asarray(o.led_world_m, dtype=np.float64).copy()
        for s in range(1, len(poses)):
            m = o2w0 @ ref_inv @ poses[s] @ w2o0
            pick = seg == s
            led[pick] = led[pick] @ m[:3, :3].T + m[:3, 3]
        out.append(dataclasses.replace(o, led_world_m=led))
    return tuple(out)


def detect_camera_moves(
    observations: Sequence[RecordingObservations],
    robot: Robot,
    calibration: Calibration,
    params: CalibrateParams | None = None,
    *,
    initial_time_offset_s: float | Mapping[str, float] = 0.0,
    two_lights: Mapping[str, NDArray[np.bool_]] | None = None,
) -> tuple[Calibration, CameraMoves | None]:
    """Look for camera moves in ``calibration``'s residuals; with one or more, fit the calibration again with
    one camera pose per segment and return it with the segments (else ``calibration`` and None).
    ``two_lights``: per recording, its frames where a second light was seen near the LED (another arm's LED,
    which the detection may have taken for a while): the jump test leaves them out."""
    params = params or CalibrateParams()
    obs = tuple(observations)
    frames = _usable_frames(obs, params, two_lights)
    threshold = float(params.move_threshold)
    found = _detect(calibration, obs, frames, robot, params, initial_time_offset_s)
    sigma_mm = tuple(float(v) * 1000.0 for v in found.sigma)
    if not found.first_frames:
        log.info(
            "no camera move: %d trajectories, unit noise %s mm, threshold %.1f",
            found.units,
            "/".join(f"{v:.2f}" for v in sigma_mm),
            threshold,
        )
        return calibration, None
    firsts, refit, poses = found.first_frames, found.calibration, found.poses
    # segment 0 is the refit's camera exactly; the others keep their registered pose relative to it
    base = refit.optical2world @ invert_transform(poses[0])
    link = invert_transform(optical2link_transform())
    links = [base @ p @ link for p in poses]
    refit = dataclasses.replace(refit, camera_link2world=links[0])
    moves, segments = [], []
    bounds = [0, *firsts, len(frames.row)]
    world = _predicted_world(refit, obs, frames)
    seg_of = np.searchsorted(np.asarray(firsts), np.arange(len(frames.row)), side="right")
    for s in range(len(links)):
        a, b = bounds[s], bounds[s + 1] - 1
        segments.append(
            CameraSegment(
                index=s,
                first_recording=frames.names[frames.recording[a]],
                first_stamp_ns=int(frames.stamp_ns[a]),
                last_recording=frames.names[frames.recording[b]],
                last_stamp_ns=int(frames.stamp_ns[b]),
                frames=int(b - a + 1),
                world_to_camera_link=_pose_dict(links[s]),
            )
        )
    for n, first in enumerate(firsts):
        rec = int(frames.recording[first])
        prev = first - 1
        same = prev >= 0 and int(frames.recording[prev]) == rec
        rec_first = int(frames.stamp_ns[np.flatnonzero(frames.recording == rec)[0]])
        at_ns = (int(frames.stamp_ns[prev]) + int(frames.stamp_ns[first])) / 2.0 if same else float(rec_first)
        step_mm, step_deg = _step(links[n], links[n + 1])
        around = (seg_of >= n) & (seg_of <= n + 1) & np.isfinite(world).all(axis=1)
        moved = links[n] @ invert_transform(links[n + 1])
        shift = np.linalg.norm(world[around] @ moved[:3, :3].T + moved[:3, 3] - world[around], axis=1)
        moves.append(
            CameraMove(
                recording=frames.names[rec],
                stamp_ns=int(frames.stamp_ns[first]) if same else rec_first,
                time_s=round((at_ns - rec_first) * 1e-9, 6),
                shift_mm=_shift_mm(found.steps_m[n], shift),
                step_mm=step_mm,
                step_deg=step_deg,
                statistic=found.statistics[n],
                threshold=found.bars[n],
                kind=found.kinds[n],
            )
        )
    result = CameraMoves(tuple(moves), tuple(segments), frames.names, sigma_mm, found.units)  # type: ignore[arg-type]
    for m in moves:
        log.info(
            "camera moved in %s at %.2f s (%s): LED shift %.2f mm, pose step %.2f mm / %.3f deg (%.1f > %.1f)",
            m.recording,
            m.kind,
            m.time_s,
            m.shift_mm,
            m.step_mm,
            m.step_deg,
            m.statistic,
            m.threshold,
        )
    return refit, result


__all__ = [
    "CameraMove",
    "CameraMoves",
    "CameraSegment",
    "detect_camera_moves",
    "largest_motion_statistic",
    "largest_statistic",
    "register_camera",
    "robust_noise_m",
    "split_statistic",
]
