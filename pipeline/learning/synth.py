"""Synthetic FK datasets (the seed's recipe): random joints within the limits -> nominal FK pose.

Rows follow the samples schema so they go wherever recorded splits go (training, tests, pre-training).
With ``joint_noise_rad`` the joint columns carry Gaussian sensor noise while the pose (and the
"camera" position, which is the true LED position here) comes from the clean joints, as the seed's
step 5 suggests: the model sees imperfect joint readings paired with the true pose.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.errors import ConfigError
from pipeline.geometry.kinematics import forward_pose
from pipeline.geometry.robot import Robot
from pipeline.io.tables import JOINT_COLUMNS, POSE_COLUMNS, SPLITS, load_schema
from pipeline.split.trajectories import trajectory_id_from_start, write_splits

SYNTH_RECORDING = "synthetic"
SYNTH_FRAME_PERIOD_NS = 33_333_333  # stamps as if a 30 Hz camera took one sample per frame


def random_joints(robot: Robot, n: int, rng: np.random.Generator) -> np.ndarray:
    """[n, 6] joints drawn uniformly within each joint's limits."""
    return rng.uniform(robot.lower, robot.upper, size=(int(n), len(robot.joints)))


def synth_dataset(
    robot: Robot,
    n: int,
    rng: np.random.Generator,
    joint_noise_rad: float = 0.0,
    *,
    recording: str = SYNTH_RECORDING,
    first_frame: int = 0,
) -> pd.DataFrame:
    """``n`` samples-schema rows: status accepted, one trajectory per sample, split unset (None)."""
    if n < 0:
        raise ConfigError(f"synthetic sample count must be >= 0, got {n}")
    if joint_noise_rad < 0:
        raise ConfigError(f"joint noise must be >= 0 rad, got {joint_noise_rad}")
    q_true = random_joints(robot, n, rng)
    q_read = q_true + rng.normal(0.0, joint_noise_rad, size=q_true.shape) if joint_noise_rad > 0 else q_true
    pose = forward_pose(robot, q_true) if n else np.zeros((0, 6))
    frame_index = np.arange(first_frame, first_frame + n, dtype=np.int64)
    stamp_ns = frame_index * SYNTH_FRAME_PERIOD_NS
    nan = np.full(n, np.nan)
    columns: dict[str, object] = {
        "recording": np.full(n, recording, dtype=object),
        "frame_index": frame_index.astype(np.int32),
        "stamp_ns": stamp_ns,
        "log_time_ns": stamp_ns,
        "status": np.full(n, "accepted", dtype=object),
        "status_detail": np.full(n, None, dtype=object),
        **{c: q_read[:, i] for i, c in enumerate(JOINT_COLUMNS)},
        **{c: pose[:, i] for i, c in enumerate(POSE_COLUMNS)},
        "led_u": nan,
        "led_v": nan,
        "led_confidence": nan,
        "led_occluded": np.zeros(n, dtype=bool),  # no image, so no detector flags
        "led_jump": np.zeros(n, dtype=bool),
        "depth_m": nan,
        "depth_valid_fraction": nan,
        "depth_stamp_ns": stamp_ns.copy(),  # a perfect camera: depth paired at the color stamp
        "depth_3D_x": pose[:, 0].copy(),
        "depth_3D_y": pose[:, 1].copy(),
        "depth_3D_z": pose[:, 2].copy(),
        "rmse": np.zeros(n),
        "joint_gap_s": np.zeros(n),
        "online_distance_m": nan,
        "trajectory_id": np.array([trajectory_id_from_start(recording, s) for s in stamp_ns], dtype=np.int64),
        "split": np.full(n, None, dtype=object),
    }
    frame = pd.DataFrame(columns)
    return frame[load_schema("samples").names]


def write_synth_splits(
    out_dir: str | Path,
    robot: Robot,
    n_train: int,
    n_val: int,
    n_test: int,
    seed: int,
    joint_noise_rad: float = 0.0,
) -> dict[str, Path]:
    """Write ``out_dir/{train,val,test}.parquet`` with exactly that many synthetic rows each (seeded)."""
    counts = {"train": int(n_train), "val": int(n_val), "test": int(n_test)}
    if any(v < 0 for v in counts.values()):
        raise ConfigError(f"split sizes must be >= 0, got {counts}")
    rng = np.random.default_rng(seed)
    frame = synth_dataset(robot, sum(counts.values()), rng, joint_noise_rad)
    frame["split"] = np.repeat(np.array(SPLITS, dtype=object), [counts[s] for s in SPLITS])
    return write_splits(frame, out_dir)
