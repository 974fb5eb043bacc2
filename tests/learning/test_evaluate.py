"""Evaluation: error measures, FK(IK(pose)) scoring, metrics/plots/figures files, determinism."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from frames import read_parquet

from pipeline.errors import DataError
from pipeline.geometry.kinematics import forward_pose
from pipeline.geometry.transforms import matrix_from_rpy
from pipeline.io.tables import POSE_COLUMNS
from pipeline.learning.evaluate import (
    _Predictions,
    evaluate_models,
    geodesic_error_deg,
    position_error_mm,
    seed_mae,
    summary,
    wrapped_difference,
)
from pipeline.learning.onnx_export import run_onnx
from pipeline.learning.synth import random_joints, synth_dataset, write_synth_splits
from pipeline.learning.train import LabelledRows, train_models
from pipeline.params import params_from_dict
from pipeline.split.trajectories import write_splits

ROOT = Path(__file__).resolve().parents[2]
TINY = {
    "epochs": 12,
    "ik_epochs": 12,
    "hidden": [32, 32],
    "ik_hidden": [32, 32],
    "synth_samples": 0,
    "batch_size": 64,
    "learning_rate": 0.01,
    "ik_refine_steps": 2,  # few, as in learning/test_train.py: the steps are an ONNX Loop (inference time, not export)
}
JOINTS = [f"joint_{i}" for i in range(1, 7)]
SPLIT_ROWS = {"train": 800, "val": 200, "test": 200}
# What TINY's models reach on these splits (through onnxruntime), measured 2026-12-25 on the 2-core CPU with
# one torch thread: FK median position error 1.65e-5 / 1.64e-5 / 1.80e-5 mm (train / val / test: FK is a residual
# on the analytic FK, float32 output; the 32x2 network alone was 68.7 / 75.8 / 75.0 mm), IK FK(IK(pose)) median
# 5.7 / 4.6 / 5.4 mm (2 refinement steps from the guess, the 16 seeds and the 48 retry seeds in ik.onnx; the
# network alone: 44.4 / 49.4 / 46.5 mm), no_solution on 95 / 94 / 96 % of the rows (2 steps rarely reach 1 mm).
# The bounds are about twice the worst of those: a 2x regression fails.
# (Orientation: the tiny IK is far off, so no IK orientation level is asserted; the values are checked against an
# independent recomputation instead.)
EVAL_FK_MEDIAN_MM = 4e-5
EVAL_IK_MEDIAN_MM = 12.0


@pytest.fixture(scope="module")
def params():
    return params_from_dict({"train": TINY}, base_dir=ROOT)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, robot, params):
    root = tmp_path_factory.mktemp("eval")
    write_synth_splits(root / "splits", robot, 800, 200, 200, seed=3)
    train_models(root / "splits", params, root / "models", device="cpu")
    return root


def test_geodesic_error_is_wrap_free_and_in_degrees():
    a = np.array([[0.0, 0.0, np.pi - 0.01]])
    b = np.array([[0.0, 0.0, -np.pi + 0.01]])
    assert geodesic_error_deg(a, b)[0] == pytest.approx(np.degrees(0.02), rel=1e-6)
    assert geodesic_error_deg(a, a)[0] == pytest.approx(0.0, abs=1e-6)
    # the same rotation written two ways at pitch = 90 deg (gimbal lock): no error
    c = np.array([[0.3, np.pi / 2, 0.0]])
    d = np.array([[0.0, np.pi / 2, -0.3]])
    assert geodesic_error_deg(c, d)[0] == pytest.approx(0.0, abs=1e-5)


def test_position_error_summary_and_seed_mae():
    true = np.zeros((4, 6))
    predicted = np.zeros((4, 6))
    predicted[:, 0] = [0.001, 0.002, 0.003, 0.004]
    err = position_error_mm(predicted, true)
    np.testing.assert_allclose(err, [1, 2, 3, 4])
    s = summary(err)
    assert s["median"] == pytest.approx(2.5) and s["max"] == pytest.approx(4) and s["mean"] == pytest.approx(2.5)
    # Keras' MAE pools all six raw outputs: angles are not wrapped, as in the seed
    predicted[:, 5] = np.pi - 0.01
    true[:, 5] = -np.pi + 0.01
    assert seed_mae(predicted, true) == pytest.approx((0.0025 + (2 * np.pi - 0.02)) / 6)
    assert summary(np.array([]))["median"] is None
    assert wrapped_difference(np.array([np.pi - 0.01]), np.array([-np.pi + 0.01]))[0] == pytest.approx(-0.02)


class _FixedSession:
    """Stands in for an onnxruntime session that returns prepared outputs."""

    def __init__(self, outputs: np.ndarray) -> None:
        self.outputs = outputs.astype(np.float32)

    def get_inputs(self):
        return [type("Input", (), {"name": "x"})()]

    def get_outputs(self):
        return [type("Output", (), {"name": "y"})()]

    def run(self, _names, _feeds):
        return [self.outputs]


def test_ik_is_scored_by_fk_of_ik_so_another_ik_branch_counts_as_right(robot):
    rng = np.random.default_rng(1)
    q = random_joints(robot, 300, rng) * 0.5
    flipped = q.copy()  # the spherical wrist's other solution: same pose, other joints
    flipped[:, 3] = wrapped_difference(q[:, 3] + np.pi, 0.0)
    flipped[:, 4] = -q[:, 4]
    flipped[:, 5] = wrapped_difference(q[:, 5] + np.pi, 0.0)
    pose = forward_pose(robot, q)
    np.testing.assert_allclose(forward_pose(robot, flipped), pose, atol=1e-9)  # the premise
    rows = LabelledRows(q, pose)
    p = _Predictions(rows, _FixedSession(pose), _FixedSession(flipped), robot, "fk")
    metrics = p.metrics()["ik"]
    assert metrics["fk_of_ik_position_error_mm"]["max"] < 0.01  # float32 rounding only
    assert metrics["fk_of_ik_orientation_error_deg"]["max"] < 0.01
    assert metrics["joint_error_deg"]["max"] > 90  # far from the recorded joints, yet right


def _angle_deg(rpy_a: np.ndarray, rpy_b: np.ndarray) -> np.ndarray:
    """Rotation angle between two roll/pitch/yaw sets, from the trace (independent of evaluate's code)."""
    trace = np.trace(np.transpose(matrix_from_rpy(rpy_a), (0, 2, 1)) @ matrix_from_rpy(rpy_b), axis1=1, axis2=2)
    return np.degrees(np.arccos(np.clip((trace - 1) / 2, -1, 1)))


def test_evaluate_writes_metrics_plots_and_figures(trained, params, robot):
    metrics = evaluate_models(trained / "models", trained / "splits", params, trained / "out")
    on_disk = json.loads((trained / "out" / "metrics.json").read_text())
    assert on_disk == json.loads(json.dumps(metrics))
    for split, n in SPLIT_ROWS.items():
        fk, ik = on_disk["fk"][split], on_disk["ik"][split]
        assert fk["rows"] == n and ik["rows"] == n
        # every figure is what the exported models give on this split, recomputed here
        frame = read_parquet(trained / "splits" / f"{split}.parquet")
        joints, pose = frame[JOINTS].to_numpy(), frame[list(POSE_COLUMNS)].to_numpy()
        fk_pose = run_onnx(trained / "models" / "fk.onnx", joints)
        ik_joints = run_onnx(trained / "models" / "ik.onnx", pose)
        reached = forward_pose(robot, ik_joints)
        fk_mm = np.linalg.norm(fk_pose[:, :3] - pose[:, :3], axis=1) * 1000
        ik_mm = np.linalg.norm(reached[:, :3] - pose[:, :3], axis=1) * 1000
        assert fk["position_error_mm"]["median"] == pytest.approx(np.median(fk_mm), rel=1e-9)
        assert fk["position_error_mm"]["p95"] == pytest.approx(np.percentile(fk_mm, 95), rel=1e-9)
        assert fk["position_error_mm"]["max"] == pytest.approx(fk_mm.max(), rel=1e-9)
        assert fk["orientation_error_deg"]["median"] == pytest.approx(
            np.median(_angle_deg(fk_pose[:, 3:], pose[:, 3:])), abs=1e-6
        )
        assert fk["seed_mae"] == pytest.approx(np.abs(fk_pose - pose).mean(), rel=1e-9)
        assert ik["fk_of_ik_position_error_mm"]["median"] == pytest.approx(np.median(ik_mm), rel=1e-9)
        assert ik["fk_of_ik_position_error_mm"]["p95"] == pytest.approx(np.percentile(ik_mm, 95), rel=1e-9)
        assert ik["fk_of_ik_orientation_error_deg"]["median"] == pytest.approx(
            np.median(_angle_deg(reached[:, 3:], pose[:, 3:])), abs=1e-6
        )
        assert ik["seed_mae"] == pytest.approx(np.abs(ik_joints - joints).mean(), rel=1e-9)
        wrapped = np.abs((ik_joints - joints + np.pi) % (2 * np.pi) - np.pi)
        assert ik["joint_error_deg"]["median"] == pytest.approx(np.degrees(np.median(wrapped)), rel=1e-9)
        # the levels these models reach, with a 2x margin
        assert fk["position_error_mm"]["median"] <= EVAL_FK_MEDIAN_MM
        assert ik["fk_of_ik_position_error_mm"]["median"] <= EVAL_IK_MEDIAN_MM
        # ik.onnx's own verdict, recomputed: FK(IK) beyond train.ik_tolerance_m (1 mm) or ik_tolerance_deg (1 deg)
        miss = (ik_mm > 1.0) | (_angle_deg(reached[:, 3:], pose[:, 3:]) > 1.0)
        assert miss.mean() > 0 and ik["no_solution_share"] == pytest.approx(miss.mean(), abs=1.5 / n)
        # plot tables: rows of this split with their true and predicted values; histograms count every row
        plots = trained / "out" / "plots"
        table = pd.read_csv(plots / f"pred_vs_true_{split}.csv")
        rows = table["row"].to_numpy()
        assert 0 < len(rows) <= n and len(np.unique(rows)) == len(rows)
        np.testing.assert_allclose(table[["true_x_m", "true_y_m", "true_z_m"]], pose[rows, :3], atol=1e-8)
        np.testing.assert_allclose(table[["fk_x_m", "fk_y_m", "fk_z_m"]], fk_pose[rows, :3], atol=1e-8)
        np.testing.assert_allclose(
            table[["fk_of_ik_x_m", "fk_of_ik_y_m", "fk_of_ik_z_m"]], reached[rows, :3], atol=1e-8
        )
        workspace = pd.read_csv(plots / f"workspace_error_{split}.csv")
        np.testing.assert_allclose(workspace["fk_position_error_mm"], fk_mm[rows], rtol=1e-7)
        np.testing.assert_allclose(workspace["ik_position_error_mm"], ik_mm[rows], rtol=1e-7)
        hist_mm = pd.read_csv(plots / f"position_error_hist_{split}.csv")
        hist_deg = pd.read_csv(plots / f"orientation_error_hist_{split}.csv")
        assert hist_mm["fk_position"].sum() == n and hist_mm["ik_position"].sum() == n
        assert hist_deg["fk_orientation"].sum() == n and hist_deg["ik_orientation"].sum() == n
    for figure in ("pred_vs_true_test", "error_hist_test", "workspace_error_test"):
        assert (trained / "out" / "figures" / f"{figure}.png").read_bytes()[:4] == b"\x89PNG"


def test_evaluation_is_deterministic(trained, params, tmp_path):
    evaluate_models(trained / "models", trained / "splits", params, tmp_path / "a")
    evaluate_models(trained / "models", trained / "splits", params, tmp_path / "b")
    assert (tmp_path / "a" / "metrics.json").read_bytes() == (tmp_path / "b" / "metrics.json").read_bytes()
    for table in sorted((tmp_path / "a" / "plots").iterdir()):
        assert table.read_bytes() == (tmp_path / "b" / "plots" / table.name).read_bytes()


def test_camera_models_report_the_nominal_fk_error_and_ik_through_the_learned_fk(robot, tmp_path):
    frame = synth_dataset(robot, 900, np.random.default_rng(4))
    frame["depth_3D_x"] += 0.02
    frame["split"] = np.where(
        np.arange(len(frame)) < 700, "train", np.where(np.arange(len(frame)) < 800, "val", "test")
    )
    write_splits(frame, tmp_path / "splits")
    camera = params_from_dict({"train": {**TINY, "label_source": "camera"}}, base_dir=ROOT)
    train_models(tmp_path / "splits", camera, tmp_path / "models", device="cpu")
    # the label source comes from the model card, whatever params say now
    metrics = evaluate_models(tmp_path / "models", tmp_path / "splits", params_from_dict({}, ROOT), tmp_path / "o")
    assert metrics["label_source"] == "camera"
    nominal = metrics["fk"]["test"]["nominal_fk_position_error_mm"]
    assert nominal["median"] == pytest.approx(20.0, abs=1e-6)
    assert "fk_model_of_ik_position_error_mm" in metrics["ik"]["test"]


def test_missing_models_are_a_data_error(params, tmp_path):
    with pytest.raises(DataError, match=r"fk\.onnx"):
        evaluate_models(tmp_path, tmp_path, params, tmp_path / "out")


@pytest.mark.parametrize("bad", ["fk.onnx", "ik.onnx"])
def test_a_model_file_onnxruntime_cannot_load_is_a_data_error_naming_it(trained, params, tmp_path, bad):
    models = tmp_path / "models"
    shutil.copytree(trained / "models", models)
    (models / bad).write_bytes(b"not a protobuf")
    with pytest.raises(DataError, match=rf"^{re.escape(str(models / bad))}: not a model onnxruntime can load \("):
        evaluate_models(models, trained / "splits", params, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_model_that_does_not_take_n_by_6_is_a_data_error_naming_it(trained, params, tmp_path):
    import onnx
    from onnx import TensorProto, helper

    models = tmp_path / "models"
    shutil.copytree(trained / "models", models)
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 3])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, ["N", 3])
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "three", [x], [y])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), models / "fk.onnx")
    with pytest.raises(DataError, match=r"fk\.onnx: model inputs are x \['N', 3\], not one \[N, 6\] input"):
        evaluate_models(models, trained / "splits", params, tmp_path / "out")


def test_a_model_card_that_is_not_json_is_a_data_error_naming_it(trained, params, tmp_path):
    models = tmp_path / "models"
    shutil.copytree(trained / "models", models)
    (models / "fk.card.json").write_text("{", encoding="utf-8")
    with pytest.raises(DataError, match=r"fk\.card\.json: cannot read the model card"):
        evaluate_models(models, trained / "splits", params, tmp_path / "out")


def test_an_empty_split_is_reported_with_zero_rows(trained, params, tmp_path, robot):
    splits = tmp_path / "splits"
    splits.mkdir()
    for name in ("train", "val"):
        (splits / f"{name}.parquet").write_bytes((trained / "splits" / f"{name}.parquet").read_bytes())
    metrics = evaluate_models(trained / "models", splits, params, tmp_path / "out")
    assert metrics["fk"]["test"] == {"rows": 0} and metrics["fk"]["val"]["rows"] == 200
    assert (tmp_path / "out" / "figures" / "pred_vs_true_val.png").exists()
