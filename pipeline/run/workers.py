"""Worker processes for a local batch: spawned with the parent's signals handled, sized by the batch, and
stopped with it.

A Ctrl-C or SIGTERM reaches the parent only; the parent stops its workers, so no worker outlives a run and none
prints a traceback of its own.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.errors import ConfigError

if TYPE_CHECKING:  # multiprocessing and the process pool are imported only when workers are spawned
    from concurrent.futures import Executor, ProcessPoolExecutor  # (10-15 ms of a short run's start-up)


class Terminated(BaseException):
    """The process was asked to stop (SIGTERM): unwinds like Ctrl-C, so temporaries are removed."""


def install_signal_handlers() -> None:
    """SIGTERM raises :class:`Terminated` in the main thread (a batch job scheduler's stop)."""
    import signal

    def on_term(signum, frame):
        raise Terminated()

    signal.signal(signal.SIGTERM, on_term)


def _worker_init() -> None:
    """Workers leave SIGINT and SIGTERM to the parent, which stops them (no traceback from each worker)."""
    import signal

    from pipeline.logs import configure_from_env

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # discards a Ctrl-C held back while this worker started
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by the parent while it spawned
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    configure_from_env()


@contextmanager
def _signals_deferred_while_spawning() -> Iterator[None]:
    """Start worker processes without losing, or half-acting on, a Ctrl-C or SIGTERM that arrives meanwhile:
    the signal is deferred until the workers are started (:func:`_spawned`), not dropped.

    A signal acted on in the middle of a spawn leaves a child reading its start-up data from a closed pipe
    (an EOFError traceback on the terminal) and outside the pool's list, so nothing stops it. Until the
    workers are started, SIGINT is blocked in this thread (a spawned process inherits the blocked mask across
    exec, so a Ctrl-C to the terminal's process group waits in a worker until :func:`_worker_init` ignores
    it) and a SIGINT or SIGTERM this process takes is only recorded. Once they are started, the previous
    handlers are back and a recorded signal acts then (KeyboardInterrupt, or :class:`Terminated`), so the run
    stops its workers and exits 130 or 143 as for any other.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    deferred = (signal.SIGTERM, signal.SIGINT)  # in this order: a scheduler's stop outranks a Ctrl-C
    arrived: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: arrived.append(signum)) for sig in deferred}
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    restored = False

    def restore() -> None:
        nonlocal restored
        if restored:
            return
        restored = True
        # a SIGINT that was pending while blocked is delivered to the recording handler here, so it is
        # recorded, never raised in the middle of the restore
        if signal.SIGINT not in blocked:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for sig in deferred:
            if sig in arrived:
                deliver_deferred(sig, previous[sig])
                return

    _SPAWN_HOOK.append(restore)
    try:
        yield
    finally:
        _SPAWN_HOOK.remove(restore)
        restore()


def deliver_deferred(sig: int, handler) -> None:
    """What signal ``sig`` would have done under ``handler`` (the one in place before the workers' start)."""
    import signal

    if handler is signal.SIG_IGN:
        return
    if callable(handler):
        handler(sig, None)
        return
    if sig == signal.SIGINT:
        raise KeyboardInterrupt
    raise Terminated()


_SPAWN_HOOK: list[Callable[[], None]] = []


@contextmanager
def _workers_skip_main() -> Iterator[None]:
    """Spawn workers without running this process's main module in each of them.

    multiprocessing's spawn runs the parent's ``__main__`` in every worker first (``armpipe``'s script, or
    pipeline.cli under ``python -m``): typer, rich and the whole CLI, 0.3-1.5 s of every worker's start for
    nothing, since everything a worker runs lives in pipeline modules. While the workers are spawned (until
    :func:`_spawned`), the main module shows neither a spec nor a file, so spawn has no main module to run.
    """
    main = sys.modules.get("__main__")
    if main is None:
        yield
        return
    saved = {key: main.__dict__[key] for key in ("__spec__", "__file__") if key in main.__dict__}
    restored = False

    def restore() -> None:
        nonlocal restored
        if not restored:
            main.__dict__.pop("__file__", None)
            main.__dict__.update(saved)
            restored = True

    main.__dict__["__spec__"] = None
    main.__dict__.pop("__file__", None)
    _SPAWN_HOOK.append(restore)
    try:
        yield
    finally:
        _SPAWN_HOOK.remove(restore)
        restore()


def _spawned() -> None:
    """Called once the pool's workers are started: the parent takes SIGINT and SIGTERM again."""
    for hook in list(_SPAWN_HOOK):
        hook()


def _stop_workers(pool: Executor) -> None:
    processes = getattr(pool, "_processes", None) or {}
    for proc in list(processes.values()):
        proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in list(processes.values()):
        proc.join(timeout=5)
        if proc.is_alive():
            proc.kill()


def spawn_pool(workers: int) -> ProcessPoolExecutor:
    """``workers`` spawned processes, each leaving SIGINT/SIGTERM to this one (:func:`_worker_init`)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_worker_init)


@contextmanager
def local_pool(workers: int) -> Iterator[ProcessPoolExecutor]:
    """A pool of ``workers`` processes for the duration of the block: started with SIGINT and SIGTERM
    deferred and without this process's main module; stopped, whatever happens, before the block's exception
    propagates."""
    pool = spawn_pool(workers)
    try:
        with _signals_deferred_while_spawning(), _workers_skip_main():
            yield pool
    except BaseException:  # interrupted, terminated or failed: no worker outlives the run
        _stop_workers(pool)
        raise
    pool.shutdown(wait=True)


# A spawned worker first imports the pipeline (about 1 CPU-s here), and a recording read in this process keeps
# about 1.7 of 2 cores busy against a worker's one: workers pay once a batch holds several CPU-seconds of work
# per core. Below this many bytes of recordings, a batch runs in this process, recording after recording: a few
# short recordings then cost what their frames cost (bench_command's 4 x 1 s recordings: 1.2 s, not 3.5 s).
SPAWN_MIN_BATCH_BYTES = 1_000_000_000


WORKERS_ENV = "ARMPIPE_WORKERS"  # worker processes of a local batch (0 or 1: none), instead of the choice above


def _local_workers(n_recordings: int, batch_bytes: int | None = None) -> int:
    """Worker processes for a local batch (<= 1: none, the recordings run in this process): one per core,
    never more than there are recordings, none for a batch smaller than SPAWN_MIN_BATCH_BYTES (``batch_bytes``
    None: not known, workers); ARMPIPE_WORKERS overrides the choice."""
    setting = os.environ.get(WORKERS_ENV, "").strip()
    if setting:
        if not setting.isdigit():
            raise ConfigError(f"{WORKERS_ENV}={setting!r}: expected a whole number of worker processes (0: none)")
        return min(n_recordings, int(setting))
    if batch_bytes is not None and batch_bytes < SPAWN_MIN_BATCH_BYTES:
        return 1
    return min(n_recordings, os.cpu_count() or 1)


def _recording_bytes(path: Path) -> int:
    """A recording's size on disk, the proxy for how long it takes (0 when it cannot be read: its own
    processing reports why)."""
    from pipeline.readers import recording_size

    try:
        return recording_size(path)
    except OSError:
        return 0


def batch_plan(paths: Sequence[Path], workers: int) -> list[tuple[int, int]]:
    """(index into ``paths``, decode threads) per recording, in the order to submit them.

    Longest first (by size), so the last recordings to finish are the short ones and no worker waits long
    at the end of the batch for another one's long recording; ties keep the given order. Every recording gets
    one thread (each worker process has a core) except those of a last wave smaller than the pool, which would
    otherwise leave cores idle: they share the cores of the workers that have finished. The plan changes
    nothing in the outputs (results are put back in the order of ``paths``; threads only decode).
    """
    order = sorted(range(len(paths)), key=lambda i: (-_recording_bytes(Path(paths[i])), i))
    tail = len(paths) % workers if workers > 1 else 0
    threads = [1] * len(paths)
    if tail and len(paths) > workers:
        for k in range(len(paths) - tail, len(paths)):
            threads[k] = max(1, workers // tail)
    return [(i, t) for i, t in zip(order, threads, strict=True)]
