"""Format-neutral message records and their ROS 1 / ROS 2 serialisation through rosbags' typestores.

The session builds these records once; every writer serialises the same records, so one session decodes
to the same streams whichever format it is written in. Type names are the normalised ROS 2 form
(``sensor_msgs/msg/Image``); ROS 1 schemas use the ``sensor_msgs/Image`` form.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

# tf2_msgs/TFMessage as ROS 1 defines it (not in rosbags' ROS1_NOETIC store).
TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"


@dataclass(frozen=True)
class Header:
    stamp_ns: int
    frame_id: str
    seq: int = 0  # ROS 1 only


@dataclass(frozen=True)
class JointStateRecord:
    header: Header
    name: tuple[str, ...]
    position: NDArray[np.float64] = field(repr=False)
    velocity: NDArray[np.float64] = field(repr=False)
    effort: NDArray[np.float64] = field(repr=False)
    msgtype = "sensor_msgs/msg/JointState"


@dataclass(frozen=True)
class ImageRecord:
    header: Header
    height: int
    width: int
    encoding: str
    step: int
    data: NDArray[np.uint8] = field(repr=False)
    is_bigendian: int = 0
    msgtype = "sensor_msgs/msg/Image"


@dataclass(frozen=True)
class CompressedImageRecord:
    header: Header
    format: str
    data: NDArray[np.uint8] = field(repr=False)
    msgtype = "sensor_msgs/msg/CompressedImage"


@dataclass(frozen=True)
class CameraInfoRecord:
    header: Header
    height: int
    width: int
    distortion_model: str
    d: NDArray[np.float64] = field(repr=False)
    k: NDArray[np.float64] = field(repr=False)  # 9, row-major
    r: NDArray[np.float64] = field(repr=False)  # 9
    p: NDArray[np.float64] = field(repr=False)  # 12
    msgtype = "sensor_msgs/msg/CameraInfo"


@dataclass(frozen=True)
class PointStampedRecord:
    header: Header
    x: float
    y: float
    z: float
    msgtype = "geometry_msgs/msg/PointStamped"


@dataclass(frozen=True)
class TransformRecord:
    header: Header  # frame_id = parent
    child_frame_id: str
    translation: tuple[float, float, float]
    rotation_xyzw: tuple[float, float, float, float]


@dataclass(frozen=True)
class TFMessageRecord:
    transforms: tuple[TransformRecord, ...]
    msgtype = "tf2_msgs/msg/TFMessage"


Record = (
    JointStateRecord | ImageRecord | CompressedImageRecord | CameraInfoRecord | PointStampedRecord | TFMessageRecord
)


@cache
def typestore_for(ros_version: int) -> Typestore:
    """rosbags typestore: ROS 2 Humble, or ROS 1 Noetic with tf2_msgs/TFMessage registered."""
    if ros_version == 2:
        return get_typestore(Stores.ROS2_HUMBLE)
    if ros_version == 1:
        store = get_typestore(Stores.ROS1_NOETIC)
        store.register(get_types_from_msg(TF_MESSAGE_MSG, "tf2_msgs/msg/TFMessage"))
        return store
    raise ValueError(f"ros_version must be 1 or 2, got {ros_version}")


def ros1_type_name(msgtype: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs/Image``."""
    pkg, _, name = msgtype.partition("/msg/")
    return f"{pkg}/{name}"


class RosCodec:
    """Serialise records as ROS 2 CDR (``ros_version=2``) or ROS 1 (``ros_version=1``) messages."""

    def __init__(self, ros_version: int) -> None:
        self.ros_version = ros_version
        self.typestore = typestore_for(ros_version)
        self._types = self.typestore.types

    def schema_name(self, msgtype: str) -> str:
        return msgtype if self.ros_version == 2 else ros1_type_name(msgtype)

    def msgdef(self, msgtype: str) -> tuple[str, str]:
        """(message definition text with its dependencies, md5) as the format's schema records want it."""
        return self.typestore.generate_msgdef(msgtype, ros_version=self.ros_version)

    def serialize(self, record: Record) -> bytes:
        msg = self.to_message(record)
        if self.ros_version == 2:
            return bytes(self.typestore.serialize_cdr(msg, record.msgtype))
        return bytes(self.typestore.serialize_ros1(msg, record.msgtype))

    def _header(self, h: Header) -> Any:
        time = self._types["builtin_interfaces/msg/Time"](
            sec=h.stamp_ns // 1_000_000_000, nanosec=h.stamp_ns % 1_000_000_000
        )
        if self.ros_version == 1:
            return self._types["std_msgs/msg/Header"](seq=h.seq, stamp=time, frame_id=h.frame_id)
        return self._types["std_msgs/msg/Header"](stamp=time, frame_id=h.frame_id)

    def to_message(self, record: Record) -> Any:
        t = self._types
        if isinstance(record, JointStateRecord):
            return t[record.msgtype](
                header=self._header(record.header),
                name=list(record.name),
                position=np.ascontiguousarray(record.position, dtype=np.float64),
                velocity=np.ascontiguousarray(record.velocity, dtype=np.float64),
                effort=np.ascontiguousarray(record.effort, dtype=np.float64),
            )
        if isinstance(record, ImageRecord):
            return t[record.msgtype](
                header=self._header(record.header),
                height=record.height,
                width=record.width,
                encoding=record.encoding,
                is_bigendian=record.is_bigendian,
                step=record.step,
                data=np.ascontiguousarray(record.data, dtype=np.uint8),
            )
        if isinstance(record, CompressedImageRecord):
            return t[record.msgtype](
                header=self._header(record.header),
                format=record.format,
                data=np.ascontiguousarray(record.data, dtype=np.uint8),
            )
        if isinstance(record, CameraInfoRecord):
            roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
            arrays = {
                "d": np.asarray(record.d, dtype=np.float64),
                "k": np.asarray(record.k, dtype=np.float64),
                "r": np.asarray(record.r, dtype=np.float64),
                "p": np.asarray(record.p, dtype=np.float64),
            }
            if self.ros_version == 1:
                arrays = {key.upper(): value for key, value in arrays.items()}
            return t[record.msgtype](
                header=self._header(record.header),
                height=record.height,
                width=record.width,
                distortion_model=record.distortion_model,
                binning_x=0,
                binning_y=0,
                roi=roi,
                **arrays,
            )
        if isinstance(record, PointStampedRecord):
            point = t["geometry_msgs/msg/Point"](x=record.x, y=record.y, z=record.z)
            return t[record.msgtype](header=self._header(record.header), point=point)
        if isinstance(record, TFMessageRecord):
            transforms = []
            for tr in record.transforms:
                transform = t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](*tr.translation),
                    rotation=t["geometry_msgs/msg/Quaternion"](*tr.rotation_xyzw),
                )
                transforms.append(
                    t["geometry_msgs/msg/TransformStamped"](
                        header=self._header(tr.header), child_frame_id=tr.child_frame_id, transform=transform
                    )
                )
            return t[record.msgtype](transforms=transforms)
        raise TypeError(f"unknown record type {type(record).__name__}")
