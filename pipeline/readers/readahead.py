"""A reading thread ahead of the consumer: the log-time merge and deserialisation overlap the image work."""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import Any

READ_AHEAD = 4  # batches the reading thread may decode ahead of the consumer
READ_BATCH = 8  # messages handed over at once (one queue hand-off per batch, not per message)


class Raised:
    """An exception from the reading thread, handed to the consumer to raise there."""

    def __init__(self, err: BaseException) -> None:
        self.err = err


_END = object()


class ReadAhead:
    """Iterates ``items`` on a background thread, at most ``depth`` batches of ``READ_BATCH`` items ahead.

    The reader's log-time merge and rosbags' deserialisation run there (the chunks themselves are
    decompressed on the reader's own loader threads), overlapping the consumer's bookkeeping and the
    pool's decoding and detection. An
    exception raised while reading is raised again, unchanged, in the consumer. ``close`` stops the
    thread (closing the iterator on it) and waits for it, so the recording can be closed after.
    """

    def __init__(self, items: Iterable[Any], depth: int) -> None:
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._produce, args=(items,), name="armpipe-read", daemon=True)
        self._thread.start()

    def _put(self, item: Any) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def _produce(self, items: Iterable[Any]) -> None:
        iterator = iter(items)
        try:
            batch: list[Any] = []
            for item in iterator:
                batch.append(item)
                if len(batch) >= READ_BATCH:
                    if not self._put(batch):
                        return
                    batch = []
            if batch and not self._put(batch):
                return
            self._put(_END)
        except BaseException as err:  # handed over, raised in the consumer
            self._put(Raised(err))
        finally:
            close = getattr(iterator, "close", None)
            if close is not None:
                close()

    def __iter__(self) -> Iterator[Any]:
        while True:
            item = self._queue.get()
            if item is _END:
                return
            if isinstance(item, Raised):
                raise item.err
            yield from item

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
