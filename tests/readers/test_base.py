"""pipeline.readers._base: the readers' shared parts: restoring log-time order across batches, finding a
zero-filled tail."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pipeline.readers._base import ordered_by_log_time


def test_sequential_order_is_restored_across_chunks_and_disorder_is_reported() -> None:
    notes: list[str] = []
    in_order = [[(1, "a", b""), (3, "a", b"")], [(2, "b", b""), (5, "b", b"")], [(4, "c", b"")]]
    assert [t for t, _, _ in ordered_by_log_time(in_order, lambda: notes.append("x"))] == [1, 2, 3, 4, 5]
    assert notes == []
    late = [[(5, "a", b"")], [(6, "a", b"")], [(1, "b", b"")]]
    assert len(list(ordered_by_log_time(late, lambda: notes.append("x")))) == 3
    assert notes == ["x"]


@pytest.mark.parametrize(
    ("content", "start"),
    [(b"", 0), (bytes(10), 0), (b"abc", 3), (b"a" + bytes(5_000_000), 1), (b"a\0b" + bytes(7), 3), (b"\0a", 2)],
)
def test_zero_tail_start_finds_where_the_trailing_zeros_begin(tmp_path: Path, content: bytes, start: int) -> None:
    from pipeline.readers._base import zero_tail_start

    path = tmp_path / "f"
    path.write_bytes(content)
    fd = os.open(path, os.O_RDONLY)
    try:
        assert zero_tail_start(fd, len(content)) == start
    finally:
        os.close(fd)
