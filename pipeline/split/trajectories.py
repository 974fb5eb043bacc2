"""Trajectories and train/val/test splits.

Trajectories: each recording is cut, in stamp order, into runs where the arm dwells (fastest joint slower
than ``split.dwell_velocity_rad_s``) or moves, plus a cut wherever consecutive frames with joint states are
more than ``split.gap_s`` apart. Runs shorter than ``split.min_trajectory_frames`` join the run before them.
A trajectory's id is a 63-bit hash of (recording, stamp of its first frame), so it depends on nothing but
its own recording.

Splits: whole trajectories go to one split, by *systematic sampling with a hashed start* within each
recording. A recording's trajectories are put in a hashed order (optionally grouped by workspace region
first), laid end to end on a circle of circumference 1 with arc lengths proportional to their accepted
frames, the circle is rotated by a hashed phase, and each trajectory takes the split whose arc of
``split.fractions`` holds its midpoint. Consequences:

- stable: a trajectory's split depends only on the seed and its own recording, so adding or removing
  other recordings never moves it (sklearn's GroupShuffleSplit moved 6 of 20 groups when 2 were added);
- close fractions: each recording's frames match the fractions to within about half a trajectory at each
  of the three boundaries, which pure per-trajectory hashing does not give when trajectories are few or
  unequal in size;
- unbiased: the phase is uniform, so every trajectory lands in each split with the split's probability;
- the trade-off: when a recording's *own* trajectories or accepted counts change (re-gated, re-segmented),
  that recording's assignments can shift; ``split.balance_on: all`` weighs trajectories by all their
  frames instead, so re-gating alone never moves anything, at the cost of fractions only close when
  acceptance is uniform.
"""

from __future__ import annotations

import hashlib
import itertools
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import DataError
from pipeline.io.frame import Frame, as_frame, notnull
from pipeline.io.tables import JOINT_COLUMNS, POSE_COLUMNS, SPLITS, to_table, write_table
from pipeline.params import SplitParams
from pipeline.split.groups import factorize, group_mean, unique_in_order

FK_POSITION_COLUMNS = POSE_COLUMNS[:3]
COVERAGE_VOXEL_M = 0.05
_MASK63 = (1 << 63) - 1


def stable_hash63(*parts: object) -> int:
    """A non-negative 63-bit integer from the parts' text (blake2b; the same on every machine and run)."""
    text = "\x1f".join(str(p) for p in parts).encode("utf-8")
    return int.from_bytes(hashlib.blake2b(text, digest_size=8).digest(), "little") & _MASK63


def stable_unit(*parts: object) -> float:
    """A number in [0, 1) from the parts' text, uniform over inputs."""
    return stable_hash63(*parts) / float(1 << 63)


def trajectory_id_from_start(recording: str, start_stamp_ns: int) -> int:
    return stable_hash63("trajectory", recording, int(start_stamp_ns))


# --- trajectories ---------------------------------------------------------------------------------------


def _require_columns(samples: Frame, columns: tuple[str, ...] | list[str], what: str) -> None:
    missing = [c for c in columns if c not in samples.columns]
    if missing:
        raise DataError(f"{what}: samples lack columns {missing}")


def _joint_speed(t_s: np.ndarray, q: np.ndarray, window: int) -> np.ndarray:
    """Fastest joint's speed (rad/s) per frame, by a centred difference over +-window frames."""
    n = len(t_s)
    if n < 2:
        return np.zeros(n)
    idx = np.arange(n)
    lo, hi = np.maximum(idx - window, 0), np.minimum(idx + window, n - 1)
    dt = t_s[hi] - t_s[lo]
    dq = np.abs(q[hi] - q[lo]).max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(dt > 0, dq / np.where(dt > 0, dt, 1.0), 0.0)


