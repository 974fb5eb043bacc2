"""A run's accepted frames as a LeRobotDataset (LeRobot's on-disk format v3.0), written through LeRobot's own API.

``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize`` write everything as LeRobot does:
meta/info.json (features, fps, totals, paths), meta/stats.json and per-episode stats (min, max, mean, std,
count, quantiles), meta/tasks.parquet, meta/episodes/chunk-000/file-000.parquet, data/chunk-000/file-000.parquet
and the color frames as AV1 video in videos/observation.images.color/chunk-000/file-000.mp4.

Frames: the accepted rows of samples.parquet (the gated dataset), the images re-read from the recordings.
Features per frame (each element's unit ends its name; no unit: a dimensionless number or an index):

| feature | shape | names |
|---|---|---|
| observation.images.color | H, W, 3 | the color frame (video) |
| observation.state | 6 | joint_1_rad .. joint_6_rad |
| observation.ee_pose | 6 | FK pose x_m, y_m, z_m, roll_rad, pitch_rad, yaw_rad, world |
| observation.led_position | 3 | camera-derived LED position x_m, y_m, z_m, world |
| observation.led_pixel | 2 | LED pixel u_px, v_px |
| gate | 2 | rmse_m (FK vs camera positions), led_confidence (detector, 0..1) |
| header_stamp_ns | 2 | color_ns, depth_ns: the recording's header stamps of the color frame and its depth frame |
| source | 3 | stamp_ns (color header stamp), frame_index (in its recording), split_index (0 train, 1 val, 2 test) |

(LeRobot 0.4.4 cannot store shape-(1,) numeric features through add_frame, hence the small vectors.)

Time: LeRobot has no per-frame time of its own: a frame's ``timestamp`` is its index in the episode / fps, the
video is encoded at that constant rate, and ``delta_timestamps`` windows are index offsets (delta * fps). So an
episode must be frames evenly spaced in real time. Episodes are cut (:func:`evenly_timed_runs`) wherever the next
accepted frame is not within half a frame of where that clock puts it: at a rejected or dropped frame, and where
the camera's true rate drifts half a frame from the integer fps. Inside an episode ``timestamp`` then matches
the header stamp (relative to the episode's first frame) within half a frame, and a window of k frames spans
k / fps of real time. The alternative, every frame kept with a validity flag, would hand LeRobot's training
frames with no joints or no position (NaN) that its policies and stats do not know to skip.

Episodes: evenly timed runs of one trajectory (default; ordered train, val, test, so info.json's ``splits``
gives each split's episode range) or of one recording.

Installing LeRobot beside armpipe's CPU torch: see scripts/install_lerobot.sh (lerobot's declared pins would
replace torch, so it is installed with --no-deps).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.exporters._run import (
    ExportError,
    Run,
    RunRecording,
    fps_of,
    iter_frames,
    load_run,
)
from pipeline.io.atomic import apply_umask_mode, check_writable_beside
from pipeline.io.tables import CAMERA_COLUMNS, JOINT_COLUMNS, PIXEL_COLUMNS, POSE_COLUMNS, SPLITS

EPISODE_MODES = ("trajectory", "recording")
IMAGE_KEY = "observation.images.color"
SOURCE_NAMES = ("stamp_ns", "frame_index", "split_index")  # split_index: 0 train, 1 val, 2 test
STAMP_KEY = "header_stamp_ns"
STAMP_NAMES = ("color_ns", "depth_ns")
MAX_TIME_ERROR_FRAMES = 0.5  # a frame farther than this from its slot on the episode's clock starts a new episode
DEFAULT_TASK = "jog the arm with its LED in the camera's view"
INSTALL_HINT = "bash scripts/install_lerobot.sh (lerobot, its dataset dependencies, torchvision, torchcodec)"
# what scripts/install_lerobot.sh does, for an installed wheel (which has no scripts/)
WHEEL_INSTALL_HINT = (
    "pip install 'av==15.1.0' 'datasets==4.8.5' 'huggingface-hub==0.35.3' 'accelerate==1.16.0' && "
    "pip install --no-deps 'lerobot==0.4.4' 'torchvision==0.28.0' 'torchcodec==0.13.0'"
)


def install_hint() -> str:
    """How to install LeRobot here: the checkout's script when armpipe runs from a checkout, else pip's commands."""
    script = Path(__file__).resolve().parents[2] / "scripts" / "install_lerobot.sh"
    return INSTALL_HINT if script.is_file() else WHEEL_INSTALL_HINT


@dataclass(frozen=True)
class LeRobotExport:
    """What ``export_lerobot`` wrote."""

    root: Path
    repo_id: str
    episodes: int
    frames: int
    fps: int
    splits: dict[str, str]


def features_for(height: int, width: int) -> dict[str, dict[str, Any]]:
    """The LeRobot feature spec of an export (LeRobot adds timestamp, frame_index, episode_index, index, task_index)."""
    return {
        IMAGE_KEY: {"dtype": "video", "shape": (height, width, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (6,), "names": [f"{j}_rad" for j in JOINT_COLUMNS]},
        "observation.ee_pose": {
            "dtype": "float32",
            "shape": (6,),
            "names": ["x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad"],
        },
        "observation.led_position": {"dtype": "float32", "shape": (3,), "names": ["x_m", "y_m", "z_m"]},
        "observation.led_pixel": {"dtype": "float32", "shape": (2,), "names": ["u_px", "v_px"]},
        "gate": {"dtype": "float32", "shape": (2,), "names": ["rmse_m", "led_confidence"]},
        STAMP_KEY: {"dtype": "int64", "shape": (2,), "names": list(STAMP_NAMES)},
        "source": {"dtype": "int64", "shape": (3,), "names": list(SOURCE_NAMES)},
    }


def import_lerobot_dataset() -> Any:
    """``lerobot.datasets.lerobot_dataset.LeRobotDataset``, or ExportError with the install command.

    PyPI's torchvision wheels are CUDA builds: beside armpipe's CPU torch their C extension does not load, and
    torchvision 0.28 then fails at import on its fake-kernel registrations of ``nms`` and ``qnms``, the only two
    not guarded by ``_has_ops()``. LeRobot's dataset code imports torchvision (transforms, video helpers) but calls
    none of its C operators (it decodes video through torchcodec), so declaring those two operator schemas lets
    the import finish; calling ``torchvision.ops.nms`` would still fail, as it must.
    """
    try:
        import torchvision
    except ImportError as err:
        raise ExportError(f"LeRobot needs torchvision ({err}); install it: {install_hint()}") from err
    except RuntimeError as err:
        if "torchvision::" not in str(err):
            raise ExportError(f"torchvision does not import: {err}") from err
        _declare_torchvision_ops()
        for name in [n for n in sys.modules if n == "torchvision" or n.startswith("torchvision.")]:
            del sys.modules[name]
        import torchvision  # noqa: F401
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as err:
        raise ExportError(f"LeRobot is not installed ({err}); install it: {install_hint()}") from err
    return LeRobotDataset


def _declare_torchvision_ops() -> None:
    import torch

    for op in ("nms", "qnms"):
        with contextlib.suppress(RuntimeError):  # already declared (by torchvision's extension or an earlier call)
            torch.library.define(f"torchvision::{op}", "(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")


def evenly_timed_runs(stamps_ns: np.ndarray, fps: int) -> list[np.ndarray]:
    """Positions of ``stamps_ns`` (ascending) in runs whose k-th frame is within half a frame of k / fps after
    the run's first: LeRobot's clock (timestamp = index / fps) then tells each frame's real time."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    period_ns = 1e9 / fps
    runs, start = [], 0
    for i in range(1, len(stamps)):
        slot = (i - start) * period_ns
        if abs(float(stamps[i] - stamps[start]) - slot) > MAX_TIME_ERROR_FRAMES * period_ns:
            runs.append(np.arange(start, i))
            start = i
    if len(stamps):
        runs.append(np.arange(start, len(stamps)))
    return runs


