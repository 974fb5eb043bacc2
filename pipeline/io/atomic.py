"""Atomic output writes: write to a temporary sibling, fsync, then rename over the target.

A run killed at any point leaves either the previous file or the new one, never a half file.

Temporaries are named ``.NAME.armpipe-HOST-PID-RANDOM.tmp`` (HOST: 8 hex digits of a hash of the host name, PID:
the writing process). The clean-up sweep deletes only such names, only from this host, only when that process is
gone, and only within armpipe's own output layout (``--out``, its folders and their folders), so a user's own
``.*.tmp`` files, a live run's temporaries and unrelated trees below ``--out`` are never touched.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import socket
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pipeline.errors import OutputError

# armpipe's deepest output is DIR/ingest/<recording>/<file>: two folder levels below the root.
SWEEP_DEPTH = 2
_MARKER = "armpipe"
_TEMP_RE = re.compile(r"^\..+\.armpipe-(?P<host>[0-9a-f]{8})-(?P<pid>[0-9]+)-[A-Za-z0-9_]+\.tmp$")
_umask_lock = threading.Lock()


def _host_tag() -> str:
    return hashlib.sha256(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:8]


def current_umask() -> int:
    """The process umask, read without changing it where the OS allows (/proc on Linux).

    The fallback (set and restore) is serialised here, but another thread creating a file in that instant would
    still see umask 0; Linux never takes it.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _umask_lock:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def umask_mode(directory: bool = False) -> int:
    """The mode ``open()`` / ``mkdir()`` would give a new file (0666) or folder (0777) under the current umask."""
    return (0o777 if directory else 0o666) & ~current_umask()


def apply_umask_mode(path: str | Path) -> None:
    """Give ``path`` (a file, or a folder and everything in it) the modes a plain write would have given it.

    For outputs staged in ``tempfile.mkstemp`` (0600) or ``mkdtemp`` (0700) folders before their rename.
    """
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        os.chmod(path, umask_mode(directory=True))
        for sub in path.rglob("*"):
            if not sub.is_symlink():
                os.chmod(sub, umask_mode(directory=sub.is_dir()))
    else:
        os.chmod(path, umask_mode())


def temp_prefix(name: str) -> str:
    """The start of an armpipe temporary's name for a target called ``name`` (mkstemp adds RANDOM.tmp)."""
    return f".{name}.{_MARKER}-{_host_tag()}-{os.getpid()}-"


def check_writable_beside(target: str | Path) -> None:
    """Make ``target``'s folder and prove something can be created in it (a temporary folder, removed), before
    an output's work starts; OutputError naming ``target`` when not (under /proc, a read-only mount: root's
    access() says yes there)."""
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        os.rmdir(tempfile.mkdtemp(prefix=".armpipe-probe-", dir=target.parent))
    except OSError as err:
        raise OutputError(f"cannot be written ({err.strerror or err})", path=target) from None


@contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success it is renamed onto ``target``."""
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=temp_prefix(target.name), suffix=".tmp", dir=target.parent)
    except OSError as err:  # nothing written yet: one line naming the target (OUT under /proc, a read-only mount)
        raise OutputError(f"cannot be written ({err.strerror or err})", path=target) from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        # mkstemp makes 0600; outputs get what open() would give them (0644 under umask 022), so that colleagues
        # on shared storage can read them. The writer may have replaced the file, hence chmod by path.
        os.chmod(tmp, umask_mode())
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def remove_stale_temporaries(root: str | Path, max_depth: int = SWEEP_DEPTH) -> int:
    """Delete armpipe temporaries that a killed run left under ``root``; return how many.

    Only names :func:`atomic_path` makes, written on this host by a process that no longer exists, in ``root``
    and at most ``max_depth`` folder levels below it (symlinked folders are not followed).
    """
    root = Path(root)
    if not root.is_dir():
        return 0
    host = _host_tag()
    removed = 0
    level = [root]
    for depth in range(max_depth + 1):
        below: list[Path] = []
        for folder in level:
            try:
                entries = list(os.scandir(folder))
            except OSError:
                continue
            for entry in entries:
                try:
                    if entry.is_dir(follow_symlinks=False):
                        if depth < max_depth:
                            below.append(Path(entry.path))
                        continue
                    if not entry.is_file(follow_symlinks=False):
                        continue
                except OSError:
                    continue
                m = _TEMP_RE.match(entry.name)
                if m is None or m["host"] != host or _process_alive(int(m["pid"])):
                    continue
                try:
                    os.unlink(entry.path)
                    removed += 1
                except FileNotFoundError:
                    pass
        level = below
    return removed


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    except (OverflowError, OSError):
        return False
    return True


def write_atomic(target: str | Path, writer: Callable[[Path], Any]) -> Path:
    """Call ``writer(tmp_path)`` and move the result onto ``target`` atomically."""
    with atomic_path(target) as tmp:
        writer(tmp)
    return Path(target)


def write_bytes_atomic(target: str | Path, data: bytes) -> Path:
    return write_atomic(target, lambda p: p.write_bytes(data))


def write_text_atomic(target: str | Path, text: str) -> Path:
    return write_atomic(target, lambda p: p.write_text(text, encoding="utf-8"))


def write_json_atomic(target: str | Path, obj: Any, *, sort_keys: bool = True) -> Path:
    """Deterministic JSON (sorted keys, or ``obj``'s own order when it is deterministic; fixed indent) written
    atomically."""
    text = json.dumps(obj, indent=2, sort_keys=sort_keys, allow_nan=False, default=_json_default) + "\n"
    return write_text_atomic(target, text)


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
