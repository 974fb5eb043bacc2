"""Two recordings whose /tf_static place the camera 4 cm apart (a camera set up again between two days, its
/tf_static updated): the calibration takes each recording's LEDs through its own /tf_static into the first one's
camera, and the gate sees each through the calibrated pose moved as its /tf_static says
(pipeline.stages.calibrate.one_camera_frame, pipeline.stages.gate.apply_calibration)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from frames import pandas_of

from pipeline.geometry.transforms import placement, transform_from_xyz_rpy
from pipeline.simulate import SimConfig
from pipeline.simulate.motion import MotionConfig

CAMERA_XYZ = (0.0, 0.018, 0.435)  # params.yaml's camera.world_to_camera_link (the simulator's default camera)
MOVED_XYZ = (0.0, 0.058, 0.435)  # 4 cm along y on the second day


@pytest.fixture(scope="module")
def two_days(tmp_path_factory):
    from pipeline.simulate import simulate_session

    out = tmp_path_factory.mktemp("placements")
    base = SimConfig(
        duration_s=12.0,
        seed=200,
        width=320,
        height=240,
        camera_time_offset_s=0.03,
        tf_static_error_xyz=(0.002, -0.001, 0.001),
        motion=MotionConfig(wiggle_rad=0.0, ring_fraction=0.0, servo_lag_s=0.0),  # an arm that does what it reads
        sag_rad_per_m=(0.0,) * 6,
    )
    simulate_session(out / "day1.mcap", base)
    later = dataclasses.replace(base, seed=201, camera_xyz=MOVED_XYZ, start_time_ns=base.start_time_ns + 86_400 * 10**9)
    simulate_session(out / "day2.mcap", later)
    return [out / "day1.mcap", out / "day2.mcap"]


def test_placement_is_none_for_one_pose_and_the_relative_pose_otherwise() -> None:
    a = transform_from_xyz_rpy(np.array(CAMERA_XYZ), np.array([0.0, 0.52, 0.0]))
    b = transform_from_xyz_rpy(np.array(MOVED_XYZ), np.array([0.0, 0.52, 0.0]))
    assert placement(a, a.copy()) is None
    rel = placement(a, b)
    assert rel is not None and np.allclose(a @ rel, b) and abs(np.linalg.norm(rel[:3, 3]) - 0.04) < 1e-12


def test_recordings_placed_apart_by_their_tf_static_calibrate_and_gate_as_one_camera(two_days, repo_params):
    import pandas as pd

    from pipeline.params import first_pass_params
    from pipeline.run.chain import process_batch
    from pipeline.stages.calibrate import fit_calibration, input_from_result
    from pipeline.stages.gate import apply_calibration

    robot = repo_params.load_robot()
    results = process_batch(two_days, first_pass_params(repo_params), robot)
    inputs = [input_from_result(r) for r in results]
    cal = fit_calibration(inputs, repo_params, robot)
    assert cal.adopted["status"] == "calibrated", cal.adopted
    assert cal.camera_moves is None  # the 4 cm are the /tf_static's, not a knock the residuals show
    # measured: held-out residual median 0.22 mm (through one camera for both days: 0.75 mm)
    assert cal.holdout["after_inliers"]["distance_mm"]["median"] < 0.45
    for result in results:
        gated = pandas_of(apply_calibration(result, repo_params, robot, cal))
        s = gated.samples
        accepted = s["status"] == "accepted"
        assert accepted.mean() > 0.75  # measured 0.86 and 0.83 (the rest: no LED, no depth, no joints)
        assert float(np.median(s.loc[accepted, "rmse"])) < 0.2e-3  # measured 0.09 mm on both days
    # the labels: the calibrated arm's FK at the synced joints against where the LED truly was; one camera for
    # both days instead bends the arm to reach the second day's LEDs
    from pipeline.calibration.fit import calibrate, observations_from_samples

    errors = {"own tf": _label_error(results, cal, repo_params, robot, two_days)}
    samples = pd.concat([pandas_of(i.frames) for i in inputs], ignore_index=True)
    streams = {i.recording: (i.joint_stamp_ns, i.joints) for i in inputs}
    o2w = {i.recording: np.asarray(i.optical2world, dtype=np.float64) for i in inputs}
    plain = calibrate(observations_from_samples(samples, streams, o2w, repo_params.split), robot, repo_params.calibrate)
    one_camera = dataclasses.replace(plain, adopted=cal.adopted)
    errors["one camera"] = _label_error(results, one_camera, repo_params, robot, two_days)
    # measured 0.09 mm through each recording's own /tf_static, 0.35 mm through one camera for both days
    assert errors["own tf"] < 0.25e-3 and errors["one camera"] > 2 * errors["own tf"]


def _label_error(results, cal, params, robot, paths) -> float:
    """Median distance (m) of accepted frames' FK position from the simulator's true LED, rigidly aligned."""
    from frames import read_parquet

    from pipeline.io.tables import POSE_COLUMNS
    from pipeline.stages.gate import apply_calibration

    out = []
    for result, path in zip(results, paths, strict=True):
        s = pandas_of(apply_calibration(result, params, robot, cal).samples)
        truth = read_parquet(path.with_name(path.stem + ".truth.parquet")).set_index("frame_index")
        ok = (s["status"] == "accepted").to_numpy()
        fk = s.loc[ok, list(POSE_COLUMNS[:3])].to_numpy(np.float64)
        true = truth.loc[s.loc[ok, "frame_index"], ["led_world_x", "led_world_y", "led_world_z"]].to_numpy(np.float64)
        out.append((fk, true))
    fk = np.concatenate([f for f, _ in out])
    true = np.concatenate([t for _, t in out])
    # the fitted world may sit a rigid motion away from the simulator's (the base and the camera are both
    # fitted): compare after the best rigid alignment (Kabsch), which a bent arm cannot undo
    fc, tc = fk - fk.mean(axis=0), true - true.mean(axis=0)
    u, _, vt = np.linalg.svd(fc.T @ tc)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return float(np.median(np.linalg.norm(fc @ rot.T - tc, axis=1)))


def test_a_camera_pose_from_params_is_not_a_placement(two_days, repo_params):
    """A recording without /tf_static has its camera from params, a guess of the same camera: it is not taken
    through it (one camera for both, as before), and the gate does not move the calibrated pose for it."""
    from pipeline.params import first_pass_params
    from pipeline.run.chain import process_batch
    from pipeline.stages.calibrate import fit_calibration, input_from_result
    from pipeline.stages.gate import _placement

    robot = repo_params.load_robot()
    inputs = [input_from_result(r) for r in process_batch(two_days, first_pass_params(repo_params), robot)]
    placed = fit_calibration(inputs, repo_params, robot)
    assert placed.fit["placed_by_tf_static"] == ["day2"]
    own = inputs[1].optical2world
    assert _placement(placed, "day2", own) is not None and _placement(placed, "day1", own) is None
    guessed = [inputs[0], dataclasses.replace(inputs[1], camera_source="params")]
    one = fit_calibration(guessed, repo_params, robot)
    assert "placed_by_tf_static" not in one.fit and _placement(one, "day2", own) is None
