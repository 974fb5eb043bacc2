"""Running the stages: ``armpipe run`` for a batch (in this process, on local processes or on a Dask
cluster) and the DVC stage commands, which call the same stage functions with their hand-offs on disk
(pipeline.store). Both paths go through :func:`combine` and the same Parquet I/O, so they leave the same
samples and splits, byte for byte.
"""

from __future__ import annotations

import logging
import os
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from pipeline import __version__, logs
from pipeline.atomic import remove_stale_temporaries, write_json_atomic
from pipeline.errors import ConfigError, PipelineError
from pipeline.params import Params
from pipeline.records import Failure, FrameEvidence, RecordingResult
from pipeline.robot import Robot
from pipeline.schema import STATUSES, empty_frame, write_parquet

log = logging.getLogger(__name__)

EXIT_OK = 0
EXIT_SOME_FAILED = 3
EXIT_NONE_USABLE = 4
CONNECT_TIMEOUT_S = 10.0  # for the Dask scheduler to answer
SUMMARY_PARAM_SECTIONS = ("topics", "camera", "sync", "gate", "split", "detect", "depth")


@dataclass
class BatchOutcome:
    samples: pd.DataFrame
    summary: dict[str, Any]
    failures: list[Failure]
    evidence: dict[tuple[str, int], FrameEvidence] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        if not self.summary["recordings"] or all(not r["ok"] for r in self.summary["recordings"].values()):
            return EXIT_NONE_USABLE
        return EXIT_SOME_FAILED if self.failures else EXIT_OK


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

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    configure_from_env()


@contextmanager
def _workers_ignore_sigint() -> Iterator[None]:
    """Start worker processes with SIGINT ignored, so a Ctrl-C to the terminal's process group reaches only
    this process (a spawned Python keeps an ignored SIGINT ignored, even while it is still importing).

    The workers start on the first submit; SIGINT is ignored here until then, and restored right after.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    restored = False

    def restore() -> None:
        nonlocal restored
        if not restored:
            signal.signal(signal.SIGINT, previous)
            restored = True

    _SPAWN_HOOK.append(restore)
    try:
        yield
    finally:
        _SPAWN_HOOK.remove(restore)
        restore()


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
    """Called once the pool's workers are started: the parent takes SIGINT again."""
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


# --- the batch: per-recording work, then combine -----------------------------------------------------


def process_recording(path: str | Path, params: Params, robot: Robot, *, threads: int = 2) -> RecordingResult:
    """ingest -> sync -> locate -> gate for one recording, in memory."""
    from pipeline.stages.ingest import ingest_stage
    from pipeline.stages.recording import finish_recording

    ing = ingest_stage(path, params, robot, threads=threads)
    return finish_recording(ing, params, robot)


def process_one(path: str, params: Params, robot: Robot, threads: int = 2) -> RecordingResult | Failure:
    """One recording, never raising for bad input: a :class:`Failure` carries the one-line reason."""
    from pipeline.readers import recording_name

    start = time.perf_counter()
    try:
        result = process_recording(path, params, robot, threads=threads)
        log.debug("recording %s took %.2f s (process %d, %d threads)", result.recording,
                  time.perf_counter() - start, os.getpid(), threads)  # fmt: skip
        return result
    except PipelineError as err:
        return Failure(recording_name(path), str(path), str(err))
    except Exception as err:  # a bug or an unforeseen damage: still one line, and the batch goes on
        return Failure(recording_name(path), str(path), f"{path}: unexpected {type(err).__name__}: {err}")


def process_one_wire(path: str, params: Params, robot: Robot, threads: int = 2) -> bytes:
    """What a cluster worker runs: :func:`process_one`, its result as plain bytes (pipeline.wire)."""
    from pipeline.wire import encode_result

    return encode_result(process_one(path, params, robot, threads))


@dataclass(frozen=True)
class ClusterTLS:
    """Certificates for a ``tls://`` scheduler (Dask's ``distributed.security.Security``)."""

    ca_file: Path | None = None
    cert: Path | None = None
    key: Path | None = None

    def security(self):
        from distributed.security import Security

        for name, path in (("--tls-ca-file", self.ca_file), ("--tls-cert", self.cert), ("--tls-key", self.key)):
            if path is not None and not Path(path).is_file():
                raise ConfigError(f"{name} {path}: no such file")
        return Security(
            tls_ca_file=str(self.ca_file) if self.ca_file else None,
            tls_client_cert=str(self.cert) if self.cert else None,
            tls_client_key=str(self.key) if self.key else None,
            require_encryption=True,
        )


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


