"""pipeline.learning.ik_refine: Levenberg-Marquardt on the analytic FK from the net's guess and fixed seeds, in torch
and inside the ONNX graph."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from calibration_synthetic import scaled_errors

from pipeline.geometry.kinematics import forward_pose, tool2world
from pipeline.learning.evaluate import geodesic_error_deg, position_error_mm
from pipeline.learning.ik_refine import (
    TIE_M2,
    DlsRefiner,
    FlaggedIk,
    RefinedIk,
    ToleranceCheck,
    _spd_solve6,
    workspace_seeds,
)
from pipeline.learning.models import IkNet, NetConfig, ik_features_numpy, safe_scale
from pipeline.learning.onnx_export import Float64Inside, export_onnx, run_onnx
from pipeline.simulate.motion import perturbed_robot

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One torch thread, as training and onnx_session use: on the shared 2 cores, two threads per batched
    6x6 product make these tests several times slower."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def _workspace(robot, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random joints within the limits (the reachable workspace, poses behind the base included)."""
    q = np.random.default_rng(seed).uniform(robot.lower, robot.upper, (n, 6))
    return q, forward_pose(robot, q)


def _refine(robot, pose, guess, steps):
    with torch.no_grad():
        return DlsRefiner(robot, steps)(torch.as_tensor(pose), torch.as_tensor(guess)).numpy()


def _untrained_net(robot, pose) -> IkNet:
    """An IK network that has learnt nothing (seeded init): its guesses are arbitrary joints in the limits."""
    torch.manual_seed(0)
    features = ik_features_numpy(pose, "default")
    return IkNet(NetConfig(hidden=(16,)), features.mean(0), safe_scale(features.std(0), 0.1), robot.lower, robot.upper)


def test_the_6x6_elimination_solve_matches_torch():
    g = torch.Generator().manual_seed(0)
    m = torch.randn(50, 6, 6, generator=g, dtype=torch.float64)
    a = m @ m.transpose(1, 2) + 1e-3 * torch.eye(6, dtype=torch.float64)
    b = torch.randn(50, 6, generator=g, dtype=torch.float64)
    x = _spd_solve6(a, b, torch.eye(6, dtype=torch.float64))
    assert torch.allclose(x, torch.linalg.solve(a, b), atol=1e-8)


def test_frames_are_the_robots_fk(robot):
    q, pose = _workspace(robot, 200, 1)
    _, _, position, rotation = DlsRefiner(robot).frames(torch.as_tensor(q))
    assert np.abs(position.numpy() - pose[:, :3]).max() < 1e-12  # float64 constants: rounding only
    assert np.abs(rotation.numpy() - tool2world(robot, q)[:, 0:3, 0:3]).max() < 1e-12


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
    assert ((out >= arm.lower) & (out <= arm.upper)).all()
    behind = pose[:, 0] < arm.base2world[0, 3]  # poses behind the base
    assert behind.sum() > 300 and np.percentile(err[behind], 95) < 0.02


def test_a_target_beyond_a_joint_limit_stays_within_the_limits(robot):
    q = (robot.lower + robot.upper) / 2
    q_far = q.copy()
    q_far[0] = robot.upper[0] + 0.3  # joint 1 past its limit
    pose = forward_pose(robot, q_far[None])
    out = _refine(robot, pose, q[None], 6)
    assert ((out >= robot.lower) & (out <= robot.upper)).all()


def test_workspace_seeds_are_fixed_spread_and_within_the_limits(robot):
    seeds = workspace_seeds(robot, 16)
    assert seeds.shape == (16, 6) and np.array_equal(seeds, workspace_seeds(robot, 16))
    span = robot.upper - robot.lower
    assert ((seeds >= robot.lower + 0.1 * span - 1e-12) & (seeds <= robot.upper - 0.1 * span + 1e-12)).all()
    # the (joint 2, joint 3) corners first, then each joint's inset range covered by the Latin hypercube
    frac = (seeds - robot.lower) / span
    assert set(map(tuple, np.round(frac[:8, 1:3], 2))) == {(0.15, 0.15), (0.15, 0.85), (0.85, 0.15), (0.85, 0.85)}
    strata = np.floor((frac[8:] - 0.1) / 0.8 * 8).astype(int)
    assert all(sorted(strata[:, j]) == list(range(8)) for j in range(6))
    assert workspace_seeds(robot, 3).shape == (3, 6) and workspace_seeds(robot, 0).shape == (0, 6)