def _episodes(rows: pd.DataFrame, mode: str, fps: int) -> list[np.ndarray]:
    """Row positions per episode: runs of one trajectory (mode trajectory) or of the recording, cut where the
    frames stop being evenly timed (:func:`evenly_timed_runs`)."""
    if len(rows) == 0:
        return []
    groups = [np.arange(len(rows))]
    if mode != "recording":
        traj = rows["trajectory_id"].to_numpy()
        groups = np.split(groups[0], np.flatnonzero(traj[1:] != traj[:-1]) + 1)
    stamps = rows["stamp_ns"].to_numpy(np.int64)
    return [group[run] for group in groups for run in evenly_timed_runs(stamps[group], fps)]


def _plan(recs: Sequence[RunRecording], mode: str, fps: int) -> list[tuple[str, RunRecording, list[np.ndarray]]]:
    """Passes over the recordings: (split or '', recording, episodes as positions in rec.rows).

    Trajectory episodes go split by split (train, val, test) so each split is one range of episode indices;
    that takes one pass over a recording per split that has frames in it.
    """
    passes = []
    splits: Sequence[str] = SPLITS if mode == "trajectory" else ("",)
    for split in splits:
        for rec in recs:
            rows = rec.rows
            keep = rows["status"].to_numpy() == "accepted"
            if split:
                keep &= rows["split"].to_numpy() == split
            positions = np.flatnonzero(keep)
            if positions.size:
                passes.append((split, rec, [positions[e] for e in _episodes(rows.iloc[positions], mode, fps)]))
    return passes


