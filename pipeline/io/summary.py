"""qa/summary.json as typed records (schemas/summary.yaml): what each recording's readers, sync, locate and gate
found, and the batch's totals, built here and only here (a failed recording's entry included).

The file and the gate stage's ``data/gate_summary.json`` carry ``summary_version``; reading one without it, or
with another, is one line naming the file (:func:`read_summary`, :func:`read_recording_summaries`).
``to_dict`` gives back exactly the JSON values the records were built from (no coercion), so a run's
summary.json is the same bytes whether its records went through a file (DVC) or stayed in memory (``armpipe run``).
Readers that tolerate partial input (the report on a hand-made summary) use ``from_dict(..., strict=False)``:
what is missing reads None.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import DataError
from pipeline.io.atomic import write_json_atomic
from pipeline.io.frame import Frame, as_frame, isnull
from pipeline.io.tables import STATUSES
from pipeline.params import Params
from pipeline.records import CameraModel, IngestResult, LocateResult
from pipeline.stats import stats_mm

SUMMARY_VERSION = 1
VERSION_KEY = "summary_version"
# Under "recordings": a failed recording's entry holds only these keys.
FAILED_KEYS = ("path", "ok", "error", "frames", "counts", "problems")
SUMMARY_PARAM_SECTIONS = ("topics", "camera", "sync", "gate", "split", "detect", "depth")  # what ``params`` records


def _nest(cls: type, kind: str = "one") -> dict[str, Any]:
    """Field metadata: a nested record (``one``), a list of them (``many``) or a name -> record map (``keyed``)."""
    return {"record": cls, "kind": kind}


class _Record:
    """Generic dict round trip over the dataclass fields (JSON values kept as they are)."""

    _OPTIONAL: tuple[str, ...] = ()  # keys a complete entry may lack (left out of to_dict when None)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if value is None and f.name in self._OPTIONAL:
                continue
            out[f.name] = _plain(value, f.metadata.get("kind"))
        return out

    @classmethod
    def from_dict(cls, data: Any, *, strict: bool = True, where: str = "") -> Any:
        """The record from its JSON form; ``strict``: every key the schema requires must be there."""
        if not isinstance(data, Mapping):
            if strict:
                raise ValueError(f"{where or cls.__name__} is not a mapping")
            data = {}
        missing = [
            f.name
            for f in dataclasses.fields(cls)  # type: ignore[arg-type]
            if f.name not in data and f.name not in cls._required_exempt(data)
        ]
        if strict and missing:
            raise ValueError(f"{where or cls.__name__} lacks {', '.join(missing)}")
        values = {}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            raw = data.get(f.name)
            nested, kind = f.metadata.get("record"), f.metadata.get("kind")
            values[f.name] = _typed(raw, nested, kind, strict, f"{where}.{f.name}".lstrip("."))
        return cls(**values)

    @classmethod
    def _required_exempt(cls, data: Mapping[str, Any]) -> tuple[str, ...]:
        return cls._OPTIONAL


def _plain(value: Any, kind: str | None) -> Any:
    if isinstance(value, _Record):
        return value.to_dict()
    if kind == "keyed" and value is not None:
        return {k: v.to_dict() for k, v in value.items()}
    if kind == "many" and value is not None:
        return [v.to_dict() for v in value]
    if isinstance(value, tuple):
        return [_plain(v, None) for v in value]
    return value


def _typed(raw: Any, nested: Any, kind: str | None, strict: bool, where: str) -> Any:
    if nested is None or raw is None:
        return tuple(raw) if isinstance(raw, list) and kind == "tuple" else raw
    if kind == "keyed":
        if not isinstance(raw, Mapping):
            if strict:
                raise ValueError(f"{where} is not a mapping")
            return {}
        return {str(k): nested.from_dict(v, strict=strict, where=f"{where}.{k}") for k, v in raw.items()}
    if kind == "many":
        if not isinstance(raw, list):
            if strict:
                raise ValueError(f"{where} is not a list")
            return ()
        return tuple(nested.from_dict(v, strict=strict, where=f"{where}[{i}]") for i, v in enumerate(raw))
    if not isinstance(raw, Mapping) and not strict:
        return None  # a section that is not one reads as absent
    return nested.from_dict(raw, strict=strict, where=where)


# ----------------------------------------------------------------------------------------------------------
# the records (field names and types: schemas/summary.yaml; a test keeps both the same)


@dataclass(frozen=True)
class Stats(_Record):
    """n, median, p95, max, mean of a distribution (pipeline.stats); only n when it is empty."""

    n: int | None = None
    median: float | None = None
    p95: float | None = None
    max: float | None = None
    mean: float | None = None
    _OPTIONAL = ("median", "p95", "max", "mean")


@dataclass(frozen=True)
class Topic(_Record):
    name: str | None = None
    type: str | None = None
    count: int | None = None
    median_rate_hz: float | None = None


@dataclass(frozen=True)
class Inventory(_Record):
    format: str | None = None
    size_bytes: int | None = None
    duration_s: float | None = None
    topics: tuple[Topic, ...] | None = field(default=None, metadata=_nest(Topic, "many"))


@dataclass(frozen=True)
class Camera(_Record):
    """The recording's CameraInfo, and the optical frame's pose in the world that locate used."""

    width: int | None = None
    height: int | None = None
    K: list[list[float]] | None = None
    D: list[float] | None = None
    distortion_model: str | None = None
    frame_id: str | None = None
    optical2world: list[list[float]] | None = None
    source: str | None = None


@dataclass(frozen=True)
class Histogram(_Record):
    edges: list[float] | None = None  # bins + 1
    counts: list[int] | None = None


@dataclass(frozen=True)
class Latency(_Record):
    """One stream's log time - header stamp (ms), pipeline.sync.stamps.latency_figures; only n when empty."""

    n: int | None = None
    median: float | None = None
    p95: float | None = None
    max: float | None = None
    min: float | None = None
    hist: Histogram | None = field(default=None, metadata=_nest(Histogram))
    _OPTIONAL = ("median", "p95", "max", "min", "hist")


