"""The DVC stages: the per-recording stage functions with their inputs and outputs on disk.

data/ingest/<rec>/ -> data/sync/<rec>.parquet -> data/detect/<rec>.parquet -> data/gated.parquet
-> data/samples.parquet + data/splits/ ; models/ ; data/eval/ ; qa/.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.atomic import atomic_path, write_json_atomic
from pipeline.batch import Failure
from pipeline.errors import DataError, PipelineError
from pipeline.ingest import ingest_recording, read_ingest, write_ingest
from pipeline.params import Params
from pipeline.readers import recording_name
from pipeline.run import BatchOutcome, combine, write_dataset, write_qa
from pipeline.schema import read_parquet, write_parquet
from pipeline.stages import RecordingResult, gate_stage, locate_stage, recording_summary, sync_stage

INDEX = "index.json"


def _relative(path: Path) -> str:
    try:
        return os.path.relpath(path)
    except ValueError:
        return str(path)


def _ingest_one(path: str, params: Params, joint_names: tuple[str, ...], out: str, threads: int) -> dict:
    try:
        result = ingest_recording(path, params, joint_names, threads=threads)
        result.path = _relative(Path(path))
        write_ingest(result, Path(out))
        return {"recording": result.recording, "ok": True}
    except PipelineError as err:
        return {
            "recording": recording_name(path),
            "path": _relative(Path(path)),
            "ok": False,
            "error": str(err),
        }


def stage_ingest(paths: Sequence[Path], params: Params, out: Path) -> list[str]:
    """Ingest every recording (two at a time); a bad one is listed in index.json, not fatal."""
    robot = params.load_robot()
    out.mkdir(parents=True, exist_ok=True)
    args = [(str(p), params, robot.joint_names, str(out)) for p in paths]
    if len(args) > 1:
        with ProcessPoolExecutor(
            max_workers=min(len(args), os.cpu_count() or 1), mp_context=mp.get_context("spawn")
        ) as pool:
            done = list(pool.map(_ingest_one, *zip(*args, strict=True), [1] * len(args)))
    else:
        done = [_ingest_one(*a, 2) for a in args]
    index = {
        "recordings": sorted(d["recording"] for d in done if d["ok"]),
        "failed": sorted((d for d in done if not d["ok"]), key=lambda d: d["recording"]),
    }
    write_json_atomic(out / INDEX, index)
    return [d["error"] for d in index["failed"]]


def _index(ingest_dir: Path) -> dict:
    try:
        return json.loads((ingest_dir / INDEX).read_text(encoding="utf-8"))
    except OSError as err:
        raise DataError(f"no {INDEX}: run the ingest stage first", path=ingest_dir) from err


def _put_table(df: pd.DataFrame, path: Path) -> None:
    with atomic_path(path) as tmp:
        pq.write_table(pa.Table.from_pandas(df, preserve_index=False), tmp, compression="zstd")


def _per_recording(ingest_dir: Path, params: Params, out: Path, stage) -> None:
    """Run a per-recording stage over every ingested recording: out/<rec>.parquet plus out/figures.json."""
    out.mkdir(parents=True, exist_ok=True)
    figures = {}
    for rec in _index(ingest_dir)["recordings"]:
        table, figures[rec] = stage(read_ingest(ingest_dir / rec), params)
        _put_table(table, out / f"{rec}.parquet")
    write_json_atomic(out / "figures.json", figures)


def stage_sync(ingest_dir: Path, params: Params, out: Path) -> None:
    _per_recording(ingest_dir, params, out, sync_stage)


def stage_detect(ingest_dir: Path, params: Params, out: Path) -> None:
    _per_recording(ingest_dir, params, out, locate_stage)


def stage_gate(ingest_dir: Path, sync_dir: Path, detect_dir: Path, params: Params, out: Path) -> None:
    robot = params.load_robot()
    parts = []
    for rec in _index(ingest_dir)["recordings"]:
        ing = read_ingest(ingest_dir / rec)
        synced = pq.read_table(sync_dir / f"{rec}.parquet").to_pandas()
        located = pq.read_table(detect_dir / f"{rec}.parquet").to_pandas()
        parts.append(gate_stage(ing, synced, located, robot, params))
    from pipeline.schema import empty_frame

    samples = pd.concat(parts, ignore_index=True) if parts else empty_frame("samples")
    write_parquet(samples, out, "samples")


def _outcome_from_disk(data: Path, params: Params, samples: pd.DataFrame) -> BatchOutcome:
    """Rebuild the per-recording results from the stage outputs and combine them like `armpipe run`."""
    ingest_dir = data / "ingest"
    index = _index(ingest_dir)
    sync_fig = json.loads((data / "sync" / "figures.json").read_text(encoding="utf-8"))
    det_fig = json.loads((data / "detect" / "figures.json").read_text(encoding="utf-8"))
    results: list[RecordingResult | Failure] = []
    for rec in index["recordings"]:
        from pipeline.ingest import crop_array

        ing = read_ingest(ingest_dir / rec)
        rows = samples[samples["recording"] == rec].reset_index(drop=True)
        summary = recording_summary(ing, rows, sync_fig[rec], det_fig[rec], params.topics)
        crops = {int(i): crop_array(b) for i, b in zip(ing.frames["frame_index"], ing.frames["crop"], strict=True) if b}
        results.append(RecordingResult(rec, rows, summary, crops))
    results.extend(Failure(f["recording"], f["path"], f["error"]) for f in index["failed"])
    return combine(results, params)


def stage_split(samples_path: Path, params: Params, out: Path) -> None:
    """Trajectories and splits over the gated samples -> out/samples.parquet and out/splits/."""
    from pipeline.split import assign_splits, assign_trajectories

    samples = read_parquet(samples_path)
    if len(samples):
        samples["trajectory_id"] = pd.array(assign_trajectories(samples, params).to_numpy(), dtype="Int64")
        samples["split"] = assign_splits(samples, params).astype(object).where(lambda s: s.notna(), None)
    write_dataset(BatchOutcome(samples=samples, summary={}, failures=[]), out)


def stage_report(data: Path, params: Params, out: Path, metrics_path: Path | None) -> None:
    samples = read_parquet(data / "samples.parquet")
    outcome = _outcome_from_disk(data, params, samples)
    # keep the split stage's assignments (combine() recomputes them identically; use the stored ones)
    outcome.samples = samples
    metrics = None
    figures: list[Path] = []
    if metrics_path is not None and metrics_path.exists():
        metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
        fig_dir = metrics_path.parent / "figures"
        figures = sorted(fig_dir.glob("*.png")) if fig_dir.exists() else []
        outcome.summary["metrics"] = metrics
    write_qa(outcome, out, metrics, figures)
