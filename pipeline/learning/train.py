"""Train the FK and IK networks from split Parquet files and export them (ONNX, cards, seed files).

Label sources (``train.label_source``):

- ``fk``: targets are the analytic FK pose columns (end_effector_*). IK is trained on FK(IK(pose))
  against the pose through a differentiable copy of the nominal kinematics.
- ``calibrated``: targets are FK poses of the calibrated robot (``armpipe calibrate``'s robot.yaml, from
  ``train.calibrated_robot`` or the run's ``calibration/`` folder beside the splits), so the networks learn
  the physical arm; IK trains and refines through that robot's analytic kinematics.
- ``camera``: the camera-measured LED positions (depth_3D_*) are the position targets; the camera
  measures no orientation, so the orientation outputs keep the analytic FK labels. IK is then trained
  through the learned (camera-calibrated) FK network, frozen, so its joints put the *measured* LED on
  the requested position.

Architectures (``train.architecture``): ``default`` (wrap-free, see pipeline.learning.models) trained with AdamW,
a one-cycle schedule and early stopping on the validation split; ``seed`` is the seed's 6-128-64-6 with
its recipe (Adam, MSE on raw outputs, ``train.seed_recipe``). Training is seeded and deterministic on
CPU for a fixed ``train.threads``; a GPU is used when there is one (``device`` overrides).
"""

from __future__ import annotations

import contextlib
import copy
import logging
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from pipeline.errors import ConfigError, DataError
from pipeline.geometry.kinematics import forward_pose
from pipeline.geometry.robot import Robot
from pipeline.geometry.transforms import matrix_from_rpy
from pipeline.io.tables import CAMERA_COLUMNS, JOINT_COLUMNS, POSE_COLUMNS, SPLITS
from pipeline.learning.inputs import (
    check_output_dir,
    dwells_path,
    load_training_inputs,
    read_split_file,
    seed_csv_frame,
)
from pipeline.learning.models import (
    FkNet,
    IkNet,
    NetConfig,
    TorchKinematics,
    fk_features_numpy,
    fk_targets,
    ik_features_numpy,
    n_parameters,
    rotation_from_6d,
    rotation_from_rpy,
    safe_scale,
)
from pipeline.learning.onnx_export import (
    IK_FLAG_OUTPUT,
    MODEL_IO,
    array_sha256,
    export_onnx,
    file_sha256,
    first_output,
    io_description,
    onnx_torch_max_difference,
    self_description,
    write_model_card,
    write_scaler_params,
    write_seed_csv,
)
from pipeline.learning.synth import synth_dataset
from pipeline.params import Params, TrainParams
from pipeline.stats import SUMMARY_KEYS, stats_of

log = logging.getLogger(__name__)
# The IK objective measures position errors in units of this (1 mm -> 0.01) against the Frobenius
# distance of the rotations (1 deg -> ~0.025 before train.ik_rotation_weight).
IK_POSITION_SCALE_M = 0.1
_DISTANCE_EPS = 1e-8


def net_config(config: TrainParams, kind: str) -> NetConfig:
    """The shape of one network (``kind``: fk or ik) the ``train`` section asks for."""
    if config.architecture == "seed":
        return NetConfig.seed()
    hidden = config.hidden if kind == "fk" else config.ik_hidden
    return NetConfig(architecture=config.architecture, hidden=tuple(hidden), activation=config.activation)


def recipe(config: TrainParams, kind: str) -> dict[str, Any]:
    """Optimiser settings for one network."""
    if config.architecture == "seed":
        seed = config.seed_recipe
        return {
            "optimizer": "adam",
            "epochs": int(seed.epochs),
            "batch_size": int(seed.batch_size),
            "learning_rate": float(seed.learning_rate),
            "weight_decay": 0.0,
            "schedule": "constant",
            "patience": None,
        }
    return {
        "optimizer": "adamw",
        "epochs": int(config.epochs if kind == "fk" else config.ik_epochs),
        "batch_size": int(config.batch_size),
        "learning_rate": float(config.learning_rate),
        "weight_decay": float(config.weight_decay),
        "schedule": "one_cycle",
        "patience": int(config.patience),
    }


