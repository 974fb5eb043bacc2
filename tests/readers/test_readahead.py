"""pipeline.readers.readahead: the reading thread hands every item over in order, re-raises its exception in the
consumer, and stops (closing what it reads) when closed mid-way."""

from __future__ import annotations

import pytest

from pipeline.readers.readahead import READ_BATCH, ReadAhead


def test_every_item_comes_back_in_order_whatever_the_batching():
    for n in (0, 1, READ_BATCH, 3 * READ_BATCH + 5):
        ahead = ReadAhead(range(n), depth=2)
        assert list(ahead) == list(range(n))
        ahead.close()


def test_an_error_while_reading_is_raised_in_the_consumer_after_the_items_before_it():
    def items():
        yield from range(2 * READ_BATCH)
        raise ValueError("chunk at byte 123: damaged")

    ahead = ReadAhead(items(), depth=1)
    got = []
    with pytest.raises(ValueError, match="chunk at byte 123"):
        for item in ahead:
            got.append(item)
    assert got == list(range(2 * READ_BATCH))
    ahead.close()


def test_closing_mid_way_stops_the_thread_and_closes_the_iterator():
    closed = []

    def endless():
        try:
            i = 0
            while True:
                yield i
                i += 1
        finally:
            closed.append(True)

    ahead = ReadAhead(endless(), depth=2)
    first = [x for x, _ in zip(ahead, range(5), strict=False)]
    ahead.close()
    assert first == [0, 1, 2, 3, 4]
    assert not ahead._thread.is_alive() and closed == [True]
