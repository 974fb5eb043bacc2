"""pipeline.learning.models: the FK and IK networks carry their normalisation inside the graph, the residual FK
starts as the analytic FK, and the torch rotation and kinematics helpers agree with pipeline.geometry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.errors import ConfigError
from pipeline.geometry.kinematics import forward_pose, tool2world
from pipeline.geometry.transforms import matrix_from_rpy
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
    rpy_from_rotation,
)

ROOT = Path(__file__).resolve().parents[2]


def _joints(robot, n: int, seed: int) -> np.ndarray:
    mid, half = (robot.lower + robot.upper) / 2, (robot.upper - robot.lower) / 2 * 0.9
    return np.random.default_rng(seed).uniform(mid - half, mid + half, (n, 6))


def test_fk_net_default_forward_gives_raw_pose_from_its_head():
    config = NetConfig(hidden=(8,))
    net = FkNet(config, np.zeros(12), np.ones(12), np.array([0.1, 0.2, 0.3]), np.array([2.0, 2.0, 2.0]))
    head = torch.tensor([[0.5, 0.0, -0.5, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]])
    pose = net.pose_from_head(head).numpy()[0]
    np.testing.assert_allclose(pose, [1.1, 0.2, -0.7, 0.0, 0.0, 0.0], atol=1e-6)
    assert n_parameters(net) == 12 * 8 + 8 + 8 * 9 + 9


@pytest.mark.parametrize("architecture", ["default", "seed"])
def test_the_feature_normalisation_is_inside_the_graph(architecture):
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    n_features, n_scaled = (6, 6) if architecture == "seed" else (12, 3)
    mean, scale = rng.normal(0, 1, n_features), rng.uniform(0.1, 2.0, n_features)
    config = NetConfig(architecture=architecture, hidden=(8, 8))
    fk = FkNet(config, mean, scale, np.zeros(n_scaled), np.ones(n_scaled))
    q = rng.uniform(-2, 2, (5, 6))
    x = (fk_features_numpy(q, architecture) - mean) / scale  # numpy's features, normalised outside
    with torch.no_grad():
        want = fk.net(torch.as_tensor(x, dtype=torch.float32))
        got = fk.head(torch.as_tensor(q, dtype=torch.float32))
    assert got.shape == (5, 6 if architecture == "seed" else 9)
    assert torch.allclose(got, want, atol=1e-5)
    ik = IkNet(config, mean, scale, -np.ones(6), np.ones(6))
    pose = np.column_stack([rng.uniform(-0.5, 0.5, (5, 3)), rng.uniform(-1, 1, (5, 3))])
    x = (ik_features_numpy(pose, architecture) - mean) / scale
    with torch.no_grad():
        assert torch.allclose(
            ik.head(torch.as_tensor(pose, dtype=torch.float32)), ik.net(torch.as_tensor(x, dtype=torch.float32)),
            atol=1e-5,
        )  # fmt: skip


def test_an_untrained_residual_fk_is_the_analytic_fk(robot):
    q = _joints(robot, 64, 2)
    target = forward_pose(robot, q)[:, :3]
    fk = FkNet(NetConfig(hidden=(16,)), np.zeros(12), np.ones(12), target.mean(0), target.std(0), base=robot)
    assert fk.residual
    with torch.no_grad():
        pose = fk(torch.as_tensor(q, dtype=torch.float32)).numpy()
    want = forward_pose(robot, q)
    assert np.abs(pose[:, :3] - want[:, :3]).max() < 1e-5  # metres, float32
    assert np.abs(np.angle(np.exp(1j * (pose[:, 3:] - want[:, 3:])))).max() < 1e-4
    with pytest.raises(ValueError, match="no analytic base"):
        FkNet(NetConfig.seed(), np.zeros(6), np.ones(6), np.zeros(6), np.ones(6), base=robot)


def test_torch_kinematics_and_rotations_agree_with_pipeline_geometry(robot):
    q = _joints(robot, 32, 3)
    with torch.no_grad():
        t = TorchKinematics(robot)(torch.as_tensor(q, dtype=torch.float32)).numpy()  # float32 buffers
    assert np.abs(t - tool2world(robot, q)).max() < 1e-5
    rpy = np.random.default_rng(4).uniform([-3, -1.5, -3], [3, 1.5, 3], (50, 3))
    r = rotation_from_rpy(torch.as_tensor(rpy)).numpy()
    assert np.abs(r - matrix_from_rpy(rpy)).max() < 1e-12
    assert np.abs(rpy_from_rotation(torch.as_tensor(r)).numpy() - rpy).max() < 1e-9
    six = torch.as_tensor(np.random.default_rng(5).normal(0, 3, (50, 6)))
    rot = rotation_from_6d(six).numpy()
    assert np.abs(rot.transpose(0, 2, 1) @ rot - np.eye(3)).max() < 1e-9 and np.allclose(np.linalg.det(rot), 1.0)
    first = six[:, :3].numpy()
    assert np.allclose(rot[:, :, 0], first / np.linalg.norm(first, axis=1, keepdims=True))
    target = fk_targets(np.column_stack([np.zeros((50, 3)), rpy]), "default")
    assert target.shape == (50, 9) and np.allclose(target[:, 3:6], matrix_from_rpy(rpy)[:, :, 0])


def test_the_default_ik_keeps_its_joints_inside_the_limits_and_the_seeds_does_not():
    torch.manual_seed(0)
    lower, upper = np.full(6, -0.1), np.full(6, 0.1)
    far = torch.as_tensor(np.full((4, 6), 50.0), dtype=torch.float32)  # features far out: a large head
    for architecture, n_features in (("default", 12), ("seed", 6)):
        ik = IkNet(NetConfig(architecture=architecture, hidden=(4,)), np.zeros(n_features), np.ones(n_features),
                   lower, upper)  # fmt: skip
        with torch.no_grad():
            q = ik(far).numpy()
        assert q.shape == (4, 6)
        inside = bool(((q >= lower - 1e-7) & (q <= upper + 1e-7)).all())
        assert inside == (architecture == "default")


def test_bad_shapes_and_configs_are_refused():
    for bad, message in (
        ({"architecture": "resnet"}, "unknown architecture"),
        ({"activation": "sigmoid"}, "unknown activation"),
        ({"hidden": ()}, "hidden layer widths"),
        ({"hidden": (8, 0)}, "hidden layer widths"),
    ):
        with pytest.raises(ConfigError, match=message):
            NetConfig(**bad)
    assert NetConfig.seed() == NetConfig("seed", (128, 64), "relu")
    with pytest.raises(ValueError, match=r"feature normalisation must have shape \[12\]"):
        FkNet(NetConfig(hidden=(4,)), np.zeros(6), np.ones(6), np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match=r"target normalisation must have shape \[6\]"):
        FkNet(NetConfig.seed(), np.zeros(6), np.ones(6), np.zeros(3), np.ones(3))
    assert n_parameters(IkNet(NetConfig.seed(), np.zeros(6), np.ones(6), -np.ones(6), np.ones(6))) == (
        6 * 128 + 128 + 128 * 64 + 64 + 64 * 6 + 6
    )
