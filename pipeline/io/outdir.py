"""The output folder of a run: checked before any work, and locked while a run writes into it.

A second run into the same ``--out`` is refused (exit 2) instead of leaving samples from one run and the
report of another. A lock left by a killed run (its process is gone) is taken over.
"""

from __future__ import annotations

import os
import socket
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from pipeline.errors import ConfigError
from pipeline.textsafe import safe_text

LOCK_NAME = ".armpipe.lock"


def _real(path: str | Path) -> Path:
    """Where ``path`` leads: every symlink resolved (of the part that exists), ``..`` taken after them."""
    return Path(os.path.realpath(path))


def refuse_writing_over(out: str | Path, inputs: Iterable[str | Path], option: str = "--out") -> None:
    """Refuse, before any work, an output that is (or lies inside) an input: whatever path or symlink leads
    there, the same file by another name (a hard link) included. Inputs, recordings above all, are never
    written to."""
    real_out = _real(out)
    for src in inputs:
        real_src = _real(src)
        same = real_out == real_src
        if not same and real_out.exists() and real_src.exists():
            try:
                same = os.path.samefile(real_out, real_src)
            except OSError:
                same = False
        if same:
            raise ConfigError(f"{option} is the input {safe_text(src)}: inputs are never written to", path=out)
        if real_src.is_dir() and real_src in real_out.parents:
            raise ConfigError(f"{option} is inside the input {safe_text(src)}: inputs are never written to", path=out)


def check_out_dir(out: Path, inputs: Sequence[Path] = (), option: str = "--out") -> Path:
    """Refuse, in one line, an ``--out`` (or another ``option`` naming an output folder: ``--cache``) that
    cannot hold a run's outputs (not a directory, not writable, or an input or inside one, symlinks
    resolved); returns it resolved."""
    if str(out).strip() == "":
        raise ConfigError(f"{option} is empty: name a directory for the outputs")
    resolved = Path(os.path.abspath(out))
    if resolved.exists() and not resolved.is_dir():
        raise ConfigError(f"{option} exists and is not a directory", path=out)
    refuse_writing_over(out, inputs, option)
    probe = resolved
    while not probe.exists():
        probe = probe.parent
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} is not writable ({probe} does not allow it)", path=out)
    try:  # access() says yes to root everywhere: /proc, /sys, a read-only bind mount only refuse a real write
        os.rmdir(tempfile.mkdtemp(prefix=".armpipe-probe-", dir=probe))
    except OSError as err:
        raise ConfigError(f"{option} is not writable ({probe}: {err.strerror or err})", path=out) from None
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


MANIFEST_NAME = ".armpipe-outputs.json"  # the files the last run published, relative to --out, sorted

# What a run left before runs kept a manifest: its files by name, so a folder of an older run is cleaned as well
# (only where qa/summary.json says an armpipe run wrote it). Nothing else under --out is ever removed.
LEGACY_OUTPUTS = (
    "samples.parquet",
    "splits/*.parquet",
    "qa/summary.json",
    "qa/report.html",
    "models/*.onnx",
    "models/*.card.json",
    "models/scaler_params.json",
    "models/train.csv",
    "models/val.csv",
    "models/test.csv",
    "metrics.json",
    "headline.json",
    "figures/*.png",
    "plots/*.csv",
    "calibration/robot.yaml",
    "calibration/calibration.json",
)


def previous_outputs(out: Path) -> set[str]:
    """The files (relative, posix) that the previous run published into ``out``: its manifest's, or for a run
    from before manifests, its outputs by name; empty when ``out`` holds no armpipe run."""
    import json

    manifest = out / MANIFEST_NAME
    if manifest.is_file():
        try:
            listed = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            listed = None
        if isinstance(listed, list):
            return {p for p in listed if isinstance(p, str) and _inside(out, p)}
    try:
        summary = json.loads((out / "qa" / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return set()
    if not (isinstance(summary, dict) and ("armpipe_version" in summary or "summary_version" in summary)):
        return set()
    found = {str(p.relative_to(out).as_posix()) for pattern in LEGACY_OUTPUTS for p in out.glob(pattern)}
    return {p for p in found if (out / p).is_file() and not (out / p).is_symlink()}


def _inside(out: Path, relative: str) -> bool:
    """A manifest entry names a file below ``out`` (never ``..``, never absolute, never a hidden entry)."""
    parts = Path(relative).parts
    return (
        bool(parts)
        and not Path(relative).is_absolute()
        and not any(p in ("", ".", "..") for p in parts)
        and not (parts[0].startswith("."))
    )


def publish(work: Path, out: Path) -> None:
    """Move every file of ``work`` to the same place under ``out`` (each an atomic rename), the QA report
    last; record them in ``out``'s manifest; then remove the previous run's files that this run did not write
    (a --skip-train rerun leaves no old models beside new samples), and ``work``.

    ``out`` then holds one run's outputs, all of a piece. A run killed half way through publishing leaves
    files of both; the next run into ``out`` removes the old ones (they are in the previous manifest)."""
    import shutil

    from pipeline.io.atomic import write_json_atomic

    old = previous_outputs(out)
    files = sorted(p for p in work.rglob("*") if p.is_file())
    files.sort(key=lambda p: (p.relative_to(work).parts[0] == "qa", str(p)))
    new = sorted(src.relative_to(work).as_posix() for src in files)
    # the manifest lists old and new until the new files are all in place, so no kill loses track of a file
    write_json_atomic(out / MANIFEST_NAME, sorted(old | set(new)))
    for src in files:
        dest = out / src.relative_to(work)
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dest)
    write_json_atomic(out / MANIFEST_NAME, new)
    real_out = _real(out)
    for stale in sorted(old - set(new)):
        path = out / stale
        if not _real(path.parent).is_relative_to(real_out):
            continue  # through a symlinked folder to somewhere else: never removed
        if path.is_symlink() or path.is_file():
            path.unlink(missing_ok=True)
        parent = path.parent
        while parent != out and parent.is_dir() and not any(parent.iterdir()):
            parent.rmdir()
            parent = parent.parent
    shutil.rmtree(work, ignore_errors=True)