@dataclass(frozen=True)
class Sync(_Record):
    """Latency per stream (log time - header stamp) and the sync stage's stamp figures."""

    latency_ms: Mapping[str, Latency] | None = field(default=None, metadata=_nest(Latency, "keyed"))
    joint_samples: int | None = None
    joint_gaps: int | None = None
    longest_joint_gap_s: float | None = None
    method: str | None = None
    camera_time_offset_s: float | None = None
    duplicate_stamps: Mapping[str, int] | None = None
    backward_stamps: Mapping[str, int] | None = None
    zero_stamps: Mapping[str, int] | None = None
    depth_paired: int | None = None
    depth_missing: int | None = None
    frames_without_joints: int | None = None


@dataclass(frozen=True)
class Detection(_Record):
    found_rate: float | None = None
    confidence_median: float | None = None
    confidence_hist: Histogram | None = field(default=None, metadata=_nest(Histogram))
    camera_transform_source: str | None = None
    window_half_px: int | None = None
    occluded_frames: int | None = None
    static_false_led_frames: int | None = None
    jump_frames: int | None = None
    # the check against the FK hint's expected place (vision.expected)
    expected_checked_frames: int | None = None
    second_light_swapped_frames: int | None = None
    second_light_ambiguous_frames: int | None = None
    off_expected_frames: int | None = None
    # the gate's check against the calibrated references (only where it ran: a second light, a calibrated arm
    # and camera; pipeline.stages.gate)
    calibrated_checked_frames: int | None = None
    calibrated_swapped_frames: int | None = None
    calibrated_recovered_frames: int | None = None
    calibrated_ambiguous_frames: int | None = None
    calibrated_off_expected_frames: int | None = None
    _OPTIONAL = (
        "calibrated_checked_frames",
        "calibrated_swapped_frames",
        "calibrated_recovered_frames",
        "calibrated_ambiguous_frames",
        "calibrated_off_expected_frames",
    )


@dataclass(frozen=True)
class CameraMoveApplied(_Record):
    time_s: float | None = None
    stamp_ns: int | None = None
    shift_mm: float | None = None
    step_mm: float | None = None
    step_deg: float | None = None


@dataclass(frozen=True)
class CameraSegmentApplied(_Record):
    index: int | None = None
    frames: int | None = None
    first_stamp_ns: int | None = None
    world_to_camera_link: Mapping[str, Any] | None = None
    used: bool | None = None