def card_train_params(config: TrainParams) -> dict[str, Any]:
    """The ``train`` section as the model cards record it (as they always have): the seed recipe flattened
    to ``seed_epochs``, ``seed_batch_size`` and ``seed_learning_rate`` after ``threads``, then
    ``calibrated_robot``; lists for widths."""
    flat: dict[str, Any] = {}
    for f in fields(config):
        value = getattr(config, f.name)
        if f.name == "seed_recipe":
            flat.update({f"seed_{k.name}": getattr(value, k.name) for k in fields(value)})
            flat["calibrated_robot"] = config.calibrated_robot
        elif f.name != "calibrated_robot":
            flat[f.name] = list(value) if isinstance(value, tuple) else value
    return flat


@dataclass(frozen=True)
class LabelledRows:
    """Model inputs and targets for one split: joints [N, 6] and poses [N, 6] (raw units)."""

    joints: np.ndarray
    pose: np.ndarray

    def __len__(self) -> int:
        return len(self.joints)


# --- data -----------------------------------------------------------------------------------------------


def split_path(splits_dir: Path, name: str) -> Path:
    """``<name>.parquet`` in ``splits_dir``, or the seed's ``<name>.csv`` when only that is there."""
    parquet = Path(splits_dir) / f"{name}.parquet"
    csv = parquet.with_suffix(".csv")
    return csv if csv.exists() and not parquet.exists() else parquet


def read_split(splits_dir: Path, name: str, required: bool = True) -> pd.DataFrame | None:
    path = split_path(splits_dir, name)
    if not path.exists():
        if required:
            raise DataError(f"split file not found (run the split stage first): {path}")
        return None
    frame = read_split_file(path)
    missing = [c for c in (*JOINT_COLUMNS, *POSE_COLUMNS, "status") if c not in frame.columns]
    if missing:
        raise DataError(f"{path}: split file lacks columns {missing}")
    return frame


def labelled_rows(frame: pd.DataFrame, label_source: str, robot: Robot | None = None) -> LabelledRows:
    """Accepted rows with finite joints and labels, as arrays (camera: measured position, FK orientation;
    calibrated: FK of ``robot``, the calibrated arm, at the joints)."""
    frame = frame[frame["status"] == "accepted"]
    joints = frame[list(JOINT_COLUMNS)].to_numpy(dtype=np.float64)
    pose = frame[list(POSE_COLUMNS)].to_numpy(dtype=np.float64)
    if label_source == "calibrated":
        if robot is None:
            raise DataError("label_source calibrated needs the calibrated robot")
        finite = np.isfinite(joints).all(axis=1)
        pose = np.full((len(joints), 6), np.nan)
        if finite.any():
            pose[finite] = forward_pose(robot, joints[finite])
    if label_source == "camera":
        missing = [c for c in CAMERA_COLUMNS if c not in frame.columns]
        if missing:
            raise DataError(f"label_source camera needs columns {missing}")
        pose = pose.copy()
        pose[:, 0:3] = frame[list(CAMERA_COLUMNS)].to_numpy(dtype=np.float64)
    keep = np.isfinite(joints).all(axis=1) & np.isfinite(pose).all(axis=1)
    return LabelledRows(joints=joints[keep], pose=pose[keep])


def training_rows(train: pd.DataFrame, config: TrainParams, robot: Robot) -> tuple[LabelledRows, int]:
    """The training split's rows plus ``synth_samples`` seeded random-joint FK samples."""
    rows = labelled_rows(train, config.label_source, robot)
    n_synth = int(config.synth_samples)
    if n_synth == 0:
        return rows, 0
    synth = synth_dataset(robot, n_synth, np.random.default_rng([config.seed, 7]), config.synth_joint_noise_rad)
    extra = labelled_rows(synth, config.label_source, robot)
    return LabelledRows(np.vstack([rows.joints, extra.joints]), np.vstack([rows.pose, extra.pose])), n_synth


# --- determinism ----------------------------------------------------------------------------------------


def pick_device(device: str | None) -> torch.device:
    if device:
        return torch.device(device)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


@contextlib.contextmanager
def deterministic_torch(seed: int, threads: int, device: torch.device) -> Iterator[None]:
    """Seeded, deterministic kernels, fixed CPU threads; restores the previous global settings."""
    if device.type == "cuda":
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    previous_threads = torch.get_num_threads()
    previous_deterministic = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(int(threads))
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(int(seed))
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(previous_deterministic)
        torch.set_num_threads(previous_threads)


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """``threads`` torch CPU threads inside (the IK refinement's many small batched products run several
    times slower when two threads contend for the shared cores); restores the previous count."""
    previous = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _tensor(a: np.ndarray, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, dtype=np.float32), device=device)


