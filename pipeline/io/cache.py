"""The per-recording cache of ``armpipe run``: a recording's ingest, sync and locate outputs, keyed by what they
depend on, so a growing archive costs only its new recordings.

A stage's key is everything its output depends on, and nothing else:

- the recording's bytes (xxh3-128 of the file, or of a rosbag2 folder's file names and bytes): not its path,
  name or mtime, so a renamed or moved recording is still reused, and an edited one never is. The digest detects
  changed content, not a forged one: xxh3-128 is a fast non-cryptographic hash (its 128 bits make an accidental
  collision of two different recordings negligible), and a user who can write the archive or the cache can
  change any result anyway;
- the params the stage reads (:data:`STAGE_PARAMS`, the same lists dvc.yaml's per-recording stages declare),
  plus the robot file's bytes for ingest (the LED tracker's FK hint and the joint names);
- its input entry's key (sync and locate read the ingest entry);
- the code: armpipe's version and a digest of its package source (:func:`code_digest`), so any change of
  armpipe, an upgrade or an edit, rebuilds the cache rather than trusting what older code wrote.

Layout (the recording's name appears nowhere: it is set when an entry is read)::

    CACHE/v2/<recording xxh3-128>/ingest-<key digest>/   store.py's per-recording files + key.json
    CACHE/v2/<recording xxh3-128>/sync-<key digest>/     table.parquet, figures.json, key.json
    CACHE/v2/<recording xxh3-128>/locate-<key digest>/   table.parquet, meta.json, key.json

``key.json`` holds the key and the xxh3-128 of every file of the entry; it is written last, into a temporary
folder that is then renamed into place, so an entry either is complete or does not exist under its name. An
entry is used only when its key.json matches the wanted key and every file's hash matches: a half-written,
damaged or edited entry is removed and rebuilt, never trusted. Entries of another armpipe version or code are
removed when the new one is written (they can never match again); entries of other params are kept (another run
may use them). A folder of another cache format (``CACHE/v1``, issue 24's, keyed by SHA-256) is removed at the
start of a run, with one line saying so (:meth:`RecordingCache.drop_other_formats`).
"""

from __future__ import annotations

import errno
import hashlib
import json
import logging
import os
import re
import secrets
import shutil
import socket
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import xxhash

from pipeline.io.outdir import _holder_alive
from pipeline.params import Params

log = logging.getLogger(__name__)

FORMAT = "v2"  # v1 (issue 24): SHA-256 digests; v2: xxh3-128 (issue 26)
_FORMAT_DIR = re.compile(r"v[0-9]+")
DEFAULT_DIRNAME = ".armpipe-cache"  # inside --out, unless `armpipe run --cache DIR`
KEY_FILE = "key.json"
HASHES_FILE = "hashes.json"  # a memo of recordings' digests by (path, size, mtime, ctime, inode): see content_digest
TMP_MARK = ".tmp-"
CHUNK_BYTES = 8 << 20

# The params each per-recording stage reads: its cache key here and its `params:` in dvc.yaml (scripts/dvc_yaml.py).
STAGE_PARAMS: dict[str, tuple[str, ...]] = {
    "ingest": (
        "topics",
        "detect",
        # with the robot: the LED tracker's FK hint (pipeline.vision.projection; camera.source is locate's)
        "camera.world_frame",
        "camera.optical_frame",
        "camera.world_to_camera_link",
        "sync.depth_tolerance_s",
        "sync.pairing_window_s",
    ),
    "sync": ("sync",),
    "locate": ("depth", "camera", "detect"),
}
STAGE_INPUTS: dict[str, tuple[str, ...]] = {"ingest": (), "sync": ("ingest",), "locate": ("ingest",)}
STAGES = tuple(STAGE_PARAMS)


def content_digest(path: str | Path) -> str:
    """xxh3-128 (hex) of a recording's bytes: a file's, or a rosbag2 folder's (each file's relative name and
    bytes, in sorted order). The name of the recording itself is not part of it. Non-cryptographic on purpose:
    it tells changed content from unchanged at the speed of the read (SHA-256 cost 0.55-0.65 ms of CPU a frame)."""
    path = Path(path)
    h = xxhash.xxh3_128()
    if path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.is_file())
        for f in files:
            h.update(f.relative_to(path).as_posix().encode("utf-8") + b"\0")
            h.update(f.stat().st_size.to_bytes(8, "little"))
            _hash_file(f, h)
    elif path.is_file():
        _hash_file(path, h)
    else:  # a FIFO or a device (/dev/zero) would block or never end; its processing says why it is refused
        raise OSError(errno.EINVAL, "not a regular file", str(path))
    return h.hexdigest()