@dataclass(frozen=True)
class CalibrationApplied(_Record):
    camera_source: str | None = None
    camera_time_offset_s: float | None = None
    gate_model: str | None = None
    arm: str | None = None
    gate_allow_rmse_m: float | None = None
    neighbour_allow_rmse_m: float | None = None
    off_neighbours_frames: int | None = None
    camera_moves: tuple[CameraMoveApplied, ...] | None = field(default=None, metadata=_nest(CameraMoveApplied, "many"))
    camera_segments: tuple[CameraSegmentApplied, ...] | None = field(
        default=None, metadata=_nest(CameraSegmentApplied, "many")
    )
    _OPTIONAL = ("neighbour_allow_rmse_m", "off_neighbours_frames", "camera_moves", "camera_segments")


@dataclass(frozen=True)
class RecordingSummary(_Record):
    """One recording's entry under ``recordings``."""

    path: str | None = None
    ok: bool | None = None
    error: str | None = None
    frames: int | None = None
    counts: Mapping[str, int] | None = None
    problems: tuple[str, ...] | None = field(default=None, metadata={"kind": "tuple"})
    format: str | None = None
    truncated: bool | None = None
    inventory: Inventory | None = field(default=None, metadata=_nest(Inventory))
    camera: Camera | None = field(default=None, metadata=_nest(Camera))
    sync: Sync | None = field(default=None, metadata=_nest(Sync))
    detection: Detection | None = field(default=None, metadata=_nest(Detection))
    online_vs_offline_mm: Stats | None = field(default=None, metadata=_nest(Stats))
    rmse_mm: Stats | None = field(default=None, metadata=_nest(Stats))
    rmse_accepted_mm: Stats | None = field(default=None, metadata=_nest(Stats))
    calibration_applied: CalibrationApplied | None = field(default=None, metadata=_nest(CalibrationApplied))
    _OPTIONAL = ("calibration_applied",)

    def to_dict(self) -> dict[str, Any]:
        out = super().to_dict()
        return {k: out[k] for k in FAILED_KEYS} if self.ok is False else out

    @classmethod
    def _required_exempt(cls, data: Mapping[str, Any]) -> tuple[str, ...]:
        if data.get("ok") is False:
            return tuple(f.name for f in dataclasses.fields(cls) if f.name not in FAILED_KEYS)
        return cls._OPTIONAL


@dataclass(frozen=True)
class Totals(_Record):
    recordings: int | None = None
    failed: int | None = None
    frames: int | None = None
    counts: Mapping[str, int] | None = None
    accepted_fraction: float | None = None


@dataclass(frozen=True)
class BatchSummary(_Record):
    """qa/summary.json: the run's parameters, every recording's entry, totals, split balance, metrics, problems."""

    armpipe_version: str | None = None
    params: Mapping[str, Any] | None = None
    recordings: Mapping[str, RecordingSummary] | None = field(default=None, metadata=_nest(RecordingSummary, "keyed"))
    totals: Totals | None = field(default=None, metadata=_nest(Totals))
    split_balance: Mapping[str, Any] | None = None
    metrics: Mapping[str, Any] | None = None
    problems: tuple[str, ...] | None = field(default=None, metadata={"kind": "tuple"})
    calibration: Mapping[str, Any] | None = None  # pipeline.calibration.adopt.summary_block
    _OPTIONAL = ("calibration",)

    def to_dict(self) -> dict[str, Any]:
        return {VERSION_KEY: SUMMARY_VERSION, **super().to_dict()}

    def recording(self, name: str) -> RecordingSummary:
        """The entry of ``name`` (an empty one when the summary lacks it)."""
        return (self.recordings or {}).get(name) or RecordingSummary()

    def param(self, section: str, key: str) -> Any:
        """``params[section][key]`` as the run recorded it, or None."""
        value = (self.params or {}).get(section)
        return value.get(key) if isinstance(value, Mapping) else None

    @property
    def usable(self) -> bool:
        """At least one recording was read."""
        return any(r.ok for r in (self.recordings or {}).values())


RECORDS: tuple[type, ...] = (
    BatchSummary,
    Totals,
    RecordingSummary,
    Inventory,
    Topic,
    Camera,
    Sync,
    Latency,
    Histogram,
    Detection,
    Stats,
    CalibrationApplied,
    CameraMoveApplied,
    CameraSegmentApplied,
)


# ----------------------------------------------------------------------------------------------------------
# the builders