# --- the loop -------------------------------------------------------------------------------------------


@dataclass
class FitResult:
    epochs_run: int
    best_epoch: int
    best_val_loss: float
    seconds: float
    history: list[dict[str, float]]


def fit(
    net: torch.nn.Module,
    batch_loss: Callable[[torch.Tensor], torch.Tensor],
    n_train: int,
    val_loss: Callable[[], float],
    recipe: dict[str, Any],
    seed: int,
    device: torch.device,
) -> FitResult:
    """Minibatch training with early stopping on ``val_loss``; the best epoch's weights are kept.

    ``batch_loss(indices)`` returns the loss of a batch of training rows (indices on ``device``).
    """
    batch_size = min(int(recipe["batch_size"]), n_train)
    steps_per_epoch = max(n_train // batch_size, 1)
    epochs = int(recipe["epochs"])
    lr = float(recipe["learning_rate"])
    if recipe["optimizer"] == "adam":
        optimizer: torch.optim.Optimizer = torch.optim.Adam(net.parameters(), lr=lr)
    else:
        optimizer = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=float(recipe["weight_decay"]))
    scheduler = None
    if recipe["schedule"] == "one_cycle":
        scheduler = torch.optim.lr_scheduler.OneCycleLR(
            optimizer, max_lr=lr, total_steps=epochs * steps_per_epoch, pct_start=0.1
        )
    generator = torch.Generator().manual_seed(int(seed))
    patience = recipe.get("patience")
    start = time.perf_counter()
    net.eval()
    with torch.no_grad():  # the untrained net is the one to beat (a residual net starts at the analytic FK)
        best_loss, best_epoch = float(val_loss()), 0
    best_state = copy.deepcopy(net.state_dict())
    history: list[dict[str, float]] = [{"epoch": 0, "train_loss": float("nan"), "val_loss": best_loss}]
    epoch = 0
    for epoch in range(1, epochs + 1):
        net.train()
        order = torch.randperm(n_train, generator=generator).to(device)
        total = 0.0
        for step in range(steps_per_epoch):
            idx = order[step * batch_size : (step + 1) * batch_size]
            loss = batch_loss(idx)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
            total += float(loss.detach())
        net.eval()
        with torch.no_grad():
            current = float(val_loss())
        history.append({"epoch": epoch, "train_loss": total / steps_per_epoch, "val_loss": current})
        if epoch % 10 == 0 or epoch == 1:
            log.info("epoch %d/%d: train loss %.3g, val loss %.3g", epoch, epochs, total / steps_per_epoch, current)
        if current < best_loss:
            best_loss, best_epoch = current, epoch
            best_state = copy.deepcopy(net.state_dict())
        elif patience is not None and epoch - best_epoch >= int(patience):
            break
    net.load_state_dict(best_state)
    net.eval()
    log.info("stopped after %d epochs; best val loss %.3g at epoch %d", epoch, best_loss, best_epoch)
    return FitResult(epoch, best_epoch, best_loss, time.perf_counter() - start, history)


# --- FK -------------------------------------------------------------------------------------------------


def build_fk(config: TrainParams, rows: LabelledRows, robot: Robot | None = None) -> FkNet:
    """The FK network, normalised on ``rows``; a residual on ``robot``'s analytic FK where ``train.fk_residual``
    is on, a robot is given and the architecture is the default one."""
    shape = net_config(config, "fk")
    arch = shape.architecture
    features = fk_features_numpy(rows.joints, arch)
    targets = fk_targets(rows.pose, arch)
    if arch == "seed":  # the seed regresses raw outputs
        target_mean, target_scale = np.zeros(6), np.ones(6)
    else:
        target_mean = targets[:, 0:3].mean(axis=0)
        target_scale = safe_scale(targets[:, 0:3].std(axis=0), config.position_floor_m)
    return FkNet(
        shape,
        features.mean(axis=0),
        safe_scale(features.std(axis=0), config.feature_floor),
        target_mean,
        target_scale,
        base=robot if (robot is not None and config.fk_residual and arch != "seed") else None,
    )


