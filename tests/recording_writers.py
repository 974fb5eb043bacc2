"""Small recordings for reader tests, written in every format from one logical stream.

``sample_stream`` is deterministic (seeded): joint states at 100 Hz (seven joints, shuffled order),
rgb8 color, 16UC1 depth, jpeg CompressedImage, CameraInfo and PointStamped at 30 Hz, one /tf_static.
Header stamps are earlier than log times (images arrive ~30 ms late), as on the real system.
``write_recording`` serialises each message with rosbags (ROS 2 Humble or ROS 1 Noetic types) and
writes it with the format's own writer: mcap's Writer, rosbags' rosbag1 and rosbag2 Writers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer
from rosbags.typesys.store import Typestore

from pipeline.readers._typestores import builtin_typestore

FORMATS = ("mcap-ros2", "mcap-ros1", "ros1-bag", "rosbag2-sqlite3", "rosbag2-mcap")
START_NS = 1_700_000_000_000_000_000
JOINTS = ("joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6")
MESSAGE_JOINT_ORDER = ("gripper", "joint_3", "joint_1", "joint_2", "joint_6", "joint_4", "joint_5")
SMALL_CHUNK_BYTES = 8 * 1024

TOPICS = {
    "joint_states": ("/left_arm/joint_states", "sensor_msgs/msg/JointState"),
    "color": ("/camera/color/image_raw", "sensor_msgs/msg/Image"),
    "depth": ("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image"),
    "compressed": ("/camera/color/image_raw/compressed", "sensor_msgs/msg/CompressedImage"),
    "camera_info": ("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo"),
    "deprojected": ("/camera/deprojection_position", "geometry_msgs/msg/PointStamped"),
    "tf_static": ("/tf_static", "tf2_msgs/msg/TFMessage"),
}


@dataclass(frozen=True)
class Event:
    """One message, independent of ROS version: ``fields`` is turned into a message by ``build``."""

    topic: str
    msgtype: str
    log_time_ns: int
    fields: dict[str, Any] = field(repr=False)


def sample_stream(duration_s: float = 1.0, seed: int = 7, width: int = 32, height: int = 24) -> list[Event]:
    """A deterministic session in log-time order."""
    rng = np.random.default_rng(seed)
    events: list[Event] = []
    topic = {role: name for role, (name, _) in TOPICS.items()}
    msgtype = {role: typ for role, (_, typ) in TOPICS.items()}
    events.append(
        Event(
            topic["tf_static"],
            msgtype["tf_static"],
            START_NS,
            {
                "transforms": [
                    (START_NS, "world", "camera_link", [0.0, 0.018, 0.435], [0.0, 0.0, 0.0, 1.0]),
                    (START_NS, "camera_link", "camera_color_optical_frame", [0.0, 0.0, 0.0], [-0.5, 0.5, -0.5, 0.5]),
                ]
            },
        )
    )
    for i in range(int(duration_s * 100)):
        stamp = START_NS + 5_000_000 + i * 10_000_000
        positions = rng.uniform(-1.0, 1.0, len(MESSAGE_JOINT_ORDER))
        events.append(
            Event(
                topic["joint_states"],
                msgtype["joint_states"],
                stamp + 1_000_000,
                {"stamp": stamp, "frame": "", "names": list(MESSAGE_JOINT_ORDER), "position": positions},
            )
        )
    k = [40.0, 0.0, width / 2, 0.0, 40.0, height / 2, 0.0, 0.0, 1.0]
    for i in range(int(duration_s * 30)):
        stamp = START_NS + 10_000_000 + i * 33_333_333
        arrival = stamp + 30_000_000
        color = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        depth = rng.integers(300, 2000, (height, width), dtype=np.uint16)
        frame = "camera_color_optical_frame"
        events += [
            Event(
                topic["color"],
                msgtype["color"],
                arrival,
                {"stamp": stamp, "frame": frame, "encoding": "rgb8", "pixels": color},
            ),
            Event(
                topic["depth"],
                msgtype["depth"],
                arrival + 2_000_000,
                {"stamp": stamp, "frame": frame, "encoding": "16UC1", "pixels": depth},
            ),
            Event(
                topic["compressed"],
                msgtype["compressed"],
                arrival + 3_000_000,
                {"stamp": stamp, "frame": frame, "format": "jpeg", "data": _jpeg(color)},
            ),
            Event(
                topic["camera_info"],
                msgtype["camera_info"],
                arrival + 1_000_000,
                {"stamp": stamp, "frame": frame, "width": width, "height": height, "k": k, "d": [0.1, -0.05, 0, 0, 0]},
            ),
            Event(
                topic["deprojected"],
                msgtype["deprojected"],
                arrival + 4_000_000,
                {"stamp": stamp, "frame": "world", "xyz": rng.uniform(-0.5, 0.5, 3)},
            ),
        ]
    events.sort(key=lambda event: event.log_time_ns)
    return events


def _jpeg(rgb: np.ndarray) -> np.ndarray:
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
    if not ok:
        raise RuntimeError("cv2.imencode failed")
    return data.reshape(-1)


# -- building messages for one typestore ------------------------------------------------------------------
class Builder:
    """Turns ``Event.fields`` into rosbags message objects of one ROS version."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.store: Typestore = builtin_typestore("ros1" if ros1 else "cdr")
        self.types = self.store.types

    def header(self, stamp_ns: int, frame: str) -> Any:
        time = self.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        if self.ros1:
            return self.types["std_msgs/msg/Header"](seq=0, stamp=time, frame_id=frame)
        return self.types["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    def build(self, event: Event) -> Any:
        makers: dict[str, Callable[[dict[str, Any]], Any]] = {
            "sensor_msgs/msg/JointState": self._joint_state,
            "sensor_msgs/msg/Image": self._image,
            "sensor_msgs/msg/CompressedImage": self._compressed,
            "sensor_msgs/msg/CameraInfo": self._camera_info,
            "geometry_msgs/msg/PointStamped": self._point,
            "tf2_msgs/msg/TFMessage": self._tf,
        }
        return makers[event.msgtype](event.fields)

    def serialize(self, event: Event) -> bytes:
        message = self.build(event)
        if self.ros1:
            return bytes(self.store.serialize_ros1(message, event.msgtype))
        return bytes(self.store.serialize_cdr(message, event.msgtype))

    def _joint_state(self, f: dict[str, Any]) -> Any:
        n = len(f["names"])
        return self.types["sensor_msgs/msg/JointState"](
            header=self.header(f["stamp"], f["frame"]),
            name=list(f["names"]),
            position=np.asarray(f["position"], dtype=np.float64),
            velocity=np.zeros(n),
            effort=np.zeros(n),
        )

    def _image(self, f: dict[str, Any]) -> Any:
        pixels = np.ascontiguousarray(f["pixels"])
        height, width = pixels.shape[:2]
        row_bytes = pixels.nbytes // height
        step = f.get("step", row_bytes)
        data = np.zeros((height, step), dtype=np.uint8)
        data[:, :row_bytes] = pixels.view(np.uint8).reshape(height, row_bytes)
        return self.types["sensor_msgs/msg/Image"](
            header=self.header(f["stamp"], f["frame"]),
            height=height,
            width=width,
            encoding=f["encoding"],
            is_bigendian=int(f.get("is_bigendian", 0)),
            step=step,
            data=data.reshape(-1),
        )

    def _compressed(self, f: dict[str, Any]) -> Any:
        return self.types["sensor_msgs/msg/CompressedImage"](
            header=self.header(f["stamp"], f["frame"]),
            format=f["format"],
            data=np.asarray(f["data"], dtype=np.uint8),
        )

    def _camera_info(self, f: dict[str, Any]) -> Any:
        roi = self.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        k = np.asarray(f["k"], dtype=np.float64)
        p = np.zeros(12)
        p[[0, 2, 5, 6, 10]] = [k[0], k[2], k[4], k[5], 1.0]
        matrices = {"d": np.asarray(f["d"], dtype=np.float64), "k": k, "r": np.eye(3).reshape(-1), "p": p}
        if self.ros1:
            matrices = {name.upper(): value for name, value in matrices.items()}
        return self.types["sensor_msgs/msg/CameraInfo"](
            header=self.header(f["stamp"], f["frame"]),
            height=f["height"],
            width=f["width"],
            distortion_model=f.get("model", "plumb_bob"),
            binning_x=0,
            binning_y=0,
            roi=roi,
            **matrices,
        )

    def _point(self, f: dict[str, Any]) -> Any:
        x, y, z = (float(v) for v in f["xyz"])
        return self.types["geometry_msgs/msg/PointStamped"](
            header=self.header(f["stamp"], f["frame"]), point=self.types["geometry_msgs/msg/Point"](x=x, y=y, z=z)
        )

    def _tf(self, f: dict[str, Any]) -> Any:
        t = self.types
        transforms = [
            t["geometry_msgs/msg/TransformStamped"](
                header=self.header(stamp, parent),
                child_frame_id=child,
                transform=t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                    rotation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                ),
            )
            for stamp, parent, child, xyz, q in f["transforms"]
        ]
        return t["tf2_msgs/msg/TFMessage"](transforms=transforms)


