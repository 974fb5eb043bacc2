"""Evaluate the exported models (through onnxruntime, as the C++ nodes run them) on every split.

Per split:

- FK: position error (mm: mean, median, p95, max), geodesic orientation error (deg), and the seed's
  figure, Keras' mean absolute error over the six raw outputs (m and rad mixed, angles not wrapped).
- IK: scored by FK(IK(pose)) against the pose, with the nominal kinematics (position mm, orientation
  deg); in camera mode also through the learned fk.onnx, the camera-calibrated forward map. Joint error
  against the recorded joints is secondary: the arm has several IK branches and any of them is a right
  answer. The seed's MAE over the six joints is given too.
- camera mode only: the nominal FK's error against the camera positions, the figure a learned FK beats.

Outputs: ``metrics.json`` (DVC metrics, written atomically), ``headline.json`` (the short DVC metrics:
accepted share, median RMSE, FK/IK medians), ``plots/*.csv`` (DVC plots: predicted vs true, error
histograms with bin start/end, error over the workspace) and ``figures/*.png``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.errors import DataError
from pipeline.geometry.kinematics import forward_pose
from pipeline.geometry.robot import Robot
from pipeline.geometry.transforms import matrix_from_rpy
from pipeline.io.atomic import atomic_path, write_json_atomic, write_text_atomic
from pipeline.io.tables import CAMERA_COLUMNS, SPLITS
from pipeline.learning.onnx_export import IK_FLAG_OUTPUT, onnx_session, run_onnx, run_onnx_outputs
from pipeline.learning.train import LabelledRows, labelled_rows, read_split
from pipeline.params import Params
from pipeline.stats import SUMMARY_KEYS, stats_of

PLOT_ROWS = 2000  # rows per split in the plot tables (evenly spaced, deterministic)
HIST_BINS = 40  # error histograms: this many bins from 0 to a round number above the larger p99
HEADLINE_FILE = "headline.json"  # the few numbers `dvc metrics show` is read for, beside metrics.json


def _nice_ceiling(value: float) -> float:
    """The smallest of 1, 1.5, 2, 2.5, 3, 4, 5, 6, 8 x 10^k at or above ``value`` (> 0)."""
    if not np.isfinite(value) or value <= 0:
        return 1.0
    exponent = np.floor(np.log10(value))
    for step in (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0):
        if step * 10**exponent >= value * (1 - 1e-12):
            return float(step * 10**exponent)
    return float(10 ** (exponent + 1))


def histogram_edges(*errors: np.ndarray, bins: int = HIST_BINS) -> np.ndarray:
    """Bin edges from 0 to a round number at or above the largest p99 of ``errors``: bins where the data is,
    with the few larger values piled into the last bin (a fixed 0-50 mm range left most bins empty)."""
    finite = [e[np.isfinite(e)] for e in errors]
    p99 = max((float(np.percentile(e, 99.0)) for e in finite if e.size), default=1.0)
    return np.linspace(0.0, _nice_ceiling(p99 * 1.05), bins + 1)


def histogram_table(x_name: str, groups: dict[str, np.ndarray], bins: int = HIST_BINS) -> pd.DataFrame:
    """Counts per bin for DVC's bar template: ``x_name`` is the bin start, ``bin_end`` its end; values past
    the last edge count in the last bin."""
    edges = histogram_edges(*groups.values(), bins=bins)
    table = pd.DataFrame({x_name: edges[:-1], "bin_end": edges[1:]})
    for name, values in groups.items():
        values = values[np.isfinite(values)]
        table[name] = np.histogram(np.minimum(values, edges[-1] * (1 - 1e-12)), edges)[0]
    return table


def position_error_mm(predicted: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Euclidean distance (mm) between positions [N, 3] in metres."""
    return np.linalg.norm(np.asarray(predicted)[:, 0:3] - np.asarray(true)[:, 0:3], axis=1) * 1000.0


