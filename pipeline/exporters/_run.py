"""What the exporters read: a run directory (``armpipe run --out DIR``) and the color frames of its recordings.

The run keeps one row per color frame (samples.parquet) but not the images: the exporters re-read them from the
original recordings, whose paths qa/summary.json keeps. A frame is matched to its row by (header stamp, log
time), the pair ingest ordered the frames by, so a recording that was rewritten or cut since the run is noticed
(rows whose frame is not found) instead of pairing images with the wrong joints.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from pipeline.errors import DataError, PipelineError, RecordingError
from pipeline.geometry.transforms import FloatArray, optical2link_transform, transform_from_xyz_rpy
from pipeline.io.tables import JOINT_COLUMNS, POSE_COLUMNS
from pipeline.params import TopicsParams
from pipeline.records import CameraModel

SAMPLES_FILE = "samples.parquet"
SUMMARY_FILE = "qa/summary.json"
MAX_REORDER_FRAMES = 64  # frames held back while an earlier one is awaited


class ExportError(PipelineError):
    """A run directory or one of its recordings cannot be exported."""


@dataclass(frozen=True)
class Camera:
    """A recording's color camera: its intrinsics (``model.frame_id``: the optical frame) and where that frame
    sits in the world."""

    model: CameraModel
    optical2world: FloatArray = field(repr=False)  # [4, 4]

    def project(self, points_world: FloatArray) -> FloatArray:
        """Pixels [N, 2] (u, v) of world points [N, 3] (pinhole, no distortion; NaN behind the camera)."""
        world2optical = np.linalg.inv(self.optical2world)
        p = np.asarray(points_world, dtype=np.float64) @ world2optical[:3, :3].T + world2optical[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(p[:, 2] > 1e-6, p[:, 2], np.nan)
            k = self.model.K
            u = k[0, 0] * p[:, 0] / z + k[0, 2]
            v = k[1, 1] * p[:, 1] / z + k[1, 2]
        return np.stack([u, v], axis=1)


@dataclass(frozen=True)
class RunRecording:
    """One recording of a run: its name, its file, and its rows of samples.parquet (frame order)."""

    name: str
    path: Path
    rows: pd.DataFrame = field(repr=False)
    camera: Camera | None  # None: summary.json has no camera entry (read from the recording then)


@dataclass(frozen=True)
class Run:
    """A run directory as the exporters need it."""

    root: Path
    samples: pd.DataFrame = field(repr=False)
    summary: Mapping[str, Any] = field(repr=False)
    topics: TopicsParams

    def recordings(self, names: Sequence[str] | None = None, search: Sequence[Path] = ()) -> list[RunRecording]:
        """The run's recordings (all, or ``names``) with their files found; ExportError when one is missing."""
        known = list(dict.fromkeys(self.samples["recording"].tolist()))
        if names:
            unknown = [n for n in names if n not in known]
            if unknown:
                raise ExportError(
                    f"no recording {', '.join(unknown)} in this run (it has: {', '.join(known)})",
                    path=self.root / SAMPLES_FILE,
                )
            known = [n for n in known if n in names]
        entries = self.summary.get("recordings", {})
        out = []
        for name in known:
            entry = entries.get(name) or {}
            rows = self.samples[self.samples["recording"] == name].sort_values("frame_index").reset_index(drop=True)
            out.append(RunRecording(name, self._find(name, entry.get("path"), search), rows, _camera(entry)))
        return out

    def refuse_output(self, out: Path, recs: Sequence[RunRecording]) -> None:
        """Before any work: ``out`` may be neither the run's own files nor (inside) a recording it reads,
        whatever path or symlink leads there (ExportError, exit 2)."""
        from pipeline.errors import ConfigError
        from pipeline.io.outdir import refuse_writing_over

        reads = [self.root / SAMPLES_FILE, self.root / SUMMARY_FILE, *(r.path for r in recs)]
        try:
            refuse_writing_over(out, reads, option="OUT")
        except ConfigError as err:
            raise ExportError(err.problem, path=out) from None

    def _find(self, name: str, recorded: str | None, search: Sequence[Path]) -> Path:
        if not recorded:
            raise ExportError(f"qa/summary.json has no path for recording {name}", path=self.root / SUMMARY_FILE)
        given = Path(recorded)
        candidates = [given] if given.is_absolute() else [Path.cwd() / given, self.root.parent / given]
        candidates += [Path(folder) / given.name for folder in search]
        for candidate in candidates:
            if candidate.exists():
                return candidate
        looked = ", ".join(str(c) for c in candidates)
        raise ExportError(
            f"recording {name} is missing or was moved (looked for {looked}); pass --recordings DIR", path=recorded
        )


