"""pipeline.simulate.motion: min-jerk moves between dwells, the planned trajectory's segments, encoder rounding."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.params import load_params
from pipeline.simulate import SimConfig
from pipeline.simulate.camera import d435_camera
from pipeline.simulate.motion import (
    ArmErrors,
    MotionConfig,
    PhysicalArm,
    Trajectory,
    led_in_view,
    min_jerk,
    perturbed_robot,
    plan_trajectory,
    quantise,
)

REPO = Path(__file__).resolve().parents[2]


def test_min_jerk_starts_and_ends_at_rest_and_peaks_at_15_8ths_midway():
    s = np.linspace(0.0, 1.0, 2001)
    blend, d = min_jerk(s)
    assert (blend[0], blend[-1], d[0], d[-1]) == (0.0, 1.0, 0.0, 0.0)
    assert blend[1000] == pytest.approx(0.5) and d.max() == pytest.approx(1.875) and d.argmax() == 1000
    assert np.all(np.diff(blend) > 0)
    assert np.allclose(np.gradient(blend, s), d, atol=1e-5)
    second = np.gradient(d, s)  # zero acceleration at both ends too (the "min-jerk" part): 60 s - 180 s^2 + 120 s^3
    assert abs(second[0]) < 0.05 and abs(second[-1]) < 0.05 and second.max() == pytest.approx(5.77, abs=0.01)
    assert min_jerk(np.array([-0.5, 1.5]))[0].tolist() == [0.0, 1.0]  # clipped outside [0, 1]


def test_a_dwell_holds_its_joints_and_a_move_goes_end_to_end():
    a, b = np.zeros(6), np.array([0.4, -0.2, 0.0, 0.1, 0.0, -0.6])
    traj = Trajectory(
        start_s=np.array([0.0, 1.0, 2.0, 3.0]),
        kinds=("dwell", "move", "dwell"),
        q_from=np.stack([a, a, b]),
        q_to=np.stack([a, b, b]),
        wiggle_from=np.zeros((3, 6)),
        wiggle_to=np.zeros((3, 6)),
    )
    t = np.array([0.0, 0.5, 0.999999, 1.0, 1.5, 2.0, 2.7, 3.5])
    q, v = traj.commanded(t)
    assert traj.segment_index(t).tolist() == [0, 0, 0, 1, 1, 2, 2, 2]  # past the end: the last segment
    assert np.allclose(q[:4], a) and np.allclose(q[5:], b) and np.allclose(q[4], (a + b) / 2)
    assert np.allclose(v[[0, 1, 3, 5, 6, 7]], 0.0)
    assert np.allclose(v[4], 1.875 * (b - a))  # one-second move: the peak speed is 15/8 of the step
    fine = np.linspace(1.0, 2.0, 1001)
    qf, vf = traj.commanded(fine)
    assert np.allclose(np.gradient(qf, fine, axis=0), vf, atol=1e-4)


@pytest.fixture(scope="module")
def arm_and_camera():
    params = load_params(REPO / "params.yaml")
    camera = d435_camera(160, 120, params.camera.world_to_camera_link.xyz, SimConfig().camera_rpy)  # the sim's view
    arm = PhysicalArm(perturbed_robot(params.load_robot(), ArmErrors(), np.random.default_rng(1)), np.zeros(6))
    return arm, camera


def test_a_planned_session_alternates_dwells_and_bounded_moves_that_keep_the_led_in_view(arm_and_camera):
    arm, camera = arm_and_camera
    config = MotionConfig(pool_size=20000)
    traj = plan_trajectory(arm, camera, 20.0, config, np.random.default_rng(7), start_s=-0.5)
    kinds = np.array(traj.kinds)
    assert kinds[0] == "dwell" and np.all(kinds[::2] == "dwell") and np.all(kinds[1::2] == "move")
    assert traj.start_s[0] == -0.5 and traj.start_s[-1] >= 19.5 and np.all(np.diff(traj.start_s) > 0)
    length = np.diff(traj.start_s)
    dwell, move = kinds == "dwell", kinds == "move"
    assert np.all((length[dwell] >= config.dwell_s[0]) & (length[dwell] <= config.dwell_s[1]))
    assert np.all(length[move] >= config.min_move_s) and move.sum() >= 5
    assert np.array_equal(traj.q_from[dwell], traj.q_to[dwell])
    assert np.array_equal(traj.q_to[:-1], traj.q_from[1:])  # each segment starts where the last ended
    step = np.abs(traj.q_to[move] - traj.q_from[move]).max(axis=1)
    assert np.all(1.875 * step / length[move] <= config.peak_speed_rad_s[1] + 1e-9)
    margin = config.margin_fraction * camera.width
    assert led_in_view(arm, camera, traj.q_from[dwell], margin, config.depth_range_m).all()
    robot = arm.robot
    assert np.all((traj.q_from >= robot.lower) & (traj.q_from <= robot.upper))
    again = plan_trajectory(arm, camera, 20.0, config, np.random.default_rng(7), start_s=-0.5)
    assert np.array_equal(again.start_s, traj.start_s) and np.array_equal(again.q_to, traj.q_to)


def test_quantise_rounds_to_the_encoder_resolution_and_zero_is_exact():
    q = np.array([0.00049, 0.0005001, -0.0012, 1.23456])
    assert np.allclose(quantise(q, 0.001), [0.0, 0.001, -0.001, 1.235])
    assert quantise(q, 0.0) is q