def geodesic_error_deg(rpy_predicted: np.ndarray, rpy_true: np.ndarray) -> np.ndarray:
    """Rotation angle (deg) of R_pred^T R_true for roll, pitch, yaw [N, 3]: wrap- and gimbal-free."""
    r_a, r_b = matrix_from_rpy(rpy_predicted), matrix_from_rpy(rpy_true)
    cos = (np.einsum("nij,nij->n", r_a, r_b) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def wrapped_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b wrapped into [-pi, pi)."""
    return (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi


def summary(values: np.ndarray) -> dict[str, float | None]:
    """Mean, median, p95 and max of the finite values (None each when there are none)."""
    return stats_of(values, SUMMARY_KEYS)


def seed_mae(predicted: np.ndarray, true: np.ndarray) -> float | None:
    """Keras' mean_absolute_error as the seed reports it: raw outputs, all six pooled, no wrapping."""
    if len(true) == 0:
        return None
    return float(np.mean(np.abs(np.asarray(predicted) - np.asarray(true))))


def _card(models_dir: Path) -> dict[str, Any]:
    """The FK model card's ``data`` (empty without a card); a card that is not a JSON object is a DataError."""
    card = models_dir / "fk.card.json"
    if not card.exists():
        return {}
    try:
        data = json.loads(card.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise DataError(f"cannot read the model card ({err})", path=card) from None
    if not isinstance(data, dict) or not isinstance(data.get("data", {}), dict):
        raise DataError("the model card is not a JSON object with a data object", path=card)
    return data.get("data", {})


def _session(path: Path) -> Any:
    """An onnxruntime session of an exported model; a file onnxruntime cannot load, or a model that does not
    take [N, 6] (the CONTRACT's input), is a DataError naming it, not an internal error."""
    from onnxruntime.capi import onnxruntime_pybind11_state as ort_errors

    load_errors = tuple(
        getattr(ort_errors, name)
        for name in ("Fail", "InvalidArgument", "InvalidGraph", "InvalidProtobuf", "NoModel", "NoSuchFile")
        if hasattr(ort_errors, name)
    )
    try:
        session = onnx_session(path)
    except load_errors as err:
        reason = (str(err).strip().splitlines() or [type(err).__name__])[-1][:200]
        raise DataError(f"not a model onnxruntime can load ({reason})", path=path) from None
    inputs = session.get_inputs()
    if len(inputs) != 1 or len(inputs[0].shape) != 2 or inputs[0].shape[1] != 6:
        shapes = ", ".join(f"{i.name} {list(i.shape)}" for i in inputs)
        raise DataError(f"model inputs are {shapes or 'none'}, not one [N, 6] input", path=path)
    return session


def _label_source(models_dir: Path, params: Params) -> str:
    card = models_dir / "fk.card.json"
    if card.exists():
        source = _card(models_dir).get("label_source")
        if source in ("fk", "camera", "calibrated"):
            return source
    return params.train.label_source


class _Predictions:
    """Everything one split's evaluation computes, kept for metrics, plot tables and figures."""

    def __init__(
        self,
        rows: LabelledRows,
        fk_session: Any,
        ik_session: Any,
        robot: Robot,
        label_source: str,
        camera_m: np.ndarray | None = None,
    ):
        self.rows = rows
        self.fk_pose = run_onnx(fk_session, rows.joints)
        ik_out = run_onnx_outputs(ik_session, rows.pose)
        self.ik_joints = next(iter(ik_out.values())).astype(np.float64)
        self.no_solution = ik_out.get(IK_FLAG_OUTPUT)  # None: an ik.onnx without the flag (camera labels)
        self.reached = forward_pose(robot, self.ik_joints) if len(rows) else np.zeros((0, 6))
        self.fk_position_mm = position_error_mm(self.fk_pose, rows.pose)
        self.fk_orientation_deg = geodesic_error_deg(self.fk_pose[:, 3:6], rows.pose[:, 3:6])
        self.ik_position_mm = position_error_mm(self.reached, rows.pose)
        self.ik_orientation_deg = geodesic_error_deg(self.reached[:, 3:6], rows.pose[:, 3:6])
        self.joint_error_deg = np.degrees(np.abs(wrapped_difference(self.ik_joints, rows.joints)))
        self.through_model = None
        self.nominal_fk_mm = None
        # against the camera-measured LED (depth_3D_*), whatever the labels are: a model 3 mm from nominal FK
        # but 34 mm from the camera shows here
        self.fk_camera_mm = position_error_mm(self.fk_pose, camera_m) if camera_m is not None else None
        self.label_camera_mm = position_error_mm(rows.pose, camera_m) if camera_m is not None else None
        if label_source == "camera":
            self.through_model = position_error_mm(run_onnx(fk_session, self.ik_joints), rows.pose)
            self.nominal_fk_mm = position_error_mm(forward_pose(robot, rows.joints), rows.pose) if len(rows) else None

    def metrics(self) -> dict[str, Any]:
        rows = self.rows
        fk = {
            "rows": len(rows),
            "position_error_mm": summary(self.fk_position_mm),
            "orientation_error_deg": summary(self.fk_orientation_deg),
            "seed_mae": seed_mae(self.fk_pose, rows.pose),
        }
        if self.nominal_fk_mm is not None:
            fk["nominal_fk_position_error_mm"] = summary(self.nominal_fk_mm)
        if self.fk_camera_mm is not None and self.label_camera_mm is not None:
            fk["camera_position_error_mm"] = summary(self.fk_camera_mm)
            fk["labels_vs_camera_position_error_mm"] = summary(self.label_camera_mm)
        ik = {
            "rows": len(rows),
            "fk_of_ik_position_error_mm": summary(self.ik_position_mm),
            "fk_of_ik_orientation_error_deg": summary(self.ik_orientation_deg),
            "joint_error_deg": summary(self.joint_error_deg.ravel()),
            "seed_mae": seed_mae(self.ik_joints, rows.joints),
        }
        if self.no_solution is not None:  # ik.onnx's own verdict: FK(IK) beyond train.ik_tolerance_m / _deg
            ik["no_solution_share"] = float(np.mean(self.no_solution)) if len(rows) else None
        if self.through_model is not None:
            ik["fk_model_of_ik_position_error_mm"] = summary(self.through_model)
        return {"fk": fk, "ik": ik}

    def plot_rows(self) -> np.ndarray:
        n = len(self.rows)
        return np.unique(np.linspace(0, n - 1, min(n, PLOT_ROWS)).round().astype(np.int64)) if n else np.zeros(0, int)


def _plot_tables(split: str, p: _Predictions) -> dict[str, pd.DataFrame]:
    idx = p.plot_rows()
    true, pred = p.rows.pose[idx], p.fk_pose[idx]
    pred_vs_true = pd.DataFrame({"row": idx})
    for i, axis in enumerate(("x", "y", "z")):
        pred_vs_true[f"true_{axis}_m"] = true[:, i]
        pred_vs_true[f"fk_{axis}_m"] = pred[:, i]
        pred_vs_true[f"fk_of_ik_{axis}_m"] = p.reached[idx, i]
    workspace = pd.DataFrame(
        {
            "x_m": true[:, 0],
            "y_m": true[:, 1],
            "z_m": true[:, 2],
            "fk_position_error_mm": p.fk_position_mm[idx],
            "fk_orientation_error_deg": p.fk_orientation_deg[idx],
            "ik_position_error_mm": p.ik_position_mm[idx],
        }
    )
    hist_mm = histogram_table("error_mm", {"fk_position": p.fk_position_mm, "ik_position": p.ik_position_mm})
    hist_deg = histogram_table(
        "error_deg", {"fk_orientation": p.fk_orientation_deg, "ik_orientation": p.ik_orientation_deg}
    )
    return {
        f"pred_vs_true_{split}": pred_vs_true,
        f"workspace_error_{split}": workspace,
        f"position_error_hist_{split}": hist_mm,
        f"orientation_error_hist_{split}": hist_deg,
    }


def _write_csv(frame: pd.DataFrame, path: Path) -> Path:
    return write_text_atomic(path, frame.to_csv(index=False, float_format="%.9g", lineterminator="\n"))


def _save_figure(fig: Any, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, metadata={"Software": None})


def _figures(split: str, p: _Predictions, fig_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = p.plot_rows()
    true = p.rows.pose[idx]
    paths = []

    fig, axes = plt.subplots(1, 3, figsize=(12, 4), constrained_layout=True)
    for i, (ax, axis) in enumerate(zip(axes, ("x", "y", "z"), strict=True)):
        ax.scatter(true[:, i], p.fk_pose[idx, i], s=3, alpha=0.5, label="FK model")
        ax.scatter(true[:, i], p.reached[idx, i], s=3, alpha=0.5, label="FK(IK(pose))")
        lo, hi = float(np.min(true[:, i])), float(np.max(true[:, i]))
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.8)
        ax.set_xlabel(f"true {axis} (m)")
        ax.set_ylabel(f"predicted {axis} (m)")
    axes[0].legend(loc="upper left", markerscale=3)
    fig.suptitle(f"predicted vs true position ({split})")
    paths.append(fig_dir / f"pred_vs_true_{split}.png")
    _save_figure(fig, paths[-1])
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, (fk, ik, unit, what) in zip(
        axes,
        (
            (p.fk_position_mm, p.ik_position_mm, "mm", "position"),
            (p.fk_orientation_deg, p.ik_orientation_deg, "deg", "orientation"),
        ),
        strict=True,
    ):
        edges = histogram_edges(fk, ik)
        top = edges[-1] * (1 - 1e-12)
        ax.hist(np.minimum(fk, top), bins=edges, alpha=0.6, label="FK")
        ax.hist(np.minimum(ik, top), bins=edges, alpha=0.6, label="FK(IK(pose))")
        ax.set_xlabel(f"{what} error ({unit}; larger than {edges[-1]:g} piled in the last bin)")
        ax.set_ylabel("rows")
        ax.legend(loc="upper right")
    fig.suptitle(f"error histograms ({split})")
    paths.append(fig_dir / f"error_hist_{split}.png")
    _save_figure(fig, paths[-1])
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    for ax, err, name in ((axes[0], p.fk_position_mm, "FK"), (axes[1], p.ik_position_mm, "FK(IK(pose))")):
        sc = ax.scatter(
            true[:, 0],
            true[:, 1],
            c=err[idx],
            s=4,
            cmap="viridis",
            vmax=max(float(np.percentile(err[idx], 95)), 1e-6) if len(idx) else None,
        )
        fig.colorbar(sc, ax=ax, label="position error (mm)")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(name)
        ax.set_aspect("equal", adjustable="datalim")
    fig.suptitle(f"position error over the workspace, top view ({split})")
    paths.append(fig_dir / f"workspace_error_{split}.png")
    _save_figure(fig, paths[-1])
    plt.close(fig)
    return paths


def headline_metrics(metrics: dict[str, Any], splits_dir: Path | None = None) -> dict[str, Any]:
    """The few numbers a dataset and its models are judged by, flat (one short `dvc metrics show` line):
    accepted share and frames, median RMSE of accepted frames, and the FK/IK medians on the held-out split
    (test, else val). Dataset figures come from ``samples.parquet`` beside the splits folder when it is there
    (``armpipe run`` and DVC's data/ both keep it there), else from the split files (accepted frames only)."""
    out: dict[str, Any] = {}
    splits_dir = Path(splits_dir) if splits_dir is not None else None
    if splits_dir is not None:
        samples_path = splits_dir.parent / "samples.parquet"
        accepted_rmse: list[np.ndarray] = []
        for split in SPLITS:
            path = splits_dir / f"{split}.parquet"
            if path.is_file():
                rmse = pd.read_parquet(path, columns=["rmse"])["rmse"]
                accepted_rmse.append(pd.to_numeric(rmse, errors="coerce").to_numpy(dtype=float))
        if samples_path.is_file():
            status = pd.read_parquet(samples_path, columns=["status"])["status"]
            out["frames"] = len(status)
            out["accepted_share"] = float((status == "accepted").mean()) if len(status) else None
        rmse = np.concatenate(accepted_rmse) if accepted_rmse else np.zeros(0)
        rmse = rmse[np.isfinite(rmse)]
        out["accepted_frames"] = int(rmse.size)
        out["accepted_rmse_median_mm"] = float(np.median(rmse) * 1000.0) if rmse.size else None
    held_out = next((s for s in ("test", "val") if (metrics.get("fk", {}).get(s) or {}).get("rows")), None)
    out["model_split"] = held_out
    fk = metrics.get("fk", {}).get(held_out, {}) if held_out else {}
    ik = metrics.get("ik", {}).get(held_out, {}) if held_out else {}
    out["fk_position_median_mm"] = (fk.get("position_error_mm") or {}).get("median")
    out["fk_orientation_median_deg"] = (fk.get("orientation_error_deg") or {}).get("median")
    out["ik_position_median_mm"] = (ik.get("fk_of_ik_position_error_mm") or {}).get("median")
    out["ik_orientation_median_deg"] = (ik.get("fk_of_ik_orientation_error_deg") or {}).get("median")
    return out


def _scoring_robot(models_dir: Path, splits_dir: Path, params: Params, label_source: str) -> Robot:
    """The robot FK(IK) is scored with: the robot the labels came from (the card's ``data.label_robot``, else
    what train resolves): calibrated labels, and fk labels with ``gate.model: calibrated``; else nominal."""
    nominal = params.load_robot()
    if label_source == "camera" or (label_source == "fk" and params.gate.model != "calibrated"):
        return nominal
    from dataclasses import replace

    from pipeline.learning.train import label_robot

    if label_source == "fk":  # the run's calibration/ beside the splits (its card names it relatively)
        return label_robot(replace(params.train, label_source="fk"), params, splits_dir, nominal)
    card = models_dir / "fk.card.json"
    if card.exists():
        path = _card(models_dir).get("label_robot")
        if path and Path(path).exists():
            from pipeline.geometry.robot import load_robot

            return load_robot(path)
    config = replace(params.train, label_source="calibrated")
    return label_robot(config, params, splits_dir, nominal)


def _camera_positions(frame: pd.DataFrame, label_source: str, robot: Robot, n_rows: int) -> np.ndarray | None:
    """depth_3D_* [n, 3] aligned with labelled_rows(frame, label_source) (NaN where not measured)."""
    from pipeline.io.tables import JOINT_COLUMNS, POSE_COLUMNS

    if any(c not in frame.columns for c in CAMERA_COLUMNS):
        return None
    accepted = frame[frame["status"] == "accepted"]
    joints = accepted[list(JOINT_COLUMNS)].to_numpy(dtype=np.float64)
    camera = accepted[list(CAMERA_COLUMNS)].to_numpy(dtype=np.float64)
    keep = np.isfinite(joints).all(axis=1)
    if label_source == "camera":
        keep &= np.isfinite(camera).all(axis=1)
    if label_source in ("fk", "camera"):
        keep &= np.isfinite(
            accepted[list(POSE_COLUMNS)].to_numpy(dtype=np.float64)[:, 3 if label_source == "camera" else 0 :]
        ).all(axis=1)
    out = camera[keep]
    return out if len(out) == n_rows else None


def evaluate_models(models_dir: Path, splits_dir: Path, params: Params, out_dir: Path) -> dict:
    """Evaluate ``models_dir/{fk,ik}.onnx`` on each ``splits_dir/<split>.parquet``; write into ``out_dir``.

    Writes ``out_dir/metrics.json`` (everything), ``out_dir/headline.json`` (see :func:`headline_metrics`),
    ``out_dir/plots/*.csv`` and ``out_dir/figures/*.png``; returns the
    metrics. Splits without a file or without usable rows are reported with ``rows: 0``.
    """
    models_dir, splits_dir, out_dir = Path(models_dir), Path(splits_dir), Path(out_dir)
    for name in ("fk.onnx", "ik.onnx"):
        if not (models_dir / name).exists():
            raise DataError(f"model not found (run the train stage first): {models_dir / name}")
    label_source = _label_source(models_dir, params)
    robot = _scoring_robot(models_dir, splits_dir, params, label_source)
    fk_session, ik_session = _session(models_dir / "fk.onnx"), _session(models_dir / "ik.onnx")
    metrics: dict[str, Any] = {"label_source": label_source, "fk": {}, "ik": {}}
    evaluated: dict[str, _Predictions] = {}
    for split in SPLITS:
        frame = read_split(splits_dir, split, required=False)
        rows = labelled_rows(frame, label_source, robot) if frame is not None else None
        if rows is None or len(rows) == 0:
            metrics["fk"][split] = {"rows": 0}
            metrics["ik"][split] = {"rows": 0}
            continue
        camera_m = _camera_positions(frame, label_source, robot, len(rows))
        predictions = _Predictions(rows, fk_session, ik_session, robot, label_source, camera_m)
        for kind, values in predictions.metrics().items():
            metrics[kind][split] = values
        for name, table in _plot_tables(split, predictions).items():
            _write_csv(table, out_dir / "plots" / f"{name}.csv")
        evaluated[split] = predictions
    # figures for the held-out split (test, else val, else train): the plot tables cover every split
    for split in ("test", "val", "train"):
        if split in evaluated:
            _figures(split, evaluated[split], out_dir / "figures")
            break
    write_json_atomic(out_dir / "metrics.json", metrics)
    write_json_atomic(out_dir / HEADLINE_FILE, headline_metrics(metrics, splits_dir))
    return metrics