def _runs(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start indices and lengths of runs of equal labels."""
    if len(labels) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    starts = np.flatnonzero(np.r_[True, labels[1:] != labels[:-1]])
    lengths = np.diff(np.r_[starts, len(labels)])
    return starts, lengths


def _absorb_short_runs(labels: np.ndarray, min_frames: int) -> np.ndarray:
    """Relabel runs shorter than ``min_frames`` as the run before them (the first as the run after it)."""
    labels = labels.copy()
    starts, lengths = _runs(labels)
    for k, (s, n) in enumerate(zip(starts, lengths, strict=True)):
        if n >= min_frames:
            continue
        if s > 0:
            labels[s : s + n] = labels[s - 1]
        elif k + 1 < len(starts):
            labels[s : s + n] = labels[starts[k + 1]]
    return labels


def _segment_one_recording(
    recording: str, stamp_ns: np.ndarray, q: np.ndarray, params: SplitParams
) -> tuple[np.ndarray, np.ndarray]:
    """trajectory_id and whether the trajectory is a dwell, per frame of one recording (in stamp order)."""
    n = len(stamp_ns)
    valid = np.isfinite(q).all(axis=1)
    segment = np.zeros(n, dtype=np.int64)  # running segment number per frame
    segment_dwells = np.zeros(1, dtype=bool)  # per segment: a dwell run (no frame with joints: none)
    if valid.any():
        vi = np.flatnonzero(valid)
        t_s = (stamp_ns[vi] - stamp_ns[vi[0]]).astype(np.float64) * 1e-9
        block = np.r_[0, np.cumsum(np.diff(t_s) > params.gap_s)]
        moving = np.zeros(len(vi), dtype=bool)
        for b in np.unique(block):
            sel = np.flatnonzero(block == b)
            speed = _joint_speed(t_s[sel], q[vi[sel]], params.velocity_window_frames)
            moving[sel] = speed >= params.dwell_velocity_rad_s
        # one label per (block, dwell/move) run, short runs absorbed within their block
        labels = block * 2 + moving
        for b in np.unique(block):
            sel = np.flatnonzero(block == b)
            labels[sel] = _absorb_short_runs(labels[sel], params.min_trajectory_frames)
        seg_valid = np.r_[0, np.cumsum(labels[1:] != labels[:-1])]
        # frames without joints take the segment before them (the first segment when at the start)
        owner = np.maximum(np.searchsorted(vi, np.arange(n), side="right") - 1, 0)
        segment = seg_valid[owner]
        starts = np.flatnonzero(np.r_[True, seg_valid[1:] != seg_valid[:-1]])
        first_of_segment = vi[starts]
        segment_dwells = labels[starts] % 2 == 0
    else:
        first_of_segment = np.array([0])
    ids = np.array([trajectory_id_from_start(recording, stamp_ns[i]) for i in first_of_segment], dtype=np.int64)
    return ids[segment], segment_dwells[segment]


def segment_trajectories(samples: Frame, params: SplitParams) -> tuple[np.ndarray, np.ndarray]:
    """trajectory_id (int64) and ``dwell`` (bool: the trajectory is a run where the arm dwells) per row.

    The ids are :func:`assign_trajectories`'; rows with NaN joints belong to the trajectory before them and
    share its kind. Both arrays are in ``samples``' row order.
    """
    samples = as_frame(samples)
    _require_columns(samples, ("recording", "stamp_ns", *JOINT_COLUMNS), "segment_trajectories")
    out = np.zeros(len(samples), dtype=np.int64)
    dwell = np.zeros(len(samples), dtype=bool)
    recordings = np.asarray(samples["recording"])
    stamps = np.asarray(samples["stamp_ns"], dtype=np.int64)
    joints = samples.values(JOINT_COLUMNS, np.float64)
    for recording in unique_in_order(recordings):
        rows = np.flatnonzero(recordings == recording)
        order = rows[np.argsort(stamps[rows], kind="stable")]
        out[order], dwell[order] = _segment_one_recording(str(recording), stamps[order], joints[order], params)
    return out, dwell


def assign_trajectories(samples: Frame, params: SplitParams) -> np.ndarray:
    """trajectory_id (int64) per row: dwell/move runs from joint speed, cut at gaps, per recording.

    Rows with NaN joints take the trajectory of the frame with joints before them (or, at the start of a
    recording, the first trajectory). The result is in ``samples``' row order.
    """
    samples = as_frame(samples)
    _require_columns(samples, ("recording", "stamp_ns", *JOINT_COLUMNS), "assign_trajectories")
    return segment_trajectories(samples, params)[0]


# --- splits ---------------------------------------------------------------------------------------------


def _region_keys(positions: np.ndarray, voxel_m: float) -> list[tuple[int, int, int]]:
    """Coarse workspace voxel of each trajectory's mean position ((0, 0, 0) where unknown)."""
    keys = []
    for p in positions:
        if np.isfinite(p).all():
            keys.append(tuple(int(v) for v in np.floor(p / voxel_m)))
        else:
            keys.append((0, 0, 0))
    return keys


def _systematic_assignment(
    weights: np.ndarray, order_keys: list[tuple], phase: float, fractions: dict[str, float]
) -> np.ndarray:
    """Split name per group: groups in key order on a circle, rotated by ``phase``, cut at the fractions."""
    order = sorted(range(len(weights)), key=lambda k: order_keys[k])
    w = weights[order].astype(np.float64)
    total = w.sum()
    mid = (np.cumsum(w) - w / 2) / total if total > 0 else (np.arange(len(w)) + 0.5) / max(len(w), 1)
    u = (phase + mid) % 1.0
    edges = np.cumsum([fractions[s] for s in SPLITS])
    names = np.array(SPLITS, dtype=object)[np.minimum(np.searchsorted(edges, u, side="right"), len(SPLITS) - 1)]
    out = np.empty(len(weights), dtype=object)
    out[order] = names
    return out


def _pair_codes(recording: np.ndarray, trajectory: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group code per row of (recording, trajectory_id), groups sorted by recording then id (as pandas'
    ``groupby(sort=True)``), with each group's recording name and id."""
    rec_code, names = factorize(recording, sort=True)
    tid_code, tids = factorize(trajectory, sort=True)
    key = rec_code.astype(np.int64) * max(len(tids), 1) + tid_code
    code, keys = factorize(key, sort=True)
    return code, np.asarray(names, dtype=object)[keys // max(len(tids), 1)], np.asarray(tids)[keys % max(len(tids), 1)]


def assign_splits(samples: Frame, params: SplitParams, positions: np.ndarray | None = None) -> np.ndarray:
    """'train' / 'val' / 'test' for accepted rows (None elsewhere): whole trajectories, stable, balanced.

    ``positions`` [N, 3] (m): where each row is, for the workspace regions of ``split.stratify``; None: the FK
    label columns. The split stage gives the nominal arm's FK of the joints, which no calibration moves: a
    region taken from the labels changed whenever a new recording changed the batch's calibration, and with it
    the order of the trajectories on the circle, so existing trajectories changed split.

    Uses ``samples.trajectory_id`` when every row has one, else segments with assign_trajectories. Grouping is
    done on numpy codes; the groups' mean positions are pandas' grouped mean to the bit
    (pipeline.split.groups.group_mean), so the regions and the splits are what they were with pandas.
    """
    samples = as_frame(samples)
    _require_columns(samples, ("recording", "stamp_ns", "status"), "assign_splits")
    if "trajectory_id" in samples.columns and notnull(samples["trajectory_id"]).all():
        trajectory = np.asarray(np.ma.getdata(samples["trajectory_id"]), dtype=np.int64)
    else:
        trajectory = assign_trajectories(samples, params)
    accepted = _is(samples["status"], "accepted")
    out = np.full(len(samples), None, dtype=object)
    if not len(samples):
        return out
    weighted = accepted if params.balance_on == "accepted" else np.ones(len(samples), dtype=bool)
    code, group_recording, group_trajectory = _pair_codes(_texts(samples["recording"]), trajectory)
    n_groups = len(group_trajectory)
    weight = np.bincount(code, weights=weighted, minlength=n_groups).astype(np.int64)
    kept = np.bincount(code, weights=accepted, minlength=n_groups) > 0
    has_fk = positions is not None or all(c in samples.columns for c in FK_POSITION_COLUMNS)
    stratified = bool(params.stratify) and has_fk
    if stratified:
        pos = (
            np.asarray(positions, dtype=np.float64)
            if positions is not None
            else samples.values(FK_POSITION_COLUMNS, np.float64)
        )
        pos = np.where(accepted[:, None], pos, np.nan)
        means = group_mean(pos, code, n_groups)
    group_split = np.full(n_groups, None, dtype=object)
    kept_groups = np.flatnonzero(kept)
    kept_recordings = group_recording[kept_groups]
    starts = np.flatnonzero(np.r_[True, kept_recordings[1:] != kept_recordings[:-1]]) if len(kept_groups) else []
    edges = np.r_[starts, len(kept_groups)].astype(np.int64)  # one recording's kept groups per interval
    for lo, hi in itertools.pairwise(edges.tolist()):
        groups = kept_groups[lo:hi]
        recording = str(group_recording[groups[0]])
        hashes = [stable_hash63(params.seed, "order", recording, int(t)) for t in group_trajectory[groups]]
        if stratified:
            regions = _region_keys(means[groups], params.stratify_voxel_m)
            keys = [(*r, h) for r, h in zip(regions, hashes, strict=True)]
        else:
            keys = [(h,) for h in hashes]
        group_split[groups] = _systematic_assignment(
            weight[groups], keys, stable_unit(params.seed, "phase", recording), params.fractions.as_dict()
        )
    out[accepted] = group_split[code[accepted]]
    return out


# --- balance report and files ---------------------------------------------------------------------------


def _voxel_count(pos: np.ndarray, voxel_m: float) -> int:
    """How many ``voxel_m`` voxels the finite positions occupy."""
    pos = pos[np.isfinite(pos).all(axis=1)]
    return len(np.unique(np.floor(pos / voxel_m).astype(np.int64), axis=0)) if len(pos) else 0


def _is(values: np.ndarray, name: str) -> np.ndarray:
    """Rows whose value is ``name`` (False where missing)."""
    return np.asarray(np.asarray(values, dtype=object) == name, dtype=bool)


def _texts(values: np.ndarray) -> np.ndarray:
    """A column's values as strings (an object array)."""
    out = np.empty(len(values), dtype=object)
    out[:] = [str(v) for v in np.asarray(values, dtype=object).tolist()]
    return out


def _split_codes(split: np.ndarray) -> np.ndarray:
    """Index into SPLITS per row, -1 where the row is in no split."""
    codes = np.full(len(split), -1, dtype=np.int64)
    for k, name in enumerate(SPLITS):
        codes[_is(split, name)] = k
    return codes


def split_balance(samples: Frame, voxel_m: float = COVERAGE_VOXEL_M) -> dict[str, Any]:
    """Counts and workspace coverage per split, plus consistency checks.

    Per split: frames, frame_fraction (of all split frames), trajectories, recordings, x/y/z ranges of
    the FK position (m), occupied ``voxel_m`` voxels and their share of all voxels the accepted rows occupy.
    ``trajectories_in_several_splits`` must be 0; ``accepted_without_split`` counts accepted rows left out.
    Trajectories are (recording, trajectory_id) pairs; rows lacking either count in no trajectory.
    """
    samples = as_frame(samples)
    _require_columns(samples, ("recording", "status", "trajectory_id", "split"), "split_balance")
    has_fk = all(c in samples.columns for c in FK_POSITION_COLUMNS)
    split = _split_codes(samples["split"])
    in_split = notnull(samples["split"])
    accepted = _is(samples["status"], "accepted")
    n_split = int(in_split.sum())
    recording = np.asarray(samples["recording"], dtype=object)
    has_recording = notnull(recording)
    rec_code = np.full(len(samples), -1, dtype=np.int64)
    rec_code[has_recording] = factorize(recording[has_recording])[0]
    tid = samples["trajectory_id"]
    keyed = (rec_code >= 0) & notnull(tid)
    pair = np.full(len(samples), -1, dtype=np.int64)
    if keyed.any():
        tid_code = factorize(np.asarray(np.ma.getdata(tid), dtype=np.int64)[keyed])[0]
        pair[keyed] = factorize(rec_code[keyed].astype(np.int64) * (int(tid_code.max()) + 1) + tid_code)[0]
    pos = samples.values(FK_POSITION_COLUMNS, float) if has_fk else np.zeros((len(samples), 0))
    all_voxels = _voxel_count(pos[accepted], voxel_m) if has_fk else 0
    per_split: dict[str, Any] = {}
    for k, name in enumerate(SPLITS):
        rows = split == k
        frames = int(rows.sum())
        entry: dict[str, Any] = {
            "frames": frames,
            "frame_fraction": (frames / n_split) if n_split else 0.0,
            "trajectories": len(unique_in_order(pair[rows & keyed])),
            "recordings": len(unique_in_order(rec_code[rows & (rec_code >= 0)])),
        }
        if has_fk:
            part = pos[rows]
            finite = part[np.isfinite(part).all(axis=1)]
            for i, axis in enumerate("xyz"):
                entry[f"{axis}_range_m"] = (
                    [float(finite[:, i].min()), float(finite[:, i].max())] if len(finite) else None
                )
            voxels = _voxel_count(part, voxel_m)
            entry["voxels_occupied"] = voxels
            entry["voxel_coverage"] = (voxels / all_voxels) if all_voxels else 0.0
        per_split[name] = entry
    labelled = in_split & keyed
    several = 0
    if labelled.any():
        # distinct (trajectory, split) pairs; a trajectory in several splits appears more than once
        label_code = factorize(_texts(np.asarray(samples["split"], dtype=object)[labelled]))[0]
        distinct = unique_in_order(pair[labelled] * (int(label_code.max()) + 1) + label_code) // (
            int(label_code.max()) + 1
        )
        several = int((np.bincount(distinct) > 1).sum())
    return {
        "splits": per_split,
        "voxel_m": voxel_m,
        "voxels_occupied_all": all_voxels,
        "accepted_frames": int(accepted.sum()),
        "accepted_without_split": int((accepted & ~in_split).sum()),
        "trajectories_in_several_splits": several,
    }


def write_splits(samples: Frame, out_dir: str | Path) -> dict[str, Path]:
    """Write ``out_dir/{train,val,test}.parquet`` (schema "samples", rows whose ``split`` is that name).

    ``out_dir`` is the splits folder itself (``DIR/splits``). Each file is written atomically; each is its rows
    converted on their own (the same bytes as those rows of samples.parquet's table: Arrow's filter would need
    ``pyarrow.compute``, 40 ms of a short run's start-up, for what converting the rows costs).
    """
    samples = as_frame(samples)
    _require_columns(samples, ("split",), "write_splits")
    out_dir = Path(out_dir)
    split = _split_codes(samples["split"])
    return {
        name: write_table(to_table(samples.take(split == k), "samples"), out_dir / f"{name}.parquet")
        for k, name in enumerate(SPLITS)
    }


def write_dataset(samples: Frame, out_dir: Path) -> None:
    """samples.parquet and splits/ (CONTRACT), each file atomically, through the samples schema."""
    samples = as_frame(samples)
    write_table(to_table(samples, "samples"), out_dir / "samples.parquet")
    write_splits(samples, out_dir / "splits")
