"""Running the per-recording work for a batch: in this process, on local processes, or on a Dask cluster.

The same function (:func:`process_one`) runs everywhere; its result is plain data (DataFrame, dicts,
arrays), so gathering from a cluster gives exactly what a local run computes.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import ConfigError, PipelineError
from pipeline.params import Params
from pipeline.robot import Robot
from pipeline.stages import RecordingResult, process_recording

CONNECT_TIMEOUT_S = 10.0  # for the Dask scheduler to answer


@dataclass(frozen=True)
class Failure:
    recording: str
    path: str
    error: str


def process_one(path: str, params: Params, robot: Robot, threads: int = 2) -> RecordingResult | Failure:
    """One recording, never raising for bad input: a :class:`Failure` carries the one-line reason."""
    from pipeline.readers import recording_name

    try:
        return process_recording(path, params, robot, threads=threads)
    except PipelineError as err:
        return Failure(recording_name(path), str(path), str(err))
    except Exception as err:  # a bug or an unforeseen damage: still one line, and the batch goes on
        return Failure(recording_name(path), str(path), f"{path}: unexpected {type(err).__name__}: {err}")


def _check_scheduler(cluster: str) -> None:
    """Fail at once, in one line, for an address that is malformed or where nothing listens.

    Without this, a malformed address makes ``Client`` raise half-built (its ``__del__`` then hangs and
    prints a traceback) and a closed port takes the whole connect timeout to report.
    """
    from distributed.comm.addressing import get_address_host_port, parse_address
    from distributed.comm.registry import backends

    scheme, _ = parse_address(cluster)
    if scheme not in backends:
        raise ConfigError(f"--cluster {cluster}: unknown scheme {scheme!r} (expected tcp://HOST:PORT)")
    if scheme not in ("tcp", "tls"):
        return
    try:
        host, port = get_address_host_port(cluster)
    except ValueError as err:
        raise ConfigError(f"--cluster {cluster}: not a scheduler address ({err}; expected tcp://HOST:PORT)") from None
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as err:
        reason = err.strerror or str(err) or type(err).__name__
        raise PipelineError(f"cannot connect to Dask scheduler at {cluster} ({reason})") from None


@contextmanager
def _executor(cluster: str | None, n_recordings: int) -> Iterator[tuple[Executor | None, object | None]]:
    if cluster:
        try:
            from distributed import Client
        except ImportError as err:  # pragma: no cover - dask is a hard dependency
            raise PipelineError("--cluster needs dask[distributed]: pip install 'dask[distributed]'") from err
        _check_scheduler(cluster)
        try:
            client = Client(cluster, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as err:
            raise PipelineError(f"cannot connect to Dask scheduler at {cluster} ({err})") from None
        try:
            yield client.get_executor(pure=False), client
        finally:
            client.close()
        return
    workers = min(n_recordings, os.cpu_count() or 1)
    if workers <= 1:
        yield None, None
        return
    import multiprocessing as mp

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        yield pool, None


def process_batch(
    paths: Sequence[Path],
    params: Params,
    robot: Robot,
    *,
    cluster: str | None = None,
    on_done: Callable[[RecordingResult | Failure], None] | None = None,
) -> list[RecordingResult | Failure]:
    """Process every recording; results come back in the order of ``paths`` whatever finished first."""
    results: dict[int, RecordingResult | Failure] = {}
    with _executor(cluster, len(paths)) as (pool, _client):
        if pool is None:
            for i, p in enumerate(paths):
                results[i] = process_one(str(p), params, robot, threads=2)
                if on_done:
                    on_done(results[i])
        else:
            threads = 1 if cluster is None else 2
            futures = {pool.submit(process_one, str(p), params, robot, threads): i for i, p in enumerate(paths)}
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    results[i] = fut.result()
                except Exception as err:  # a worker died (killed, out of memory)
                    results[i] = Failure(Path(paths[i]).stem, str(paths[i]), f"{paths[i]}: worker failed: {err}")
                if on_done:
                    on_done(results[i])
    return [results[i] for i in range(len(paths))]