def _fk_normalised_targets(net: FkNet, pose: np.ndarray) -> np.ndarray:
    arch = net.config.architecture
    targets = fk_targets(pose, arch)
    mean, scale = net.target_mean.cpu().numpy(), net.target_scale.cpu().numpy()
    if arch == "seed":
        return (targets - mean) / scale
    return np.concatenate([(targets[:, 0:3] - mean) / scale, targets[:, 3:9]], axis=1)


def train_fk(
    config: TrainParams, train: LabelledRows, val: LabelledRows, device: torch.device, robot: Robot | None = None
) -> tuple[FkNet, FitResult]:
    net = build_fk(config, train, robot).to(device)
    x_train, y_train = _tensor(train.joints, device), _tensor(_fk_normalised_targets(net, train.pose), device)
    x_val, y_val = _tensor(val.joints, device), _tensor(_fk_normalised_targets(net, val.pose), device)

    def batch_loss(idx: torch.Tensor) -> torch.Tensor:
        return ((net.head(x_train[idx]) - y_train[idx]) ** 2).mean()

    def val_loss() -> float:
        return float(((net.head(x_val) - y_val) ** 2).mean())

    result = fit(net, batch_loss, len(train), val_loss, recipe(config, "fk"), config.seed, device)
    return net.cpu(), result


# --- IK -------------------------------------------------------------------------------------------------


def build_ik(config: TrainParams, rows: LabelledRows, robot: Robot) -> IkNet:
    shape = net_config(config, "ik")
    arch = shape.architecture
    features = ik_features_numpy(rows.pose, arch)
    # metre features (the position) get the position floor, angles and rotation entries the feature floor
    floors = np.r_[np.full(3, config.position_floor_m), np.full(features.shape[1] - 3, config.feature_floor)]
    if arch == "seed":
        joint_mean, joint_scale = np.zeros(6), np.ones(6)  # the seed regresses raw joints
    else:
        joint_mean, joint_scale = None, None  # a fraction of each joint's range
    return IkNet(
        shape,
        features.mean(axis=0),
        safe_scale(features.std(axis=0), floors),
        robot.lower,
        robot.upper,
        joint_mean,
        joint_scale,
    )


