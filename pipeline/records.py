"""Records that cross module boundaries: what readers yield and what message decoding returns."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.geometry import FloatArray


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
    read its fields through pipeline.messages, which hides ROS 1 / ROS 2 naming differences."""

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

    def has_distortion(self) -> bool:
        return bool(np.any(np.abs(self.D) > 0))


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
