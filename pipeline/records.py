"""Records that cross module boundaries: what readers yield, what message decoding returns, and the stages'
hand-offs."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.geometry.transforms import FloatArray


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a recording as its index (or a scan) describes it."""

    name: str
    msgtype: str  # normalised ROS 2 form, e.g. "sensor_msgs/msg/Image"
    count: int
    serialization: str  # "cdr" (ROS 2) or "ros1"


@dataclass(frozen=True)
class Message:
    """One message in log-time order. ``msg`` is the decoded object (rosbags or mcap decoder type);
    read its fields through pipeline.readers.messages, which hides ROS 1 / ROS 2 naming differences."""

    topic: str
    msgtype: str
    log_time_ns: int
    msg: Any


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics from sensor_msgs/CameraInfo."""

    width: int
    height: int
    K: FloatArray = field(repr=False)  # [3, 3]
    D: FloatArray = field(repr=False)  # [n]
    distortion_model: str = "plumb_bob"
    frame_id: str = ""

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])


@dataclass(frozen=True)
class TransformEdge:
    """One tf edge: ``child2parent`` maps points in ``child`` into ``parent``."""

    parent: str
    child: str
    child2parent: FloatArray = field(repr=False)


@dataclass(frozen=True)
class FrameEvidence:
    """What the QA contact sheet shows of one color frame.

    ``crop`` is the RGB crop centred on the detection (image centre when none), ``crop_origin`` its top-left
    pixel; ``thumbnail`` the whole frame downscaled by ``thumbnail_scale`` (e.g. 0.125); ``depth_window_m`` the
    aligned depth around the LED in metres (NaN invalid) with its top-left pixel ``window_origin``, or None.
    """

    crop: np.ndarray = field(repr=False)
    crop_origin: tuple[int, int] = (0, 0)
    thumbnail: np.ndarray | None = field(default=None, repr=False)
    thumbnail_scale: float = 0.125
    depth_window_m: np.ndarray | None = field(default=None, repr=False)
    window_origin: tuple[int, int] = (0, 0)


@dataclass(frozen=True)
class SyncResult:
    """Joints at each color frame's stamp (``table``: joint_1..6, joint_gap_s, joints_ok; frame order) and the
    stream's stamp figures."""

    table: Any = field(repr=False)  # pipeline.io.frame.Frame
    figures: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class LocateResult:
    """The LED's depth and position per color frame (``table``: led_*, depth_*, led_optical_*, depth_3D_*),
    the optical -> world transform used and where it came from, and the stage's figures."""

    table: Any = field(repr=False)  # pipeline.io.frame.Frame
    optical2world: FloatArray = field(repr=False)
    camera_source: str
    figures: dict[str, Any] = field(default_factory=dict)
    problems: tuple[str, ...] = ()


@dataclass(frozen=True)
class JointSamples:
    """A recording's joint_states samples in stamp order: what calibration and re-syncing need."""

    stamp_ns: Any = field(repr=False)  # int64 [M]
    positions: FloatArray = field(repr=False)  # [M, 6] chain order


@dataclass(frozen=True)
class RecordingResult:
    """One recording through ingest -> sync -> locate -> gate: its samples rows, its summary.json entry, the
    contact-sheet evidence of its frames, and what a later re-gate (calibration) needs."""

    recording: str
    samples: Any = field(repr=False)  # pipeline.io.frame.Frame, schemas/samples.yaml
    summary: Any = field(repr=False)  # pipeline.io.summary.RecordingSummary
    # by frame index: in memory, or left in the ingest table on disk (pipeline.ingest.evidence.EvidenceOnDisk)
    evidence: Mapping[int, FrameEvidence] = field(default_factory=dict, repr=False)
    joints: JointSamples | None = field(default=None, repr=False)
    led_optical_m: FloatArray | None = field(default=None, repr=False)  # [N, 3] in samples' row order
    # both lights of every frame (stage_locate's cand_* columns, samples' row order) where a second light moves on
    # its own path, for the check against the calibrated references; None: no second light
    led_candidates: Any = field(default=None, repr=False)  # pipeline.io.frame.Frame | None


@dataclass(frozen=True)
class Failure:
    """A recording that could not be used, with its one-line reason."""

    recording: str
    path: str
    error: str


@dataclass
class IngestResult:
    """Everything later stages need from one recording, small enough to keep in memory or on disk."""

    recording: str
    path: str
    format: str
    inventory: dict[str, Any]
    frames: Any  # pipeline.io.frame.Frame: one row per color message, by (stamp, log time)
    joints_stamp_ns: Any
    joints_log_ns: Any
    joints: Any  # [M, 6] chain order
    camera: CameraModel | None
    tf_edges: list[TransformEdge]
    deprojected: Any  # pipeline.io.frame.Frame: stamp_ns, log_time_ns, frame_id, x, y, z
    latency: dict[str, dict[str, Any]]  # per role: log time - header stamp figures
    depth_stamps_ns: Any
    problems: list[str] = field(default_factory=list)
    truncated: bool = False
    thumbnail_shape: tuple[int, ...] = ()  # (h, w, 3) of every non-empty ``frames["thumbnail"]``
    # the frames table on disk whose evidence columns (ingest.evidence.EVIDENCE_COLUMNS) ``frames`` was read
    # without (pipeline.io.store.read_ingest(..., evidence=False)); None: ``frames`` has them
    evidence_file: str | None = None