def load_run(run_dir: Path) -> Run:
    """samples.parquet and qa/summary.json of ``armpipe run --out RUN_DIR``; ExportError naming what is wrong."""
    run_dir = Path(run_dir)
    samples_path, summary_path = run_dir / SAMPLES_FILE, run_dir / SUMMARY_FILE
    for path in (samples_path, summary_path):
        if not path.is_file():
            raise ExportError("not found: is this the --out directory of `armpipe run`?", path=path)
    try:
        samples = pd.read_parquet(samples_path)
    except Exception as err:  # pyarrow raises many types for a damaged file
        raise ExportError(f"cannot read: {err}", path=samples_path) from err
    missing = [
        c
        for c in ("recording", "frame_index", "stamp_ns", "log_time_ns", "status", *JOINT_COLUMNS, *POSE_COLUMNS)
        if c not in samples.columns
    ]
    if missing:
        raise ExportError(f"missing columns {', '.join(missing)}", path=samples_path)
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, ValueError) as err:
        raise ExportError(f"cannot read: {err}", path=summary_path) from err
    topics = dict((summary.get("params") or {}).get("topics") or {})
    defaults = TopicsParams()
    topics = TopicsParams(**{k: topics.get(k, getattr(defaults, k)) for k in defaults.__dataclass_fields__})
    return Run(run_dir, samples, summary, topics)


def _camera(entry: Mapping[str, Any]) -> Camera | None:
    cam = entry.get("camera")
    if not cam or cam.get("optical2world") is None or cam.get("K") is None:
        return None
    model = CameraModel(
        width=int(cam["width"]),
        height=int(cam["height"]),
        K=np.asarray(cam["K"], dtype=np.float64).reshape(3, 3),
        D=np.asarray(cam.get("D") or [], dtype=np.float64),
        distortion_model=str(cam.get("distortion_model") or "plumb_bob"),
        frame_id=str(cam.get("frame_id") or "camera_color_optical_frame"),
    )
    return Camera(model, np.asarray(cam["optical2world"], dtype=np.float64).reshape(4, 4))


@dataclass(frozen=True)
class Frame:
    """One color frame of a recording, matched to its samples.parquet row (``row``: index in ``RunRecording.rows``)."""

    row: int
    stamp_ns: int
    image: NDArray[np.uint8] = field(repr=False)  # RGB [H, W, 3]