# Measured 2026-12-16 (2-core CPU) on these 400 poses of random joints within the limits, with an untrained
# network (its guess refined alone misses 44 % of them by > 1 mm) and the default 16 seeds, 16 steps: nominal
# arm median 3e-14 mm, p95 1.0e-6 mm, 0.75 % > 1 mm; perturbed arm p95 2.1e-6 mm, 2.0 % > 1 mm (behind the
# base: p95 7e-5 / 3e-5 mm). Bounds: about twice those shares; p95 50x (float64 convergence, not a level).
@pytest.mark.parametrize("which", ["nominal", "perturbed"])
def test_seeds_reach_poses_all_over_the_workspace(robot, which):
    arm = robot if which == "nominal" else perturbed_robot(robot, scaled_errors(1.0), np.random.default_rng(3))
    _, pose = _workspace(arm, 400, 5)
    net = _untrained_net(arm, pose)
    with torch.no_grad():
        out = RefinedIk(net, DlsRefiner(arm), workspace_seeds(arm, 16)).double().eval()(torch.as_tensor(pose)).numpy()
        alone = RefinedIk(net, DlsRefiner(arm)).double().eval()(torch.as_tensor(pose)).numpy()
    reached = forward_pose(arm, out)
    err = position_error_mm(reached, pose)
    assert np.median(err) < 1e-9 and np.percentile(err, 95) < 1e-4
    # geodesic_error_deg's own floor is ~2e-6 deg (arccos near 1)
    assert np.percentile(geodesic_error_deg(reached[:, 3:], pose[:, 3:]), 95) < 1e-4
    assert np.mean(err > 1.0) <= 0.04
    behind = pose[:, 0] < arm.base2world[0, 3]
    assert behind.sum() > 150 and np.percentile(err[behind], 95) < 1e-3
    assert ((out >= arm.lower) & (out <= arm.upper)).all()
    # the network's guess refined alone misses many poses (the reason for the seeds)
    assert np.mean(position_error_mm(forward_pose(arm, alone), pose) > 1.0) > 0.3


def test_joint_1_alignment_is_what_makes_few_seeds_enough(robot):
    _, pose = _workspace(robot, 300, 6)
    net = _untrained_net(robot, pose)
    fails = {}
    for align in (True, False):
        model = RefinedIk(net, DlsRefiner(robot), workspace_seeds(robot, 8), align_joint1=align).double().eval()
        with torch.no_grad():
            out = model(torch.as_tensor(pose)).numpy()
        fails[align] = np.mean(position_error_mm(forward_pose(robot, out), pose) > 1.0)
    assert fails[True] <= 0.6 * fails[False], fails  # measured 4.0 % vs 10 %


