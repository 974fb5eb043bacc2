"""The output folder of a run: checked before any work, and locked while a run writes into it.

A second run into the same ``--out`` is refused (exit 2) instead of leaving samples from one run and the
report of another. A lock left by a killed run (its process is gone) is taken over.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from pipeline.errors import ConfigError

LOCK_NAME = ".armpipe.lock"


def check_out_dir(out: Path, inputs: Sequence[Path] = ()) -> Path:
    """Refuse, in one line, an ``--out`` that cannot hold a run's outputs; returns it resolved."""
    if str(out).strip() == "":
        raise ConfigError("--out is empty: name a directory for the outputs")
    resolved = Path(os.path.abspath(out))
    if resolved.exists() and not resolved.is_dir():
        raise ConfigError("--out exists and is not a directory", path=out)
    for src in inputs:
        source = Path(os.path.abspath(src))
        if resolved == source or source in resolved.parents:
            raise ConfigError(f"--out is inside the input recording {src}: recordings are never written to", path=out)
    probe = resolved
    while not probe.exists():
        probe = probe.parent
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(f"--out is not writable ({probe} does not allow it)", path=out)
    return resolved


def _holder_alive(text: str) -> bool:
    host, _, pid = text.strip().partition(":")
    if host != socket.gethostname() or not pid.isdigit():
        return True  # another machine's run (shared storage): assume it is alive
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextmanager
def out_dir_lock(out: Path) -> Iterator[Path]:
    """Hold ``out/.armpipe.lock`` for the duration of a run (created atomically; removed at the end)."""
    out.mkdir(parents=True, exist_ok=True)
    lock = out / LOCK_NAME
    me = f"{socket.gethostname()}:{os.getpid()}"
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                holder = lock.read_text(encoding="utf-8")
            except OSError:
                holder = ""
            if holder and _holder_alive(holder):
                raise ConfigError(
                    f"another armpipe run ({holder.strip()}) is writing into this folder; wait for it or use "
                    f"another --out (remove {LOCK_NAME} if no run is going on)",
                    path=out,
                ) from None
            lock.unlink(missing_ok=True)  # a killed run's lock
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(me + "\n")
        break
    else:  # pragma: no cover - lost the race twice
        raise ConfigError("could not take the output lock", path=out)
    try:
        yield lock
    finally:
        try:
            if lock.read_text(encoding="utf-8").strip() == me:
                lock.unlink()
        except OSError:
            pass


STAGING_PREFIX = ".armpipe-staging-"


def staging_dir(out: Path) -> Path:
    """This run's staging folder inside ``out`` (same filesystem, so publishing is renames only)."""
    path = out / f"{STAGING_PREFIX}{socket.gethostname()}-{os.getpid()}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def remove_stale_staging(out: Path) -> int:
    """Remove staging folders of armpipe runs on this host whose process is gone; return how many."""
    import shutil

    removed = 0
    if not out.is_dir():
        return 0
    for entry in out.iterdir():
        if not (entry.name.startswith(STAGING_PREFIX) and entry.is_dir() and not entry.is_symlink()):
            continue
        host, _, pid = entry.name[len(STAGING_PREFIX) :].rpartition("-")
        if not _holder_alive(f"{host}:{pid}"):
            shutil.rmtree(entry, ignore_errors=True)
            removed += 1
    return removed


def publish(work: Path, out: Path) -> None:
    """Move every file of ``work`` to the same place under ``out`` (each an atomic rename), the QA report
    last, then remove ``work``."""
    files = sorted(p for p in work.rglob("*") if p.is_file())
    files.sort(key=lambda p: (p.relative_to(work).parts[0] == "qa", str(p)))
    for src in files:
        dest = out / src.relative_to(work)
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dest)
    import shutil

    shutil.rmtree(work, ignore_errors=True)
