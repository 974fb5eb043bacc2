"""Reading message fields into numpy, whatever decoded them.

Messages arrive as rosbags dataclasses (ROS 2 or ROS 1 Noetic types), mcap_ros2 dynamic objects or
mcap_ros1 genpy objects. They differ in field names (``sec``/``nanosec`` vs ``secs``/``nsecs``,
``k``/``d`` vs ``K``/``D``) and in how arrays come (numpy views, bytes, lists, tuples). These functions
hide that. Arrays returned as views of the message buffer may be read-only: copy before writing.
"""

from __future__ import annotations

import sys
from collections import deque
from collections.abc import Sequence
from itertools import pairwise
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline.errors import DataError, DecodeError
from pipeline.geometry.transforms import FloatArray, invert_transform, transform_from_quaternion
from pipeline.records import CameraModel, TransformEdge

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"

MM_PER_M = 1000.0
_LITTLE_ENDIAN_HOST = sys.byteorder == "little"

# encoding -> (numpy dtype, channels)
_IMAGE_ENCODINGS: dict[str, tuple[np.dtype[Any], int]] = {
    "rgb8": (np.dtype(np.uint8), 3),
    "bgr8": (np.dtype(np.uint8), 3),
    "rgba8": (np.dtype(np.uint8), 4),
    "bgra8": (np.dtype(np.uint8), 4),
    "mono8": (np.dtype(np.uint8), 1),
    "8UC1": (np.dtype(np.uint8), 1),
    "16UC1": (np.dtype(np.uint16), 1),
    "mono16": (np.dtype(np.uint16), 1),
    "32FC1": (np.dtype(np.float32), 1),
}
_COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1")
_DEPTH_ENCODINGS = {"16UC1": 1.0 / MM_PER_M, "mono16": 1.0 / MM_PER_M, "32FC1": 1.0}

# compressed_depth_image_transport: a 12-byte ConfigHeader (int32 format, float32 depthParam[2])
# before the PNG; for 32FC1 the PNG holds quantised inverse depth.
COMPRESSED_DEPTH_HEADER_BYTES = 12
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"


def _field(msg: Any, *names: str) -> Any:
    """The first of ``names`` that ``msg`` has (ROS 2 name first, then its ROS 1 spelling)."""
    for name in names:
        value = getattr(msg, name, None)
        if value is not None:
            return value
    raise DataError(f"{type(msg).__name__} has no field {' or '.join(names)}")


def _bytes_view(data: Any) -> NDArray[np.uint8]:
    """uint8 view of a message's byte array (numpy array, bytes, memoryview, list)."""
    if isinstance(data, np.ndarray):
        return data.view(np.uint8) if data.dtype != np.uint8 else data
    if isinstance(data, bytes | bytearray | memoryview):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8)


def _stamp_ns(stamp: Any) -> int:
    sec = getattr(stamp, "sec", None)
    if sec is None:
        sec = stamp.secs  # genpy Time
        return int(sec) * 1_000_000_000 + int(stamp.nsecs)
    return int(sec) * 1_000_000_000 + int(stamp.nanosec)


def header_stamp_ns(msg: Any) -> int | None:
    """The message's header stamp in nanoseconds, or None when it has no header."""
    header = getattr(msg, "header", None)
    if header is None:
        return None
    stamp = getattr(header, "stamp", None)
    return None if stamp is None else _stamp_ns(stamp)


def _frame_id(msg: Any) -> str:
    header = getattr(msg, "header", None)
    return str(getattr(header, "frame_id", "") or "").lstrip("/") if header is not None else ""


def joint_positions(msg: Any, names: Sequence[str]) -> FloatArray:
    """float64 [len(names)] positions of a sensor_msgs/JointState, picked by joint name.

    The message may list its joints in any order and carry extra ones (a gripper); those are ignored.
    NaN positions come back as NaN. DataError names the joints the message lacks, or names more than once.
    """
    msg_names = list(msg.name)
    positions = np.asarray(msg.position, dtype=np.float64)
    if positions.shape[0] < len(msg_names):
        raise DataError(f"JointState has {len(msg_names)} names but {positions.shape[0]} positions")
    index = {name: i for i, name in enumerate(msg_names)}
    missing = [name for name in names if name not in index]
    if missing:
        raise DataError(f"JointState lacks joints {', '.join(missing)} (it has {', '.join(msg_names) or 'none'})")
    if len(index) < len(msg_names):  # a name listed twice: which position is that joint's is unknown
        twice = [name for name in names if msg_names.count(name) > 1]
        if twice:
            raise DataError(f"JointState names {', '.join(twice)} more than once (it has {', '.join(msg_names)})")
    return positions[[index[name] for name in names]]


