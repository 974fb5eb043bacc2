"""The DVC stages' on-disk format, in one place: what each stage leaves under data/ and how it is read back.

```
data/ingest/<rec>/frames.parquet     per color frame: detection, depth window, crop, thumbnail
data/ingest/<rec>/joints.parquet     joint_states samples (stamp, log time, joint_1..6)
data/ingest/<rec>/deprojected.parquet, depth_stamps.parquet, meta.json
data/ingest/<rec>/failed.json        instead of the above: a recording that could not be used, and why
data/sync/<rec>/table.parquet        joints at each frame's stamp; figures.json beside it
data/locate/<rec>/table.parquet      LED depth and position; meta.json beside it (figures, pose and its source)
data/{sync,locate}/<rec>/skipped.json  instead: the recording's ingest failed
data/gated.parquet                   the samples rows, statuses set, no trajectories yet
data/gate_summary.json               every recording's qa/summary.json entry (pipeline.io.summary), failed included
data/samples.parquet, data/splits/   after the split stage (CONTRACT names)
data/dwells.parquet                  after the split stage: one averaged sample per dwell (pipeline.split.dwells)
```
Every recording has folders of its own, so each is one DVC stage instance (``ingest@<rec>``, ...) and one
``armpipe run`` cache entry (pipeline.io.cache): adding a recording writes new folders and touches no other.
The batch-level stages read the set of recordings back from the folders (:func:`read_index`).
Every table goes through :func:`write_table` / :func:`read_table` (the schema module's one write and read
path, each table declared in ``schemas/stage_*.yaml``), so the files carry their units and nulls, nullable
integers stay integers, and the DVC path hands each stage exactly what ``armpipe run`` does.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.errors import DataError
from pipeline.io import tables
from pipeline.io.atomic import write_json_atomic
from pipeline.io.frame import Frame
from pipeline.io.tables import JOINT_COLUMNS, read_parquet
from pipeline.records import CameraModel, IngestResult, LocateResult, SyncResult, TransformEdge

META = "meta.json"
FAILED = "failed.json"
SKIPPED = "skipped.json"
TABLE = "table.parquet"
FIGURES = "figures.json"
GATE_SUMMARY = "gate_summary.json"  # beside the gate stage's gated.parquet
# The ingest frames table's bulky per-frame bytes (pipeline.ingest.evidence): what read_ingest(evidence=False)
# leaves on disk.
EVIDENCE_COLUMNS = ("crop", "thumbnail", "depth_window", "alt_depth_window")
FRAMES = "frames.parquet"  # the ingest stage's frames table, in data/ingest/<recording>/


def write_table(df: Any, path: Path, schema_name: str) -> None:
    """A stage's intermediate table, validated against ``schemas/<schema_name>.yaml`` (so it carries its units
    and nulls like every armpipe table) and written atomically (deterministic bytes for the same frame)."""
    tables.write_parquet(df, path, schema_name)


def read_table(path: Path, schema_name: str | None = None, *, leave_out: Sequence[str] = ()) -> Frame:
    """A stage's table as a :class:`~pipeline.io.frame.Frame` (``schema_name``: the schema whose nullable ints it
    has; default: the file's own; ``.to_pandas()`` for a DataFrame; ``leave_out``: columns not read);
    a file that is missing or not Parquet is a :class:`DataError` naming it, not an internal error."""
    try:
        return read_parquet(path, schema_name, leave_out=leave_out)
    except FileNotFoundError as err:
        raise DataError("not found; run the stage that writes it", path=path) from err
    except (OSError, pa.ArrowException) as err:
        raise DataError(f"cannot read stage output ({err}); run the stage that writes it", path=path) from err


def read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise DataError(f"cannot read {what} ({err}); run the stage that writes it", path=path) from err


# --- ingest -------------------------------------------------------------------------------------------


def write_failed(rec_dir: Path, recording: str, path: str, error: str) -> None:
    """data/ingest/<rec>/failed.json: the recording could not be used (the batch goes on without it)."""
    rec_dir = Path(rec_dir)
    rec_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(rec_dir / FAILED, {"recording": recording, "path": path, "error": error})


def write_skipped(rec_dir: Path, recording: str) -> None:
    """A later per-recording stage's folder for a recording whose ingest failed (DVC wants every out to exist)."""
    rec_dir = Path(rec_dir)
    rec_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(rec_dir / SKIPPED, {"recording": recording, "reason": "its ingest failed"})


def ingest_failed(rec_dir: Path) -> bool:
    return (Path(rec_dir) / FAILED).is_file()


def recording_names(ingest_dir: Path) -> list[str]:
    """Every recording under ``ingest_dir``, usable or failed, sorted."""
    index = read_index(ingest_dir)
    return sorted(index["recordings"] + [f["recording"] for f in index["failed"]])


