"""pipeline.calibration.fit against the simulator's truth (observations from its motion and kinematics).

Levels asserted are about twice those measured (bench/bench_calibrate.py prints the measured figures):
a true 30 ms camera clock offset, a /tf_static 4 mm and 0.5 deg off the true camera, 12-bit encoders,
depth noise and 10 % wrong detections.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from calibration_synthetic import (
    CLEAN_MOTION,
    holdout_masks,
    holdout_truth_errors_mm,
    nominal_truth_errors_mm,
    scaled_errors,
    synthetic_session,
)

from pipeline.calibration.fit import (
    CalibrateParams,
    RecordingObservations,
    _layout,
    _Problem,
    calibrate,
    load_calibration,
    observations_from_samples,
    write_calibration,
)
from pipeline.errors import ConfigError, DataError
from pipeline.geometry.robot import load_robot
from pipeline.geometry.transforms import apply_transform, invert_transform
from pipeline.split.trajectories import stable_unit

ROOT = Path(__file__).resolve().parents[2]
TRUE_OFFSET_S = 0.030


@pytest.fixture(scope="module")
def robot():
    return load_robot(ROOT / "robots" / "hex7bot_left.yaml")


@pytest.fixture(scope="module")
def nominal_case(robot):
    """A nominal arm: only the camera and the clock offsets to find."""
    sessions = [
        synthetic_session(robot, recording=f"nom{k}", seed=10 + k, duration_s=40.0, outlier_fraction=0.1)
        for k in range(2)
    ]
    cal = calibrate([s.observations for s in sessions], robot, CalibrateParams(fit=("camera", "time_offset")))
    return sessions, cal


@pytest.fixture(scope="module")
def perturbed_case(robot):
    """The simulator's perturbed physical arm (about 10-26 mm nominal error), everything fitted."""
    sessions = [
        synthetic_session(
            robot,
            recording=f"arm{k}",
            seed=20 + k,
            duration_s=40.0,
            outlier_fraction=0.1,
            arm_errors=scaled_errors(1.0),
        )
        for k in range(2)
    ]
    return sessions, calibrate([s.observations for s in sessions], robot, CalibrateParams())


