"""Opening recordings: which reader a path needs, and which recordings a set of paths names."""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path

from pipeline.errors import ConfigError, PipelineError, RecordingError
from pipeline.readers._base import METADATA, Damage, Recording, RecordingReader
from pipeline.textsafe import safe_text

log = logging.getLogger(__name__)

# Each format's reader is imported when a recording needs it: listing recordings (the parent of a batch) and
# reading an MCAP file import neither rosbags' rosbag1/rosbag2 readers nor apsw (about 0.1-0.4 s of start-up).
RECORDING_SUFFIXES = (".mcap", ".bag")
_HEAD_BYTES = 16


def is_mcap(head: bytes) -> bool:
    from pipeline.readers._mcap import is_mcap

    return is_mcap(head)


def is_ros1_bag(head: bytes) -> bool:
    from pipeline.readers._ros1bag import is_ros1_bag

    return is_ros1_bag(head)


def is_sqlite3(head: bytes) -> bool:
    from pipeline.readers._sqlite3 import is_sqlite3

    return is_sqlite3(head)


def open_rosbag2(path: Path) -> Recording:
    from pipeline.readers._rosbag2 import open_rosbag2

    return open_rosbag2(path)


def _open_mcap(path: Path) -> Recording:
    from pipeline.readers._mcap import McapSource

    damage = Damage()
    source = McapSource(path, damage)
    try:
        fmt = "mcap-ros1" if source.profile == "ros1" else "mcap-ros2"
    except BaseException:
        source.close()
        raise
    return Recording(path, fmt, [source], damage)


def _open_ros1_bag(path: Path) -> Recording:
    from pipeline.readers._ros1bag import Ros1BagSource

    damage = Damage()
    return Recording(path, "ros1-bag", [Ros1BagSource(path, damage)], damage)


def _open_db3(path: Path) -> Recording:
    """A bare rosbag2 sqlite3 file (no metadata.yaml): topics and counts come from the database."""
    from pipeline.readers._sqlite3 import Sqlite3Source

    damage = Damage()
    return Recording(path, "rosbag2-sqlite3", [Sqlite3Source(path, damage)], damage)


# File content -> reader. Detection is by magic bytes, not by suffix, so a misnamed file still opens
# and a non-recording named .mcap gets a clear message.
FILE_OPENERS: tuple[tuple[Callable[[bytes], bool], Callable[[Path], Recording]], ...] = (
    (is_mcap, _open_mcap),
    (is_ros1_bag, _open_ros1_bag),
    (is_sqlite3, _open_db3),
)


def open_recording(path: str | Path) -> RecordingReader:
    """Open a recording read-only: an MCAP file, a ROS 1 bag, or a rosbag2 directory (or its metadata.yaml).

    Use as a context manager. Raises RecordingError (one line, naming the path) when the path does not
    exist, is empty, is not a recording, or has an unknown layout. Damage that still leaves something
    readable is not an error: it is described in ``reader.problems`` and flagged by ``reader.truncated``.
    """
    path = Path(path)
    if path.name == METADATA and path.is_file():
        path = path.parent
    if not path.exists():
        raise RecordingError(_not_found(path), path=path)
    try:
        if path.is_dir():
            if (path / METADATA).is_file():
                return open_rosbag2(path)
            raise RecordingError(
                f"directory without {METADATA}: not a rosbag2 recording (a folder of recordings is for "
                "`armpipe run`; name one recording in it)",
                path=path,
            )
        if not path.is_file():
            raise RecordingError("not a regular file", path=path)
        if path.stat().st_size == 0:
            raise RecordingError("empty file", path=path)
        with path.open("rb") as handle:
            head = handle.read(_HEAD_BYTES)
        for matches, opener in FILE_OPENERS:
            if matches(head):
                return opener(path)
        raise RecordingError("not a recording (expected an MCAP file, a ROS 1 bag or a rosbag2 directory)", path=path)
    except PipelineError:
        raise
    except PermissionError as err:
        raise RecordingError(f"cannot read ({err.strerror or 'permission denied'})", path=path) from None
    except OSError as err:  # each reader turns what its library raises on damaged bytes into a RecordingError
        raise RecordingError(f"cannot read recording ({err.strerror or err})", path=path) from None