def read_index(ingest_dir: Path) -> dict[str, Any]:
    """The recordings under ``ingest_dir`` (one folder each): ``{"recordings": [names], "failed": [{recording,
    path, error}]}``, sorted. A folder with neither meta.json nor failed.json is a half-written one: refused."""
    ingest_dir = Path(ingest_dir)
    if not ingest_dir.is_dir():
        raise DataError("no ingest output here; run the ingest stage", path=ingest_dir)
    recordings, failed = [], []
    for d in sorted(p for p in ingest_dir.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if (d / META).is_file():
            recordings.append(d.name)
        elif (d / FAILED).is_file():
            failed.append(read_json(d / FAILED, "the ingest stage's failed.json"))
        else:
            raise DataError("incomplete ingest output (no meta.json or failed.json); run the ingest stage", path=d)
    return {"recordings": recordings, "failed": sorted(failed, key=lambda f: f["recording"])}


def write_ingest(result: IngestResult, rec_dir: Path) -> Path:
    """data/ingest/<recording>/: frames, joints, deprojected, depth_stamps (Parquet), each atomic, then meta.json
    (last: a folder without it is a half-written one)."""
    d = Path(rec_dir)
    d.mkdir(parents=True, exist_ok=True)
    write_table(result.frames, d / FRAMES, "stage_frames")
    positions = np.asarray(result.joints, dtype=np.float64).reshape(-1, len(JOINT_COLUMNS))
    joints = Frame({"stamp_ns": result.joints_stamp_ns, "log_time_ns": result.joints_log_ns})
    for k, col in enumerate(JOINT_COLUMNS):
        joints[col] = positions[:, k]
    write_table(joints, d / "joints.parquet", "stage_joints")
    write_table(result.deprojected, d / "deprojected.parquet", "stage_deprojected")
    write_table(Frame({"stamp_ns": result.depth_stamps_ns}), d / "depth_stamps.parquet", "stage_depth_stamps")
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
    write_json_atomic(d / META, meta)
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


def read_ingest(rec_dir: Path, *, evidence: bool = True) -> IngestResult:
    """data/ingest/<recording>/ as written by :func:`write_ingest`. ``evidence=False``: the frames table without
    its bulky per-frame bytes (crops, thumbnails, depth windows: pipeline.ingest.evidence.EVIDENCE_COLUMNS),
    which stay on disk for the report to read for the frames it shows (``evidence_file``); what neither
    locates nor reports reads the rest only."""
    d = Path(rec_dir)
    meta = read_json(d / META, "the ingest stage's meta.json")
    joints = read_table(d / "joints.parquet")
    frames_path = d / FRAMES
    return IngestResult(
        recording=meta["recording"],
        path=meta["path"],
        format=meta["format"],
        inventory=meta["inventory"],
        frames=read_table(frames_path, leave_out=() if evidence else EVIDENCE_COLUMNS),
        joints_stamp_ns=np.asarray(joints["stamp_ns"], dtype=np.int64),
        joints_log_ns=np.asarray(joints["log_time_ns"], dtype=np.int64),
        joints=joints.values(JOINT_COLUMNS),
        camera=None if meta["camera"] is None else camera_from_json(meta["camera"]),
        tf_edges=[TransformEdge(e["parent"], e["child"], np.asarray(e["child2parent"])) for e in meta["tf_edges"]],
        deprojected=read_table(d / "deprojected.parquet"),
        latency=meta["latency"],
        depth_stamps_ns=np.asarray(read_table(d / "depth_stamps.parquet")["stamp_ns"], dtype=np.int64),
        problems=meta["problems"],
        truncated=meta["truncated"],
        thumbnail_shape=tuple(meta.get("thumbnail_shape", ())),
        evidence_file=None if evidence else str(frames_path),
    )


def leave_evidence_on_disk(ing: IngestResult, rec_dir: Path) -> IngestResult:
    """``ing`` (read from ``rec_dir`` with its evidence) as ``read_ingest(rec_dir, evidence=False)`` gives it."""
    ing.frames = ing.frames.drop(EVIDENCE_COLUMNS)
    ing.evidence_file = str(Path(rec_dir) / FRAMES)
    return ing


# --- sync and locate ------------------------------------------------------------------------------


def write_sync(res: SyncResult, rec_dir: Path) -> None:
    """data/sync/<rec>/: the table, then its figures."""
    rec_dir = Path(rec_dir)
    rec_dir.mkdir(parents=True, exist_ok=True)
    write_table(res.table, rec_dir / TABLE, "stage_sync")
    write_json_atomic(rec_dir / FIGURES, res.figures)


def read_sync(sync_dir: Path, rec: str) -> SyncResult:
    d = Path(sync_dir) / rec
    return SyncResult(table=read_table(d / TABLE), figures=read_json(d / FIGURES, "the sync stage's figures.json"))


def write_locate(res: LocateResult, rec_dir: Path) -> None:
    """data/locate/<rec>/: the table, then meta.json (figures, camera pose and its source, problems)."""
    rec_dir = Path(rec_dir)
    rec_dir.mkdir(parents=True, exist_ok=True)
    write_table(res.table, rec_dir / TABLE, "stage_locate")
    meta = {
        "figures": res.figures,
        "optical2world": np.asarray(res.optical2world).tolist(),
        "camera_source": res.camera_source,
        "problems": list(res.problems),
    }
    write_json_atomic(rec_dir / META, meta)


def read_locate(locate_dir: Path, rec: str) -> LocateResult:
    d = Path(locate_dir) / rec
    meta = read_json(d / META, "the locate stage's meta.json")
    return LocateResult(
        table=read_table(d / TABLE),
        optical2world=np.asarray(meta["optical2world"], dtype=np.float64),
        camera_source=meta["camera_source"],
        figures=meta["figures"],
        problems=tuple(meta["problems"]),
    )
