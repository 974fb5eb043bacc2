"""rosbag2 sqlite3 storage files, read with rosbags' ``Sqlite3Reader`` (apsw, read-only, immutable).

A truncated database cannot even be opened ("database disk image is malformed": its header counts more
pages than the file has). It is salvaged from a temporary copy padded with zeros to the page count its
header declares (sparse, so it costs no disk for the padding). The messages table is then scanned in
rowid order, the order rosbag2 inserted the rows (their arrival, so log time), up to the first lost page;
``ORDER BY timestamp`` would go through ``timestamp_idx``, whose pages are as likely to be lost. The scan
is put back in log-time order a batch of rows at a time (``ordered_by_log_time``). Every scan reads every
row, whatever topics are wanted, so that topic counts and every read stop at the same row and report
the same cut.
"""

from __future__ import annotations

import shutil
import struct
import tempfile
from collections.abc import Iterator
from pathlib import Path

import apsw
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

from pipeline.errors import RecordingError
from pipeline.readers._base import Channel, Damage, TimedRaw, ordered_by_log_time, truncation_problem
from pipeline.readers._typestores import Definition, normalized_msgtype

MAGIC = b"SQLite format 3\x00"
HEADER_BYTES = 100
# A salvage batch (reordered by log time as a whole) ends at this many rows or this much data.
SALVAGE_BATCH_ROWS = 256
SALVAGE_BATCH_BYTES = 16 * 1024 * 1024
_DEFINITION_FORMATS = {"ros2msg": "msg", "ros2idl": "idl"}


def _reason(err: BaseException) -> str:
    text = str(err).splitlines()[0] if str(err) else ""
    return text or type(err).__name__


