"""rosbag2 directories: metadata.yaml plus one or more storage files (sqlite3 or MCAP).

The topic list (zero-count topics included) comes from metadata.yaml; messages come from the storage
files, each read by its own source and merged by log time (split files may overlap at their edges).
A storage file listed but missing, or one that cannot be read at all (not SQLite or MCAP, cut inside its
header, a per-file zstd stream that does not decompress), loses its own messages (reported); the others
are read. A file listed twice is read once. Per-file zstd compression is undone into a temporary
directory, never beyond what leaves KEEP_FREE_BYTES free there (a zstd stream of zeros is 30000 times its
size: a hostile or oversized file is refused, not allowed to fill the disk); per-message compression on
the fly (a payload that does not decompress is skipped, counted).
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path, PurePath
from typing import Any

import zstandard

from pipeline.errors import RecordingError
from pipeline.readers._base import METADATA, Channel, Damage, Recording, Source, TimedRaw, seconds
from pipeline.readers._mcap import McapSource
from pipeline.readers._sqlite3 import Sqlite3Source
from pipeline.readers._typestores import normalized_msgtype
from pipeline.yamlfile import read_yaml

STORAGES: dict[str, tuple[str, type[McapSource] | type[Sqlite3Source]]] = {
    "sqlite3": ("rosbag2-sqlite3", Sqlite3Source),
    "mcap": ("rosbag2-mcap", McapSource),
}


MAX_MESSAGE_BYTES = 1 << 30  # a per-message zstd payload decompressing to more is skipped as damaged
KEEP_FREE_BYTES = 1 << 30  # per-file zstd output stops before leaving less free where it is written
COPY_BLOCK_BYTES = 1 << 20
ZSTD_FRAME_HEADER_MAX_BYTES = 18  # magic 4 + frame header at most 14: enough for its content size


class _MessageCompressed:
    """A source whose payloads are each zstd-compressed (rosbag2 compression_mode: message); a payload
    that does not decompress is skipped and counted (``Damage.skip``)."""

    def __init__(self, inner: Source, damage: Damage) -> None:
        self.inner = inner
        self.path = inner.path
        self._damage = damage
        self._zstd = zstandard.ZstdDecompressor()

    def channels(self) -> list[Channel]:
        return self.inner.channels()

    def raw(self, topics: frozenset[str] | None) -> Iterator[TimedRaw]:
        for log_time, topic, data in self.inner.raw(topics):
            try:
                # at most one byte past the limit is decompressed: a small payload of compressed zeros must
                # not be able to exhaust memory (zstd compresses zeros about 30000:1)
                payload = self._zstd.stream_reader(bytes(data)).read(MAX_MESSAGE_BYTES + 1)
                if len(payload) > MAX_MESSAGE_BYTES:
                    raise zstandard.ZstdError(f"decompresses to more than {MAX_MESSAGE_BYTES >> 20} MiB")
            except zstandard.ZstdError as err:
                self._damage.skip(
                    topic,
                    (log_time, len(data)),
                    "do not decompress (rosbag2 per-message zstd)",
                    f"at log time {seconds(log_time, self._damage.start_ns):.3f} s in {self.path.name}: {err}",
                )
                continue
            yield log_time, topic, payload

    def close(self) -> None:
        self.inner.close()


class Rosbag2Recording(Recording):
    """A rosbag2 directory; owns the temporary directory of decompressed files, if any."""

    def __init__(self, *args: Any, tmpdir: tempfile.TemporaryDirectory[str] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._tmpdir = tmpdir

    def close(self) -> None:
        super().close()
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None


def _metadata(path: Path) -> dict[str, Any]:
    # bounded: an alias bomb or a huge file is refused, not expanded
    data = read_yaml(path / METADATA, METADATA, error=RecordingError, where=path)
    info = data.get("rosbag2_bagfile_information") if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise RecordingError(f"{METADATA} has no rosbag2_bagfile_information: not a rosbag2 recording", path=path)
    return info


def _declared_topics(path: Path, info: dict[str, Any]) -> dict[str, tuple[str, int]]:
    declared: dict[str, tuple[str, int]] = {}
    try:
        for entry in info.get("topics_with_message_count") or []:
            topic = entry["topic_metadata"]
            if topic.get("serialization_format", "cdr") != "cdr":
                raise RecordingError(
                    f"topic {topic['name']}: serialization format {topic['serialization_format']!r} is not supported",
                    path=path,
                )
            declared[topic["name"]] = (normalized_msgtype(topic["type"]), int(entry.get("message_count", 0)))
    except (KeyError, TypeError, ValueError) as err:
        raise RecordingError(f"{METADATA}: malformed topic list ({err!r})", path=path) from None
    return declared


def open_rosbag2(path: Path) -> Recording:
    info = _metadata(path)
    storage_id = info.get("storage_identifier")
    if storage_id not in STORAGES:
        raise RecordingError(f"rosbag2 storage {storage_id!r} is not supported (expected sqlite3 or mcap)", path=path)
    fmt, source_type = STORAGES[storage_id]
    declared = _declared_topics(path, info)
    listed = [PurePath(str(name)).name for name in info.get("relative_file_paths") or []]
    if not listed:
        raise RecordingError(f"{METADATA} lists no storage files", path=path)
    names = list(dict.fromkeys(listed))  # a file listed twice is still one file
    mode = str(info.get("compression_mode") or "").lower()
    if mode not in ("", "none", "file", "message"):
        raise RecordingError(f"rosbag2 compression mode {mode!r} is not supported", path=path)
    if mode in ("file", "message") and str(info.get("compression_format") or "") != "zstd":
        raise RecordingError(f"rosbag2 compression {info.get('compression_format')!r} is not supported", path=path)

    damage = Damage()
    if len(names) < len(listed):
        twice = sorted({name for name in listed if listed.count(name) > 1})
        damage.note(f"{METADATA} lists storage file {', '.join(twice)} more than once: each is read once")
    start = (info.get("starting_time") or {}).get("nanoseconds_since_epoch")
    if isinstance(start, int) and info.get("message_count"):
        damage.start_ns = start
        duration = (info.get("duration") or {}).get("nanoseconds")
        damage.expected_s = duration / 1e9 if isinstance(duration, int) and duration > 0 else None
    present = [path / name for name in names if (path / name).is_file()]
    for name in names:
        if not (path / name).is_file():
            damage.lost(f"storage file {name} listed in {METADATA} is missing: its messages are lost")
    if not present:
        raise RecordingError(f"none of the storage files listed in {METADATA} exists", path=path)

    tmpdir = None
    sources: list[Source] = []
    unreadable: list[RecordingError] = []
    try:
        if mode == "file":
            tmpdir = tempfile.TemporaryDirectory(prefix="armpipe-rosbag2-")
        for file in present:
            try:  # one unreadable storage file loses its own messages, not the recording's
                storage = _decompressed(file, Path(tmpdir.name)) if tmpdir is not None else file
                source: Source = source_type(storage, damage)
            except RecordingError as err:
                unreadable.append(err)
                damage.lost(f"storage file {file.name} cannot be read ({err.problem}): its messages are lost")
                continue
            sources.append(_MessageCompressed(source, damage) if mode == "message" else source)
    except BaseException:
        for source in sources:
            source.close()
        if tmpdir is not None:
            tmpdir.cleanup()
        raise
    if not sources:
        if tmpdir is not None:
            tmpdir.cleanup()
        if len(unreadable) == 1:
            raise unreadable[0]  # the one storage file's own error, which names it
        each = "; ".join(f"{Path(err.path or '').name}: {err.problem}" for err in unreadable)
        raise RecordingError(f"no storage file is readable ({each})", path=path)
    return Rosbag2Recording(path, fmt, sources, damage, declared=declared, tmpdir=tmpdir)


def room_for_output(folder: Path) -> int:
    """Bytes that may be written into ``folder`` while KEEP_FREE_BYTES stay free on its file system."""
    return max(shutil.disk_usage(folder).free - KEEP_FREE_BYTES, 0)


def _decompressed(file: Path, folder: Path) -> Path:
    """``file`` (a per-file zstd storage file) decompressed into ``folder``: RecordingError when it does not
    decompress, or when its output would leave less than KEEP_FREE_BYTES free there (refused before writing
    when its frame declares its size, else when the output reaches the limit; what was written is removed)."""
    target = folder / (file.name[: -len(".zstd")] if file.name.endswith(".zstd") else file.name)
    room = room_for_output(folder)
    too_big = RecordingError(
        f"per-file zstd decompresses to more than the {room >> 20} MiB that {folder.parent} can take "
        f"(keeping {KEEP_FREE_BYTES >> 30} GiB free): not read; point TMPDIR at a larger disk if it is genuine",
        path=file,
    )
    written = 0
    try:
        with file.open("rb") as src:
            try:
                declared = zstandard.frame_content_size(src.read(ZSTD_FRAME_HEADER_MAX_BYTES))  # -1: not declared
            except zstandard.ZstdError:  # not a plain frame header: the stream below decides
                declared = -1
            if declared > room:
                raise too_big
            src.seek(0)
            with target.open("wb") as dst:
                reader = zstandard.ZstdDecompressor().stream_reader(src)
                while block := reader.read(COPY_BLOCK_BYTES):
                    written += len(block)
                    if written > room:
                        raise too_big
                    dst.write(block)
    except RecordingError:
        target.unlink(missing_ok=True)
        raise
    except zstandard.ZstdError as err:
        target.unlink(missing_ok=True)
        raise RecordingError(f"per-file zstd does not decompress ({err})", path=file) from None
    except OSError as err:  # the temporary folder full after all, or not writable
        target.unlink(missing_ok=True)
        raise RecordingError(f"per-file zstd cannot be decompressed into {folder.parent} ({err})", path=file) from None
    return target