def _hash_file(path: Path, h: Any) -> None:
    """Feed a file's bytes to ``h``: a small file in one read, a large one through one reused buffer (no new
    8 MB object per chunk)."""
    with open(path, "rb", buffering=0) as fh:
        if os.fstat(fh.fileno()).st_size <= CHUNK_BYTES:
            h.update(fh.readall())
            return
        buf = bytearray(CHUNK_BYTES)
        view = memoryview(buf)
        while n := fh.readinto(buf):
            h.update(view[:n])


def file_digest(path: Path) -> str:
    """xxh3-128 (hex) of one file's bytes: an entry's files, the robot file."""
    h = xxhash.xxh3_128()
    _hash_file(path, h)
    return h.hexdigest()


@cache
def code_digest() -> str:
    """A digest of armpipe's package source (every .py file and template under pipeline/, by relative name)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted(p for p in root.rglob("*") if p.suffix in (".py", ".j2") and "__pycache__" not in p.parts):
        h.update(f.relative_to(root).as_posix().encode("utf-8") + b"\0")
        _hash_file(f, h)
    return h.hexdigest()[:16]


def armpipe_version() -> str:
    from pipeline import __version__

    return __version__


def param_values(params: Params, names: Iterable[str]) -> dict[str, Any]:
    """``{"topics": {...}, "camera.world_frame": "world", ...}``: the named sections or dotted keys, as plain data."""
    out: dict[str, Any] = {}
    for name in names:
        section, _, key = name.partition(".")
        value = params.section(section)
        out[name] = value.get(key) if key else value
    return out


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


@dataclass(frozen=True)
class EntryKey:
    """What one stage's output for one recording depends on."""

    stage: str
    recording_digest: str  # content_digest of the recording
    params: dict[str, Any]
    inputs: dict[str, str] = field(default_factory=dict)  # input stage -> its key's digest
    armpipe_version: str = field(default_factory=armpipe_version)
    code: str = field(default_factory=code_digest)

    def as_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "stage": self.stage,
            "recording_digest": self.recording_digest,
            "params": self.params,
            "inputs": self.inputs,
            "armpipe_version": self.armpipe_version,
            "code": self.code,
        }

    @property
    def digest(self) -> str:
        return hashlib.sha256(_canonical(self.as_dict()).encode("utf-8")).hexdigest()[:20]

    @property
    def dirname(self) -> str:
        return f"{self.stage}-{self.digest}"


def recording_keys(recording_digest: str, params: Params, robot_digest: str) -> dict[str, EntryKey]:
    """The ingest, sync and locate keys of one recording under ``params`` (those the per-recording pass runs)."""
    keys: dict[str, EntryKey] = {}
    for stage in STAGES:
        values = param_values(params, STAGE_PARAMS[stage])
        if stage == "ingest":
            values["robot_digest"] = robot_digest
        inputs = {s: keys[s].digest for s in STAGE_INPUTS[stage]}
        keys[stage] = EntryKey(stage, recording_digest, values, inputs)
    return keys


def _differences(old: dict[str, Any], new: dict[str, Any]) -> str:
    """Why an entry of the same recording and stage does not match: version, code or which params."""
    if old.get("format") != new["format"]:
        return f"cache format {old.get('format')} (this armpipe writes {new['format']})"
    if old.get("armpipe_version") != new["armpipe_version"]:
        return f"written by armpipe {old.get('armpipe_version')} (this is {new['armpipe_version']})"
    if old.get("code") != new["code"]:
        return f"written by other armpipe code ({old.get('code')}; this is {new['code']})"
    params = sorted(
        k
        for k in set(old.get("params", {})) | set(new["params"])
        if old.get("params", {}).get(k) != new["params"].get(k)
    )
    if params:
        return "params changed: " + ", ".join(params)
    return "its input changed"


