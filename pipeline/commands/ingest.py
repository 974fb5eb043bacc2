"""``armpipe ingest`` (DVC stages ``ingest@<recording>``): each recording read once, its hand-off in a folder of
its own, data/ingest/<recording>/ (a bad recording's folder holds failed.json: the batch goes on without it)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from pathlib import Path

from pipeline.errors import PipelineError
from pipeline.geometry.robot import Robot
from pipeline.params import Params
from pipeline.readers import check_unique_names


def relative(path: Path) -> str:
    try:
        return os.path.relpath(path)
    except ValueError:
        return str(path)


def _ingest_one(path: str, params: Params, robot: Robot, out: str, threads: int) -> dict:
    from pipeline.io.store import write_failed, write_ingest
    from pipeline.readers import recording_name
    from pipeline.stages.ingest import ingest_stage

    name = recording_name(path)
    rec_dir = Path(out) / name
    shutil.rmtree(rec_dir, ignore_errors=True)  # nothing of an earlier run's folder survives into this one
    try:
        result = ingest_stage(path, params, robot, threads=threads)
        result.path = relative(Path(path))
        write_ingest(result, rec_dir)
        return {"recording": result.recording, "ok": True}
    except PipelineError as err:
        write_failed(rec_dir, name, relative(Path(path)), str(err))
        return {"recording": name, "ok": False, "error": str(err)}


def dvc_ingest(paths: Sequence[Path], params: Params, out: Path) -> list[str]:
    """Ingest every recording (two at a time) into out/<recording>/; returns the failures' reasons."""
    from pipeline.run.workers import _stop_workers, _workers_skip_main, spawn_pool

    check_unique_names(paths)
    robot = params.load_robot()
    out.mkdir(parents=True, exist_ok=True)
    args = [(str(p), params, robot, str(out)) for p in paths]
    if len(args) > 1:
        pool = spawn_pool(min(len(args), os.cpu_count() or 1))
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
    return [d["error"] for d in sorted(done, key=lambda d: d["recording"]) if not d["ok"]]