class _ClientPool:
    """Submits to a Dask client with its own futures: a result the client refuses to deserialize (anything a
    worker sends pickled) raises from ``result()`` instead of leaving an executor future waiting forever."""

    def __init__(self, client) -> None:
        self.client = client

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    def as_completed(self, futures):
        """In submission order (distributed's own as_completed needs a default client, which armpipe does not
        install); each ``result()`` waits for its recording."""
        return list(futures)


@contextmanager
def _executor(
    cluster: str | None, n_recordings: int, tls: ClusterTLS | None = None, *, batch_bytes: int | None = None
) -> Iterator[Executor | _ClientPool | None]:
    if cluster:
        try:
            from distributed import Client
        except ImportError as err:  # pragma: no cover - dask is a hard dependency
            raise PipelineError("--cluster needs dask[distributed]: pip install 'dask[distributed]'") from err
        _check_scheduler(cluster)
        if cluster.startswith("tls://") and tls is None:
            raise ConfigError(f"--cluster {cluster}: a tls:// scheduler needs --tls-ca-file, --tls-cert and --tls-key")
        security = tls.security() if tls is not None else None
        try:
            # results come back as bytes (pipeline.wire): refuse anything a worker sends pickled
            client = Client(
                cluster, timeout=CONNECT_TIMEOUT_S, set_as_default=False, deserializers=["msgpack"], security=security
            )
        except (OSError, TimeoutError, ValueError) as err:
            raise PipelineError(f"cannot connect to Dask scheduler at {cluster} ({err})") from None
        try:
            yield _ClientPool(client)
        finally:
            client.close()
        return
    workers = _local_workers(n_recordings, batch_bytes)
    if workers <= 1:
        yield None
        return
    import multiprocessing as mp

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_worker_init)
    try:
        with _workers_ignore_sigint(), _workers_skip_main():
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


def _prefetch_imports(modules: Sequence[str]) -> threading.Thread:
    """Import ``modules`` in a background thread while this process only waits (its workers read the
    recordings): the report's imports are then off the batch's critical path. Python's import lock makes a
    later ``import`` of the same module wait for this one, so nothing is imported twice or half."""

    def run() -> None:
        import importlib

        for name in modules:
            try:
                importlib.import_module(name)
            except BaseException:  # the stage's own import reports any problem, where it always did
                return

    thread = threading.Thread(target=run, name="armpipe-prefetch-imports", daemon=True)
    thread.start()
    return thread


# What the parent needs after the recordings: the split, the summary and the report
AFTER_RECORDINGS_MODULES = ("pipeline.stages.split", "pipeline.split", "pipeline.report")


def process_batch(
    paths: Sequence[Path],
    params: Params,
    robot: Robot,
    *,
    cluster: str | None = None,
    tls: ClusterTLS | None = None,
    on_done: Callable[[RecordingResult | Failure], None] | None = None,
) -> list[RecordingResult | Failure]:
    """Process every recording; results come back in the order of ``paths`` whatever finished first.

    Locally, a batch runs on one spawned worker per core (started once, each reading recording after
    recording: imports and the message types' compiled decoders are paid once per worker, not per
    recording), longest recordings first (:func:`batch_plan`), while this process imports what it needs
    after them; a batch too small to repay the workers' start (:data:`SPAWN_MIN_BATCH_BYTES`) runs in this
    process. Where a recording is read changes nothing in its results.
    """
    results: dict[int, RecordingResult | Failure] = {}
    batch_bytes = sum(_recording_bytes(Path(p)) for p in paths) if cluster is None and len(paths) > 1 else None
    with _executor(cluster, len(paths), tls, batch_bytes=batch_bytes) as pool:
        if pool is None:
            for i, p in enumerate(paths):
                results[i] = process_one(str(p), params, robot, threads=2)
                if on_done:
                    on_done(results[i])
        else:
            if cluster is None:
                plan = batch_plan(paths, _local_workers(len(paths), batch_bytes))
            else:
                plan = [(i, 2) for i, _ in batch_plan(paths, 1)]
            work = process_one if cluster is None else process_one_wire
            futures = {pool.submit(work, str(paths[i]), params, robot, threads): i for i, threads in plan}
            _spawned()
            _prefetch_imports(AFTER_RECORDINGS_MODULES)
            for fut in pool.as_completed(futures) if isinstance(pool, _ClientPool) else as_completed(futures):
                i = futures[fut]
                try:
                    results[i] = fut.result() if cluster is None else _checked(fut.result())
                except Exception as err:  # a worker died (killed, out of memory) or sent something else
                    results[i] = Failure(Path(paths[i]).stem, str(paths[i]), f"{paths[i]}: worker failed: {err}")
                if on_done:
                    on_done(results[i])
    return [results[i] for i in range(len(paths))]