def _image_size(msg: Any) -> tuple[int, int, int, str]:
    return int(msg.height), int(msg.width), int(msg.step), str(msg.encoding)


def image_to_array(msg: Any) -> NDArray[Any]:
    """A sensor_msgs/Image as numpy: rgb8/bgr8/rgba8/bgra8 -> HxWx3 uint8 RGB; mono8 -> HxW uint8;
    16UC1 -> HxW uint16; 32FC1 -> HxW float32 (native byte order).

    ``step`` (row padding) and ``is_bigendian`` are honoured. Unpadded rgb8, mono8, 16UC1 and 32FC1 in
    host byte order come back as views of the message data without a copy (possibly read-only).
    DecodeError for an unknown encoding or data whose size does not match step and height.
    """
    height, width, step, encoding = _image_size(msg)
    if encoding not in _IMAGE_ENCODINGS:
        raise DecodeError(f"unsupported image encoding {encoding!r} (supported: {', '.join(_IMAGE_ENCODINGS)})")
    dtype, channels = _IMAGE_ENCODINGS[encoding]
    row_bytes = width * channels * dtype.itemsize
    data = _bytes_view(msg.data)
    if step < row_bytes:
        raise DecodeError(f"{width}x{height} {encoding} image: step {step} is less than a row ({row_bytes} bytes)")
    if data.size < step * height:
        raise DecodeError(
            f"{width}x{height} {encoding} image: {data.size} bytes of data, step x height needs {step * height}"
        )
    big_endian = bool(msg.is_bigendian) and dtype.itemsize > 1
    typed = dtype.newbyteorder(">" if big_endian else "<")
    if step == row_bytes:
        flat = data[: step * height]
    else:
        flat = np.ascontiguousarray(data[: step * height].reshape(height, step)[:, :row_bytes])
    pixels = flat.view(typed).reshape((height, width, channels) if channels > 1 else (height, width))
    if big_endian == _LITTLE_ENDIAN_HOST and dtype.itemsize > 1:
        pixels = pixels.astype(dtype)  # to native byte order (a copy)
    if encoding == "bgr8":
        return cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB)
    if encoding == "rgba8":
        return cv2.cvtColor(pixels, cv2.COLOR_RGBA2RGB)
    if encoding == "bgra8":
        return cv2.cvtColor(pixels, cv2.COLOR_BGRA2RGB)
    return pixels


def _imdecode(data: NDArray[np.uint8], what: str) -> NDArray[Any]:
    if data.size == 0:
        raise DecodeError(f"{what}: no data")
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DecodeError(f"{what}: data cannot be decoded as an image")
    return image


def _compressed_depth(data: NDArray[np.uint8], fmt: str) -> NDArray[Any]:
    """compressed_depth_image_transport payload -> uint16 (16UC1) or float32 metres (32FC1)."""
    original = fmt.split(";")[0].strip()
    if "rvl" in fmt.lower():
        raise DecodeError(f"compressedDepth with the RVL codec ({fmt!r}) is not supported; record it as png")
    if data.size <= COMPRESSED_DEPTH_HEADER_BYTES:
        raise DecodeError(
            f"compressedDepth image ({fmt!r}): shorter than its {COMPRESSED_DEPTH_HEADER_BYTES}-byte header"
        )
    header = data[:COMPRESSED_DEPTH_HEADER_BYTES]
    png = data[COMPRESSED_DEPTH_HEADER_BYTES:]
    if png[:8].tobytes() != PNG_MAGIC:
        raise DecodeError(f"compressedDepth image ({fmt!r}): no PNG after the config header")
    quantised = _imdecode(png, f"compressedDepth image ({fmt!r})")
    if quantised.dtype != np.uint16 or quantised.ndim != 2:
        raise DecodeError(f"compressedDepth image ({fmt!r}): expected a 16-bit single-channel PNG")
    if original == "32FC1":
        depth_quant_a, depth_quant_b = header[4:12].view("<f4").astype(np.float32)
        inverse = quantised.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = depth_quant_a / (inverse - depth_quant_b)
        depth[quantised == 0] = np.nan
        return depth.astype(np.float32, copy=False)
    if original in ("16UC1", "mono16", ""):
        return quantised
    raise DecodeError(f"compressedDepth image of encoding {original!r} is not supported")