def forward_map(config: TrainParams, robot: Robot, fk_net: FkNet, device: torch.device):
    """The differentiable joints -> (position [N, 3], rotation [N, 3, 3]) map the IK loss goes through."""
    if config.label_source in ("fk", "calibrated"):  # robot: the calibrated one for calibrated labels
        kinematics = TorchKinematics(robot).to(device)

        def analytic(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            t = kinematics(q)
            return t[:, 0:3, 3], t[:, 0:3, 0:3]

        return analytic
    learned = copy.deepcopy(fk_net).to(device).eval()
    for p in learned.parameters():
        p.requires_grad_(False)

    def through_fk_net(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        head = learned.head(q)
        position = head[:, 0:3] * learned.target_scale + learned.target_mean
        return position, rotation_from_6d(head[:, 3:9])

    return through_fk_net


def train_ik(
    config: TrainParams,
    train: LabelledRows,
    val: LabelledRows,
    robot: Robot,
    fk_net: FkNet,
    device: torch.device,
) -> tuple[IkNet, FitResult]:
    net = build_ik(config, train, robot).to(device)
    pose_train, pose_val = _tensor(train.pose, device), _tensor(val.pose, device)
    if net.config.architecture == "seed":
        q_train, q_val = _tensor(train.joints, device), _tensor(val.joints, device)

        def batch_loss(idx: torch.Tensor) -> torch.Tensor:
            return ((net.head(pose_train[idx]) - q_train[idx]) ** 2).mean()

        def val_loss() -> float:
            return float(((net.head(pose_val) - q_val) ** 2).mean())

    else:
        fk = forward_map(config, robot, fk_net, device)
        r_train, r_val = rotation_from_rpy(pose_train[:, 3:6]), rotation_from_rpy(pose_val[:, 3:6])
        w_rot, w_lim = float(config.ik_rotation_weight), float(config.ik_limit_weight)

        def objective(pose: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
            head = net.head(pose)
            position_hat, rotation_hat = fk(net.joints_from_head(head))
            # distances, not squared distances: the few poses where the net must jump between IK branches
            # keep large errors whatever it does, and squaring would let them dominate the fit of the rest
            position_term = torch.sqrt(
                (((position_hat - pose[:, 0:3]) / IK_POSITION_SCALE_M) ** 2).sum(dim=1) + _DISTANCE_EPS
            )
            rotation_term = torch.sqrt(((rotation_hat - rotation) ** 2).sum(dim=(1, 2)) + _DISTANCE_EPS)
            limit_term = (torch.relu(head.abs() - 1.0) ** 2).sum(dim=1)
            return (position_term + w_rot * rotation_term + w_lim * limit_term).mean()

        def batch_loss(idx: torch.Tensor) -> torch.Tensor:
            return objective(pose_train[idx], r_train[idx])

        def val_loss() -> float:
            return float(objective(pose_val, r_val))

    result = fit(net, batch_loss, len(train), val_loss, recipe(config, "ik"), config.seed + 1, device)
    return net.cpu(), result


# --- validation figures for the cards -------------------------------------------------------------------


def _angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> np.ndarray:
    cos = (np.einsum("nij,nij->n", r_a, r_b) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _summary(values: np.ndarray) -> dict[str, float]:
    """Mean, median, p95 and max of the finite values (NaN each when there are none)."""
    return stats_of(values, SUMMARY_KEYS, missing=float("nan"))


def _predict(net: torch.nn.Module, values: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return first_output(net(_tensor(values, torch.device("cpu")))).numpy().astype(np.float64)


def fk_figures(net: FkNet, rows: LabelledRows) -> dict[str, Any]:
    pred = _predict(net, rows.joints)
    position_mm = np.linalg.norm(pred[:, 0:3] - rows.pose[:, 0:3], axis=1) * 1000.0
    rotation_deg = _angle_deg(matrix_from_rpy(pred[:, 3:6]), matrix_from_rpy(rows.pose[:, 3:6]))
    return {
        "rows": len(rows),
        "position_error_mm": _summary(position_mm),
        "orientation_error_deg": _summary(rotation_deg),
    }


def ik_figures(net: IkNet, rows: LabelledRows, robot: Robot) -> dict[str, Any]:
    q = _predict(net, rows.pose)
    reached = forward_pose(robot, q) if len(q) else np.zeros((0, 6))
    position_mm = np.linalg.norm(reached[:, 0:3] - rows.pose[:, 0:3], axis=1) * 1000.0
    rotation_deg = _angle_deg(matrix_from_rpy(reached[:, 3:6]), matrix_from_rpy(rows.pose[:, 3:6]))
    return {
        "rows": len(rows),
        "fk_of_ik_position_error_mm": _summary(position_mm),
        "fk_of_ik_orientation_error_deg": _summary(rotation_deg),
    }


def _finite_or_none(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite_or_none(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


# --- entry point ----------------------------------------------------------------------------------------


def label_robot(config: TrainParams, params: Params, splits_dir: Path, nominal: Robot) -> Robot:
    """The robot whose FK the labels are: the nominal one, or the calibrated one for label_source calibrated
    (``train.calibrated_robot``, relative to the params file, else ``calibration/robot.yaml`` beside the
    splits folder, where ``armpipe run`` writes it). With ``gate.model: calibrated`` (the default) the samples'
    FK labels are the run's calibrated arm, so ``fk`` takes that calibration/robot.yaml too (the nominal arm
    where the calibration fell back; nominal without one)."""
    if config.label_source == "fk" and params.gate.model == "calibrated":
        from dataclasses import replace

        from pipeline.calibration.fit import robot_from_calibration

        for folder in (Path(splits_dir).parent / "calibration", Path(splits_dir) / "calibration"):
            if (folder / "robot.yaml").exists():  # named as the run writes it: the card is path-independent
                return replace(robot_from_calibration(folder), source="calibration/robot.yaml")
        return nominal
    if config.label_source != "calibrated":
        return nominal
    from pipeline.calibration.fit import robot_from_calibration

    if config.calibrated_robot:
        path = Path(config.calibrated_robot)
        path = path if path.is_absolute() else params.base_dir / path
        if path.is_dir():
            return robot_from_calibration(path)
        from pipeline.geometry.robot import load_robot

        return load_robot(path)
    for folder in (Path(splits_dir).parent / "calibration", Path(splits_dir) / "calibration"):
        if (folder / "robot.yaml").exists():
            return robot_from_calibration(folder)
    raise ConfigError(
        "train.label_source calibrated needs train.calibrated_robot (a calibration's robot.yaml) or a "
        f"calibration/ folder beside {splits_dir}",
        path=params.source,
    )


def ik_export_module(config: TrainParams, ik_net: IkNet, robot: Robot) -> torch.nn.Module:
    """What ik.onnx holds: ``ik_refine_steps`` damped least-squares steps on the analytic FK of ``robot``
    from the IK network's guess and from ``ik_refine_seeds`` fixed joint-box starts, the best per pose
    (pipeline.learning.ik_refine), with the ``no_solution`` flag (FlaggedIk: the analytic FK of ``robot`` at the
    returned joints beyond ``ik_tolerance_m`` / ``ik_tolerance_deg``); the net alone, unflagged, when the labels
    are camera positions (no analytic FK describes those); the net alone, flagged, when refinement is off."""
    if config.label_source == "camera":
        return ik_net
    from pipeline.learning.ik_refine import DlsRefiner, FlaggedIk, RefinedIk, ToleranceCheck, workspace_seeds

    check = ToleranceCheck(robot, float(config.ik_tolerance_m), float(config.ik_tolerance_deg))
    if int(config.ik_refine_steps) == 0:
        return FlaggedIk(ik_net, check).eval()
    refiner = DlsRefiner(robot, int(config.ik_refine_steps), float(config.ik_refine_damping))
    refined = RefinedIk(
        ik_net,
        refiner,
        workspace_seeds(robot, int(config.ik_refine_seeds)),
        retry_seeds=workspace_seeds(robot, int(config.ik_refine_retry_seeds), seed=1, corners=False),
        retry_cost_m2=float(config.ik_tolerance_m) ** 2,
    )
    return FlaggedIk(refined, check).eval()


def train_models(splits_dir: Path, params: Params, out_dir: Path, *, device: str | None = None) -> dict:
    """Train FK then IK from the splits at ``splits_dir``; write everything into ``out_dir``.

    ``splits_dir`` is a directory of ``{train,val,test}.parquet`` or of the seed's ``{train,val,test}.csv``,
    or one seed CSV file (see pipeline.learning.inputs); every input is checked before training starts.
    Writes fk.onnx, ik.onnx, fk.card.json, ik.card.json, scaler_params.json and, per split found,
    ``<split>.csv`` (the seed's 15 columns; depth_3D_* empty where the input has none). Returns a summary
    (also the cards' content).
    """
    splits_dir, out_dir = Path(splits_dir), Path(out_dir)
    config = params.train
    robot = label_robot(config, params, Path(splits_dir), params.load_robot())
    inputs = load_training_inputs(splits_dir, params, config.label_source, robot)
    check_output_dir(out_dir)
    frames = {name: inputs.frame(name) for name in SPLITS}
    train_frame = frames["train"]
    if train_frame is None:  # load_training_inputs raises first; kept for type checkers
        raise DataError(f"no train split in {splits_dir}")
    train_rows, n_synth = training_rows(train_frame, config, robot)
    if len(train_rows) == 0:
        raise DataError(f"{inputs.splits['train'].path}: no accepted rows with finite joints and labels")
    val_frame = frames["val"]
    val_rows = labelled_rows(val_frame, config.label_source, robot) if val_frame is not None else None
    early_stopping_on = "val"
    if val_rows is None or len(val_rows) == 0:
        val_rows, early_stopping_on = train_rows, "train (the val split is empty)"
    torch_device = pick_device(device)
    with deterministic_torch(config.seed, config.threads, torch_device):
        fk_net, fk_fit = train_fk(config, train_rows, val_rows, torch_device, robot)
        ik_net, ik_fit = train_ik(config, train_rows, val_rows, robot, fk_net, torch_device)
    ik_net = ik_export_module(config, ik_net, robot)

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"fk": out_dir / "fk.onnx", "ik": out_dir / "ik.onnx"}
    flagged = not isinstance(ik_net, IkNet)
    data = {
        "train_rows": len(train_rows) - n_synth,
        "synthetic_rows": n_synth,
        "val_rows": len(val_rows) if early_stopping_on == "val" else 0,
        "train_hash": array_sha256(train_rows.joints, train_rows.pose),
        "val_hash": array_sha256(val_rows.joints, val_rows.pose),
        "split_files": {name: file_sha256(split.path) for name, split in inputs.splits.items()},
        "label_source": config.label_source,
        "label_robot": robot.source or robot.name,
        "early_stopping_on": early_stopping_on,
    }
    labels = {
        "position": {"camera": "camera (depth_3D_x/y/z)", "calibrated": "calibrated FK"}.get(
            config.label_source, "analytic FK"
        ),
        "orientation": "calibrated FK" if config.label_source == "calibrated" else "analytic FK",
    }
    tolerance = {"position_m": float(config.ik_tolerance_m), "orientation_deg": float(config.ik_tolerance_deg)}
    for kind, net, extra in (("fk", fk_net, ()), ("ik", ik_net, (IK_FLAG_OUTPUT,) if flagged else ())):
        io_of = io_description(kind, robot.joint_names, flagged=kind == "ik" and flagged)
        more = {"ik_tolerance": tolerance} if kind == "ik" and flagged else {}
        described = self_description(kind, io_of, robot.name, labels, data, **more)
        export_onnx(net, paths[kind], MODEL_IO[kind]["input"], MODEL_IO[kind]["output"], extra, described)
    check = {"fk": (fk_net, val_rows.joints[:1000]), "ik": (ik_net, val_rows.pose[:1000])}
    with torch_threads(config.threads):
        onnx_diff = {
            kind: {
                reference: onnx_torch_max_difference(net, paths[kind], values, kind, reference)
                for reference in ("exported", "float32")
            }
            for kind, (net, values) in check.items()
        }
    if params.dwells.train:  # the train and val splits' ok dwells are one averaged row each (pipeline.learning.inputs)
        data["dwells"] = {"averaged_in_place_of_frames": True, "file_sha256": file_sha256(dwells_path(splits_dir))}
    summary: dict[str, Any] = {}
    for kind, net, result in (("fk", fk_net, fk_fit), ("ik", ik_net, ik_fit)):
        with torch_threads(config.threads):
            figures = fk_figures(fk_net, val_rows) if kind == "fk" else ik_figures(ik_net, val_rows, robot)
        card = {
            "model": kind,
            "file": paths[kind].name,
            "onnx_sha256": file_sha256(paths[kind]),
            **io_description(kind, robot.joint_names, flagged=kind == "ik" and flagged),
            "robot": robot.name,
            "architecture": asdict(net.config),
            "parameters": n_parameters(net),
            "recipe": recipe(config, kind),
            "train_params": card_train_params(config),
            "labels": labels,
            "data": data,
            "training": {
                "epochs_run": result.epochs_run,
                "best_epoch": result.best_epoch,
                "best_val_loss": result.best_val_loss,
                "seconds": round(result.seconds, 1),
                "device": str(torch_device),
            },
            "metrics_val": figures,
            # ONNX vs the torch module it was traced from, and vs the module run in float32
            "onnx_vs_torch_max_abs_diff": onnx_diff[kind]["exported"],
            "onnx_vs_torch_float32_max_abs_diff": onnx_diff[kind]["float32"],
        }
        if kind == "ik":
            card["ik_objective"] = (
                "joint MSE (the seed's)"
                if net.config.architecture == "seed"
                else "FK(IK(pose)) vs pose through "
                + {"camera": "the learned FK network", "calibrated": "the calibrated kinematics"}.get(
                    config.label_source, "the nominal kinematics"
                )
            )
            card["ik_refinement"] = (
                {
                    "steps": int(config.ik_refine_steps),
                    "seeds": int(config.ik_refine_seeds),
                    "retry_seeds": int(config.ik_refine_retry_seeds),
                    "damping": float(config.ik_refine_damping),
                    "method": "damped least squares on the analytic FK from the net's guess and the fixed seeds "
                    "(joint 1 turned to the target's azimuth), clamped to the joint limits, the candidate with "
                    "the smallest pose error (then the retry seeds for the poses still beyond ik_tolerance_m), "
                    "inside ik.onnx",
                }
                if flagged and int(config.ik_refine_steps) > 0
                else None
            )
            card["ik_tolerance"] = (
                {
                    "position_m": float(config.ik_tolerance_m),
                    "orientation_deg": float(config.ik_tolerance_deg),
                    "output": IK_FLAG_OUTPUT,
                    "robot": robot.source or robot.name,
                }
                if flagged
                else None
            )
        card = _finite_or_none(card)
        write_model_card(out_dir / f"{kind}.card.json", card)
        summary[kind] = card
    write_scaler_params(out_dir / "scaler_params.json", train_rows.joints, config.feature_floor)
    for name, frame in frames.items():
        if frame is not None:
            write_seed_csv(seed_csv_frame(frame), out_dir / f"{name}.csv")
    return summary