def _checked(data: object) -> RecordingResult | Failure:
    from pipeline.wire import decode_result

    return decode_result(data)


def combine(results: Sequence[RecordingResult | Failure], params: Params) -> BatchOutcome:
    """Samples of every usable recording, trajectories and splits assigned, plus the QA summary."""
    from pipeline.split import split_balance
    from pipeline.stages.split import split_stage
    from pipeline.stages.summarize import status_counts

    ok = sorted((r for r in results if isinstance(r, RecordingResult)), key=lambda r: r.recording)
    failures = [r for r in results if isinstance(r, Failure)]
    frames = [r.samples for r in ok]
    samples = pd.concat(frames, ignore_index=True) if frames else empty_frame("samples")
    samples = split_stage(samples, params.split)
    recordings: dict[str, Any] = {r.recording: r.summary for r in ok}
    for f in failures:
        recordings[f.recording] = {
            "path": f.path,
            "ok": False,
            "error": f.error,
            "frames": 0,
            "counts": dict.fromkeys(STATUSES, 0),
            "problems": [f.error],
        }
    counts = status_counts(samples["status"])
    problems = [f"{name}: {p}" for name, rec in sorted(recordings.items()) for p in rec.get("problems", [])]
    summary = {
        "armpipe_version": __version__,
        "params": {k: params.section(k) for k in SUMMARY_PARAM_SECTIONS},
        "recordings": dict(sorted(recordings.items())),
        "totals": {
            "recordings": len(recordings),
            "failed": len(failures),
            "frames": len(samples),
            "counts": counts,
            "accepted_fraction": float(counts["accepted"] / len(samples)) if len(samples) else 0.0,
        },
        "split_balance": split_balance(samples) if len(samples) else {},
        "metrics": None,
        "problems": problems,
    }
    evidence = {(r.recording, i): e for r in ok for i, e in r.evidence.items()}
    return BatchOutcome(samples=samples, summary=summary, failures=failures, evidence=evidence)


def check_unique_names(paths: Sequence[Path]) -> None:
    """Outputs name recordings by stem: two recordings with one stem cannot share a batch."""
    from pipeline.readers import recording_name

    seen: dict[str, Path] = {}
    for p in paths:
        name = recording_name(p)
        if name in seen:
            raise ConfigError(
                f"recordings {seen[name]} and {p} share the name {name!r}; outputs name recordings by stem"
            )
        seen[name] = p


def write_dataset(samples: pd.DataFrame, out_dir: Path) -> None:
    """samples.parquet and splits/ (CONTRACT), each file atomically, through the samples schema (converted
    and checked once: each split file is its rows of samples.parquet's table)."""
    from pipeline.schema import to_table, write_table
    from pipeline.split import write_splits

    table = to_table(samples, "samples")
    write_table(table, out_dir / "samples.parquet")
    write_splits(samples, out_dir / "splits", table=table)


