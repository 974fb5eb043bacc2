"""Recording writers for every format armpipe reads, behind one small interface.

| fmt            | container                         | messages   |
|----------------|-----------------------------------|------------|
| ``mcap``       | MCAP (mcap.Writer, chunk CRCs)    | ROS 2 CDR  |
| ``mcap-ros1``  | MCAP (mcap.Writer, chunk CRCs)    | ROS 1      |
| ``bag``        | ROS 1 bag (rosbags.rosbag1)       | ROS 1      |
| ``rosbag2``    | rosbag2 directory, sqlite3 storage| ROS 2 CDR  |
| ``rosbag2-mcap``| rosbag2 directory, MCAP storage  | ROS 2 CDR  |

Each writer is created at its final path's temporary twin by :func:`open_writer`; the caller renames.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO, Protocol

import mcap.writer as mcap_writer_module
import zstandard
from mcap.writer import CompressionType
from mcap.writer import Writer as McapFileWriter
from rosbags.rosbag1 import Writer as Rosbag1FileWriter
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2DirWriter

from pipeline.errors import ConfigError
from pipeline.simulate.messages import Record, RosCodec

FORMATS = ("mcap", "mcap-ros1", "bag", "rosbag2", "rosbag2-mcap")
# Whether a format's recording is one file (True) or a directory (False).
FORMAT_IS_FILE = {"mcap": True, "mcap-ros1": True, "bag": True, "rosbag2": False, "rosbag2-mcap": False}
MCAP_COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
BAG_COMPRESSIONS = ("lz4", "bz2", "none")
ROSBAG2_VERSION = 9
MCAP_CHUNK_BYTES = 4 * 1024 * 1024
# zstd level for MCAP chunks. mcap's Writer always uses zstandard's default (3); on dark noisy frames level 1
# is about 5x faster and compresses as well (2.2:1 vs 1.9:1 measured here).
MCAP_ZSTD_LEVEL = 1


class _LevelledZstd:
    """Stands in for the ``zstandard`` module inside mcap.writer: ``compress`` at a chosen level."""

    def __init__(self, level: int) -> None:
        self._compressor = zstandard.ZstdCompressor(level=level)

    def compress(self, data: bytes) -> bytes:
        return self._compressor.compress(data)


@contextmanager
def _mcap_zstd_level(shim: _LevelledZstd) -> Iterator[None]:
    """Route mcap.writer's chunk compression through ``shim`` for the duration of one call."""
    saved = mcap_writer_module.zstandard
    mcap_writer_module.zstandard = shim  # type: ignore[assignment]
    try:
        yield
    finally:
        mcap_writer_module.zstandard = saved


class RecordingWriter(Protocol):
    """Topics are added first, in a fixed order; then records are written in log-time order."""

    def add_topic(self, topic: str, msgtype: str) -> None: ...

    def write(self, topic: str, log_time_ns: int, record: Record) -> None: ...

    def close(self) -> None: ...


class McapRecordingWriter:
    """MCAP with ROS 2 (``cdr`` / ``ros2msg``) or ROS 1 (``ros1`` / ``ros1msg``) messages."""

    def __init__(self, path: Path, ros_version: int, compression: str = "zstd") -> None:
        if compression not in MCAP_COMPRESSIONS:
            raise ConfigError(f"unknown MCAP compression {compression!r} (use {', '.join(MCAP_COMPRESSIONS)})")
        self.codec = RosCodec(ros_version)
        self._stream: BinaryIO = open(path, "wb")  # noqa: SIM115 (closed in close())
        self._writer = McapFileWriter(
            self._stream, chunk_size=MCAP_CHUNK_BYTES, compression=MCAP_COMPRESSIONS[compression], enable_crcs=True
        )
        self._writer.start(profile="ros2" if ros_version == 2 else "ros1", library="armpipe-simulate")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._zstd = _LevelledZstd(MCAP_ZSTD_LEVEL)
        self._encoding = "cdr" if ros_version == 2 else "ros1"
        self._schema_encoding = "ros2msg" if ros_version == 2 else "ros1msg"

    def add_topic(self, topic: str, msgtype: str) -> None:
        if msgtype not in self._schemas:
            text, _ = self.codec.msgdef(msgtype)
            self._schemas[msgtype] = self._writer.register_schema(
                name=self.codec.schema_name(msgtype), encoding=self._schema_encoding, data=text.encode()
            )
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding=self._encoding, schema_id=self._schemas[msgtype]
        )
        self._sequence[topic] = 0

    def write(self, topic: str, log_time_ns: int, record: Record) -> None:
        data = self.codec.serialize(record)
        with _mcap_zstd_level(self._zstd):
            self._writer.add_message(
                channel_id=self._channels[topic],
                log_time=log_time_ns,
                publish_time=log_time_ns,
                sequence=self._sequence[topic],
                data=data,
            )
        self._sequence[topic] += 1

    def close(self) -> None:
        try:
            with _mcap_zstd_level(self._zstd):
                self._writer.finish()
        finally:
            self._stream.close()


class _RosbagsWriter:
    """What rosbags' bag and rosbag2 writers share: one connection per topic, serialised records."""

    codec: RosCodec
    _writer: Any
    _connections: dict[str, object]

    def add_topic(self, topic: str, msgtype: str) -> None:
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.codec.typestore)

    def write(self, topic: str, log_time_ns: int, record: Record) -> None:
        self._writer.write(self._connections[topic], log_time_ns, self.codec.serialize(record))  # type: ignore[arg-type]

    def close(self) -> None:
        self._writer.close()


class Rosbag1RecordingWriter(_RosbagsWriter):
    """ROS 1 bag v2.0 through rosbags, lz4 or bz2 chunks."""

    def __init__(self, path: Path, compression: str = "lz4") -> None:
        if compression not in BAG_COMPRESSIONS:
            raise ConfigError(f"unknown bag compression {compression!r} (use {', '.join(BAG_COMPRESSIONS)})")
        self.codec = RosCodec(1)
        self._writer = Rosbag1FileWriter(path)
        if compression != "none":
            self._writer.set_compression(Rosbag1FileWriter.CompressionFormat[compression.upper()])
        self._writer.open()
        self._connections: dict[str, object] = {}


class Rosbag2RecordingWriter(_RosbagsWriter):
    """rosbag2 directory (metadata.yaml + one storage file named after the directory) through rosbags."""

    def __init__(self, path: Path, storage: str = "sqlite3") -> None:
        plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
        self.codec = RosCodec(2)
        self._writer = Rosbag2DirWriter(path, version=ROSBAG2_VERSION, storage_plugin=plugin)
        self._writer.open()
        self._connections: dict[str, object] = {}


def open_writer(fmt: str, path: Path, *, compression: str = "zstd", bag_compression: str = "lz4") -> RecordingWriter:
    """A writer for ``fmt`` creating ``path`` (a file, or for rosbag2 a directory that must not exist)."""
    if fmt == "mcap":
        return McapRecordingWriter(path, 2, compression)
    if fmt == "mcap-ros1":
        return McapRecordingWriter(path, 1, compression)
    if fmt == "bag":
        return Rosbag1RecordingWriter(path, bag_compression)
    if fmt == "rosbag2":
        return Rosbag2RecordingWriter(path, "sqlite3")
    if fmt == "rosbag2-mcap":
        return Rosbag2RecordingWriter(path, "mcap")
    raise ConfigError(f"unknown recording format {fmt!r} (use {', '.join(FORMATS)})")