def compressed_to_array(msg: Any, *, depth: bool = False) -> NDArray[Any]:
    """A sensor_msgs/CompressedImage as numpy.

    Color (``depth=False``): jpeg/png -> HxWx3 uint8 RGB; a single-channel png -> HxW uint8 (a grayscale
    jpeg comes back as three equal channels).
    Depth (``depth=True``): 16-bit png -> HxW uint16 (mm), ``compressedDepth`` (PNG behind the 12-byte
    config header) -> uint16 for 16UC1, float32 metres for 32FC1 (inverse-depth quantisation undone,
    0 -> NaN). DecodeError for undecodable data, lossy depth, or compressedDepth with the RVL codec.
    """
    fmt = str(getattr(msg, "format", "") or "")
    data = _bytes_view(msg.data)
    if depth:
        if "compresseddepth" in fmt.lower():
            return _compressed_depth(data, fmt)
        if "jpeg" in fmt.lower() or "jpg" in fmt.lower():
            raise DecodeError(f"depth image compressed as JPEG ({fmt!r}) is lossy and not supported")
        image = _imdecode(data, f"depth image ({fmt!r})")
        if image.ndim != 2 or image.dtype != np.uint16:
            raise DecodeError(
                f"depth image ({fmt!r}): expected a 16-bit single-channel PNG, got {image.dtype} "
                f"with {1 if image.ndim == 2 else image.shape[2]} channels"
            )
        return image
    if data[:3].tobytes() == JPEG_MAGIC:
        # libjpeg writes RGB itself: no BGR -> RGB pass over the frame (0.27 of 1.25 ms at 640x480)
        image = cv2.imdecode(data, cv2.IMREAD_COLOR_RGB)
        if image is None:
            raise DecodeError(f"compressed image ({fmt!r}): data cannot be decoded as an image")
        return image
    image = _imdecode(data, f"compressed image ({fmt!r})")
    if image.dtype != np.uint8:
        raise DecodeError(f"compressed color image ({fmt!r}) has {image.dtype} pixels, expected 8-bit")
    if image.ndim == 2:
        return image
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _normalized_type(msgtype: str) -> str:
    return msgtype.replace("/", "/msg/", 1) if msgtype.count("/") == 1 else msgtype


def is_raw_image(msgtype: str) -> bool:
    """Whether ``msgtype`` is sensor_msgs/Image (raw pixels, no decoding: :func:`image_to_array` is a view)."""
    return _normalized_type(msgtype) == IMAGE


def color_image(msg: Any, msgtype: str) -> NDArray[np.uint8]:
    """RGB uint8 HxWx3 (or HxW for mono) from a sensor_msgs/Image or CompressedImage."""
    msgtype = _normalized_type(msgtype)
    if msgtype == IMAGE:
        encoding = str(msg.encoding)
        if encoding not in _COLOR_ENCODINGS:
            raise DecodeError(f"expected a color image, got encoding {encoding!r}")
        return image_to_array(msg)
    if msgtype == COMPRESSED_IMAGE:
        return compressed_to_array(msg)
    raise DecodeError(f"unsupported color image type {msgtype} (expected {IMAGE} or {COMPRESSED_IMAGE})")


def depth_image(msg: Any, msgtype: str) -> tuple[NDArray[Any], float]:
    """(raw HxW depth, metres per unit): uint16 in mm (0.001) or float32 in m (1.0). 0 or NaN is invalid."""
    msgtype = _normalized_type(msgtype)
    if msgtype == IMAGE:
        encoding = str(msg.encoding)
        if encoding not in _DEPTH_ENCODINGS:
            raise DecodeError(f"expected a depth image (16UC1 or 32FC1), got encoding {encoding!r}")
        return image_to_array(msg), _DEPTH_ENCODINGS[encoding]
    if msgtype == COMPRESSED_IMAGE:
        depth = compressed_to_array(msg, depth=True)
        return depth, (1.0 if depth.dtype == np.float32 else 1.0 / MM_PER_M)
    raise DecodeError(f"unsupported depth image type {msgtype} (expected {IMAGE} or {COMPRESSED_IMAGE})")