def status_counts(status: Any) -> dict[str, int]:
    """Rows per status, every status of the CONTRACT listed (0 when absent), in its order; one pass over the
    column (six comparisons of a string column cost more than the rest of a recording's summary)."""
    status = np.asarray(status, dtype=object)
    kept = status[~isnull(status)]
    values, counts = np.unique(np.array([str(v) for v in kept], dtype=object), return_counts=True)
    found = dict(zip(values.tolist(), counts.tolist(), strict=True))
    return {s: int(found.get(s, 0)) for s in STATUSES}


def stamp_problems(sync_fig: Mapping[str, Any], topics: Mapping[str, str]) -> list[str]:
    """One line per stream whose header stamps had to be repaired (what sync did about it included)."""
    lines = []
    what = {
        "duplicate_stamps": "{n} duplicate header stamps ({fix})",
        "backward_stamps": "{n} header stamps go backwards in log order (ordered by header stamp)",
        "zero_stamps": "{n} zero header stamps ({fix})",
    }
    fixes = {
        "duplicate_stamps": {"color": "each frame keeps its row", "default": "the first logged is used"},
        "zero_stamps": {
            "color": "kept, they cannot be synced",
            "depth": "they pair only with color frames stamped zero, which cannot be synced",
            "default": "those samples are skipped",
        },
    }
    for key, template in what.items():
        for role, n in sorted(sync_fig.get(key, {}).items()):
            if n:
                fix = fixes.get(key, {}).get(role, fixes.get(key, {}).get("default", ""))
                lines.append(f"topic {topics.get(role, role)} ({role}): " + template.format(n=n, fix=fix))
    return lines


def camera_summary(cam: CameraModel, optical2world: Any, source: str) -> Camera:
    from pipeline.io.store import camera_to_json

    return Camera(**camera_to_json(cam), optical2world=np.asarray(optical2world).tolist(), source=source)


def _gate_figures(samples: Frame) -> dict[str, Any]:
    """What the gate's statuses and RMSE give a recording's entry (recomputed whenever it is re-gated)."""
    samples = as_frame(samples)
    accepted = np.asarray(samples["status"]) == "accepted"
    rmse = np.asarray(samples["rmse"], dtype=np.float64)
    return {
        "frames": len(samples),
        "counts": status_counts(samples["status"]),
        "rmse_mm": Stats.from_dict(stats_mm(rmse)),
        "rmse_accepted_mm": Stats.from_dict(stats_mm(rmse[accepted])),
    }


def recording_summary(
    ing: IngestResult,
    samples: Frame,
    sync_fig: Mapping[str, Any],
    located: LocateResult,
    topics: Mapping[str, str] | None = None,
) -> RecordingSummary:
    """A read recording's entry, from its stage results (counts come from the gated samples themselves)."""
    latency = {role: ing.latency[role] for role in ("joint_states", "color", "depth") if role in ing.latency}
    camera = None if ing.camera is None else camera_summary(ing.camera, located.optical2world, located.camera_source)
    return RecordingSummary(
        path=ing.path,
        format=ing.format,
        ok=True,
        error=None,
        truncated=ing.truncated,
        inventory=Inventory.from_dict(dict(ing.inventory)),
        camera=camera,
        sync=Sync.from_dict({"latency_ms": latency, **sync_fig}),
        detection=Detection.from_dict(located.figures),
        online_vs_offline_mm=Stats.from_dict(stats_mm(np.asarray(samples["online_distance_m"], dtype=np.float64))),
        problems=(*ing.problems, *located.problems, *stamp_problems(sync_fig, topics or {})),
        **_gate_figures(samples),
    )


def regated_summary(
    entry: RecordingSummary, samples: Frame, camera: Camera | None, applied: CalibrationApplied
) -> RecordingSummary:
    """The entry after its samples were gated again with a calibration's camera, offset or model."""
    return dataclasses.replace(entry, camera=camera, calibration_applied=applied, **_gate_figures(samples))


def failed_summary(path: str, error: str) -> RecordingSummary:
    """The entry of a recording that could not be used: its one-line reason, no frames."""
    return RecordingSummary(
        path=path, ok=False, error=error, frames=0, counts=dict.fromkeys(STATUSES, 0), problems=(error,)
    )