def _frame_values(row: pd.Series) -> dict[str, np.ndarray]:
    split = row.get("split")
    return {
        "observation.state": row[list(JOINT_COLUMNS)].to_numpy(np.float32),
        "observation.ee_pose": row[list(POSE_COLUMNS)].to_numpy(np.float32),
        "observation.led_position": row[list(CAMERA_COLUMNS)].to_numpy(np.float32),
        "observation.led_pixel": row[list(PIXEL_COLUMNS)].to_numpy(np.float32),
        "gate": np.array([row["rmse"], row.get("led_confidence", np.nan)], dtype=np.float32),
        STAMP_KEY: np.array([row["stamp_ns"], _int_or(row.get("depth_stamp_ns"), -1)], dtype=np.int64),
        "source": np.array(
            [row["stamp_ns"], row["frame_index"], SPLITS.index(split) if split in SPLITS else -1], dtype=np.int64
        ),
    }


def _int_or(value: Any, default: int) -> int:
    return default if value is None or pd.isna(value) else int(value)


def export_lerobot(
    run_dir: Path,
    out: Path,
    *,
    episodes: str = "trajectory",
    recordings: Sequence[str] | None = None,
    search: Sequence[Path] = (),
    repo_id: str | None = None,
    task: str = DEFAULT_TASK,
    robot_type: str | None = None,
) -> LeRobotExport:
    """Write the LeRobotDataset ``out`` (a new directory) from a run directory."""
    if episodes not in EPISODE_MODES:
        raise ExportError(f"unknown episode mode {episodes!r} (expected {' or '.join(EPISODE_MODES)})")
    out = Path(out)
    if out.exists():
        raise ExportError("exists; LeRobot writes a new dataset directory: remove it or choose another", path=out)
    check_writable_beside(out)
    run = load_run(run_dir)
    recs = run.recordings(recordings, search)
    run.refuse_output(Path(out), recs)
    if not any((rec.rows["status"] == "accepted").any() for rec in recs):
        raise ExportError("no accepted frames to export", path=Path(run_dir) / "samples.parquet")
    fps, (height, width) = _common_rate_and_size(run, recs)
    plan = _plan(recs, episodes, fps)
    LeRobotDataset = import_lerobot_dataset()
    _quiet_libraries()
    repo_id = repo_id or f"armpipe/{out.name}"
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    split_ranges: dict[str, list[int]] = {}
    n_episodes = n_frames = 0
    try:
        dataset = LeRobotDataset.create(
            repo_id, fps, features_for(height, width), root=tmp, robot_type=robot_type, use_videos=True
        )
        for split, rec, episode_rows in plan:
            wanted = np.concatenate(episode_rows)
            episode_of = np.full(len(rec.rows), -1, dtype=np.int64)
            for i, positions in enumerate(episode_rows):
                episode_of[positions] = i
            current = -1
            for frame in iter_frames(rec, run.topics, wanted.tolist()):
                if frame.image.shape[:2] != (height, width):
                    raise ExportError(f"frame {rec.rows.at[frame.row, 'frame_index']} is not {width}x{height}")
                if episode_of[frame.row] != current and current >= 0:
                    dataset.save_episode(parallel_encoding=False)
                    n_episodes += 1
                current = int(episode_of[frame.row])
                dataset.add_frame({IMAGE_KEY: frame.image, **_frame_values(rec.rows.iloc[frame.row]), "task": task})
                n_frames += 1
            dataset.save_episode(parallel_encoding=False)
            n_episodes += 1
            if split:
                split_ranges.setdefault(split, [n_episodes - len(episode_rows), n_episodes])[1] = n_episodes
        dataset.finalize()
        splits = _write_splits(tmp, split_ranges)
        _sort_stats(tmp)
        apply_umask_mode(tmp)  # LeRobot writes its video through tempfile (0600) and moves it
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return LeRobotExport(out, repo_id, n_episodes, n_frames, fps, splits)