# -- writing ----------------------------------------------------------------------------------------------
def _ros1_name(msgtype: str) -> str:
    return msgtype.replace("/msg/", "/")


def _write_mcap(
    events: list[Event],
    path: Path,
    ros1: bool,
    compression: CompressionType,
    chunk: int,
    finish: bool = True,
    options: dict[str, Any] | None = None,
) -> None:
    builder = Builder(ros1)
    with path.open("wb") as stream:
        writer = McapWriter(stream, chunk_size=chunk, compression=compression, enable_crcs=True, **(options or {}))
        writer.start(profile="ros1" if ros1 else "ros2", library="armpipe-tests")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for event in events:
            if event.msgtype not in schemas:
                if ros1:
                    text = builder.store.generate_msgdef(event.msgtype)[0]
                    schemas[event.msgtype] = writer.register_schema(_ros1_name(event.msgtype), "ros1msg", text.encode())
                else:
                    text = builder.store.generate_msgdef(event.msgtype, ros_version=2)[0]
                    schemas[event.msgtype] = writer.register_schema(event.msgtype, "ros2msg", text.encode())
            if event.topic not in channels:
                channels[event.topic] = writer.register_channel(
                    event.topic, "ros1" if ros1 else "cdr", schemas[event.msgtype]
                )
            writer.add_message(channels[event.topic], event.log_time_ns, builder.serialize(event), event.log_time_ns)
        if finish:
            writer.finish()
        else:
            writer.flush()  # every chunk written, but no DataEnd, summary or footer: a writer that died