def test_exported_onnx_matches_torch_and_holds_the_steps_as_loops(robot, tmp_path):
    _, pose = _workspace(robot, 100, 4)
    net = _untrained_net(robot, pose)
    sizes = {}
    for steps in (2, 16):
        model = RefinedIk(net, DlsRefiner(robot, steps), workspace_seeds(robot, 16)).eval()
        path = export_onnx(model, tmp_path / f"ik{steps}.onnx", "pose", "joints")
        graph = onnx.load(path).graph
        assert [n.op_type for n in graph.node].count("Loop") == 2  # the guess's steps, the seeds' steps
        sizes[steps] = (len(graph.node), path.stat().st_size)
        got = run_onnx(path, pose)
        with torch.no_grad():
            expected = Float64Inside(model)(torch.as_tensor(pose, dtype=torch.float32)).numpy()
        assert got.shape == (100, 6)
        assert np.abs(got - expected).max() < 1e-5  # float32 ends; measured 0 (the same float64 ops)
        assert ((got >= robot.lower - 1e-6) & (got <= robot.upper + 1e-6)).all()  # float32 output
    # the steps are a Loop: the graph does not grow with them (measured 407 vs 408 nodes, 86192 vs 86280 bytes)
    assert abs(sizes[2][0] - sizes[16][0]) <= 2 and abs(sizes[2][1] - sizes[16][1]) < 1000, sizes
    reached = forward_pose(robot, got)
    assert np.percentile(position_error_mm(reached, pose), 95) < 1e-3  # float32 output: ~1e-4 mm


def test_seeds_run_only_for_the_poses_the_guess_misses(robot, tmp_path):
    """The seeds' sub-batch may be empty (every guess converged) or one pose: ONNX still matches torch."""
    _, pose = _workspace(robot, 200, 7)
    net = _untrained_net(robot, pose)
    model = RefinedIk(net, DlsRefiner(robot), workspace_seeds(robot, 16)).eval()
    with torch.no_grad():
        _, cost = model.refiner.solve(torch.as_tensor(pose), net.double()(torch.as_tensor(pose)))
    net.float()
    reached_by_guess = cost.numpy()[:, 0] <= TIE_M2
    assert 10 < reached_by_guess.sum() < 190
    path = export_onnx(model, tmp_path / "ik.onnx", "pose", "joints")
    for rows in (reached_by_guess, ~reached_by_guess, np.arange(200) == np.argmin(reached_by_guess)):
        with torch.no_grad():
            expected = Float64Inside(model)(torch.as_tensor(pose[rows], dtype=torch.float32)).numpy()
        got = run_onnx(path, pose[rows])
        assert got.shape == (rows.sum(), 6) and np.abs(got - expected).max() < 1e-5
        assert np.percentile(position_error_mm(forward_pose(robot, got), pose[rows]), 90) < 1e-3