def batch_summary(
    recordings: Mapping[str, RecordingSummary],
    samples: Frame,
    params: Params,
    split_balance: Mapping[str, Any],
    version: str,
) -> BatchSummary:
    """qa/summary.json of a batch: ``samples`` are its gated and split rows, ``split_balance`` their balance."""
    counts = status_counts(samples["status"])
    ordered = dict(sorted(recordings.items()))
    problems = tuple(f"{name}: {p}" for name, rec in ordered.items() for p in rec.problems or ())
    return BatchSummary(
        armpipe_version=version,
        params={k: params.section(k) for k in SUMMARY_PARAM_SECTIONS},
        recordings=ordered,
        totals=Totals(
            recordings=len(ordered),
            failed=sum(1 for r in ordered.values() if r.ok is False),
            frames=len(samples),
            counts=counts,
            accepted_fraction=float(counts["accepted"] / len(samples)) if len(samples) else 0.0,
        ),
        split_balance=dict(split_balance),
        metrics=None,
        problems=problems,
    )


# ----------------------------------------------------------------------------------------------------------
# files


def _load_versioned(path: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise DataError(f"cannot read {what} ({err}); run the stage that writes it", path=path) from err
    if not isinstance(data, dict):
        raise DataError(f"{what} is not a JSON object", path=path)
    version = data.get(VERSION_KEY)
    if version != SUMMARY_VERSION:
        found = (
            "no summary_version (written before armpipe versioned it)"
            if version is None
            else (f"summary_version {version!r}")
        )
        raise DataError(
            f"{what} has {found}; this armpipe reads summary_version {SUMMARY_VERSION}: run it again to rewrite it",
            path=path,
        )
    return data


def read_summary(path: Path) -> BatchSummary:
    """qa/summary.json, its version checked; DataError naming the file for an old, unknown or damaged one."""
    data = _load_versioned(path, "qa/summary.json")
    try:
        return BatchSummary.from_dict({k: v for k, v in data.items() if k != VERSION_KEY})
    except ValueError as err:
        raise DataError(f"qa/summary.json does not match schemas/summary.yaml: {err}", path=path) from None


def write_summary(path: Path, summary: BatchSummary) -> Path:
    return write_json_atomic(path, summary.to_dict())


def write_recording_summaries(path: Path, recordings: Mapping[str, RecordingSummary]) -> Path:
    """The gate stage's per-recording entries (data/gate_summary.json), for the stages after it. Keys keep the
    builder's order (latency streams as the readers list them, ...), so the report drawn from the file is the one
    drawn from the records in memory."""
    body = {name: r.to_dict() for name, r in sorted(recordings.items())}
    return write_json_atomic(path, {VERSION_KEY: SUMMARY_VERSION, "recordings": body}, sort_keys=False)


def read_recording_summaries(path: Path) -> dict[str, RecordingSummary]:
    data = _load_versioned(path, "the gate stage's summary")
    try:
        raw = data["recordings"]
        return {str(k): RecordingSummary.from_dict(v, where=f"recordings.{k}") for k, v in raw.items()}
    except (KeyError, AttributeError, ValueError) as err:
        raise DataError(f"the gate stage's summary does not match schemas/summary.yaml: {err}", path=path) from None


def as_summary(summary: BatchSummary | Mapping[str, Any] | None) -> BatchSummary | None:
    """A typed summary from either form; a mapping is read tolerantly (what it lacks reads None)."""
    if summary is None or isinstance(summary, BatchSummary):
        return summary
    data = {k: v for k, v in summary.items() if k != VERSION_KEY}
    return BatchSummary.from_dict(data, strict=False) if data else None


__all__ = [
    "FAILED_KEYS",
    "RECORDS",
    "SUMMARY_PARAM_SECTIONS",
    "SUMMARY_VERSION",
    "VERSION_KEY",
    "BatchSummary",
    "CalibrationApplied",
    "Camera",
    "Detection",
    "Histogram",
    "Inventory",
    "Latency",
    "RecordingSummary",
    "Stats",
    "Sync",
    "Topic",
    "Totals",
    "as_summary",
    "batch_summary",
    "camera_summary",
    "failed_summary",
    "read_recording_summaries",
    "read_summary",
    "recording_summary",
    "regated_summary",
    "stamp_problems",
    "status_counts",
    "write_recording_summaries",
    "write_summary",
]