def _write_bag(events: list[Event], path: Path, compression: str, chunk: int) -> None:
    builder = Builder(ros1=True)
    writer = Bag1Writer(path)
    if compression != "none":
        writer.set_compression(Bag1Writer.CompressionFormat[compression.upper()])
    writer.chunk_threshold = chunk
    with writer:
        connections: dict[str, Any] = {}
        for event in events:
            if event.topic not in connections:
                connections[event.topic] = writer.add_connection(event.topic, event.msgtype, typestore=builder.store)
            writer.write(connections[event.topic], event.log_time_ns, builder.serialize(event))


def _write_rosbag2(events: list[Event], path: Path, storage: StoragePlugin, chunk: int | None) -> None:
    """rosbags writes metadata.yaml and the storage file; with ``chunk`` an MCAP storage file is then
    rewritten by mcap's Writer (chunked, chunk CRCs: what ROS 2's recorder writes; rosbags' own MCAP
    writer makes 1 MiB chunks without CRCs)."""
    builder = Builder(ros1=False)
    with Bag2Writer(path, version=9, storage_plugin=storage) as writer:
        connections: dict[str, Any] = {}
        for event in events:
            if event.topic not in connections:
                connections[event.topic] = writer.add_connection(event.topic, event.msgtype, typestore=builder.store)
            writer.write(connections[event.topic], event.log_time_ns, builder.serialize(event))
    if storage == StoragePlugin.MCAP and chunk is not None:
        _write_mcap(events, path / f"{path.name}.mcap", False, CompressionType.ZSTD, chunk)


def write_recording(
    events: list[Event],
    path: Path,
    fmt: str,
    *,
    chunk_bytes: int = SMALL_CHUNK_BYTES,
    compression: str = "zstd",
    rosbags_mcap: bool = False,
    unfinished: bool = False,
    mcap_options: dict[str, Any] | None = None,
) -> Path:
    """Write ``events`` as ``fmt`` at ``path`` (a file, or a directory for rosbag2) and return the path.

    ``compression``: zstd/lz4/none for MCAP; lz4/bz2/none for ROS 1 bags (zstd means lz4 there).
    ``rosbags_mcap``: keep rosbags' own MCAP storage file in a rosbag2-mcap directory.
    ``unfinished``: an MCAP file left without its summary, as by a recorder that was killed.
    ``mcap_options``: more keyword arguments for mcap's Writer (use_statistics, index_types, ...).
    """
    mcap_compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    if fmt == "mcap-ros2":
        _write_mcap(events, path, False, mcap_compression[compression], chunk_bytes, not unfinished, mcap_options)
    elif fmt == "mcap-ros1":
        _write_mcap(events, path, True, mcap_compression[compression], chunk_bytes, not unfinished, mcap_options)
    elif fmt == "ros1-bag":
        _write_bag(events, path, "lz4" if compression == "zstd" else compression, chunk_bytes)
    elif fmt == "rosbag2-sqlite3":
        _write_rosbag2(events, path, StoragePlugin.SQLITE3, None)
    elif fmt == "rosbag2-mcap":
        _write_rosbag2(events, path, StoragePlugin.MCAP, None if rosbags_mcap else chunk_bytes)
    else:
        raise ValueError(f"unknown format {fmt!r}")
    return path


def recording_path(folder: Path, fmt: str, stem: str = "session") -> Path:
    """Where a recording of ``fmt`` goes: a file with the format's suffix, or a directory."""
    suffix = {"mcap-ros2": ".mcap", "mcap-ros1": ".mcap", "ros1-bag": ".bag"}.get(fmt, "")
    return folder / f"{stem}_{fmt.replace('-', '_')}{suffix}"


def storage_file(recording: Path) -> Path:
    """The single storage file of a recording (the file itself, or a rosbag2 directory's one file)."""
    if recording.is_file():
        return recording
    files = [p for p in recording.iterdir() if p.suffix in (".db3", ".mcap")]
    if len(files) != 1:
        raise ValueError(f"{recording} has {len(files)} storage files")
    return files[0]


def metadata_topics(folder: Path) -> dict[str, tuple[str, int]]:
    """Topic -> (type, message count) as a rosbag2 directory's metadata.yaml declares them."""
    import yaml

    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {
        t["topic_metadata"]["name"]: (t["topic_metadata"]["type"], t["message_count"])
        for t in info["topics_with_message_count"]
    }