def test_unreachable_and_singular_poses_give_finite_joints_within_the_limits(robot):
    # 5 m away, at the shoulder, straight up on joint 1's axis (flange azimuth undefined), pitch at 90 deg
    base = robot.base2world[0:3, 3]
    odd = np.array(
        [
            [5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            np.r_[np.add(base, (0.0, 0.0, 0.12)), 0.0, 0.0, 0.0],
            np.r_[np.add(base, (0.0, 0.0, 0.55)), 0.0, 0.0, 0.0],
            np.r_[np.add(base, (0.1, 0.0, 0.2)), np.pi, np.pi / 2, -np.pi],
        ]
    )
    model = RefinedIk(_untrained_net(robot, odd), DlsRefiner(robot), workspace_seeds(robot, 16)).double().eval()
    with torch.no_grad():
        out = model(torch.as_tensor(odd)).numpy()
    assert np.isfinite(out).all() and ((out >= robot.lower) & (out <= robot.upper)).all()


def test_no_solution_is_true_exactly_where_fk_of_the_returned_joints_misses_the_tolerance(robot, tmp_path):
    """ik.onnx's second output against the analytic FK (numpy, float64) of the float32 joints it returns: a refinement
    too short to reach every pose (3 steps, 2 seeds) so that both answers occur, plus an unreachable pose and a NaN."""
    _, pose = _workspace(robot, 400, 21)
    net = _untrained_net(robot, pose)
    with torch.no_grad():  # half of the poses near the net's guess (those converge in a few steps)
        guess = net(torch.as_tensor(pose[:200], dtype=torch.float32)).numpy().astype(np.float64)
    near = np.clip(guess + np.random.default_rng(3).normal(0.0, 0.05, guess.shape), robot.lower, robot.upper)
    pose[:200] = forward_pose(robot, near)
    pose = np.vstack([pose, [5.0, 0.0, 0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 0.0, 0.0, 0.0]])
    tol_m, tol_deg = 1e-3, 1.0
    check = ToleranceCheck(robot, tol_m, tol_deg)
    model = FlaggedIk(RefinedIk(net, DlsRefiner(robot, 3), workspace_seeds(robot, 2)), check)
    path = export_onnx(model.eval(), tmp_path / "ik.onnx", "pose", "joints", ("no_solution",))
    session = onnx.load(path).graph
    assert [o.name for o in session.output] == ["joints", "no_solution"]
    # declared as the CONTRACT says, [N, 6] and [N] (a C++ node sizes its buffers from these)
    declared = [[d.dim_param or d.dim_value for d in o.type.tensor_type.shape.dim] for o in session.output]
    assert declared == [["N", 6], ["N"]], declared
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    joints, flag = sess.run(None, {"pose": pose.astype(np.float32)})
    assert joints.dtype == np.float32 and flag.dtype == bool and flag.shape == (len(pose),)
    np.testing.assert_array_equal(joints, run_onnx(path, pose).astype(np.float32))  # the first output as before
    pose32 = pose.astype(np.float32).astype(np.float64)  # what the graph saw
    reached = forward_pose(robot, joints[:-1].astype(np.float64))
    error_mm = position_error_mm(reached, pose32[:-1])
    error_deg = geodesic_error_deg(reached[:, 3:], pose32[:-1, 3:])
    miss = (error_mm > tol_m * 1000) | (error_deg > tol_deg)
    assert 50 < miss.sum() < 350, miss.sum()  # both answers occur
    near_boundary = (np.abs(error_mm - tol_m * 1000) < 1e-6) | (np.abs(error_deg - tol_deg) < 1e-6)
    assert not near_boundary.any()
    np.testing.assert_array_equal(flag[:-1], miss)
    assert flag[400] and flag[401]  # unreachable, NaN
    with torch.no_grad():  # torch agrees with the graph
        _, torch_flag = Float64Inside(model)(torch.as_tensor(pose, dtype=torch.float32))
    np.testing.assert_array_equal(torch_flag.numpy(), flag)


def test_retry_seeds_run_only_for_the_poses_still_beyond_the_tolerance(robot, tmp_path):
    """The retry round reaches poses the first round leaves beyond ik_tolerance (fewer misses, none made worse),
    and the graph agrees with torch when its sub-batch is empty."""
    _, pose = _workspace(robot, 300, 5)
    net = _untrained_net(robot, pose)
    first = RefinedIk(net, DlsRefiner(robot, 4), workspace_seeds(robot, 2)).double().eval()
    retry = (
        RefinedIk(
            net,
            DlsRefiner(robot, 4),
            workspace_seeds(robot, 2),
            retry_seeds=workspace_seeds(robot, 16, 1, corners=False),
        )
        .double()
        .eval()
    )
    with torch.no_grad():
        e_first = position_error_mm(forward_pose(robot, first(torch.as_tensor(pose)).numpy()), pose)
        e_retry = position_error_mm(forward_pose(robot, retry(torch.as_tensor(pose)).numpy()), pose)
    net.float()
    # measured: 139 -> 49 of 300 beyond 1 mm
    assert (e_retry > 1.0).sum() < 0.6 * (e_first > 1.0).sum()
    reached = e_first <= 1e-3  # within sqrt(retry_cost) = 1 mm weighted: the retry leaves these alone
    np.testing.assert_array_equal(e_retry[reached], e_first[reached])
    path = export_onnx(retry.float().eval(), tmp_path / "ik.onnx", "pose", "joints")
    for rows in (reached, ~reached):
        with torch.no_grad():
            expected = Float64Inside(retry)(torch.as_tensor(pose[rows], dtype=torch.float32)).numpy()
        assert np.abs(run_onnx(path, pose[rows]) - expected).max() < 1e-5
