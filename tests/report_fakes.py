"""Realistic fakes of the report's inputs (samples.parquet rows, qa/summary.json, contact-sheet evidence, a
camera) and the SVG readers the report tests share (tests/report/)."""

from __future__ import annotations

from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np
import pandas as pd

from pipeline.geometry.kinematics import forward_pose
from pipeline.geometry.robot import load_robot
from pipeline.io.tables import STATUSES, load_schema
from pipeline.records import FrameEvidence

ROOT = Path(__file__).resolve().parents[1]


TRAJECTORY_BASE = 2**62 + 12345


TOPICS = (
    ("/left_arm/joint_states", "sensor_msgs/msg/JointState", 100.0),
    ("/camera/color/image_raw", "sensor_msgs/msg/Image", 30.0),
    ("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", 30.0),
    ("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", 30.0),
    ("/camera/deprojection_position", "geometry_msgs/msg/PointStamped", 30.0),
)


def fake_samples(
    recordings: dict[str, int],
    seed: int = 0,
    frozen_joint_6: bool = False,
    allow_rmse: float = 0.025,
    noise: float = 1.0,
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> pd.DataFrame:
    """samples.parquet-like rows: smooth joint motion, real FK, noisy camera positions (``noise`` scales the
    error, ``offset_m`` is added to every camera position: a miscalibrated camera), statuses by precedence."""
    rng = np.random.default_rng(seed)
    robot = load_robot(ROOT / "robots" / "hex7bot_left.yaml")
    parts = []
    for rec_index, (name, frames) in enumerate(recordings.items()):
        t = np.arange(frames) / 30.0
        phases = rng.uniform(0, 2 * np.pi, 6)
        joints = 0.6 * np.sin(0.2 * t[:, None] * (1 + np.arange(6)) / 3 + phases)
        if frozen_joint_6:
            joints[:, 5] = 1e-19 * rng.standard_normal(frames)
        pose = forward_pose(robot, joints)
        led_found = rng.random(frames) > 0.08
        depth_ok = rng.random(frames) > 0.05
        joint_ok = rng.random(frames) > 0.03
        error = noise * rng.gamma(2.0, 0.006, (frames, 1)) * rng.standard_normal((frames, 3)) + np.array(offset_m)
        camera = pose[:, :3] + error
        camera[rng.random(frames) < 0.02, 0] += 1.0  # depth spikes: camera x far beyond the arm's reach
        rmse = np.sqrt((error**2).sum(axis=1) / 3.0)
        x_ok = camera[:, 0] <= 1.0
        status = np.full(frames, "accepted", dtype=object)
        status[rmse > allow_rmse] = "rmse_above_gate"
        status[~x_ok] = "x_out_of_range"
        status[~joint_ok] = "no_joint_state"
        status[~depth_ok] = "depth_invalid"
        status[~led_found] = "led_not_found"
        has_camera = led_found & depth_ok
        has_fk = joint_ok
        nan = np.full(frames, np.nan)
        trajectory = (t // 1.5).astype(np.int64) + TRAJECTORY_BASE  # 63-bit-hash-like: float64 cannot hold them
        frame = pd.DataFrame(
            {
                "recording": name,
                "frame_index": np.arange(frames, dtype=np.int32),
                "stamp_ns": (1_700_000_000 * 10**9 + rec_index * 10**12 + (t * 1e9)).astype(np.int64),
                "log_time_ns": (1_700_000_000 * 10**9 + rec_index * 10**12 + (t * 1e9) + 3e7).astype(np.int64),
                "status": status,
            }
        )
        for k in range(6):
            frame[f"joint_{k + 1}"] = np.where(has_fk, joints[:, k], nan)
        for k, axis in enumerate(("x", "y", "z", "roll", "pitch", "yaw")):
            frame[f"end_effector_{axis}"] = np.where(has_fk, pose[:, k], nan)
        frame["led_u"] = np.where(led_found, rng.uniform(100, 540, frames), nan)
        frame["led_v"] = np.where(led_found, rng.uniform(80, 400, frames), nan)
        frame["led_confidence"] = np.where(led_found, rng.uniform(0.55, 1.0, frames), rng.uniform(0.0, 0.5, frames))
        frame["depth_m"] = np.where(has_camera, rng.uniform(0.4, 1.2, frames), nan)
        frame["depth_valid_fraction"] = np.where(led_found, rng.uniform(0.0, 1.0, frames), nan)
        frame["depth_stamp_ns"] = pd.array(np.where(depth_ok, frame["stamp_ns"], 0), dtype="Int64")
        for k, axis in enumerate("xyz"):
            frame[f"depth_3D_{axis}"] = np.where(has_camera, camera[:, k], nan)
        frame["rmse"] = np.where(has_camera & has_fk, rmse, nan)
        frame["joint_gap_s"] = np.where(joint_ok, 0.005, 0.3)
        frame["online_distance_m"] = np.where(has_camera, np.abs(rng.normal(0.004, 0.003, frames)), nan)
        frame["trajectory_id"] = trajectory
        parts.append(frame)
    samples = pd.concat(parts, ignore_index=True)
    accepted = samples["status"] == "accepted"
    trajectory_number = samples.groupby(["recording", "trajectory_id"], sort=True).ngroup()
    bucket = trajectory_number % 10
    split = np.where(bucket < 8, "train", np.where(bucket < 9, "val", "test")).astype(object)
    samples["split"] = np.where(accepted, split, None)
    schema = load_schema("samples")
    for column in schema.columns:  # columns the report does not read (yet): their neutral values
        if column.name not in samples.columns:
            samples[column.name] = False if column.type == "bool" else np.nan
    return samples[schema.names]


def fake_summary(samples: pd.DataFrame, failed: dict[str, str] | None = None) -> dict[str, Any]:
    rng = np.random.default_rng(1)
    recordings: dict[str, Any] = {}
    for name, group in samples.groupby("recording", sort=True):
        frames = len(group)
        latency = {}
        for topic, _, _ in TOPICS[:3]:
            values = rng.gamma(4.0, 8.0, 500)
            counts, edges = np.histogram(values, bins=30)
            latency[topic] = {
                "median": float(np.median(values)),
                "p95": float(np.percentile(values, 95)),
                "max": float(values.max()),
                "hist": {"edges": edges.tolist(), "counts": counts.tolist()},
            }
        recordings[str(name)] = {
            "path": f"/data/lab/{name}.mcap",
            "format": "mcap",
            "ok": True,
            "error": None,
            "inventory": {
                "duration_s": frames / 30.0,
                "size_bytes": frames * 1_400_000,
                "topics": [
                    {"name": n, "type": ty, "count": int(frames * hz / 30), "median_rate_hz": hz}
                    for n, ty, hz in TOPICS
                ],
            },
            "frames": frames,
            "counts": {s: int((group["status"] == s).sum()) for s in STATUSES},
            "sync": {
                "latency_ms": latency,
                "depth_paired": frames - 3,
                "depth_missing": 3,
                "joint_gaps": 1,
                "duplicate_stamps": 0,
                "backward_stamps": 0,
            },
            "detection": {"found_rate": 0.9, "confidence_median": 0.8},
            "online_vs_offline_mm": {"n": frames, "median": 4.0, "p95": 9.0, "max": 20.0},
            "rmse_mm": {"median": 8.0, "p95": 20.0},
            "problems": [],
        }
    for name, error in (failed or {}).items():
        recordings[name] = {
            "path": f"/data/lab/{name}.bag",
            "format": "bag",
            "ok": False,
            "error": error,
            "problems": [],
        }
    counts = samples["status"].value_counts()
    return {
        "armpipe_version": "0.1.0",
        "params": {"gate": {"allow_rmse": 0.025, "x_range": 1.0}, "detect": {"min_confidence": 0.5}},
        "recordings": recordings,
        "totals": {
            "recordings": len(recordings),
            "failed": len(failed or {}),
            "frames": len(samples),
            "counts": {s: int(counts.get(s, 0)) for s in STATUSES},
        },
        "split_balance": {},
        "metrics": None,
        "problems": [],
    }


def fake_crops(samples: pd.DataFrame, keys: list[tuple[str, int]], seed: int = 0) -> dict[tuple[str, int], np.ndarray]:
    rng = np.random.default_rng(seed)
    by_key = samples.set_index(["recording", "frame_index"])
    crops = {}
    yy, xx = np.mgrid[0:48, 0:48]
    for key in keys:
        crop = rng.integers(10, 60, (48, 48, 3)).astype(np.float64)
        if np.isfinite(by_key.loc[key, "led_u"]):
            r2 = (yy - 24) ** 2 + (xx - 24) ** 2
            crop[..., 0] += 200 * np.exp(-r2 / 18.0)
            crop += (255 * np.exp(-r2 / 4.0))[..., None]
        crops[key] = np.clip(crop, 0, 255).astype(np.uint8)
    return crops


CAMERA = {  # looking straight down at the arm from 1 m: optical x = world x, optical y = world -y
    "width": 640,
    "height": 480,
    "K": [[300.0, 0.0, 320.0], [0.0, 300.0, 240.0], [0.0, 0.0, 1.0]],
    "D": [0.0, 0.0, 0.0, 0.0, 0.0],
    "distortion_model": "plumb_bob",
    "optical2world": [[1.0, 0, 0, 0.2], [0, -1.0, 0, 0.1], [0, 0, -1.0, 1.0], [0, 0, 0, 1.0]],
    "source": "tf_static",
}


THUMB_SCALE = 0.125


def fake_evidence(samples: pd.DataFrame, keys: list[tuple[str, int]]) -> dict[tuple[str, int], FrameEvidence]:
    """FrameEvidence as ingest will give it: crop, a dark thumbnail with a bright LED dot, a depth window
    (empty for depth_invalid frames)."""
    crops = fake_crops(samples, keys)
    by_key = samples.set_index(["recording", "frame_index"])
    out = {}
    h, w = int(CAMERA["height"] * THUMB_SCALE), int(CAMERA["width"] * THUMB_SCALE)
    for key in keys:
        row = by_key.loc[key]
        thumb = np.full((h, w, 3), 30, np.uint8)
        if np.isfinite(row["led_u"]):
            thumb[int(row["led_v"] * THUMB_SCALE), int(row["led_u"] * THUMB_SCALE)] = 255
        window = np.full((7, 7), 0.8)
        if row["status"] == "depth_invalid":
            window[:] = np.nan
        out[key] = FrameEvidence(crop=crops[key], thumbnail=thumb, thumbnail_scale=THUMB_SCALE, depth_window_m=window)
    return out


SVG_NS = "{http://www.w3.org/2000/svg}"


def svg_texts(root: ElementTree.Element) -> list[str]:
    return [t.text or "" for t in root.iter(SVG_NS + "text")]


def svg_dots(root: ElementTree.Element, colour: str) -> int:
    """Dots drawn in ``colour``: zero-length strokes ("M x y h0") of round-capped paths."""
    return sum(p.get("d", "").count("h0") for p in root.iter(SVG_NS + "path") if p.get("stroke") == colour)
