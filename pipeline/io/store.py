"""The DVC stages' on-disk format, in one place: what each stage leaves under data/ and how it is read back.

```
data/ingest/index.json               recordings ingested, and those that failed with their reason
data/ingest/<rec>/frames.parquet     per color frame: detection, depth window, crop, thumbnail
data/ingest/<rec>/joints.parquet     joint_states samples (stamp, log time, joint_1..6)
data/ingest/<rec>/deprojected.parquet, depth_stamps.parquet, meta.json
data/sync/<rec>.parquet              joints at each frame's stamp; data/sync/figures.json
data/locate/<rec>.parquet            LED depth and position; data/locate/figures.json (+ pose and its source)
data/gated.parquet                   the samples rows, statuses set, no trajectories yet
data/gate_summary.json               every recording's qa/summary.json entry (pipeline.io.summary), failed included
data/samples.parquet, data/splits/   after the split stage (CONTRACT names)
```
Every table goes through :func:`write_table` / :func:`read_table` (the schema module's one write and read
path, each table declared in ``schemas/stage_*.yaml``), so the files carry their units and nulls, nullable
integers stay integers, and the DVC path hands each stage exactly what ``armpipe run`` does.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from pipeline.errors import DataError
from pipeline.io import tables
from pipeline.io.atomic import write_json_atomic
from pipeline.io.tables import read_parquet
from pipeline.records import CameraModel, IngestResult, LocateResult, SyncResult, TransformEdge

INDEX = "index.json"
FIGURES = "figures.json"
GATE_SUMMARY = "gate_summary.json"  # beside the gate stage's gated.parquet


def write_table(df: pd.DataFrame, path: Path, schema_name: str) -> None:
    """A stage's intermediate table, validated against ``schemas/<schema_name>.yaml`` (so it carries its units
    and nulls like every armpipe table) and written atomically (deterministic bytes for the same frame)."""
    tables.write_parquet(df, path, schema_name)


def read_table(path: Path) -> pd.DataFrame:
    try:
        return read_parquet(path)
    except (OSError, pa.ArrowException) as err:
        raise DataError(f"cannot read stage output ({err}); run the stage that writes it", path=path) from err


def read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise DataError(f"cannot read {what} ({err}); run the stage that writes it", path=path) from err


# --- ingest -------------------------------------------------------------------------------------------


def write_index(out: Path, done: list[dict[str, Any]]) -> dict[str, Any]:
    index = {
        "recordings": sorted(d["recording"] for d in done if d["ok"]),
        "failed": sorted((d for d in done if not d["ok"]), key=lambda d: d["recording"]),
    }
    write_json_atomic(out / INDEX, index)
    return index


def read_index(ingest_dir: Path) -> dict[str, Any]:
    return read_json(Path(ingest_dir) / INDEX, f"{INDEX} of the ingest stage")


def write_ingest(result: IngestResult, out_dir: Path) -> Path:
    """data/ingest/<recording>/: frames, joints, deprojected, depth_stamps (Parquet) and meta.json, each atomic."""
    d = Path(out_dir) / result.recording
    d.mkdir(parents=True, exist_ok=True)
    write_table(result.frames, d / "frames.parquet", "stage_frames")
    joints = pd.DataFrame(result.joints, columns=[f"joint_{i + 1}" for i in range(result.joints.shape[1])])
    joints.insert(0, "log_time_ns", result.joints_log_ns)
    joints.insert(0, "stamp_ns", result.joints_stamp_ns)
    write_table(joints, d / "joints.parquet", "stage_joints")
    write_table(result.deprojected, d / "deprojected.parquet", "stage_deprojected")
    write_table(pd.DataFrame({"stamp_ns": result.depth_stamps_ns}), d / "depth_stamps.parquet", "stage_depth_stamps")
    cam = result.camera
    meta = {
        "recording": result.recording,
        "path": result.path,
        "format": result.format,
        "inventory": result.inventory,
        "camera": None if cam is None else camera_to_json(cam),
        "tf_edges": [
            {"parent": e.parent, "child": e.child, "child2parent": e.child2parent.tolist()} for e in result.tf_edges
        ],
        "latency": result.latency,
        "problems": result.problems,
        "truncated": result.truncated,
        "thumbnail_shape": list(result.thumbnail_shape),
    }
    write_json_atomic(d / "meta.json", meta)
    return d


def camera_to_json(cam: CameraModel) -> dict[str, Any]:
    return {
        "width": cam.width,
        "height": cam.height,
        "K": cam.K.tolist(),
        "D": cam.D.tolist(),
        "distortion_model": cam.distortion_model,
        "frame_id": cam.frame_id,
    }


def camera_from_json(cam: dict[str, Any]) -> CameraModel:
    return CameraModel(
        width=cam["width"],
        height=cam["height"],
        K=np.asarray(cam["K"], dtype=np.float64),
        D=np.asarray(cam["D"], dtype=np.float64),
        distortion_model=cam["distortion_model"],
        frame_id=cam["frame_id"],
    )


def read_ingest(rec_dir: Path) -> IngestResult:
    d = Path(rec_dir)
    meta = read_json(d / "meta.json", "the ingest stage's meta.json")
    joints = read_table(d / "joints.parquet")
    jcols = [c for c in joints.columns if c.startswith("joint_")]
    return IngestResult(
        recording=meta["recording"],
        path=meta["path"],
        format=meta["format"],
        inventory=meta["inventory"],
        frames=read_table(d / "frames.parquet"),
        joints_stamp_ns=joints["stamp_ns"].to_numpy(np.int64),
        joints_log_ns=joints["log_time_ns"].to_numpy(np.int64),
        joints=joints[jcols].to_numpy(np.float64),
        camera=None if meta["camera"] is None else camera_from_json(meta["camera"]),
        tf_edges=[TransformEdge(e["parent"], e["child"], np.asarray(e["child2parent"])) for e in meta["tf_edges"]],
        deprojected=read_table(d / "deprojected.parquet"),
        latency=meta["latency"],
        depth_stamps_ns=read_table(d / "depth_stamps.parquet")["stamp_ns"].to_numpy(np.int64),
        problems=meta["problems"],
        truncated=meta["truncated"],
        thumbnail_shape=tuple(meta.get("thumbnail_shape", ())),
    )


# --- sync and locate ------------------------------------------------------------------------------


def write_sync(results: dict[str, SyncResult], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for rec, res in results.items():
        write_table(res.table, out / f"{rec}.parquet", "stage_sync")
    write_json_atomic(out / FIGURES, {rec: res.figures for rec, res in results.items()})


def read_sync(sync_dir: Path, rec: str) -> SyncResult:
    figures = read_json(sync_dir / FIGURES, "the sync stage's figures.json")
    return SyncResult(table=read_table(sync_dir / f"{rec}.parquet"), figures=figures[rec])


def write_locate(results: dict[str, LocateResult], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for rec, res in results.items():
        write_table(res.table, out / f"{rec}.parquet", "stage_locate")
    meta = {
        rec: {
            "figures": res.figures,
            "optical2world": np.asarray(res.optical2world).tolist(),
            "camera_source": res.camera_source,
            "problems": list(res.problems),
        }
        for rec, res in results.items()
    }
    write_json_atomic(out / FIGURES, meta)


def read_locate(locate_dir: Path, rec: str) -> LocateResult:
    meta = read_json(locate_dir / FIGURES, "the locate stage's figures.json")[rec]
    return LocateResult(
        table=read_table(locate_dir / f"{rec}.parquet"),
        optical2world=np.asarray(meta["optical2world"], dtype=np.float64),
        camera_source=meta["camera_source"],
        figures=meta["figures"],
        problems=tuple(meta["problems"]),
    )
