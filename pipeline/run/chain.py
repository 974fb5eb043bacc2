"""The in-memory chain of ``armpipe run``: every recording through ingest -> sync -> locate -> gate (in this
process, on local worker processes or on a Dask cluster), then calibrate, split, train, evaluate and report.

The DVC stage commands (pipeline.commands) call the same stage functions with their hand-offs on disk; both go
through :func:`pipeline.stages.batch.combine` and the same Parquet I/O, so they leave the same samples and
splits, byte for byte.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, as_completed
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

from pipeline import logs
from pipeline.geometry.robot import Robot
from pipeline.io.atomic import remove_stale_temporaries
from pipeline.io.cache import RecordingCache
from pipeline.params import Params
from pipeline.readers import check_unique_names
from pipeline.records import Failure, RecordingResult
from pipeline.run.cluster import (
    ClusterTLS,
    _ClientPool,
    build_entries_wire,
    checked_entries,
    checked_result,
    cluster_pool,
    process_one_wire,
)
from pipeline.run.recording import build_entries, process_one, utf8_text
from pipeline.run.reuse import CachedRecordings
from pipeline.run.workers import _local_workers, _recording_bytes, _spawned, batch_plan, local_pool
from pipeline.split.dwells import average_dwells, write_dwells
from pipeline.split.trajectories import write_dataset
from pipeline.stages.batch import EXIT_NONE_USABLE, EXIT_OK, EXIT_SOME_FAILED, BatchOutcome, combine

log = logging.getLogger(__name__)

__all__ = [
    "EXIT_NONE_USABLE",
    "EXIT_OK",
    "EXIT_SOME_FAILED",
    "BatchOutcome",
    "ClusterTLS",
    "calibrate_recordings",
    "process_batch",
    "run_batch",
]


@contextmanager
def _executor(
    cluster: str | None, n_recordings: int, tls: ClusterTLS | None = None, *, batch_bytes: int | None = None
) -> Iterator[Executor | _ClientPool | None]:
    """Where the recordings run: a Dask cluster, local worker processes, or (None) this process."""
    if cluster:
        with cluster_pool(cluster, tls) as pool:
            yield pool
        return
    workers = _local_workers(n_recordings, batch_bytes)
    if workers <= 1:
        yield None
        return
    with local_pool(workers) as pool:
        yield pool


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


AFTER_RECORDINGS_MODULES = ("pipeline.stages.split", "pipeline.split.trajectories", "pipeline.report")


def process_batch(
    paths: Sequence[Path],
    params: Params,
    robot: Robot,
    *,
    cluster: str | None = None,
    tls: ClusterTLS | None = None,
    on_done: Callable[[RecordingResult | Failure], None] | None = None,
    cache: RecordingCache | None = None,
) -> list[RecordingResult | Failure]:
    """Process every recording; results come back in the order of ``paths`` whatever finished first.

    Locally, a batch runs on one spawned worker per core (started once, each reading recording after
    recording: imports and the message types' compiled decoders are paid once per worker, not per
    recording), longest recordings first (:func:`batch_plan`), while this process imports what it needs
    after them; a batch too small to repay the workers' start (:data:`SPAWN_MIN_BATCH_BYTES`) runs in this
    process. Where a recording is read changes nothing in its results.

    With a ``cache`` (pipeline.io.cache), every recording is looked up first, here, and only those it lacks are
    processed (pipeline.run.reuse); their outputs go into the cache and every result is read back from it.
    """
    results: dict[int, RecordingResult | Failure] = {}
    reuse = CachedRecordings(cache, params, robot) if cache is not None else None
    todo = list(range(len(paths)))
    if reuse is not None and not cache.holds_entries():
        # a new cache: nothing to look up, so every recording is processed at once while its hash (which only
        # files its entries) is computed beside it, off the batch's critical path
        reuse.hash_beside(paths)
        log.info("0 of %d recordings reused from the cache, %d to process", len(paths), len(paths))
    elif reuse is not None:
        reuse.hash_all(paths)
        todo = []
        for i, p in enumerate(paths):
            hit = reuse.lookup(p)
            if hit is None:
                todo.append(i)
                continue
            results[i] = hit
            if on_done:
                on_done(hit)
        cache.report_outdated()
        log.info("%d of %d recordings reused from the cache, %d to process", len(paths) - len(todo), len(paths),
                 len(todo))  # fmt: skip
    completed = False
    try:
        _process_some(paths, todo, params, robot, results, cluster, tls, on_done, reuse)
        completed = True
    finally:
        if reuse is not None:
            reuse.finish(cancel=not completed)
    return [results[i] for i in range(len(paths))]


def _process_some(paths, todo, params, robot, results, cluster, tls, on_done, reuse) -> None:
    """Process ``paths[i]`` for every i in ``todo`` into ``results[i]`` (through the cache when ``reuse``)."""
    if not todo:
        return
    sub = [paths[i] for i in todo]

    def finish(i: int, value) -> None:
        if reuse is not None:
            try:
                value = reuse.store(paths[i], value)
            except Exception as err:  # an entry that cannot be written or read back: this recording fails
                value = Failure(Path(paths[i]).stem, str(paths[i]), f"{paths[i]}: cache: {err}")
        results[i] = value
        if on_done:
            on_done(value)

    batch_bytes = sum(_recording_bytes(Path(p)) for p in sub) if cluster is None and len(sub) > 1 else None
    with _executor(cluster, len(sub), tls, batch_bytes=batch_bytes) as pool:
        if reuse is None:
            work = process_one if cluster is None else process_one_wire
        else:
            work = build_entries if cluster is None else build_entries_wire
        decode = checked_result if reuse is None else checked_entries
        if pool is None:
            for i in todo:
                if reuse is None:
                    finish(i, work(str(paths[i]), params, robot, 2))
                    continue
                results[i] = reuse.build_here(paths[i], 2)  # into the cache as it is made, then read back
                if on_done:
                    on_done(results[i])
            return
        if cluster is None:
            plan = batch_plan(sub, _local_workers(len(sub), batch_bytes))
        else:
            plan = [(j, 2) for j, _ in batch_plan(sub, 1)]
        futures = {pool.submit(work, str(sub[j]), params, robot, threads): todo[j] for j, threads in plan}
        _spawned()
        _prefetch_imports(AFTER_RECORDINGS_MODULES)
        for fut in pool.as_completed(futures) if isinstance(pool, _ClientPool) else as_completed(futures):
            i = futures[fut]
            try:
                value = fut.result() if cluster is None else decode(fut.result())
            except Exception as err:  # a worker died (killed, out of memory) or sent something else
                shown = utf8_text(str(paths[i]))
                results[i] = Failure(utf8_text(Path(paths[i]).stem), shown, f"{shown}: worker failed: {err}")
                if on_done:
                    on_done(results[i])
                continue
            finish(i, value)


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
    cache: Path | None = None,
) -> BatchOutcome:
    """Process ``paths`` and leave the CONTRACT's outputs under ``out_dir`` (each file written atomically),
    holding the folder's lock throughout. ``cache``: the per-recording cache's folder (pipeline.io.cache;
    None: none, every recording is processed)."""
    from pipeline.io.outdir import check_out_dir, out_dir_lock

    check_unique_names(paths)
    check_out_dir(out_dir, paths)
    robot = params.load_robot()
    with out_dir_lock(out_dir):
        store = RecordingCache(cache) if cache is not None else None
        return _run_locked(paths, params, robot, out_dir, skip_train, cluster, tls, on_recording, on_stage, store)


def _run_locked(paths, params, robot, out_dir, skip_train, cluster, tls, on_recording, on_stage, cache) -> BatchOutcome:
    """Every output is written into a staging folder inside ``out_dir`` and moved into place only when all of
    them are complete: a run that is killed, interrupted or runs out of disk leaves the previous outputs as they
    were (and its staging folder, which the next run removes)."""
    from pipeline.errors import OutputError
    from pipeline.io.outdir import previous_outputs, publish, remove_stale_staging, staging_dir

    remove_stale_temporaries(out_dir)  # a killed earlier run's half files never count as outputs
    remove_stale_staging(out_dir)
    work = staging_dir(out_dir)
    try:
        outcome = _run_stages(paths, params, robot, work, skip_train, cluster, tls, on_recording, on_stage, cache)
        if outcome.exit_code == EXIT_NONE_USABLE and previous_outputs(out_dir):
            # nothing usable: what an earlier run left stays as it was, never replaced by an empty dataset
            import shutil

            shutil.rmtree(work, ignore_errors=True)
            outcome.published = False
            log.info("no usable recording: the previous outputs in %s are kept", out_dir)
            return outcome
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


def _run_stages(paths, params, robot, out_dir, skip_train, cluster, tls, on_recording, on_stage, cache) -> BatchOutcome:
    stage = on_stage or (lambda name: None)
    stage("ingest -> sync -> locate -> gate")
    from pipeline.params import first_pass_params, wants_calibration

    calibrating = wants_calibration(params)
    with logs.timed("ingest -> sync -> locate -> gate", log):
        first = first_pass_params(params) if calibrating else params
        results = process_batch(paths, first, robot, cluster=cluster, tls=tls, on_done=on_recording, cache=cache)
    if cache is not None:
        log.info("%s", cache.summary())
    calibrating = calibrating and any(isinstance(r, RecordingResult) for r in results)
    if calibrating:
        stage("calibrate")
        with logs.timed("calibrate", log):
            results = calibrate_and_apply(results, params, robot, out_dir)
    stage("split")
    with logs.timed("split", log):
        outcome = combine(results, params)
        if calibrating:
            from pipeline.calibration.adopt import add_summary

            outcome.summary = add_summary(outcome.summary, out_dir / "calibration", params)
        out_dir.mkdir(parents=True, exist_ok=True)
        write_dataset(outcome.samples, out_dir)
        # computed once: dwells.parquet's rows are also the report's dwells section
        dwells = average_dwells(outcome.samples, params.split, params.dwells)
        write_dwells(outcome.samples, params.split, params.dwells, out_dir, dwells)
    metrics = None
    figures: list[Path] = []
    if not skip_train and (outcome.samples["split"] == "train").any():
        stage("train")  # before the imports: torch's takes seconds, which the bar would show as the split's
        from pipeline.learning.inputs import TooFewTrainingRows

        try:
            with logs.timed("train", log):
                from pipeline.learning.evaluate import evaluate_models
                from pipeline.learning.train import train_models

                train_models(out_dir / "splits", params, out_dir / "models")
        except TooFewTrainingRows as err:  # as with no train rows: the dataset and its report, without models
            problems = (*outcome.summary.problems, f"{err.problem}: models not trained")
            outcome.summary = replace(outcome.summary, problems=problems)
        else:
            stage("evaluate")
            with logs.timed("evaluate", log):
                metrics = evaluate_models(out_dir / "models", out_dir / "splits", params, out_dir)
            figures = sorted((out_dir / "figures").glob("*.png")) if (out_dir / "figures").exists() else []
            outcome.summary = replace(outcome.summary, metrics=metrics)
    elif not skip_train:
        problems = (*outcome.summary.problems, "no accepted training rows: models not trained")
        outcome.summary = replace(outcome.summary, problems=problems)
    stage("report")
    with logs.timed("report", log):
        from pipeline.report.qa_files import write_qa

        write_qa(
            out_dir / "qa",
            outcome.samples,
            outcome.summary,
            outcome.evidence,
            params,
            metrics,
            figures,
            out_dir / "calibration" if calibrating else None,
            verdict=outcome.verdict,
            dwells=dwells,
        )
    return outcome


def calibrate_and_apply(
    results: list[RecordingResult | Failure], params: Params, robot: Robot, out_dir: Path
) -> list[RecordingResult | Failure]:
    """Fit the calibration to every usable recording, write out_dir/calibration/, and re-gate each recording
    with what params take from it."""
    from pipeline.calibration.fit import load_calibration, write_calibration
    from pipeline.stages.calibrate import calibrate_stage
    from pipeline.stages.gate import apply_calibration

    calibration = calibrate_stage([r for r in results if isinstance(r, RecordingResult)], params, robot)
    # gate with the calibration as written (its camera pose rebuilt from the file's xyz/rpy), as the DVC gate
    # stage does: both then give the same samples to the last bit
    calibration = load_calibration(write_calibration(calibration, out_dir))
    return [apply_calibration(r, params, robot, calibration) if isinstance(r, RecordingResult) else r for r in results]


def calibrate_recordings(paths: Sequence[Path], params: Params, out: Path) -> Path:
    """``armpipe calibrate REC...``: the per-recording pass, then the fit, written to out/calibration/."""
    from pipeline.calibration.fit import write_calibration
    from pipeline.io.outdir import check_out_dir
    from pipeline.params import first_pass_params
    from pipeline.stages.calibrate import calibrate_stage

    check_unique_names(paths)
    check_out_dir(out, paths)  # before the work: a --out that cannot be written is refused at once
    robot = params.load_robot()
    results = process_batch(paths, first_pass_params(params), robot)
    for failure in (r for r in results if isinstance(r, Failure)):
        log.warning("skipped %s", failure.error)
    calibration = calibrate_stage([r for r in results if isinstance(r, RecordingResult)], params, robot)
    return write_calibration(calibration, out)
