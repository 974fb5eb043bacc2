"""pipeline.readers._prefetch: chunks loaded ahead of the reader, bounded in bytes and in count; what a load
raises is raised by ``get``; a key asked for out of turn is loaded on the spot. (Through the MCAP chunk loader:
test_mcap_chunks.py.)"""

from __future__ import annotations

import threading

import pytest

from pipeline.readers import _prefetch
from pipeline.readers._prefetch import Prefetcher


def _prefetcher(n: int, size: int = 10, fail: int | None = None):
    loaded: list[int] = []
    lock = threading.Lock()

    def load(key: int) -> str:
        with lock:
            loaded.append(key)
        if key == fail:
            raise OSError(f"chunk {key}: read error")
        return f"chunk {key}"

    return Prefetcher(list(range(n)), load, lambda key: size), loaded


def test_gets_return_each_load_in_order_within_the_byte_and_count_bounds(monkeypatch):
    monkeypatch.setattr(_prefetch, "PREFETCH_BYTES", 35)  # three chunks of 10 bytes ahead, then a fourth starts
    monkeypatch.setattr(_prefetch, "PREFETCH_MAX_AHEAD", 16)
    pf, _ = _prefetcher(10)
    try:
        assert pf.get(0) == "chunk 0" and pf.pending() == [1, 2, 3, 4]
        monkeypatch.setattr(_prefetch, "PREFETCH_MAX_AHEAD", 2)
        assert pf.get(1) == "chunk 1" and pf.pending() == [2, 3, 4]  # nothing new while over the count bound
        assert [pf.get(i) for i in range(2, 10)] == [f"chunk {i}" for i in range(2, 10)]
        assert pf.pending() == []
    finally:
        pf.close()


def test_the_next_chunk_is_loaded_ahead_whatever_its_size(monkeypatch):
    monkeypatch.setattr(_prefetch, "PREFETCH_BYTES", 1)
    pf, _ = _prefetcher(4, size=10**9)
    try:
        pf.get(0)
        assert pf.pending() == [1]
    finally:
        pf.close()


def test_a_failed_load_raises_in_get_and_an_out_of_turn_key_is_loaded_on_the_spot(monkeypatch):
    monkeypatch.setattr(_prefetch, "PREFETCH_BYTES", 1)
    pf, loaded = _prefetcher(6, fail=1)
    try:
        pf.get(0)
        with pytest.raises(OSError, match="chunk 1: read error"):
            pf.get(1)
        assert pf.get(5) == "chunk 5"
        assert pf.get(3) == "chunk 3"  # never submitted (the reader jumped past it): loaded here, once
        assert loaded.count(3) == 1 and 4 not in loaded
    finally:
        pf.close()