def iter_frames(rec: RunRecording, topics: TopicsParams, rows: Sequence[int] | None = None) -> Iterator[Frame]:
    """The color frames of ``rows`` (all rows when None), in frame order, decoded to RGB.

    Frames are matched by (header stamp, log time); ExportError when a wanted frame is not in the recording.
    Reads the recording once; frames arrive in log-time order and are re-ordered by frame index with a small
    buffer (images arrive in stamp order up to the recorder's latency jitter).
    """
    from pipeline.readers import messages as msgs
    from pipeline.readers import open_recording

    table = rec.rows
    wanted_rows = np.arange(len(table)) if rows is None else np.asarray(sorted(set(rows)), dtype=np.int64)
    keys: dict[tuple[int, int], list[int]] = {}
    for r in wanted_rows:
        key = (int(table.at[r, "stamp_ns"]), int(table.at[r, "log_time_ns"]))
        keys.setdefault(key, []).append(int(r))
    pending: dict[int, Frame] = {}
    yielded = 0
    order = iter(wanted_rows.tolist())
    next_row = next(order, None)
    try:
        reader_cm = open_recording(rec.path)
    except PipelineError as err:
        raise ExportError(f"recording {rec.name}: {err.problem}", path=rec.path) from err
    with reader_cm as reader:
        for message in reader.messages([topics.color]):
            stamp = int(msgs.header_stamp_ns(message.msg) or 0)
            matched = keys.get((stamp, message.log_time_ns))
            if not matched:
                continue
            r = matched.pop(0)
            try:
                image = msgs.color_image(message.msg, message.msgtype)
            except PipelineError as err:
                raise ExportError(f"frame {table.at[r, 'frame_index']}: {err.problem}", path=rec.path) from err
            if image.ndim == 2:
                image = np.repeat(image[:, :, None], 3, axis=2)
            pending[r] = Frame(r, stamp, np.ascontiguousarray(image))
            while next_row is not None and next_row in pending:
                yield pending.pop(next_row)
                yielded += 1
                next_row = next(order, None)
            if len(pending) > MAX_REORDER_FRAMES:  # the next frame is not coming: say so before memory grows
                break
    if next_row is not None:
        raise ExportError(
            f"recording {rec.name}: frame {table.at[next_row, 'frame_index']} of the run is not in it "
            f"({yielded} of {len(wanted_rows)} frames read before); was it changed since the run?",
            path=rec.path,
        )


def camera_from_recording(rec: RunRecording, topics: TopicsParams, summary: Mapping[str, Any]) -> Camera:
    """The camera of a recording whose summary entry has none: its CameraInfo, and /tf_static (else the params'
    ``camera.world_to_camera_link``) for the optical frame's pose in the world."""
    from pipeline.readers import messages as msgs
    from pipeline.readers import open_recording

    params = (summary.get("params") or {}).get("camera") or {}
    world = str(params.get("world_frame") or "world")
    info = None
    tree = msgs.TransformTree()
    with open_recording(rec.path) as reader:
        wanted = [t for t in (topics.camera_info, topics.tf_static) if t in reader.topics()]
        for message in reader.messages(wanted):
            if message.topic == topics.camera_info and info is None:
                info = msgs.camera_model(message.msg)
            elif message.topic == topics.tf_static:
                for edge in msgs.tf_edges(message.msg):
                    tree.add(edge)
    if info is None:
        raise ExportError(f"recording {rec.name} has no {topics.camera_info} message", path=rec.path)
    frame = info.frame_id or str(params.get("optical_frame") or "camera_color_optical_frame")
    try:
        optical2world = tree.lookup(world, frame)
    except DataError:
        link = params.get("world_to_camera_link") or {"xyz": [0.0, 0.0, 0.0], "rpy": [0.0, 0.0, 0.0]}
        optical2world = transform_from_xyz_rpy(link["xyz"], link["rpy"]) @ optical2link_transform()
    return Camera(dataclasses.replace(info, frame_id=frame), optical2world)


def camera_of(rec: RunRecording, run: Run) -> Camera:
    """The summary's camera entry, else what the recording says."""
    if rec.camera is not None:
        return rec.camera
    try:
        return camera_from_recording(rec, run.topics, run.summary)
    except RecordingError as err:
        raise ExportError(f"recording {rec.name}: {err.problem}", path=rec.path) from err


def fps_of(rows: pd.DataFrame) -> float:
    """The color rate (Hz) from the median header-stamp step; 30 when fewer than two frames."""
    stamps = np.sort(rows["stamp_ns"].to_numpy(np.int64))
    steps = np.diff(stamps)
    steps = steps[steps > 0]
    return 30.0 if steps.size == 0 else float(1e9 / np.median(steps))