class RecordingCache:
    """The cache folder; ``stats`` counts, per stage, entries ``reused``, ``built`` and ``rebuilt``."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.base = self.root / FORMAT
        self.stats: Counter[str] = Counter()
        self.outdated: Counter[str] = Counter()  # why entries of other armpipe versions or code were not used
        self._memo: dict[str, Any] | None = None
        self._memo_dirty = False

    def content_digest(self, path: str | Path) -> str:
        """:func:`content_digest`, remembered by the file's (or folder's files') path, size, mtime, ctime and
        inode, so a rerun over an unchanged archive does not read every recording again. Any write to a file
        changes its ctime, which no tool can set back: an edited recording is always hashed again."""
        if self._memo is None:
            try:
                memo = json.loads((self.base / HASHES_FILE).read_text(encoding="utf-8"))
            except (OSError, ValueError):
                memo = {}
            self._memo = memo if isinstance(memo, dict) else {}
        where = os.path.abspath(path)
        stamp = _stat_stamp(Path(path))
        known = self._memo.get(where)
        if isinstance(known, list) and len(known) == 2 and known[0] == stamp:
            return known[1]
        digest = content_digest(path)
        self._memo[where] = [stamp, digest]
        self._memo_dirty = True
        return digest

    def save_hashes(self) -> None:
        from pipeline.io.atomic import write_json_atomic

        if self._memo is not None and self._memo_dirty:
            self.base.mkdir(parents=True, exist_ok=True)
            write_json_atomic(self.base / HASHES_FILE, dict(sorted(self._memo.items())))
            self._memo_dirty = False

    def entry_dir(self, key: EntryKey) -> Path:
        return self.base / key.recording_digest / key.dirname

    def sweep(self) -> int:
        """Remove temporary entry folders of writers on this host that are gone (a killed run); return how many."""
        removed = 0
        if not self.base.is_dir():
            return 0
        for rec in self.base.iterdir():
            if not rec.is_dir() or rec.name.startswith("."):
                continue
            for d in rec.iterdir():
                if TMP_MARK not in d.name:
                    continue
                if not _holder_alive(_temporary_holder(d.name)):
                    shutil.rmtree(d, ignore_errors=True)
                    removed += 1
        return removed

    def drop_other_formats(self) -> int:
        """Remove the folders of other cache formats (``CACHE/v1`` beside this armpipe's ``CACHE/v2``: keyed by
        other digests, no lookup can ever find them), saying so in one line; return how many entries they held."""
        if not self.root.is_dir():
            return 0
        entries = 0
        for old in sorted(self.root.iterdir()):
            killed = TMP_MARK in old.name and _FORMAT_DIR.fullmatch(old.name.split(TMP_MARK)[0][1:])
            if killed and old.name.startswith(".") and not _holder_alive(_temporary_holder(old.name)):
                shutil.rmtree(old, ignore_errors=True)  # a removal killed halfway
                continue
            if not old.is_dir() or old.name == FORMAT or not _FORMAT_DIR.fullmatch(old.name):
                continue
            n = sum(1 for rec in old.iterdir() if rec.is_dir() for d in rec.iterdir() if TMP_MARK not in d.name)
            if n:
                log.warning("cache %s: %d entries of cache format %s (this armpipe writes %s): rebuilt",
                            self.root, n, old.name, FORMAT)  # fmt: skip
            entries += n
            _remove(old)
        return entries

    def holds_entries(self) -> bool:
        """Whether any recording has a folder here (False for a new cache: no lookup can hit, so a batch need not
        wait for the recordings' hashes before it processes them)."""
        if not self.base.is_dir():
            return False
        return any(rec.is_dir() and not rec.name.startswith(".") for rec in self.base.iterdir())

    def lookup(self, key: EntryKey, recording: str, *, count: bool = True) -> Path | None:
        """The entry's folder when it is complete, intact and of exactly this key; else None (saying why when an
        entry of this recording and stage was there but cannot be used; a damaged one is removed)."""
        d = self.entry_dir(key)
        want = key.as_dict()
        if d.is_dir():
            problem = self._check(d, want)
            if problem is None:
                self.stats[f"{key.stage}_reused"] += count
                return d
            log.warning("cache: %s: %s entry %s (%s); rebuilt", recording, key.stage, d, problem)
            self.stats[f"{key.stage}_rebuilt"] += 1
            _remove(d)
            return None
        for other in self._siblings(key):
            old = _read_key(other)
            if old is not None and (old.get("armpipe_version"), old.get("code")) != (key.armpipe_version, key.code):
                reason = _differences(old, want)
                log.debug("cache: %s: %s entry %s; rebuilt", recording, key.stage, reason)
                self.stats[f"{key.stage}_rebuilt"] += 1
                self.outdated[reason] += 1
                return None
        return None

    def _siblings(self, key: EntryKey) -> list[Path]:
        rec = self.base / key.recording_digest
        if not rec.is_dir():
            return []
        return sorted(p for p in rec.glob(f"{key.stage}-*") if p.is_dir() and TMP_MARK not in p.name)

    @staticmethod
    def _check(d: Path, want: dict[str, Any]) -> str | None:
        """None when ``d`` is a complete, intact entry of key ``want``; else what is wrong with it."""
        have = _read_key(d)
        if have is None:
            return "no readable key.json: a half-written entry"
        files = have.pop("files", None)
        if have != want:
            return _differences(have, want)
        if not isinstance(files, dict) or not files:
            return "key.json lists no files"
        present = {p.name for p in d.iterdir() if p.name != KEY_FILE}
        if present != set(files):
            return f"files {sorted(present ^ set(files))} missing or unexpected"
        for name, digest in sorted(files.items()):
            if file_digest(d / name) != digest:
                return f"{name} does not match its hash (damaged or edited)"
        return None

    def put(self, key: EntryKey, write: Callable[[Path], None]) -> Path:
        """Write an entry: ``write(folder)`` fills a temporary folder, key.json with every file's hash goes in
        last, and the folder is renamed into place (a concurrent writer of the same key: its entry is kept)."""
        final = self.entry_dir(key)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = _temporary(final)
        tmp.mkdir()
        try:
            write(tmp)
            files = {p.name: file_digest(p) for p in sorted(tmp.iterdir()) if p.is_file()}
            if not files or any(not p.is_file() for p in tmp.iterdir()):
                raise ValueError(f"cache entry {final.name}: expected files only, got {sorted(os.listdir(tmp))}")
            (tmp / KEY_FILE).write_text(_canonical({**key.as_dict(), "files": files}) + "\n", encoding="utf-8")
            if final.exists() and self._check(final, key.as_dict()) is None:  # a concurrent writer's: kept
                shutil.rmtree(tmp, ignore_errors=True)
                return final
            if final.exists():
                _remove(final)
            os.rename(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self.stats[f"{key.stage}_built"] += 1
        for other in self._siblings(key):  # entries no armpipe of this version/code can use again
            old = _read_key(other)
            if other != final and (
                old is None or (old.get("armpipe_version"), old.get("code")) != (key.armpipe_version, key.code)
            ):
                _remove(other)
        return final

    def put_files(self, key: EntryKey, files: dict[str, bytes]) -> Path:
        """An entry from its files' bytes (what a cluster worker sends back)."""

        def write(folder: Path) -> None:
            for name, data in files.items():
                if not name or "/" in name or name.startswith(".") or name == KEY_FILE:
                    raise ValueError(f"cache entry {key.dirname}: bad file name {name!r}")
                (folder / name).write_bytes(data)

        return self.put(key, write)

    def report_outdated(self) -> None:
        """One line per reason why entries of another armpipe were rebuilt (not one per recording)."""
        for reason, n in sorted(self.outdated.items()):
            log.warning("cache %s: %d entries %s: rebuilt", self.root, n, reason)
        self.outdated.clear()

    def summary(self) -> str:
        s = self.stats
        return (
            f"cache {self.root}: ingest reused {s['ingest_reused']}, built {s['ingest_built']}; "
            f"sync reused {s['sync_reused']}, built {s['sync_built']}; "
            f"locate reused {s['locate_reused']}, built {s['locate_built']}"
        )


def _stat_stamp(path: Path) -> list[Any]:
    """What changes whenever a recording's bytes may have: each file's relative name, size, mtime, ctime, inode."""
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    out: list[Any] = []
    for f in files:
        st = f.stat()
        out.append([f.relative_to(path).as_posix() if path.is_dir() else "", st.st_size, st.st_mtime_ns,
                    st.st_ctime_ns, st.st_ino])  # fmt: skip
    return out


def _read_key(d: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((d / KEY_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _temporary(d: Path) -> Path:
    """A hidden sibling of ``d`` named for this host and process (what :meth:`RecordingCache.sweep` parses)."""
    return d.parent / f".{d.name}{TMP_MARK}{socket.gethostname()}@{os.getpid()}-{secrets.token_hex(4)}"


def _temporary_holder(name: str) -> str:
    """``host:pid`` of the process that named a temporary folder (:func:`_temporary`)."""
    host, _, pid = name.rsplit(TMP_MARK, 1)[1].rsplit("-", 1)[0].rpartition("@")
    return f"{host}:{pid}"


def _remove(d: Path) -> None:
    """Take an entry out of its name first (a rename), then delete it: a reader never sees it half removed."""
    trash = _temporary(d)
    try:
        os.rename(d, trash)
    except OSError:
        return
    shutil.rmtree(trash, ignore_errors=True)


def entry_files(folder: Path) -> dict[str, bytes]:
    """An entry's files (not key.json) as bytes, for the wire."""
    return {p.name: p.read_bytes() for p in sorted(Path(folder).iterdir()) if p.is_file() and p.name != KEY_FILE}
