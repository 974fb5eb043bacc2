"""ONNX export: raw values in and out, matches torch, dynamic batch, wrap-free orientation, seed files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pandas as pd
import pytest
import torch

from pipeline.geometry.kinematics import forward_pose
from pipeline.geometry.transforms import matrix_from_rpy
from pipeline.learning.evaluate import geodesic_error_deg
from pipeline.learning.models import FkNet, IkNet, NetConfig, fk_targets, ik_features_numpy, rotation_from_rpy
from pipeline.learning.onnx_export import (
    SEED_CSV_COLUMNS,
    export_onnx,
    onnx_session,
    onnx_torch_max_difference,
    run_onnx,
    scaler_params,
    write_scaler_params,
    write_seed_csv,
)
from pipeline.learning.synth import random_joints, synth_dataset
from pipeline.learning.train import LabelledRows, build_fk, build_ik, deterministic_torch, train_fk
from pipeline.params import SeedRecipe, TrainParams

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def rows(robot):
    q = random_joints(robot, 2000, np.random.default_rng(0))
    return LabelledRows(q, forward_pose(robot, q))


@pytest.fixture(scope="module")
def nets(robot, rows):
    torch.manual_seed(0)
    config = TrainParams(hidden=(32, 32), ik_hidden=(32, 32))
    return build_fk(config, rows), build_ik(config, rows, robot)


def awkward_poses(robot, n: int, rng: np.random.Generator) -> np.ndarray:
    """Poses with yaw at +-pi and pitch at +-90 deg among ordinary ones."""
    pose = forward_pose(robot, random_joints(robot, n, rng))
    pose[: n // 4, 5] = np.pi - rng.uniform(0, 1e-4, n // 4)
    pose[n // 4 : n // 2, 5] = -np.pi + rng.uniform(0, 1e-4, n // 2 - n // 4)
    pose[n // 2 : n // 2 + 10, 4] = np.pi / 2 - 1e-6
    return pose


def test_fk_onnx_matches_torch_within_1e_5(nets, robot, tmp_path):
    fk, _ = nets
    path = export_onnx(fk, tmp_path / "fk.onnx", "joints", "pose")
    q = random_joints(robot, 3000, np.random.default_rng(1))
    q[:10] = robot.lower
    q[10:20] = robot.upper
    assert onnx_torch_max_difference(fk, path, q, "fk") <= 1e-5
    assert onnx_torch_max_difference(fk, path, q, "fk", reference="float32") <= 1e-5


def test_ik_onnx_matches_torch_within_1e_5_including_yaw_at_pi(nets, robot, tmp_path):
    _, ik = nets
    path = export_onnx(ik, tmp_path / "ik.onnx", "pose", "joints")
    poses = awkward_poses(robot, 3000, np.random.default_rng(2))
    assert onnx_torch_max_difference(ik, path, poses, "ik") <= 1e-5
    assert onnx_torch_max_difference(ik, path, poses, "ik", reference="float32") <= 1e-5


def test_onnx_models_take_any_batch_and_name_their_inputs(nets, tmp_path):
    fk, ik = nets
    export_onnx(fk, tmp_path / "fk.onnx", "joints", "pose")
    export_onnx(ik, tmp_path / "ik.onnx", "pose", "joints")
    for name, inp, out in (("fk", "joints", "pose"), ("ik", "pose", "joints")):
        model = onnx.load(tmp_path / f"{name}.onnx")
        assert [i.name for i in model.graph.input] == [inp]
        assert [o.name for o in model.graph.output] == [out]
        dims = model.graph.input[0].type.tensor_type.shape.dim
        assert dims[0].dim_param and dims[1].dim_value == 6
        session = onnx_session(tmp_path / f"{name}.onnx")
        for n in (1, 7, 1000):
            result = session.run(None, {inp: np.zeros((n, 6), dtype=np.float32)})[0]
            assert result.shape == (n, 6) and result.dtype == np.float32


def test_export_is_byte_identical_for_the_same_weights(nets, tmp_path):
    fk, _ = nets
    one = export_onnx(fk, tmp_path / "a.onnx", "joints", "pose").read_bytes()
    two = export_onnx(fk, tmp_path / "b.onnx", "joints", "pose").read_bytes()
    assert one == two


def test_ik_outputs_stay_within_the_joint_limits(nets, robot, tmp_path):
    _, ik = nets
    path = export_onnx(ik, tmp_path / "ik.onnx", "pose", "joints")
    rng = np.random.default_rng(3)
    far = np.c_[rng.uniform(-5, 5, (500, 3)), rng.uniform(-np.pi, np.pi, (500, 3))]
    q = run_onnx(path, far)
    assert (q >= robot.lower - 1e-6).all() and (q <= robot.upper + 1e-6).all()


def test_wrap_free_representations_are_continuous_across_yaw_pi():
    below = np.array([[0.3, 0.1, 0.2, 0.4, 0.2, np.pi - 1e-4]])
    above = np.array([[0.3, 0.1, 0.2, 0.4, 0.2, -np.pi + 1e-4]])
    assert np.abs(fk_targets(below, "default") - fk_targets(above, "default")).max() < 1e-3
    assert np.abs(ik_features_numpy(below, "default") - ik_features_numpy(above, "default")).max() < 1e-3
    # the seed's raw targets jump by 2 pi there
    assert np.abs(fk_targets(below, "seed") - fk_targets(above, "seed")).max() > 6.0
    r = rotation_from_rpy(torch.tensor(below[:, 3:6])).numpy()
    np.testing.assert_allclose(r, matrix_from_rpy(below[:, 3:6]), atol=1e-12)


def test_default_fk_learns_orientation_through_yaw_pi_where_the_seed_cannot(robot):
    """One joint sweeps the tool's yaw through +-pi: raw regression averages +pi and -pi there."""
    rng = np.random.default_rng(4)
    q = np.tile([0.0, 0.0, 0.0, 0.0, 0.5, 2.0], (1200, 1))
    q[:, 0] = rng.uniform(-2.6, -0.6, len(q))  # yaw from about 1.9 rad through +-pi to about -1.1 rad
    pose = forward_pose(robot, q)
    assert (np.abs(pose[:, 5]) > 3.0).mean() > 0.1  # the family does cross yaw = +-pi
    train, val = LabelledRows(q[:1000], pose[:1000]), LabelledRows(q[1000:], pose[1000:])
    errors = {}
    for arch in ("default", "seed"):
        config = TrainParams(
            architecture=arch,
            hidden=(64, 64),
            epochs=60,
            batch_size=50,
            learning_rate=0.01,
            seed_recipe=SeedRecipe(epochs=60, batch_size=50, learning_rate=0.01),
        )
        with deterministic_torch(0, 1, torch.device("cpu")):
            net, _ = train_fk(config, train, val, torch.device("cpu"))
        with torch.no_grad():
            predicted = net(torch.tensor(val.joints, dtype=torch.float32)).double().numpy()
        errors[arch] = geodesic_error_deg(predicted[:, 3:6], val.pose[:, 3:6])
    near_pi = np.abs(val.pose[:, 5]) > 2.8
    assert np.median(errors["default"]) < 2.0
    assert np.median(errors["default"][near_pi]) < 3.0
    assert np.median(errors["seed"][near_pi]) > 5 * np.median(errors["default"][near_pi])