def camera_model(msg: Any) -> CameraModel:
    """Intrinsics of a sensor_msgs/CameraInfo (K 3x3, D, distortion model, size, frame)."""
    k = np.asarray(_field(msg, "k", "K"), dtype=np.float64)
    if k.size != 9:
        raise DataError(f"CameraInfo K has {k.size} values, expected 9")
    d = np.asarray(_field(msg, "d", "D"), dtype=np.float64).reshape(-1)
    return CameraModel(
        width=int(msg.width),
        height=int(msg.height),
        K=k.reshape(3, 3).copy(),
        D=d.copy(),
        distortion_model=str(msg.distortion_model or "plumb_bob"),
        frame_id=_frame_id(msg),
    )


def point_xyz(msg: Any) -> tuple[str, FloatArray]:
    """(frame_id, float64 [3]) of a geometry_msgs/PointStamped."""
    point = msg.point
    return _frame_id(msg), np.array([point.x, point.y, point.z], dtype=np.float64)


def tf_edges(msg: Any) -> list[TransformEdge]:
    """The transforms of a tf2_msgs/TFMessage as edges (``child2parent``); leading '/' dropped from frames."""
    edges = []
    for transform in msg.transforms:
        translation = transform.transform.translation
        rotation = transform.transform.rotation
        edges.append(
            TransformEdge(
                parent=_frame_id(transform),
                child=str(transform.child_frame_id).lstrip("/"),
                child2parent=transform_from_quaternion(
                    [translation.x, translation.y, translation.z], [rotation.x, rotation.y, rotation.z, rotation.w]
                ),
            )
        )
    return edges


class TransformTree:
    """Static transforms between frames; looks up chains in either direction."""

    def __init__(self) -> None:
        self._edges: dict[tuple[str, str], FloatArray] = {}  # (child, parent) -> child2parent
        self._neighbours: dict[str, set[str]] = {}

    def add(self, edge: TransformEdge) -> None:
        """Add or replace the transform between ``edge.child`` and ``edge.parent``."""
        self._edges.pop((edge.parent, edge.child), None)  # a reversed duplicate would be ambiguous
        self._edges[(edge.child, edge.parent)] = np.asarray(edge.child2parent, dtype=np.float64)
        self._neighbours.setdefault(edge.child, set()).add(edge.parent)
        self._neighbours.setdefault(edge.parent, set()).add(edge.child)

    def frames(self) -> set[str]:
        return set(self._neighbours)

    def _step(self, source: str, target: str) -> FloatArray:
        """source2target for two adjacent frames."""
        if (source, target) in self._edges:
            return self._edges[(source, target)]
        return invert_transform(self._edges[(target, source)])

    def lookup(self, target: str, source: str) -> FloatArray:
        """4x4 ``source2target``: maps points in ``source`` into ``target``. DataError when no chain links them."""
        if target == source:
            return np.eye(4)
        if source not in self._neighbours or target not in self._neighbours:
            unknown = [frame for frame in (source, target) if frame not in self._neighbours]
            raise DataError(
                f"no transform from {source} to {target}: unknown frame {', '.join(unknown)} "
                f"(known: {', '.join(sorted(self._neighbours)) or 'none'})"
            )
        previous: dict[str, str] = {source: source}
        queue = deque([source])
        while queue:
            frame = queue.popleft()
            if frame == target:
                break
            for neighbour in sorted(self._neighbours[frame]):
                if neighbour not in previous:
                    previous[neighbour] = frame
                    queue.append(neighbour)
        if target not in previous:
            raise DataError(f"no transform chain from {source} to {target} (the frames are not connected)")
        chain = [target]
        while chain[-1] != source:
            chain.append(previous[chain[-1]])
        chain.reverse()  # source ... target
        source2target = np.eye(4)
        for here, there in pairwise(chain):
            source2target = self._step(here, there) @ source2target
        return source2target
