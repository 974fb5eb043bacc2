"""``armpipe run`` over a cache (pipeline.io.cache): a recording whose bytes, per-recording params and code are
unchanged is read back from its entries; only the others are read, decoded and detected again.

The parent looks every recording up before anything is submitted (locally or to a Dask cluster), so workers
get only the recordings the cache lacks; they send the stage outputs back as entry files, which the parent
writes into its cache and then reads like any entry (a recording processed in this process writes its entries
directly: :meth:`CachedRecordings.build_here`). A fresh run and a rerun thus build every recording's
result the same way, from the same files: their samples and splits are byte-identical.
"""

from __future__ import annotations

import logging
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

from pipeline.errors import PipelineError
from pipeline.geometry.robot import Robot
from pipeline.io.cache import EntryKey, RecordingCache, file_digest, recording_keys
from pipeline.params import Params
from pipeline.records import Failure, IngestResult, RecordingResult

log = logging.getLogger("pipeline.run.chain")


class CachedRecordings:
    """The cache as one batch sees it: keys per recording under this batch's params, entries read back."""

    def __init__(self, cache: RecordingCache, params: Params, robot: Robot) -> None:
        self.cache = cache
        self.params = params
        self.robot = robot
        self.robot_digest = file_digest(params.robot_path)
        self._keys: dict[str, dict[str, EntryKey]] = {}
        self._hashing: dict[str, Future] = {}  # path -> its key being computed beside the processing
        self._hasher: ThreadPoolExecutor | None = None
        cache.drop_other_formats()
        cache.sweep()

    def keys(self, path: str | Path) -> dict[str, EntryKey]:
        p = str(path)
        pending = self._hashing.get(p)
        return pending.result() if pending is not None else self.keys_now(p)  # OSError: unreadable

    def hash_all(self, paths) -> None:
        """Every recording's key, the hashing spread over threads (each chunk's read releases the GIL);
        an unreadable recording is left to its processing, which says why."""
        import contextlib
        import os

        def one(p) -> None:
            with contextlib.suppress(OSError):
                self.keys(p)

        with ThreadPoolExecutor(max_workers=min(len(paths), os.cpu_count() or 1) or 1) as pool:
            list(pool.map(one, paths))
        self.cache.save_hashes()

    def hash_beside(self, paths) -> None:
        """Every recording's key computed on one background thread, in order, while the recordings are processed
        (for a cache that holds no entry at all, where no lookup can hit: the keys only file the new entries).
        :meth:`keys` waits for a path's own; :meth:`finish` for all of them."""
        self._hasher = ThreadPoolExecutor(max_workers=1, thread_name_prefix="armpipe-hash")
        for p in dict.fromkeys(map(str, paths)):
            self._hashing[p] = self._hasher.submit(self.keys_now, p)

    def keys_now(self, path: str) -> dict[str, EntryKey]:
        if path not in self._keys:
            self._keys[path] = recording_keys(self.cache.content_digest(path), self.params, self.robot_digest)
        return self._keys[path]

    def finish(self, *, cancel: bool = False) -> None:
        """Wait for the background hashing (if any) and keep the hashes' memo; ``cancel`` (the batch did not
        complete): drop what is not hashed yet, without waiting or keeping anything."""
        if self._hasher is None:
            return
        self._hasher.shutdown(wait=not cancel, cancel_futures=cancel)
        self._hasher = None
        if not cancel:
            self._hashing.clear()
            self.cache.save_hashes()

    def lookup(self, path: str | Path) -> RecordingResult | None:
        """The recording's result from its entries when its ingest entry is there and intact (sync and locate
        are built from it here when params changed only theirs); None when it must be ingested again."""
        from pipeline.readers import recording_name
        from pipeline.run.recording import undecodable_name

        if undecodable_name(path) is not None:
            return None  # refused by its processing, whatever bytes it holds
        try:
            keys = self.keys(path)
        except OSError:
            return None  # unreadable: its processing reports why
        folder = self.cache.lookup(keys["ingest"], recording_name(path))
        if folder is None:
            return None
        try:
            return self._result(path, keys, folder)
        except PipelineError as err:  # intact by its hashes, yet unreadable: never trusted, rebuilt
            log.warning("cache: %s: entry %s cannot be read (%s); rebuilt", recording_name(path), folder, err)
            return None

    def build_here(self, path: str | Path, threads: int = 2) -> RecordingResult | Failure:
        """What a worker's :func:`~pipeline.run.recording.build_entries` and :meth:`store` do, in this process:
        each stage's output is written straight into its cache entry (the same files, without a temporary folder
        or a copy of their bytes in memory: 15-20 MB at 120 s of 640x480), then the result is read back from
        them. Never raises for bad input (a :class:`Failure`)."""
        from pipeline.run.recording import _never_raising

        return _never_raising(str(path), threads, lambda: self._build_here(path, threads))

    def _build_here(self, path: str | Path, threads: int) -> RecordingResult | Failure:
        from pipeline.run.recording import stage_writers

        writers = stage_writers(path, self.params, self.robot, threads)
        try:
            keys = self.keys(path)
            folders = {stage: self.cache.put(keys[stage], write) for stage, write in writers.items()}
            del writers  # the outputs are on disk now: freed before the result is read back (peak memory)
            return self._result(path, keys, folders["ingest"], count=False)
        except Exception as err:  # an entry that cannot be written or read back: this recording fails
            return Failure(Path(path).stem, str(path), f"{path}: cache: {err}")

    def store(self, path: str | Path, entries: dict[str, dict[str, bytes]] | Failure) -> RecordingResult | Failure:
        """Write a worker's entries into the cache, then read the recording's result back from them."""
        if isinstance(entries, Failure):
            return entries
        keys = self.keys(path)
        missing = {"ingest", "sync", "locate"} - set(entries)
        if missing:
            raise PipelineError(f"{path}: worker sent no {sorted(missing)} output")
        folder = self.cache.put_files(keys["ingest"], entries["ingest"])
        for stage in ("sync", "locate"):
            self.cache.put_files(keys[stage], entries[stage])
        entries.clear()  # the bytes are on disk now: freed before the result is read back (peak memory)
        return self._result(path, keys, folder, count=False)

    def _result(
        self, path: str | Path, keys: dict[str, EntryKey], ingest_folder: Path, *, count: bool = True
    ) -> RecordingResult:
        from pipeline.io.store import (
            leave_evidence_on_disk,
            read_ingest,
            read_locate,
            read_sync,
            write_locate,
            write_sync,
        )
        from pipeline.readers import recording_name
        from pipeline.stages.recording import result_from_stages, sync_and_locate

        name = recording_name(path)
        sync_folder = self.cache.lookup(keys["sync"], name, count=count)
        locate_folder = self.cache.lookup(keys["locate"], name, count=count)
        relocate = sync_folder is None or locate_folder is None
        # the evidence stays in the entry (the report reads it); locating again reads its depth windows
        ing = read_ingest(ingest_folder, evidence=relocate)
        _rename(ing, path)
        if relocate:
            synced, located = sync_and_locate(ing, self.params)
            leave_evidence_on_disk(ing, ingest_folder)
            if sync_folder is None:
                sync_folder = self.cache.put(keys["sync"], lambda d: write_sync(synced, d))
            if locate_folder is None:
                locate_folder = self.cache.put(keys["locate"], lambda d: write_locate(located, d))
        synced = read_sync(sync_folder.parent, sync_folder.name)
        located = read_locate(locate_folder.parent, locate_folder.name)
        return result_from_stages(ing, synced, located, self.params, self.robot)


def _rename(ing: IngestResult, path: str | Path) -> None:
    """An entry is keyed by bytes, not by name: the recording is named (and its path given) as it is now."""
    from pipeline.readers import recording_name

    ing.recording = recording_name(path)
    ing.path = str(path)
