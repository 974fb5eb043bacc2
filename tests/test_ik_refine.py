"""pipeline.ik_refine: damped least-squares steps on the analytic FK, in torch and inside the ONNX graph."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.calibrate_synthetic import scaled_errors
from pipeline.evaluate import geodesic_error_deg, position_error_mm
from pipeline.export import Float64Inside, export_onnx, run_onnx
from pipeline.ik_refine import DlsRefiner, RefinedIk, spd_solve
from pipeline.kinematics import forward_pose
from pipeline.models import IkNet, NetConfig, ik_features_numpy, safe_scale
from pipeline.robot import load_robot
from pipeline.simulate.motion import perturbed_robot

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def robot():
    return load_robot(ROOT / "robots" / "hex7bot_left.yaml")


def _workspace(robot, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random joints within the limits (the reachable workspace, poses behind the base included)."""
    q = np.random.default_rng(seed).uniform(robot.lower, robot.upper, (n, 6))
    return q, forward_pose(robot, q)


def _refine(robot, pose, guess, steps):
    with torch.no_grad():
        return DlsRefiner(robot, steps).double()(torch.as_tensor(pose), torch.as_tensor(guess)).numpy()


def test_spd_solve_matches_torch():
    g = torch.Generator().manual_seed(0)
    m = torch.randn(50, 6, 6, generator=g, dtype=torch.float64)
    a = m @ m.transpose(1, 2) + 1e-3 * torch.eye(6, dtype=torch.float64)
    b = torch.randn(50, 6, generator=g, dtype=torch.float64)
    assert torch.allclose(spd_solve(a, b), torch.linalg.solve(a, b), atol=1e-8)


def test_frames_are_the_robots_fk(robot):
    q, pose = _workspace(robot, 200, 1)
    _, _, position, _ = DlsRefiner(robot).double().frames(torch.as_tensor(q))
    assert np.abs(position.numpy() - pose[:, :3]).max() < 1e-7  # float32 DH buffers: ~1.5e-8 m


@pytest.mark.parametrize("which", ["nominal", "perturbed"])
def test_steps_reach_the_pose_from_a_nearby_guess(robot, which):
    arm = robot if which == "nominal" else perturbed_robot(robot, scaled_errors(1.0), np.random.default_rng(3))
    q, pose = _workspace(arm, 3000, 2)
    guess = np.clip(q + np.random.default_rng(3).normal(0.0, 0.05, q.shape), arm.lower, arm.upper)
    before = position_error_mm(forward_pose(arm, guess), pose)
    out = _refine(arm, pose, guess, 6)
    reached = forward_pose(arm, out)
    err = position_error_mm(reached, pose)
    assert np.median(before) > 10.0
    assert np.median(err) < 2e-4 and np.percentile(err, 95) < 0.02  # measured median 1.5e-5, p95 ~1e-3 mm
    assert np.percentile(geodesic_error_deg(reached[:, 3:], pose[:, 3:]), 95) < 0.01
    assert ((out >= arm.lower - 1e-6) & (out <= arm.upper + 1e-6)).all()  # float32 limit buffers
    behind = pose[:, 0] < arm.base2world[0, 3]  # poses behind the base
    assert behind.sum() > 300 and np.percentile(err[behind], 95) < 0.02


def test_a_target_beyond_a_joint_limit_stays_within_the_limits(robot):
    q = (robot.lower + robot.upper) / 2
    q_far = q.copy()
    q_far[0] = robot.upper[0] + 0.3  # joint 1 past its limit
    pose = forward_pose(robot, q_far[None])
    out = _refine(robot, pose, q[None], 6)
    assert ((out >= robot.lower - 1e-6) & (out <= robot.upper + 1e-6)).all()


def test_exported_onnx_matches_torch(robot, tmp_path):
    _, pose = _workspace(robot, 500, 4)
    features = ik_features_numpy(pose, "default")
    net = IkNet(NetConfig(hidden=(16,)), features.mean(0), safe_scale(features.std(0), 0.1), robot.lower, robot.upper)
    model = RefinedIk(net, DlsRefiner(robot, 2)).eval()
    path = export_onnx(model, tmp_path / "ik.onnx", "pose", "joints")
    got = run_onnx(path, pose)
    with torch.no_grad():
        expected = Float64Inside(model)(torch.as_tensor(pose, dtype=torch.float32)).numpy()
    assert got.shape == (500, 6)
    assert np.abs(got - expected).max() < 1e-5  # float32 ends; measured ~4e-6 rad
    assert ((got >= robot.lower - 1e-6) & (got <= robot.upper + 1e-6)).all()