def _not_found(path: Path) -> str:
    """Why ``path`` (which does not exist) is not there: a symbolic link names its missing target."""
    if path.is_symlink():
        try:
            return f"not found (a symbolic link to {safe_text(os.readlink(path))}, which does not exist)"
        except OSError:
            pass
    return "not found"


def _is_recording(path: Path) -> bool:
    """A folder entry that names a recording: a rosbag2 directory, or a .mcap / .bag entry of any kind. A link
    whose target is gone, or a FIFO, is kept, so the batch says it failed and why instead of dropping it."""
    if path.is_dir():
        return (path / METADATA).is_file()
    return path.suffix.lower() in RECORDING_SUFFIXES


def _recordings_below(folder: Path) -> list[Path]:
    found: list[Path] = []
    visited: set[str] = set()
    for root, dirs, files in os.walk(folder, followlinks=True):
        real = os.path.realpath(root)
        if real in visited:  # a symlink loop or a second link to a folder already searched
            dirs[:] = []
            continue
        visited.add(real)
        root_path = Path(root)
        keep = []
        for name in sorted(dirs):
            if name.startswith("."):
                continue
            if (root_path / name / METADATA).is_file():
                found.append(root_path / name)  # a rosbag2 directory: itself, not its storage files
            else:
                keep.append(name)
        dirs[:] = keep
        # hidden files too: macOS leaves a "._NAME.mcap" AppleDouble file beside each recording it copies
        found.extend(root_path / name for name in files if not name.startswith(".") and _is_recording(root_path / name))
    return sorted(found)


def find_recordings(paths: Sequence[str | Path]) -> list[Path]:
    """The recordings that ``paths`` name.

    A .mcap or .bag file, any other file named explicitly, and a rosbag2 directory (it holds metadata.yaml)
    stand for themselves; any other directory stands for every recording below it (files and rosbag2
    directories, recursively, symlinks followed, hidden entries skipped), sorted; a path that resolves to a
    recording already listed (a symlink to it) is read once, with a warning. Raises RecordingError
    for a path that does not exist and for a directory that holds no recording.
    """
    out: list[Path] = []
    seen: dict[Path, Path] = {}
    for item in paths:
        path = Path(item)
        if path.name == METADATA and path.is_file():
            path = path.parent
        if not path.exists():
            raise RecordingError(_not_found(path), path=path)
        if path.is_dir() and not (path / METADATA).is_file():
            below = _recordings_below(path)
            if not below:
                raise RecordingError(
                    "no recordings in this directory (looked for .mcap, .bag and rosbag2 directories)", path=path
                )
        else:
            below = [path]
        for recording in below:
            key = recording.resolve()
            first = seen.setdefault(key, recording)
            if first is recording:
                out.append(recording)
            elif recording != first:  # a symlink (or another path) to a recording already listed: said, not silent
                log.warning("%s: the same recording as %s, read once", safe_text(str(recording)), safe_text(str(first)))
    return out


def recording_size(path: str | Path) -> int:
    """A recording's bytes on disk: a file's size, a rosbag2 directory's files summed. OSError as stat raises."""
    path = Path(path)
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def recording_name(path: str | Path) -> str:
    """A recording's name in outputs: a file's stem, a rosbag2 directory's name (of the directory the path
    resolves to when it ends in ``.``, ``..`` or nothing, so ``bags/sub/..`` is named ``bags``)."""
    path = Path(path)
    if path.name == METADATA:
        path = path.parent
    if path.name in ("", ".", ".."):
        path = path.resolve()
    if path.is_dir():
        return path.name
    return path.stem


def check_unique_names(paths: Sequence[Path]) -> None:
    """Outputs name recordings by stem: two recordings with one stem cannot share a batch."""
    seen: dict[str, Path] = {}
    for p in paths:
        name = recording_name(p)
        if name in seen:
            raise ConfigError(
                f"recordings {seen[name]} and {p} share the name {name!r}; outputs name recordings by stem"
            )
        seen[name] = p