def run_batch(
    paths: Sequence[Path],
    params: Params,
    out_dir: Path,
    *,
    skip_train: bool = False,
    cluster: str | None = None,
    tls: ClusterTLS | None = None,
    on_recording: Callable[[RecordingResult | Failure], None] | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> BatchOutcome:
    """Process ``paths`` and leave the CONTRACT's outputs under ``out_dir`` (each file written atomically),
    holding the folder's lock throughout."""
    from pipeline.outdir import check_out_dir, out_dir_lock

    check_unique_names(paths)
    check_out_dir(out_dir, paths)
    robot = params.load_robot()
    with out_dir_lock(out_dir):
        return _run_locked(paths, params, robot, out_dir, skip_train, cluster, tls, on_recording, on_stage)


def _run_locked(paths, params, robot, out_dir, skip_train, cluster, tls, on_recording, on_stage) -> BatchOutcome:
    """Every output is written into a staging folder inside ``out_dir`` and moved into place only when all of
    them are complete: a run that is killed, interrupted or runs out of disk leaves the previous outputs as they
    were (and its staging folder, which the next run removes)."""
    from pipeline.errors import OutputError
    from pipeline.outdir import publish, remove_stale_staging, staging_dir

    remove_stale_temporaries(out_dir)  # a killed earlier run's half files never count as outputs
    remove_stale_staging(out_dir)
    work = staging_dir(out_dir)
    try:
        outcome = _run_stages(paths, params, robot, work, skip_train, cluster, tls, on_recording, on_stage)
        publish(work, out_dir)
    except OSError as err:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
        where = err.filename or out_dir
        raise OutputError(
            f"could not write the outputs ({err.strerror or err}); the previous outputs are unchanged", path=where
        ) from None
    except BaseException:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
        raise
    return outcome


def _run_stages(paths, params, robot, out_dir, skip_train, cluster, tls, on_recording, on_stage) -> BatchOutcome:
    stage = on_stage or (lambda name: None)
    stage("ingest -> sync -> locate -> gate")
    from pipeline.params import first_pass_params, wants_calibration

    calibrating = wants_calibration(params)
    with logs.timed("ingest -> sync -> locate -> gate", log):
        first = first_pass_params(params) if calibrating else params
        results = process_batch(paths, first, robot, cluster=cluster, tls=tls, on_done=on_recording)
    if calibrating:
        stage("calibrate")
        with logs.timed("calibrate", log):
            results = calibrate_and_apply(results, params, robot, out_dir)
    stage("split")
    with logs.timed("split", log):
        outcome = combine(results, params)
        out_dir.mkdir(parents=True, exist_ok=True)
        write_dataset(outcome.samples, out_dir)
    metrics = None
    figures: list[Path] = []
    if not skip_train and (outcome.samples["split"] == "train").any():
        stage("train")  # before the imports: torch's takes seconds, which the bar would show as the split's
        with logs.timed("train", log):
            from pipeline.evaluate import evaluate_models
            from pipeline.train import train_models

            train_models(out_dir / "splits", params, out_dir / "models")
        stage("evaluate")
        with logs.timed("evaluate", log):
            metrics = evaluate_models(out_dir / "models", out_dir / "splits", params, out_dir)
        figures = sorted((out_dir / "figures").glob("*.png")) if (out_dir / "figures").exists() else []
        outcome.summary["metrics"] = metrics
    elif not skip_train:
        outcome.summary["problems"].append("no accepted training rows: models not trained")
    stage("report")
    with logs.timed("report", log):
        write_qa(outcome, out_dir / "qa", params, metrics, figures, out_dir / "calibration" if calibrating else None)
    return outcome


def calibrate_and_apply(
    results: list[RecordingResult | Failure], params: Params, robot: Robot, out_dir: Path
) -> list[RecordingResult | Failure]:
    """Fit the calibration to every usable recording, write out_dir/calibration/, and re-gate each recording
    with what params take from it."""
    from pipeline.calibrate import write_calibration
    from pipeline.stages.calibrate import apply_calibration, calibrate_stage

    calibration = calibrate_stage([r for r in results if isinstance(r, RecordingResult)], params, robot)
    write_calibration(calibration, out_dir)
    return [apply_calibration(r, params, robot, calibration) if isinstance(r, RecordingResult) else r for r in results]


def write_qa(
    outcome: BatchOutcome,
    qa_dir: Path,
    params: Params,
    metrics: dict | None,
    figures: Sequence[Path],
    calibration_dir: Path | None = None,
) -> None:
    from pipeline.report import select_contact_sheet_frames, write_report

    write_json_atomic(qa_dir / "summary.json", outcome.summary)
    wanted = select_contact_sheet_frames(outcome.samples) if len(outcome.samples) else []
    evidence = {k: outcome.evidence[k] for k in wanted if k in outcome.evidence}
    kwargs: dict[str, Any] = {}
    if params.qa is not None and not isinstance(params.qa, dict):
        kwargs["qa"] = params.qa
    cal_file = calibration_dir / "calibration.json" if calibration_dir is not None else None
    if cal_file is not None and cal_file.is_file():
        import json

        calibration = json.loads(cal_file.read_text(encoding="utf-8"))
        if calibration.get("world_to_camera_link"):
            kwargs["calibration"] = calibration
    write_report(qa_dir / "report.html", outcome.samples, outcome.summary, evidence, metrics, figures, **kwargs)


# --- the DVC stages: the same functions, hand-offs on disk --------------------------------------------


def _relative(path: Path) -> str:
    try:
        return os.path.relpath(path)
    except ValueError:
        return str(path)


def _ingest_one(path: str, params: Params, robot: Robot, out: str, threads: int) -> dict:
    from pipeline.readers import recording_name
    from pipeline.stages.ingest import ingest_stage
    from pipeline.store import write_ingest

    try:
        result = ingest_stage(path, params, robot, threads=threads)
        result.path = _relative(Path(path))
        write_ingest(result, Path(out))
        return {"recording": result.recording, "ok": True}
    except PipelineError as err:
        return {"recording": recording_name(path), "path": _relative(Path(path)), "ok": False, "error": str(err)}


def dvc_ingest(paths: Sequence[Path], params: Params, out: Path) -> list[str]:
    """Ingest every recording (two at a time); a bad one is listed in index.json, not fatal."""
    import multiprocessing as mp

    from pipeline.store import write_index

    check_unique_names(paths)
    robot = params.load_robot()
    out.mkdir(parents=True, exist_ok=True)
    args = [(str(p), params, robot, str(out)) for p in paths]
    if len(args) > 1:
        pool = ProcessPoolExecutor(
            max_workers=min(len(args), os.cpu_count() or 1),
            mp_context=mp.get_context("spawn"),
            initializer=_worker_init,
        )
        try:
            with _workers_skip_main():  # map submits every recording: the workers are spawned here
                pending = pool.map(_ingest_one, *zip(*args, strict=True), [1] * len(args))
            done = list(pending)
        except BaseException:
            _stop_workers(pool)
            raise
        pool.shutdown(wait=True)
    else:
        done = [_ingest_one(*a, 2) for a in args]
    index = write_index(out, done)
    return [d["error"] for d in index["failed"]]


def dvc_sync(ingest_dir: Path, params: Params, out: Path) -> None:
    from pipeline.params import first_pass_params
    from pipeline.stages.sync import sync_stage
    from pipeline.store import read_index, read_ingest, write_sync

    sync = first_pass_params(params).sync
    offset = float(sync.camera_time_offset_s)
    recs = read_index(ingest_dir)["recordings"]
    write_sync({rec: sync_stage(read_ingest(ingest_dir / rec), sync, offset) for rec in recs}, out)


def dvc_locate(ingest_dir: Path, params: Params, out: Path) -> None:
    from pipeline.params import first_pass_params
    from pipeline.stages.locate import locate_stage
    from pipeline.store import read_index, read_ingest, write_locate

    camera = first_pass_params(params).camera
    recs = read_index(ingest_dir)["recordings"]
    write_locate(
        {rec: locate_stage(read_ingest(ingest_dir / rec), params.depth, camera, detect=params.detect) for rec in recs},
        out,
    )


def _results_from_disk(ingest_dir: Path, sync_dir: Path, locate_dir: Path, params: Params) -> list:
    """The per-recording results as the run path has them after its first pass (before any calibration)."""
    from pipeline.params import first_pass_params
    from pipeline.stages.recording import result_from_stages

    params = first_pass_params(params)
    from pipeline.store import read_index, read_ingest, read_locate, read_sync

    robot = params.load_robot()
    index = read_index(ingest_dir)
    results: list[RecordingResult | Failure] = []
    for rec in index["recordings"]:
        ing = read_ingest(ingest_dir / rec)
        results.append(result_from_stages(ing, read_sync(sync_dir, rec), read_locate(locate_dir, rec), params, robot))
    results.extend(Failure(f["recording"], f["path"], f["error"]) for f in index["failed"])
    return results


def calibrate_recordings(paths: Sequence[Path], params: Params, out: Path) -> Path:
    """``armpipe calibrate REC...``: the per-recording pass, then the fit, written to out/calibration/."""
    from pipeline.calibrate import write_calibration
    from pipeline.params import first_pass_params
    from pipeline.stages.calibrate import calibrate_stage

    check_unique_names(paths)
    robot = params.load_robot()
    results = process_batch(paths, first_pass_params(params), robot)
    for failure in (r for r in results if isinstance(r, Failure)):
        log.warning("skipped %s", failure.error)
    calibration = calibrate_stage([r for r in results if isinstance(r, RecordingResult)], params, robot)
    return write_calibration(calibration, out)


def dvc_calibrate(ingest_dir: Path, sync_dir: Path, locate_dir: Path, params: Params, out: Path) -> None:
    """data/calibration/: fitted when params ask for it; otherwise a note saying none was asked for."""
    from pipeline.calibrate import CALIBRATION_DIR, write_calibration
    from pipeline.params import wants_calibration
    from pipeline.stages.calibrate import calibrate_stage

    if not wants_calibration(params):
        note = {"calibrated": False, "reason": "params ask for no calibration (calibrate.enabled is false)"}
        write_json_atomic(out / CALIBRATION_DIR / "calibration.json", note)
        return
    results = _results_from_disk(ingest_dir, sync_dir, locate_dir, params)
    calibration = calibrate_stage([r for r in results if isinstance(r, RecordingResult)], params, params.load_robot())
    write_calibration(calibration, out)


def _calibrated(results: list, params: Params, calibration_dir: Path | None) -> list:
    from pipeline.params import wants_calibration
    from pipeline.stages.calibrate import apply_calibration

    if calibration_dir is None or not wants_calibration(params):
        return results
    from pipeline.calibrate import load_calibration

    calibration = load_calibration(calibration_dir)
    robot = params.load_robot()
    return [apply_calibration(r, params, robot, calibration) if isinstance(r, RecordingResult) else r for r in results]


def dvc_gate(
    ingest_dir: Path, sync_dir: Path, locate_dir: Path, params: Params, out: Path, calibration_dir: Path | None = None
) -> None:
    results = _calibrated(_results_from_disk(ingest_dir, sync_dir, locate_dir, params), params, calibration_dir)
    parts = [r.samples for r in sorted((r for r in results if isinstance(r, RecordingResult)), key=_name)]
    samples = pd.concat(parts, ignore_index=True) if parts else empty_frame("samples")
    write_parquet(samples, out, "samples")


def _name(r: RecordingResult) -> str:
    return r.recording


def dvc_split(samples_path: Path, params: Params, out: Path) -> None:
    """Trajectories and splits over the gated samples -> out/samples.parquet and out/splits/."""
    from pipeline.schema import read_parquet
    from pipeline.stages.split import split_stage

    write_dataset(split_stage(read_parquet(samples_path, "samples"), params.split), out)


def dvc_report(data: Path, params: Params, out: Path, metrics_path: Path | None) -> None:
    """qa/ from the stage outputs: the same summary and report as ``armpipe run``."""
    import json

    from pipeline.params import wants_calibration
    from pipeline.schema import read_parquet

    cal_dir = data / "calibration" if wants_calibration(params) else None
    results = _calibrated(_results_from_disk(data / "ingest", data / "sync", data / "locate", params), params, cal_dir)
    outcome = combine(results, params)
    # the split stage's stored assignments are what the dataset holds (combine recomputes the same)
    outcome.samples = read_parquet(data / "samples.parquet", "samples")
    metrics = None
    figures: list[Path] = []
    if metrics_path is not None and metrics_path.exists():
        metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
        fig_dir = metrics_path.parent / "figures"
        figures = sorted(fig_dir.glob("*.png")) if fig_dir.exists() else []
        outcome.summary["metrics"] = metrics
    write_qa(outcome, out, params, metrics, figures, cal_dir)