def _quiet_libraries() -> None:
    """No per-episode progress bars (datasets) or encoder chatter (SVT-AV1, FFmpeg) on the terminal.

    LeRobot hands FFmpeg's logging back to FFmpeg's own callback after each encode
    (``av.logging.restore_default_callback``), which prints at FFmpeg's level, INFO by default: the mp4
    muxer's "Starting second pass: moving the moov atom ..." once per episode file. FFmpeg's level itself is
    set to ERROR here, so errors still show and the chatter does not.
    """
    import av
    import datasets

    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1, LeRobot's encoder, prints its configuration unless told
    datasets.disable_progress_bars()
    av.logging.set_level(av.logging.ERROR)
    av.logging.set_libav_level(av.logging.ERROR)


def _common_rate_and_size(run: Run, recs: Sequence[RunRecording]) -> tuple[int, tuple[int, int]]:
    """LeRobot's integer fps and the frame size, which all exported recordings must share."""
    rates = {rec.name: round(fps_of(rec.rows)) for rec in recs}
    if len(set(rates.values())) > 1:
        listed = ", ".join(f"{name} {hz} Hz" for name, hz in rates.items())
        raise ExportError(f"recordings differ in frame rate ({listed}); export them apart with --recording")
    sizes = {rec.name: (rec.camera.model.height, rec.camera.model.width) for rec in recs if rec.camera is not None}
    if len(set(sizes.values())) > 1:
        raise ExportError("recordings differ in image size; export them apart with --recording")
    if sizes:
        size = next(iter(sizes.values()))
    else:  # no camera entry in the summary: take the size of the first frame
        first = next(iter_frames(recs[0], run.topics, [0]))
        size = first.image.shape[:2]
    return max(int(next(iter(rates.values()))), 1), (int(size[0]), int(size[1]))


def _sort_stats(root: Path) -> None:
    """meta/stats.json with its features in name order: LeRobot collects them through a set, so their order (and
    the file's bytes) otherwise changes from one process to the next. Same values, same layout (write_json)."""
    from lerobot.datasets.utils import STATS_PATH, write_json

    path = root / STATS_PATH
    stats = json.loads(path.read_text())
    write_json({name: stats[name] for name in sorted(stats)}, path)


def _write_splits(root: Path, ranges: dict[str, list[int]]) -> dict[str, str]:
    """info.json's ``splits`` as episode ranges per split (LeRobot itself writes ``{"train": "0:N"}``)."""
    from lerobot.datasets.utils import load_info, write_info

    info = load_info(root)
    if ranges:
        info["splits"] = {name: f"{a}:{b}" for name, (a, b) in ranges.items()}
        write_info(info, root)
    return dict(info["splits"])