def test_seed_csv_has_the_seeds_15_columns_in_order_and_only_accepted_rows(robot, tmp_path):
    frame = synth_dataset(robot, 10, np.random.default_rng(5))
    frame.loc[[2, 5], "status"] = "rmse_above_gate"
    write_seed_csv(frame, tmp_path / "train.csv")
    header = (tmp_path / "train.csv").read_text().splitlines()[0].split(",")
    assert header == [
        "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6",
        "end_effector_x", "end_effector_y", "end_effector_z",
        "end_effector_roll", "end_effector_pitch", "end_effector_yaw",
        "depth_3D_x", "depth_3D_y", "depth_3D_z",
    ]  # fmt: skip
    assert tuple(header) == SEED_CSV_COLUMNS
    back = pd.read_csv(tmp_path / "train.csv")
    assert len(back) == 8
    np.testing.assert_allclose(back["joint_1"], frame.loc[frame["status"] == "accepted", "joint_1"], rtol=1e-8)


def test_scaler_params_are_the_seeds_standard_scaler_with_a_safe_scale(tmp_path):
    rng = np.random.default_rng(6)
    joints = rng.normal(0.2, 0.7, (113, 6))
    joints[:, 5] = -0.001534  # constant, as the seed's joint_6
    write_scaler_params(tmp_path / "scaler_params.json", joints, floor=0.1)
    params = json.loads((tmp_path / "scaler_params.json").read_text())
    np.testing.assert_allclose(params["mean"], joints.mean(axis=0))
    np.testing.assert_allclose(params["var"], joints.var(axis=0))  # population variance, as sklearn
    assert params["n_samples_seen"] == 113
    assert params["scale"][5] == pytest.approx(0.1)
    np.testing.assert_allclose(params["scale"][:5], np.sqrt(joints.var(axis=0)[:5] + 0.01))
    assert scaler_params(joints, 0.1) == params


def test_fk_graph_holds_the_normalisation_and_atan2(nets, tmp_path):
    fk, _ = nets
    model = onnx.load(export_onnx(fk, tmp_path / "fk.onnx", "joints", "pose"))
    ops = {n.op_type for n in model.graph.node}
    assert {"Sin", "Cos", "Sub", "Div", "Atan"} <= ops  # sin/cos features, normalisation, atan2 -> rpy


def test_seed_fk_net_is_a_plain_mlp_on_standardised_joints():
    net = FkNet(NetConfig.seed(), np.zeros(6), np.ones(6), np.zeros(6), np.ones(6))
    layers = [m for m in net.net if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in layers] == [(6, 128), (128, 64), (64, 6)]
    ik = IkNet(NetConfig.seed(), np.zeros(6), np.ones(6), -np.ones(6), np.ones(6), np.zeros(6), np.ones(6))
    x = torch.full((1, 6), 5.0)
    assert torch.equal(ik(x), ik.joints_from_head(ik.head(x)))  # the seed's IK is not clamped
