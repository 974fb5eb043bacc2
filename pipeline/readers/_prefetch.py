"""Loading a reader's next chunks on worker threads while the current one is consumed.

Reading a recording is mostly decompression (zstd, lz4, bz2) and checksums, which release the GIL. A
``Prefetcher`` is given the order in which a reader will ask for its chunks and loads them on two
threads ahead of it, bounded in bytes and in count, so decompression of the next chunks overlaps
everything done with the current one and memory stays at a few chunks.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Generic, TypeVar

Key = TypeVar("Key")
Loaded = TypeVar("Loaded")

PREFETCH_BYTES = 24 * 1024 * 1024  # bytes (as ``size`` counts them) loaded ahead of the consumer
PREFETCH_MAX_AHEAD = 16  # and never more chunks than this
LOADER_THREADS = 2


class Prefetcher(Generic[Key, Loaded]):
    """``load(keys[i])`` for i = 0, 1, ... on worker threads, a bounded way ahead of ``get``.

    ``get(i)`` returns what loading ``keys[i]`` returned, or raises what it raised. Keys are expected to be
    asked for in order; one asked for out of turn is loaded then and there, on the calling thread. The
    next key is always loaded ahead, whatever its size.
    """

    def __init__(self, keys: Sequence[Key], load: Callable[[Key], Loaded], size: Callable[[Key], int]) -> None:
        self._keys = keys
        self._load = load
        self._size = size
        self._pool = ThreadPoolExecutor(max_workers=LOADER_THREADS, thread_name_prefix="armpipe-chunk")
        self._futures: dict[int, Future[Loaded]] = {}
        self._next = 0  # the next position to submit

    def _submit_ahead(self, current: int) -> None:
        self._next = max(self._next, current)
        ahead = [i for i in self._futures if i > current]
        ahead_bytes = sum(self._size(self._keys[i]) for i in ahead)
        while self._next < len(self._keys) and (
            self._next <= current + 1 or (ahead_bytes < PREFETCH_BYTES and len(ahead) < PREFETCH_MAX_AHEAD)
        ):
            key = self._keys[self._next]
            self._futures[self._next] = self._pool.submit(self._load, key)
            if self._next > current:
                ahead.append(self._next)
                ahead_bytes += self._size(key)
            self._next += 1

    def get(self, i: int) -> Loaded:
        self._submit_ahead(i)
        future = self._futures.pop(i, None)
        if future is None:
            return self._load(self._keys[i])
        return future.result()

    def pending(self) -> list[int]:
        """Positions submitted and not yet taken."""
        return sorted(self._futures)

    def close(self) -> None:
        """Cancel what has not started and wait for what has."""
        for future in self._futures.values():
            future.cancel()
        self._futures.clear()
        self._pool.shutdown(wait=True, cancel_futures=True)