class Sqlite3Source:
    """One rosbag2 .db3 file."""

    def __init__(self, path: Path, damage: Damage) -> None:
        self.path = path
        self._damage = damage
        self._reader: Sqlite3Reader | None = Sqlite3Reader(path)
        self._salvage: apsw.Connection | None = None
        self._tmpdir: tempfile.TemporaryDirectory[str] | None = None
        self._salvaged_channels: list[Channel] | None = None
        try:
            self._reader.open()
        except ReaderError as err:
            self._reader = None
            reason = _reason(err)
            if "missing tables" in reason:
                raise RecordingError("sqlite3 database without rosbag2 tables", path=path) from None
            if "malformed" not in reason and "not a database" not in reason:
                raise RecordingError(f"cannot read rosbag2 sqlite3 file ({reason})", path=path) from None
            header = _storage_header(path)  # not SQLite at all, or cut inside its header: nothing to salvage
            damage.note(f"{path.name}: sqlite3 database is damaged ({reason.split(': ')[-1]}): salvaging its pages")
            self._open_salvage_copy(header)
        if self._reader is not None and self._reader.metadata.message_count and damage.start_ns is None:
            damage.start_ns = self._reader.metadata.start_time

    # -- salvage ---------------------------------------------------------------------------------------
    def _open_salvage_copy(self, header: bytes) -> None:
        (page_size,) = struct.unpack(">H", header[16:18])
        (page_count,) = struct.unpack(">I", header[28:32])
        page_size = 65536 if page_size == 1 else page_size
        self._tmpdir = tempfile.TemporaryDirectory(prefix="armpipe-salvage-")
        copy = Path(self._tmpdir.name) / self.path.name
        shutil.copyfile(self.path, copy)
        with copy.open("r+b") as handle:
            if handle.seek(0, 2) < page_size * page_count:
                handle.truncate(page_size * page_count)  # sparse: the missing pages read as zeros
        try:
            self._salvage = apsw.Connection(
                f"file:{copy}?immutable=1", flags=apsw.SQLITE_OPEN_READONLY | apsw.SQLITE_OPEN_URI
            )
        except apsw.Error as err:
            self.close()
            raise RecordingError(
                f"damaged sqlite3 database cannot be opened ({_reason(err)})", path=self.path
            ) from None

    def _salvage_topics(self, connection: apsw.Connection) -> list[Channel]:
        try:
            definitions: dict[str, Definition] = {}
            tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if "message_definitions" in tables:
                for name, encoding, text in connection.execute(
                    "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
                ):
                    msgtype = normalized_msgtype(name)
                    definitions[msgtype] = Definition(msgtype, text, _DEFINITION_FORMATS.get(encoding, ""))
            rows = list(connection.execute("SELECT id, name, type, serialization_format FROM topics"))
        except apsw.Error as err:
            raise RecordingError(
                f"damaged rosbag2 sqlite3 file: its topic table is lost ({_reason(err)})", path=self.path
            ) from None
        counts: dict[int, int] = {}
        for topic_id, _, _ in self._salvaged_rows(connection):
            counts[topic_id] = counts.get(topic_id, 0) + 1
        return [
            Channel(
                name,
                normalized_msgtype(msgtype),
                fmt,
                counts.get(topic_id, 0),
                definitions.get(normalized_msgtype(msgtype)),
            )
            for topic_id, name, msgtype, fmt in rows
        ]

    def _salvaged_rows(self, connection: apsw.Connection) -> Iterator[tuple[int, int, bytes]]:
        """(topic_id, timestamp, data) of every readable row in rowid order; the cut is reported once."""
        read = 0
        last: int | None = None
        try:
            for topic_id, timestamp, data in connection.execute("SELECT topic_id, timestamp, data FROM messages"):
                if not isinstance(timestamp, int) or not isinstance(data, bytes):
                    continue  # a row whose pages are lost
                read += 1
                last = timestamp if last is None else max(last, timestamp)
                if self._damage.start_ns is None:
                    self._damage.start_ns = timestamp
                yield topic_id, timestamp, data
        except apsw.Error as err:
            self._damage.lost(truncation_problem(self._damage, self.path.name, "a lost page", _reason(err), read, last))

    def _salvaged_batches(
        self, connection: apsw.Connection, names: dict[int, str], wanted: set[int]
    ) -> Iterator[list[TimedRaw]]:
        """The wanted rows in rowid order, a bounded batch at a time."""
        batch: list[TimedRaw] = []
        size = 0
        for topic_id, timestamp, data in self._salvaged_rows(connection):
            if topic_id not in wanted:
                continue
            batch.append((timestamp, names[topic_id], data))
            size += len(data)
            if len(batch) >= SALVAGE_BATCH_ROWS or size >= SALVAGE_BATCH_BYTES:
                yield batch
                batch, size = [], 0
        yield batch

    def _note_disorder(self) -> None:
        self._damage.note(f"{self.path.name}: salvaged rows are out of log-time order; their order is approximate")

    # -- source interface --------------------------------------------------------------------------------
    def channels(self) -> list[Channel]:
        if self._reader is None:
            if self._salvaged_channels is None:
                if self._salvage is None:
                    raise RecordingError("database is closed", path=self.path)
                self._salvaged_channels = self._salvage_topics(self._salvage)
            return self._salvaged_channels
        out = []
        for c in self._reader.connections:
            msgtype = normalized_msgtype(c.msgtype)
            fmt = {"MSG": "msg", "IDL": "idl"}.get(c.msgdef.format.name, "")
            definition = Definition(msgtype, c.msgdef.data, fmt) if fmt else None
            out.append(Channel(c.topic, msgtype, c.ext.serialization_format, c.msgcount, definition))
        return out

    def raw(self, topics: frozenset[str] | None) -> Iterator[TimedRaw]:
        if self._reader is None:
            if self._salvage is None:
                raise RecordingError("database is closed", path=self.path)
            names = {row[0]: row[1] for row in self._salvage.execute("SELECT id, name FROM topics")}
            wanted = {tid for tid, name in names.items() if topics is None or name in topics}
            if wanted:
                yield from ordered_by_log_time(
                    self._salvaged_batches(self._salvage, names, wanted), self._note_disorder
                )
            return
        wanted = [c for c in self._reader.connections if topics is None or c.topic in topics]
        if not wanted:
            return
        read = 0
        last: int | None = None
        try:
            for connection, timestamp, data in self._reader.messages(wanted):
                read += 1
                last = timestamp
                yield timestamp, connection.topic, data
        except apsw.Error as err:
            self._damage.lost(truncation_problem(self._damage, self.path.name, "a lost page", _reason(err), read, last))

    def close(self) -> None:
        if self._reader is not None and self._reader.dbconn is not None:
            self._reader.close()
        if self._salvage is not None:
            self._salvage.close()
            self._salvage = None
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None


def _storage_header(path: Path) -> bytes:
    """The 100-byte database header; RecordingError when the file is not SQLite or too short to hold it."""
    try:
        with path.open("rb") as handle:
            header = handle.read(HEADER_BYTES)
    except OSError as err:
        raise RecordingError(f"cannot read rosbag2 sqlite3 file ({err.strerror or err})", path=path) from None
    if not header:
        raise RecordingError("rosbag2 sqlite3 file is empty", path=path)
    if not header.startswith(MAGIC[: len(header)]):  # (a shorter file must be the magic's start)
        raise RecordingError("not an SQLite database (no 'SQLite format 3' header)", path=path)
    if len(header) < HEADER_BYTES:
        raise RecordingError(f"sqlite3 database truncated inside its header ({len(header)} bytes)", path=path)
    return header


def is_sqlite3(head: bytes) -> bool:
    return head.startswith(MAGIC)