def _rotation_deg(a2w, b2w) -> float:
    r = a2w[:3, :3].T @ b2w[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def test_analytic_jacobian_matches_finite_differences(robot):
    session = synthetic_session(robot, seed=1, duration_s=6.0, arm_errors=scaled_errors(1.0))
    obs = session.observations
    mask = np.isfinite(obs.led_world_m).all(axis=1)
    layout = _layout(robot, [obs.recording], np.array([0.02]))
    problem = _Problem(robot, [obs], [mask], obs.optical2world)
    x = layout.nominal.copy()
    x[:6] = [0.01, -0.02, 0.005, 0.003, 0.001, -0.002]
    _, jac = problem.predict(x, layout, jacobian=True)
    for c in range(len(x)):
        step = np.zeros_like(x)
        step[c] = 1e-6
        numeric = (problem.predict(x + step, layout)[0] - problem.predict(x - step, layout)[0]) / 2e-6
        assert np.abs(numeric - jac[:, :, c]).max() < 1e-6, layout.names[c]


def test_time_offset_is_found_within_a_millisecond(nominal_case, perturbed_case):
    for sessions, cal in (nominal_case, perturbed_case):
        for s in sessions:
            error_ms = abs(cal.camera_time_offset_s[s.observations.recording] - TRUE_OFFSET_S) * 1000.0
            assert error_ms < 1.0, (s.observations.recording, error_ms)  # measured 0.05-0.6 ms


def test_servo_lag_the_encoders_do_not_see_adds_to_the_offset(robot):
    """The offset LED data define is the delay from the reported joints to the arm's seen motion: with the arm
    following its encoders' reading ``lag`` late, the estimate moves by ``lag`` (no LED data can tell a servo
    lag from a clock offset; why tests/stages/test_calibrate.py's default-physics session reads about 34 ms)."""
    import dataclasses

    def offsets(lag: float) -> np.ndarray:
        motion = dataclasses.replace(CLEAN_MOTION, servo_lag_s=lag)
        sessions = [
            synthetic_session(robot, recording=f"lag{k}", seed=30 + k, duration_s=20.0, motion=motion) for k in range(2)
        ]
        cal = calibrate([s.observations for s in sessions], robot, CalibrateParams(fit=("camera", "time_offset")))
        return np.array([cal.camera_time_offset_s[f"lag{k}"] for k in range(2)])

    without = offsets(0.0)
    assert np.abs(without - TRUE_OFFSET_S).max() < 0.0025  # measured 0.22, 1.24 ms (20 s, nominal arm)
    shift = offsets(0.010) - without
    assert np.abs(shift - 0.010).max() < 0.0005, shift  # measured 9.77 and 10.14 ms (4 ms lag: 3.87, 4.02 ms)


def test_extrinsics_match_the_true_camera_with_a_nominal_arm(nominal_case):
    sessions, cal = nominal_case
    true = sessions[0].camera_link2world_true
    tf = invert_transform(sessions[0].observations.optical2world)  # the /tf_static pose is 4 mm, 0.5 deg off
    assert np.linalg.norm(cal.camera_link2world_initial[:3, 3] - true[:3, 3]) > 0.003
    assert np.linalg.norm(cal.camera_link2world[:3, 3] - true[:3, 3]) < 0.0005  # measured 0.12-0.2 mm
    assert _rotation_deg(cal.camera_link2world, true) < 0.05  # measured 0.024-0.042 deg
    assert tf.shape == (4, 4)


def test_calibrated_prediction_matches_the_true_led_on_held_out_trajectories(robot, perturbed_case):
    sessions, cal = perturbed_case
    nominal = nominal_truth_errors_mm(robot, sessions)
    assert 5.0 < np.median(nominal) < 40.0  # the arm is really perturbed
    errors = holdout_truth_errors_mm(cal, sessions)
    assert len(errors) > 100
    assert np.median(errors) < 0.5  # measured 0.14-0.23 mm (target 1 mm)
    assert np.percentile(errors, 95) < 0.9  # measured 0.28-0.41 mm (target 2.5 mm)
    # the report's own held-out figures (against the noisy measurements, outliers included) improve
    before, after = cal.holdout["before"], cal.holdout["after_inliers"]
    assert after["distance_mm"]["median"] < before["distance_mm"]["median"] / 5
    assert 0.8 < cal.holdout["inlier_fraction"] < 0.95  # 10 % wrong detections


def test_holdout_is_whole_trajectories_never_fitted_and_status_independent(perturbed_case):
    sessions, cal = perturbed_case
    obs = [s.observations for s in sessions]
    masks = holdout_masks(obs)
    for o, mask in zip(obs, masks, strict=True):
        held = set(np.unique(o.trajectory_id[mask]))
        fitted = set(np.unique(o.trajectory_id[~mask & np.isfinite(o.led_world_m).all(axis=1)]))
        assert held and not held & fitted
    flagged = [
        RecordingObservations(
            o.recording,
            o.frame_stamp_ns,
            o.led_world_m,
            o.optical2world,
            o.joint_stamp_ns,
            o.joints,
            o.trajectory_id,
            usable=np.ones(len(o.frame_stamp_ns), bool),
        )
        for o in obs
    ]
    assert all((a == b).all() for a, b in zip(masks, holdout_masks(flagged), strict=True))
    assert cal.fit["frames_held_out"] == sum(int(m.sum()) for m in masks)


def test_unobservable_combinations_are_named_and_fixed(perturbed_case):
    _, cal = perturbed_case
    fixed = set(cal.observability["fixed_unobservable"])
    # joint 1's zero offset and d1 act like a camera motion; d2/d3 of the parallel joints 2 and 3 are one
    assert {"joint_1.offset", "joint_1.d", "joint_1.a", "joint_1.alpha"} <= fixed
    assert {"base.x", "base.y", "base.z", "base.rx", "base.ry", "base.rz"} <= fixed
    assert len({"joint_2.d", "joint_3.d"} & fixed) == 1
    assert len({"joint_6.d", "tool.z"} & fixed) == 1
    assert cal.observability["condition_number_fitted"] < 1e4 < cal.observability["condition_number_all"]
    assert any("joint_1.offset" in c for c in cal.observability["unobservable_combinations"])
    for p in cal.parameters:
        if p.treatment == "fitted":
            assert np.isfinite(p.std) and p.std > 0, p.name
        elif p.treatment.startswith("fixed (unobservable)"):
            assert p.value == p.nominal and p.std == 0.0, p.name


def test_offset_curve_has_its_minimum_at_the_estimate(nominal_case):
    _, cal = nominal_case
    for recording, curve in cal.offset_curves.items():
        best = curve["offsets_s"][int(np.argmin(curve["cost"]))]
        assert abs(best - cal.camera_time_offset_s[recording]) <= 0.0015
        assert curve["cost"][0] > 2 * min(curve["cost"])  # -100 ms is clearly worse


def test_write_and_load_round_trip(tmp_path, robot, perturbed_case):
    _, cal = perturbed_case
    folder = write_calibration(cal, tmp_path)
    assert folder == tmp_path / "calibration"
    loaded_robot = load_robot(folder / "robot.yaml")
    assert np.allclose(loaded_robot.dh_table(), cal.robot.dh_table())
    assert loaded_robot.joint_names == robot.joint_names
    data = json.loads((folder / "calibration.json").read_text())
    for key in ("world_to_camera_link", "camera_time_offset_s", "parameters", "observability", "holdout"):
        assert key in data
    assert set(data["world_to_camera_link"]) == {"xyz", "rpy"}
    assert len(data["data_hash"]) == 64
    assert all({"name", "value", "std", "nominal"} <= set(p) for p in data["parameters"])
    back = load_calibration(tmp_path)
    assert np.allclose(back.camera_link2world, cal.camera_link2world, atol=1e-12)
    assert back.camera_time_offset_s == pytest.approx(dict(cal.camera_time_offset_s))
    assert back.parameter("joint_2.offset").std == pytest.approx(cal.parameter("joint_2.offset").std)
    (folder / "calibration.json").write_text("{")
    with pytest.raises(ConfigError, match=r"calibration\.json: calibration file is not valid JSON"):
        load_calibration(folder)


def test_observations_from_a_samples_table(robot):
    session = synthetic_session(robot, seed=3, duration_s=4.0)
    o = session.observations
    n = len(o.frame_stamp_ns)
    status = np.where(np.isfinite(o.led_world_m).all(axis=1), "rmse_above_gate", "led_not_found")
    status[:5] = "x_out_of_range"
    samples = pd.DataFrame(
        {
            "recording": "rec",
            "stamp_ns": o.frame_stamp_ns,
            "status": status,
            "depth_3D_x": o.led_world_m[:, 0],
            "depth_3D_y": o.led_world_m[:, 1],
            "depth_3D_z": o.led_world_m[:, 2],
            "trajectory_id": o.trajectory_id,
        }
    ).iloc[::-1]
    (built,) = observations_from_samples(samples, {"rec": (o.joint_stamp_ns, o.joints)}, o.optical2world)
    assert (built.frame_stamp_ns == o.frame_stamp_ns).all()
    assert built.usable.sum() == (status == "rmse_above_gate").sum()
    assert np.allclose(
        built.led_optical_m[built.usable],
        apply_transform(invert_transform(o.optical2world), o.led_world_m)[built.usable],
    )
    with pytest.raises(DataError, match="no raw joint samples given for recording 'rec'"):
        observations_from_samples(samples, {}, o.optical2world)
    with pytest.raises(DataError, match="lack columns"):
        observations_from_samples(samples.drop(columns=["status"]), {"rec": (o.joint_stamp_ns, o.joints)}, np.eye(4))
    assert n > 0


def test_bad_inputs_raise_one_line_errors(robot):
    with pytest.raises(DataError, match="joints must have shape"):
        RecordingObservations("r", np.zeros(3, np.int64), np.zeros((3, 3)), np.eye(4), np.arange(4), np.zeros((4, 5)))
    with pytest.raises(DataError, match="at least 20 usable frames"):
        calibrate(
            [
                RecordingObservations(
                    "r", np.arange(3), np.zeros((3, 3)), np.eye(4), np.arange(4) * 10**8, np.zeros((4, 6))
                )
            ],
            robot,
        )
    with pytest.raises(ConfigError, match=r"calibrate\.loss must be one of"):
        CalibrateParams(loss="l2")
    with pytest.raises(ConfigError, match=r"unknown key calibrate\.f_scale"):
        CalibrateParams.from_mapping({"f_scale": 1})
    with pytest.raises(ConfigError, match=r"calibrate\.fit\[1\] must be one of camera, .*, got 'gravity'"):
        CalibrateParams.from_mapping({"fit": ["camera", "gravity"]})
    with pytest.raises(ConfigError, match=r"calibrate\.fit must be a list, got 'camera'"):
        CalibrateParams.from_mapping({"fit": "camera"})  # as in params.yaml
    assert CalibrateParams.from_mapping({"fit": ["camera"]}).fit == ("camera",)


def test_simulator_records_the_clock_offset_and_the_tf_static_error():
    from pipeline.io.tables import to_table
    from pipeline.simulate.motion import MotionConfig
    from pipeline.simulate.session import SimConfig, _tf_static_record, plan_session

    small = {"width": 160, "height": 120, "events": False, "right_arm": False, "motion": MotionConfig(pool_size=4000)}
    config = SimConfig(
        duration_s=2.0,
        camera_time_offset_s=0.030,
        tf_static_error_xyz=(0.004, 0.0, -0.002),
        tf_static_error_rpy=(0.0, 0.0087, 0.0),
        **small,
    )
    plan = plan_session(config, recording="sim")
    truth = plan.truth
    assert ((plan.frame_stamp_ns - truth["sense_stamp_ns"].to_numpy()) == 30_000_000).all()
    assert (truth["stamp_ns"].to_numpy() == plan.frame_stamp_ns).all()
    true_xyz = plan.camera.camera_link2world[:3, 3]
    assert truth[["camera_link_x", "camera_link_y", "camera_link_z"]].iloc[0].to_numpy() == pytest.approx(true_xyz)
    recorded = _tf_static_record(plan).transforms[0].translation
    tf_xyz = truth[["tf_static_camera_link_x", "tf_static_camera_link_y", "tf_static_camera_link_z"]].iloc[0]
    assert np.asarray(recorded) == pytest.approx(tf_xyz.to_numpy())
    assert 0.0035 < np.linalg.norm(np.asarray(recorded) - true_xyz) < 0.0055
    led = truth[["led_world_x", "led_world_y", "led_world_z"]].to_numpy()
    dh = truth[["dh_led_world_x", "dh_led_world_y", "dh_led_world_z"]].to_numpy()
    assert np.nanmedian(np.linalg.norm(dh - led, axis=1)) > 0.001  # sag and servo wiggle are not DH
    to_table(truth, "truth")  # the schema knows every column
    default = plan_session(SimConfig(duration_s=1.0, **small))
    assert (default.truth["stamp_ns"] == default.truth["sense_stamp_ns"]).all()


def test_calibrated_labels_train_and_evaluation_reports_the_camera_error(tmp_path, robot):
    """label_source calibrated: the labels are the calibrated arm's FK; evaluate scores against depth_3D_* too."""
    from pipeline.geometry.kinematics import forward_pose
    from pipeline.io.tables import JOINT_COLUMNS, POSE_COLUMNS, SPLITS
    from pipeline.learning.evaluate import evaluate_models
    from pipeline.learning.synth import synth_dataset
    from pipeline.learning.train import labelled_rows, train_models
    from pipeline.params import params_from_dict
    from pipeline.simulate.motion import perturbed_robot
    from pipeline.split.trajectories import write_splits

    physical = perturbed_robot(robot, scaled_errors(1.0), np.random.default_rng(3))
    run = tmp_path / "run"
    (run / "calibration").mkdir(parents=True)
    import yaml

    (run / "calibration" / "robot.yaml").write_text(yaml.safe_dump(physical.to_dict(), sort_keys=False))
    frame = synth_dataset(physical, 900, np.random.default_rng(1))  # depth_3D_*: the physical LED, exactly
    nominal_pose = forward_pose(robot, frame[list(JOINT_COLUMNS)].to_numpy())
    for k, col in enumerate(POSE_COLUMNS):
        frame[col] = nominal_pose[:, k]  # what the pipeline's nominal FK columns say
    frame["split"] = np.repeat(np.array(SPLITS, dtype=object), [600, 150, 150])
    write_splits(frame, run / "splits")
    train = {"epochs": 2, "ik_epochs": 2, "hidden": [16], "ik_hidden": [16], "synth_samples": 0, "batch_size": 64}
    params = params_from_dict({"train": {**train, "label_source": "calibrated", "ik_refine_steps": 1}}, base_dir=ROOT)
    summary = train_models(run / "splits", params, run / "models", device="cpu")  # finds run/calibration/
    assert summary["fk"]["data"]["label_source"] == "calibrated"
    metrics = {"calibrated": evaluate_models(run / "models", run / "splits", params, run / "eval")}
    val = frame[frame["split"] == "val"]
    camera = val[["depth_3D_x", "depth_3D_y", "depth_3D_z"]].to_numpy()
    assert np.allclose(labelled_rows(val, "calibrated", physical).pose[:, :3], camera)
    nominal_mm = np.linalg.norm(labelled_rows(val, "fk").pose[:, :3] - camera, axis=1) * 1000
    calibrated_labels = metrics["calibrated"]["fk"]["val"]["labels_vs_camera_position_error_mm"]["median"]
    assert np.median(nominal_mm) > 5.0 and calibrated_labels < 1e-6  # nominal labels miss the camera
    assert "camera_position_error_mm" in metrics["calibrated"]["fk"]["val"]
    assert metrics["calibrated"]["label_source"] == "calibrated"


def _blocks(recording: str, n_traj: int, frames_each: int) -> RecordingObservations:
    """A recording of ``n_traj`` trajectories of ``frames_each`` usable frames (30 Hz, joints around them)."""
    n = n_traj * frames_each
    stamps = np.arange(n, dtype=np.int64) * 33_333_333
    joint_stamps = np.arange(-30, n + 30, dtype=np.int64) * 33_333_333
    return RecordingObservations(
        recording,
        stamps,
        np.zeros((n, 3)),
        np.eye(4),
        joint_stamps,
        np.zeros((len(joint_stamps), 6)),
        np.repeat(np.arange(n_traj, dtype=np.int64), frames_each),
    )


def test_the_hold_out_is_topped_up_to_the_frames_a_fit_is_judged_on():
    """A 20 % draw of a few trajectories can hold out fewer than the 20 frames adoption needs (a 20 s session
    of the simulator held out 19, and the whole session stayed nominal): more trajectories are held out, in the
    same seeded order, never past half the usable frames; a draw that already suffices is left as it is."""
    from pipeline.calibration.adopt import MIN_HOLDOUT_FRAMES

    params = CalibrateParams()
    for seed in range(12):
        p = dataclasses.replace(params, seed=seed)
        obs = (_blocks("rec", 12, 8),)
        masks = holdout_masks(list(obs), p)
        held = int(sum(m.sum() for m in masks))
        assert MIN_HOLDOUT_FRAMES <= held <= 48  # whole trajectories of 8 frames, at most half of 96
        assert held % 8 == 0
        drawn = {k for k in range(12) if stable_unit("calibrate-holdout", seed, "rec", k) < p.holdout_fraction}
        assert drawn <= set(np.unique(obs[0].trajectory_id[masks[0]]))  # the draw is kept, only added to
    # plenty drawn: unchanged (40 trajectories of 10 frames: a 20 % draw holds some 80 frames)
    obs = (_blocks("long", 40, 10),)
    masks = holdout_masks(list(obs), params)
    drawn = np.array(
        [stable_unit("calibrate-holdout", params.seed, "long", k) < params.holdout_fraction for k in range(40)]
    )
    assert (masks[0] == np.repeat(drawn, 10)).all()
    # too few frames for 20 held out under half: half at most, the fit keeps the rest
    obs = (_blocks("short", 4, 6),)
    held = int(holdout_masks(list(obs), params)[0].sum())
    assert 6 <= held <= 12
