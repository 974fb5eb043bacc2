"""Training: the levels the small test configuration reaches, determinism, safe normalisation, label sources,
files (the inputs, checked before any training, are in test_inputs.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pandas as pd
import pytest
from frames import read_parquet
from quick_training import quick_params

from pipeline.errors import ConfigError, DataError
from pipeline.geometry.kinematics import forward_pose
from pipeline.learning.models import safe_scale
from pipeline.learning.onnx_export import SEED_CSV_COLUMNS, onnx_session, run_onnx
from pipeline.learning.synth import synth_dataset, write_synth_splits
from pipeline.learning.train import LabelledRows, build_fk, train_models
from pipeline.params import TrainParams, params_from_dict
from pipeline.split.trajectories import write_splits

ROOT = Path(__file__).resolve().parents[2]
TINY = {
    "epochs": 30,
    "ik_epochs": 30,
    "hidden": [64, 64],
    "ik_hidden": [64, 64],
    "synth_samples": 0,
    "batch_size": 64,
    "learning_rate": 0.01,
    "seed_recipe": {"epochs": 4, "batch_size": 64},
    # ik.onnx as params.yaml has it: 16 Levenberg-Marquardt steps from the net's guess and 16 fixed seeds
}


def tiny_params(**train):
    return params_from_dict({"train": {**TINY, **train}}, base_dir=ROOT)


@pytest.fixture(scope="module")
def splits_dir(tmp_path_factory, robot):
    out = tmp_path_factory.mktemp("splits")
    write_synth_splits(out, robot, 1500, 300, 300, seed=1)
    return out


@pytest.fixture(scope="module")
def trained(tmp_path_factory, splits_dir):
    out = tmp_path_factory.mktemp("models")
    summary = train_models(splits_dir, tiny_params(), out, device="cpu")
    return out, summary


# What TINY reaches on the 1500/300 synthetic splits (val, through onnxruntime), measured 2026-12-25 on the
# 2-core CPU (torch 2.13.0, one thread; training is deterministic there). FK is a residual on the analytic FK
# (train.fk_residual): median 1.75e-5 mm, max 4.7e-5 mm, orientation median 6.8e-6 deg (float32 output; a trivial
# predictor: 204 mm; the 64x64 network without the analytic base: 36.6 mm, 27.0 deg); IK FK(IK(pose)) median
# 1.2e-5 mm, p95 3.1e-5 mm (float32 joints out), max 0.33 mm with ik.onnx's refinement from the net's guess and 16
# seeds (the net refined alone, 2 steps: median 13.9 mm; trivial: 256 mm).
# The bounds are about twice those, so that a 2x regression fails (bench/bench_train.py measures the default
# configuration's levels on 10k held-out joints).
TINY_FK_MEDIAN_MM = 4e-5
TINY_FK_MAX_MM = 1e-4
TINY_FK_ORIENTATION_MEDIAN_DEG = 1.5e-5
TINY_IK_MEDIAN_MM = 3e-5
TINY_IK_P95_MM = 1e-4
TINY_IK_MAX_MM = 0.7


def test_tiny_training_reaches_its_measured_levels(trained, splits_dir, robot):
    models, summary = trained
    val = read_parquet(splits_dir / "val.parquet")
    joints = val[[f"joint_{i}" for i in range(1, 7)]].to_numpy()
    pose = forward_pose(robot, joints)
    train_pose = read_parquet(splits_dir / "train.parquet")[["end_effector_x", "end_effector_y", "end_effector_z"]]
    trivial_fk_mm = np.median(np.linalg.norm(pose[:, :3] - train_pose.to_numpy().mean(axis=0), axis=1)) * 1000
    fk_err_mm = np.linalg.norm(run_onnx(models / "fk.onnx", joints)[:, :3] - pose[:, :3], axis=1) * 1000
    fk_mm = np.median(fk_err_mm)
    assert fk_mm <= TINY_FK_MEDIAN_MM < 0.4 * trivial_fk_mm, (fk_mm, trivial_fk_mm)
    assert fk_err_mm.max() <= TINY_FK_MAX_MM
    # FK labels of the base robot leave the residual nothing to learn: early stopping keeps the untrained
    # (analytic) net and stops after `patience` epochs without a better val loss
    assert summary["fk"]["training"]["best_epoch"] == 0
    assert summary["fk"]["training"]["epochs_run"] == TrainParams().patience
    # the card's figures are these (torch vs onnxruntime: rounding only)
    assert summary["fk"]["metrics_val"]["position_error_mm"]["median"] == pytest.approx(fk_mm, abs=0.01)
    assert summary["fk"]["metrics_val"]["orientation_error_deg"]["median"] <= TINY_FK_ORIENTATION_MEDIAN_DEG

    mid = (robot.lower + robot.upper) / 2  # trivial IK: every pose -> the middle of the joint box
    trivial_ik_mm = np.median(np.linalg.norm(forward_pose(robot, mid[None])[:, :3] - pose[:, :3], axis=1)) * 1000
    reached = forward_pose(robot, run_onnx(models / "ik.onnx", pose))
    ik_err_mm = np.linalg.norm(reached[:, :3] - pose[:, :3], axis=1) * 1000
    ik_mm = np.median(ik_err_mm)
    assert ik_mm <= TINY_IK_MEDIAN_MM < 0.15 * trivial_ik_mm, (ik_mm, trivial_ik_mm)
    assert np.percentile(ik_err_mm, 95) <= TINY_IK_P95_MM and ik_err_mm.max() <= TINY_IK_MAX_MM
    assert summary["ik"]["metrics_val"]["fk_of_ik_position_error_mm"]["median"] == pytest.approx(ik_mm, abs=0.01)


@pytest.mark.parametrize("refine_steps", [0, 2])  # the net alone (flagged); the refinement, seeds and retry seeds
def test_two_runs_give_identical_models_and_figures(splits_dir, tmp_path, refine_steps):
    first = train_models(splits_dir, quick_params(ik_refine_steps=refine_steps), tmp_path / "a", device="cpu")
    again = train_models(splits_dir, quick_params(ik_refine_steps=refine_steps), tmp_path / "b", device="cpu")
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.5, 1.5, (200, 6))
    for name in ("fk.onnx", "ik.onnx"):
        np.testing.assert_array_equal(run_onnx(tmp_path / "a" / name, x), run_onnx(tmp_path / "b" / name, x))
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert again["fk"]["metrics_val"] == first["fk"]["metrics_val"]
    assert again["ik"]["metrics_val"] == first["ik"]["metrics_val"]


def test_train_writes_onnx_cards_scaler_and_seed_csvs(trained):
    models, _ = trained
    for name in ("fk.onnx", "ik.onnx", "fk.card.json", "ik.card.json", "scaler_params.json"):
        assert (models / name).exists(), name
    card = json.loads((models / "fk.card.json").read_text())
    assert card["inputs"][0]["name"] == "joints" and card["outputs"][0]["name"] == "pose"
    assert card["outputs"][0]["units"] == ["m", "m", "m", "rad", "rad", "rad"]
    assert card["data"]["train_rows"] == 1500 and len(card["data"]["train_hash"]) == 64
    assert card["parameters"] > 0 and card["train_params"]["label_source"] == "fk"
    assert card["onnx_vs_torch_max_abs_diff"] <= 1e-5
    ik_card = json.loads((models / "ik.card.json").read_text())
    assert ik_card["inputs"][0]["name"] == "pose" and ik_card["outputs"][0]["name"] == "joints"
    # the added flag output, after CONTRACT's joints, and the tolerance it checks
    assert [o["name"] for o in ik_card["outputs"]] == ["joints", "no_solution"]
    assert ik_card["ik_tolerance"]["position_m"] == 0.001 and ik_card["ik_tolerance"]["orientation_deg"] == 1.0
    assert ik_card["ik_refinement"]["retry_seeds"] == 48
    assert [o.name for o in onnx_session(models / "ik.onnx").get_outputs()] == ["joints", "no_solution"]
    scaler = json.loads((models / "scaler_params.json").read_text())
    assert set(scaler) == {"mean", "scale", "var", "n_samples_seen"} and scaler["n_samples_seen"] == 1500
    for split, n in (("train", 1500), ("val", 300), ("test", 300)):
        csv = pd.read_csv(models / f"{split}.csv")
        assert list(csv.columns) == list(SEED_CSV_COLUMNS) and len(csv) == n


def test_each_onnx_file_describes_itself_as_its_card_does(trained):
    """A colleague handed fk.onnx or ik.onnx alone reads its inputs, outputs, units, frame, arm and data from
    the file: doc strings and armpipe.* metadata, what onnxruntime (and the C++ API) shows."""
    from pipeline.learning.onnx_export import model_description

    models, _ = trained
    for kind, source, target in (("fk", "joints", "pose"), ("ik", "pose", "joints")):
        card = json.loads((models / f"{kind}.card.json").read_text())
        meta = model_description(models / f"{kind}.onnx")
        assert meta["model"] == kind and meta["robot"] == card["robot"] and meta["card"] == f"{kind}.card.json"
        assert meta["io"] == {"inputs": card["inputs"], "outputs": card["outputs"]}
        assert meta["train_hash"] == card["data"]["train_hash"] and meta["labels"] == card["labels"]
        session = onnx_session(models / f"{kind}.onnx")
        shown = session.get_modelmeta()
        assert shown.custom_metadata_map["armpipe.model"] == kind
        assert f"Input '{source}': float32 [N, 6]" in shown.description
        assert f"Output '{target}': float32 [N, 6]" in shown.description
        assert "x (m), y (m), z (m), roll (rad), pitch (rad), yaw (rad), world frame" in shown.description
        graph = onnx.load(str(models / f"{kind}.onnx")).graph
        docs = {v.name: v.doc_string for v in (*graph.input, *graph.output)}
        assert "joint_1 (rad), joint_2 (rad)" in docs["joints"] and "roll (rad)" in docs["pose"]
    ik_meta = model_description(models / "ik.onnx")
    assert ik_meta["ik_tolerance"] == {"position_m": 0.001, "orientation_deg": 1.0}
    assert "no_solution" in onnx_session(models / "ik.onnx").get_modelmeta().description


def test_seed_architecture_is_the_seeds_6_128_64_6(splits_dir, tmp_path):
    summary = train_models(splits_dir, tiny_params(architecture="seed"), tmp_path, device="cpu")
    # Keras summary in the seed: 896 + 8256 + 390 parameters
    assert summary["fk"]["parameters"] == 9542
    assert summary["ik"]["parameters"] == 9542
    assert summary["fk"]["recipe"]["optimizer"] == "adam" and summary["fk"]["recipe"]["epochs"] == 4
    x = np.zeros((3, 6))
    assert run_onnx(tmp_path / "fk.onnx", x).shape == (3, 6)


def test_near_constant_features_do_not_blow_up_the_normalisation(robot, tmp_path):
    rng = np.random.default_rng(2)
    frame = synth_dataset(robot, 600, rng)
    frame["joint_6"] = -0.001534 + rng.normal(0, 4e-19, len(frame))  # the seed's joint_6: scale 4e-19
    frame["joint_4"] = -0.010738  # exactly constant
    frame["split"] = np.where(np.arange(len(frame)) < 500, "train", "val")
    write_splits(frame, tmp_path / "splits")
    params = tiny_params(architecture="seed")
    train_models(tmp_path / "splits", params, tmp_path / "models", device="cpu")
    scaler = json.loads((tmp_path / "models" / "scaler_params.json").read_text())
    floor = params.train.feature_floor
    assert min(scaler["scale"]) >= floor
    # joints far from the training values still give poses of arm size, not 1e18
    moved = np.tile(frame[[f"joint_{i}" for i in range(1, 7)]].to_numpy()[:5], (1, 1))
    moved[:, 3] += 0.5
    moved[:, 5] += 0.5
    out = run_onnx(tmp_path / "models" / "fk.onnx", moved)
    assert np.isfinite(out).all() and np.abs(out[:, :3]).max() < 2.0


def test_safe_scale_bounds_the_amplification():
    scale = safe_scale(np.array([0.0, 1e-19, 0.5]), floor=0.01)
    assert scale[0] == pytest.approx(0.01) and scale[1] == pytest.approx(0.01)
    assert scale[2] == pytest.approx(0.5, rel=1e-3)
    rows = LabelledRows(np.zeros((10, 6)), np.zeros((10, 6)))
    net = build_fk(TrainParams(), rows)
    assert float(net.feature_scale.min()) >= 0.01 * 0.999


def test_camera_label_source_learns_the_measured_positions(robot, tmp_path):
    rng = np.random.default_rng(3)
    frame = synth_dataset(robot, 1800, rng)
    offset_m = np.array([0.05, -0.03, 0.0])  # the "real" LED sits away from the nominal FK
    for i, c in enumerate(("depth_3D_x", "depth_3D_y", "depth_3D_z")):
        frame[c] = frame[c] + offset_m[i]
    frame["split"] = np.where(np.arange(len(frame)) < 1500, "train", "val")
    write_splits(frame, tmp_path / "splits")
    summary = train_models(tmp_path / "splits", tiny_params(label_source="camera"), tmp_path / "m", device="cpu")
    assert summary["fk"]["labels"]["position"].startswith("camera")
    val = frame[frame["split"] == "val"]
    joints = val[[f"joint_{i}" for i in range(1, 7)]].to_numpy()
    predicted = run_onnx(tmp_path / "m" / "fk.onnx", joints)[:, :3]
    nominal = val[["end_effector_x", "end_effector_y", "end_effector_z"]].to_numpy()
    learned_offset = np.median(predicted - nominal, axis=0)
    np.testing.assert_allclose(learned_offset, offset_m, atol=0.02)
    assert "learned FK network" in summary["ik"]["ik_objective"]


def test_synthetic_samples_are_mixed_into_training(splits_dir, tmp_path):
    summary = train_models(splits_dir, quick_params(synth_samples=500), tmp_path, device="cpu")
    assert summary["fk"]["data"]["synthetic_rows"] == 500 and summary["fk"]["data"]["train_rows"] == 1500


def test_missing_train_split_is_a_data_error(tmp_path):
    with pytest.raises(DataError, match=r"train\.parquet"):
        train_models(tmp_path, tiny_params(), tmp_path / "out", device="cpu")


def test_bad_train_params_are_config_errors():
    with pytest.raises(ConfigError, match=r"train\.epochs must be >= 1"):
        tiny_params(epochs=0)
    with pytest.raises(ConfigError, match=r"train\.activation must be one of"):
        tiny_params(activation="swish2")


@pytest.fixture()
def no_training(monkeypatch):
    """Fail the test if training starts: input problems must surface before it (as test_inputs.py's)."""

    def refuse(*args, **kwargs):
        raise AssertionError("training started before the inputs were found bad")

    monkeypatch.setattr("pipeline.learning.train.train_fk", refuse)


def test_an_output_path_that_is_a_file_fails_before_training(splits_dir, tmp_path, no_training):
    (tmp_path / "models").write_text("not a folder")
    with pytest.raises(DataError, match=r"models: cannot write the models there: it is a file"):
        train_models(splits_dir, quick_params(), tmp_path / "models", device="cpu")
