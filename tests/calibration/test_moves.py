"""Camera moves: the simulator's bumped camera (SimConfig.camera_move_*), the detection and per-segment poses
(pipeline/calibration/moves.py) and the gate that takes each frame through its segment's pose."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from frames import pandas_of

from pipeline.calibration.moves import CameraMove, CameraMoves, CameraSegment, register_camera, split_statistic
from pipeline.errors import ConfigError
from pipeline.geometry.transforms import invert_transform, rpy_from_matrix, transform_from_xyz_rpy
from pipeline.simulate import SimConfig
from pipeline.simulate.camera import SimCamera
from pipeline.simulate.session import camera_move_fields, plan_session

SMALL = {"duration_s": 4.0, "seed": 7, "width": 320, "height": 240}


def _link2world(row) -> np.ndarray:
    names = ("x", "y", "z", "roll", "pitch", "yaw")
    v = [float(row[f"camera_link_{n}"]) for n in names]
    return transform_from_xyz_rpy(v[:3], v[3:])


def test_a_camera_move_changes_only_what_the_moved_camera_sees() -> None:
    step_xyz, step_rpy = (0.003, -0.001, 0.002), (0.0, 0.0035, 0.001)
    fixed = plan_session(SimConfig(**SMALL)).truth
    moved_plan = plan_session(
        SimConfig(**SMALL, camera_move_time_s=2.0, camera_move_xyz=step_xyz, camera_move_rpy=step_rpy)
    )
    moved = moved_plan.truth
    after = moved["camera_pose_index"].to_numpy() == 1
    nominal_t = moved["frame_index"].to_numpy() / 30.0
    assert np.array_equal(after, nominal_t >= 2.0)
    # the arm, its joints, events and statuses do not change; frames before the move do not change at all
    for col in ("led_world_x", "joint_1", "true_joint_3", "expected_status", "event", "stamp_ns"):
        assert fixed[col].equals(moved[col]), col
    assert np.array_equal(fixed.loc[~after, "led_u"], moved.loc[~after, "led_u"])
    # after it, the truth pixel is the true LED through the moved camera, whose pose the truth gives
    before_pose, after_pose = _link2world(moved[~after].iloc[0]), _link2world(moved[after].iloc[0])
    step = invert_transform(before_pose) @ after_pose
    assert np.allclose(step, transform_from_xyz_rpy(step_xyz, step_rpy), atol=1e-9)
    cam = moved_plan.camera
    bumped = SimCamera(cam.width, cam.height, cam.K, cam.D, after_pose)
    uv, depth = bumped.project(moved.loc[after, ["led_world_x", "led_world_y", "led_world_z"]].to_numpy())
    assert np.allclose(uv, moved.loc[after, ["led_u", "led_v"]].to_numpy(), atol=1e-6)
    assert np.allclose(depth, moved.loc[after, "led_depth_m"].to_numpy(), atol=1e-9)
    assert np.abs(moved.loc[after, "led_u"].to_numpy() - fixed.loc[after, "led_u"].to_numpy()).max() > 1.0
    assert moved["camera_move_time_s"].iloc[0] == 2.0
    assert moved["camera_move_m"].iloc[0] == pytest.approx(float(np.linalg.norm(step_xyz)))
    angle = math.degrees(math.acos((np.trace(step[:3, :3]) - 1.0) / 2.0))
    assert moved["camera_move_rad"].iloc[0] == pytest.approx(math.radians(angle))
    # /tf_static keeps the pose before the move
    assert np.allclose(moved_plan.tf_static_link2world, before_pose)


def test_a_fixed_camera_has_one_pose_and_no_move_in_the_truth() -> None:
    truth = plan_session(SimConfig(**SMALL)).truth
    assert (truth["camera_pose_index"] == 0).all() and truth["camera_move_time_s"].isna().all()
    assert (truth["camera_move_m"] == 0).all() and (truth["camera_move_rad"] == 0).all()


def test_the_camera_move_option_is_seconds_millimetres_and_degrees() -> None:
    fields = camera_move_fields("10, 2, 0, -1, 0, 0.2")
    assert fields["camera_move_time_s"] == 10.0
    assert np.allclose(fields["camera_move_xyz"], (0.002, 0.0, -0.001))
    assert np.allclose(fields["camera_move_rpy"], (0.0, math.radians(0.2), 0.0))
    cfg = SimConfig.from_cli_options(duration=20, camera_move="5,1")
    assert cfg.camera_move_time_s == 5.0 and cfg.camera_move_xyz == pytest.approx((0.001, 0.0, 0.0))
    with pytest.raises(ConfigError, match=r"--camera-move 'x,1': expected T,DX,DY,DZ"):
        camera_move_fields("x,1")
    with pytest.raises(ConfigError, match=r"camera_move_time_s must be in \[0, duration_s 4\)"):
        SimConfig(**SMALL, camera_move_time_s=4.0)


def test_register_camera_recovers_a_pose_despite_wrong_detections() -> None:
    rng = np.random.default_rng(3)
    truth = transform_from_xyz_rpy((0.21, -0.25, 0.22), (-2.1, 0.4, 1.9))
    optical = rng.uniform((-0.15, -0.1, 0.4), (0.15, 0.1, 0.8), (400, 3))
    world = optical @ truth[:3, :3].T + truth[:3, 3]
    measured = optical + rng.normal(0.0, 0.0005, optical.shape)
    measured[::10] += rng.normal(0.0, 0.03, measured[::10].shape)  # 10 % wrong detections, cm off
    start = truth @ transform_from_xyz_rpy((0.004, 0.002, -0.003), (0.004, -0.003, 0.002))
    pose = register_camera(world, measured, 0.002, start)
    rel = invert_transform(truth) @ pose
    assert np.linalg.norm(rel[:3, 3]) < 3e-4  # measured 5e-5
    assert np.abs(rpy_from_matrix(rel[:3, :3])).max() < 1e-3


def test_the_split_statistic_peaks_at_a_step_and_needs_three_units_a_side() -> None:
    rng = np.random.default_rng(1)
    values = rng.normal(0.0, 0.001, (20, 3))
    values[12:] += (0.006, 0.0, 0.0)
    t = split_statistic(values, np.full(3, 0.001))
    assert int(np.nanargmax(t)) == 11  # the split after unit 11
    assert np.isnan(t[:2]).all() and np.isnan(t[-2:]).all() and np.isfinite(t[2:-2]).all()


def test_frames_take_the_segment_of_the_moves_before_them_across_recordings() -> None:
    pose = {"xyz": [0.0, 0.0, 0.4], "rpy": [0.0, 0.5, 0.0]}
    moves = CameraMoves(
        moves=(
            CameraMove("b", 2_000, 1.0, 2.0, 2.0, 0.0, 900.0, 40.0),
            CameraMove("c", 5_000, 0.0, 3.0, 1.0, 0.2, 80.0, 40.0),
        ),
        segments=tuple(CameraSegment(i, "a", 0, "c", 9, 10, pose) for i in range(3)),
        recording_order=("a", "b", "c"),
        noise_mm=(0.3, 0.3, 0.3),
        units=30,
    )
    stamps = np.array([1_000, 2_000, 3_000, 5_000, 6_000])
    assert moves.segment_index("a", stamps).tolist() == [0, 0, 0, 0, 0]
    assert moves.segment_index("b", stamps).tolist() == [0, 1, 1, 1, 1]
    assert moves.segment_index("c", stamps).tolist() == [1, 1, 1, 2, 2]
    assert CameraMoves.from_dict(moves.to_dict()) == moves


# ---------------------------------------------------------------------------------------------- end to end


def _dwell_move_time(config: SimConfig) -> float:
    """A time 70 % into a dwell of at least 0.9 s (0.4 s settle, then frames either side) in the middle of the
    session (from the plan's truth)."""
    truth = plan_session(config).truth
    t = (truth["sense_stamp_ns"] - truth["sense_stamp_ns"].iloc[0]).to_numpy() * 1e-9
    for seg in truth["segment_id"].unique():
        rows = truth["segment_id"].to_numpy() == seg
        if truth.loc[rows, "segment_kind"].iloc[0] != "dwell":
            continue
        start, stop = t[rows][0], t[rows][-1]
        if stop - start >= 0.9 and 0.3 * config.duration_s < start and stop < 0.85 * config.duration_s:
            return round(float(start + 0.6 * (stop - start)), 3)
    raise AssertionError("no long dwell in the middle of the session")


def _fit(path, params):
    from pipeline.params import first_pass_params
    from pipeline.run.chain import process_batch
    from pipeline.stages.calibrate import fit_calibration, input_from_result

    robot = params.load_robot()
    results = process_batch([path], first_pass_params(params), robot)
    return results, fit_calibration([input_from_result(r) for r in results], params, robot), robot


def test_a_camera_knocked_while_the_arm_dwells_is_found_and_each_segment_gated_with_its_pose(tmp_path, repo_params):
    import pandas as pd

    from pipeline.calibration.fit import load_calibration, write_calibration
    from pipeline.simulate import simulate_session
    from pipeline.simulate.motion import MotionConfig
    from pipeline.stages.gate import apply_calibration

    # an arm that does what its encoders say (the calibration's premise: with the default servo wiggle a 14 s
    # session's residuals carry each dwell's servo offset, which the knock would have to stand out from)
    base = SimConfig(
        duration_s=14.0,
        seed=31,
        width=320,
        height=240,
        camera_time_offset_s=0.03,
        tf_static_error_xyz=(0.004, 0, 0),
        motion=MotionConfig(wiggle_rad=0.0, ring_fraction=0.0, servo_lag_s=0.0),
        sag_rad_per_m=(0.0,) * 6,
    )
    at = _dwell_move_time(base)
    config = dataclasses.replace(base, camera_move_time_s=at, camera_move_xyz=(0.0015, -0.001, 0.0008))
    path = tmp_path / "bumped.mcap"
    sim = simulate_session(path, config)
    truth = pd.read_parquet(sim.truth)
    results, cal, robot = _fit(path, repo_params)
    assert cal.camera_moves is not None and len(cal.camera_moves.moves) == 1
    move = cal.camera_moves.moves[0]
    assert abs(move.time_s - at) < 0.1  # a sharp step: midway between the frames around it (measured 0.017 s)
    true_mm = 1000.0 * float(np.linalg.norm(config.camera_move_xyz))  # 2.0 mm
    assert abs(move.shift_mm - true_mm) < 0.2  # measured 1.96 mm
    # calibration.json keeps the segments; the gate takes each frame through its segment's pose
    cal = load_calibration(write_calibration(cal, tmp_path / "out"))
    assert cal.camera_moves is not None and len(cal.camera_moves.segments) == 2
    gated = pandas_of(apply_calibration(results[0], repo_params, robot, cal))
    applied = gated.summary.calibration_applied
    assert [s.index for s in applied.camera_segments] == [0, 1] and all(s.used for s in applied.camera_segments)
    assert applied.camera_moves[0].time_s == move.time_s
    pose_index = truth.set_index("frame_index")["camera_pose_index"]
    one_pose = pandas_of(apply_calibration(results[0], repo_params, robot, dataclasses.replace(cal, camera_moves=None)))
    rmse = {}
    for name, run in (("segments", gated), ("one pose", one_pose)):
        s = run.samples
        after = s["frame_index"].map(pose_index).to_numpy() == 1
        good = s["rmse"].notna().to_numpy() & (s["status"].isin(["accepted", "rmse_above_gate"])).to_numpy()
        rmse[name] = (float(np.median(s.loc[good & ~after, "rmse"])), float(np.median(s.loc[good & after, "rmse"])))
    # with its segment's pose a frame after the move fits the calibrated arm as well as one before it
    # (median RMSE measured 0.15 / 0.13 mm); through the one pose it sits off by the step (1.16 mm = 2 / sqrt 3)
    assert rmse["segments"][1] < 1e-3 and rmse["segments"][1] < 2.0 * rmse["segments"][0] + 2e-4
    assert rmse["one pose"][1] > 2.0 * rmse["segments"][1]


def test_a_fixed_camera_is_not_taken_for_a_moved_one(miscalibrated, repo_params):
    _, cal, _ = _fit(miscalibrated, repo_params)
    assert cal.camera_moves is None


def test_a_camera_move_the_gate_did_not_use_is_a_reason_and_one_it_used_is_not():
    from pipeline.io.summary import BatchSummary, CalibrationApplied, Camera, CameraSegmentApplied, RecordingSummary
    from pipeline.report.checks import SampleStats, qa_reasons
    from pipeline.report.qa import QaParams

    def summary(used: bool) -> BatchSummary:
        segments = tuple(CameraSegmentApplied(index=i, frames=400, used=used) for i in range(2))
        entry = RecordingSummary(
            path="a.mcap",
            ok=True,
            frames=1000,
            camera=Camera(source="calibrated" if used else "tf_static"),
            problems=(),
            calibration_applied=CalibrationApplied(camera_segments=segments),
        )
        return BatchSummary(armpipe_version="0", params={}, recordings={"a": entry}, problems=())

    stats = SampleStats(recordings=("a",), frames=1000, accepted=900)
    reasons = qa_reasons(summary(False), stats, QaParams())
    assert [r.message for r in reasons] == [
        "the camera moved during the batch but the gate took one camera pose: a"
    ] and reasons[0].advice == "set camera.source: calibrated (the calibration's per-segment poses)"
    assert qa_reasons(summary(True), stats, QaParams()) == []


def test_the_report_lists_the_moves_and_segments_of_calibration_json():
    from pipeline.report.model import _camera_moves

    pose = {"xyz": [0.0, 0.018, 0.435], "rpy": [0.0, 0.52, 0.0]}
    moves = CameraMoves(
        (CameraMove("a", 5, 5.55, 1.96, 3.59, 0.69, 1031.0, 40.0),),
        (CameraSegment(0, "a", 0, "a", 4, 122, pose), CameraSegment(1, "a", 5, "a", 9, 228, pose)),
        ("a",),
        (0.2, 0.26, 0.26),
        5,
    )
    text = repr(_camera_moves(moves.to_dict()))
    assert all(part in text for part in ("Camera moves", "5.55", "1.96", "3.59 / 0.690", "1031 > 40", "122", "228"))
    assert "a shift between dwells" in text  # how it was found (a calibration.json from before kinds: between)
    jump = dataclasses.replace(moves.moves[0], kind="motion", statistic=28.0, threshold=8.0)
    text = repr(_camera_moves(dataclasses.replace(moves, moves=(jump,)).to_dict()))
    assert "28 > 8" in text and "a jump while the arm moved" in text
    assert _camera_moves(None) == [] and _camera_moves({"moves": []}) == []


def test_wrong_detections_inside_dwells_are_not_taken_for_a_move(miscalibrated, repo_params):
    """5 % of the usable frames' LED moved 5-20 mm (as tests/test_calibrate_default.py does): single frames off
    their neighbours, which the step test leaves out."""
    from pipeline.geometry.transforms import apply_transform
    from pipeline.params import first_pass_params
    from pipeline.run.chain import process_batch
    from pipeline.stages.calibrate import fit_calibration, input_from_result
    from pipeline.stages.locate import CAMERA_COLUMNS

    robot = repo_params.load_robot()
    (result,) = pandas_of(process_batch([miscalibrated], first_pass_params(repo_params), robot))
    rng = np.random.default_rng(7)
    optical = np.array(result.led_optical_m, dtype=np.float64)
    usable = np.flatnonzero(np.isfinite(optical).all(axis=1))
    wrong = np.sort(rng.choice(usable, size=len(usable) // 20, replace=False))
    direction = rng.normal(size=(len(wrong), 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    optical[wrong] += direction * rng.uniform(0.005, 0.020, size=(len(wrong), 1))
    samples = result.samples.copy()
    o2w = np.asarray(result.summary.camera.optical2world, dtype=np.float64)
    samples.loc[wrong, list(CAMERA_COLUMNS)] = apply_transform(o2w, optical[wrong])
    result = dataclasses.replace(result, samples=samples, led_optical_m=optical)
    assert fit_calibration([input_from_result(result)], repo_params, robot).camera_moves is None


def _knocked_while_moving(tmp_path, xyz: tuple[float, float, float], at: float, clean: bool = False, seed: int = 101):
    """bench/camera_moves.py's session (20 s, default physics: the servos sit off their readings by a new
    wiggle at every dwell; ``clean``: an arm that does what its encoders say) knocked at ``at`` s, while the arm
    moves."""
    from pipeline.simulate import simulate_session
    from pipeline.simulate.motion import MotionConfig

    arm = {"motion": MotionConfig(wiggle_rad=0.0, ring_fraction=0.0, servo_lag_s=0.0), "sag_rad_per_m": (0.0,) * 6}
    config = SimConfig(
        **(arm if clean else {}),
        duration_s=20.0,
        seed=seed,
        width=320,
        height=240,
        camera_time_offset_s=0.030,
        tf_static_error_xyz=(0.004, -0.002, 0.003),
        camera_move_time_s=at,
        camera_move_xyz=xyz,
    )
    truth = plan_session(config).truth
    t = (truth["sense_stamp_ns"] - truth["sense_stamp_ns"].iloc[0]).to_numpy() * 1e-9
    kind = truth["segment_kind"].to_numpy()[np.argmin(np.abs(t - at))]
    assert kind != "dwell", kind  # the knock lands in a move
    path = tmp_path / "knocked.mcap"
    simulate_session(path, config)
    return path


def test_a_camera_knocked_while_the_arm_moves_is_found_at_its_time(tmp_path, repo_params):
    """A 5 mm knock in the middle of a move (bench/camera_moves.py --cases t5, seed 101: found at the frame,
    statistic 28-29 against the bar of 10, 14 with the arm held at nominal; fixed cameras reach 7.3 and 9.4 over 48
    batches). Between dwells the fitted arm absorbs it (the between-dwell test does not find it), but not the jump
    between two frames."""
    xyz = tuple(float(v) for v in np.array([0.36910812, -0.88309905, -0.2896468]) * 0.005)  # the bench's direction
    at = 8.315617
    _, cal, _ = _fit(_knocked_while_moving(tmp_path, xyz, at), repo_params)
    assert cal.camera_moves is not None and len(cal.camera_moves.moves) == 1
    move = cal.camera_moves.moves[0]
    assert move.kind == "motion" and move.threshold in (8.0, 10.0, 14.0) and move.statistic >= move.threshold
    assert abs(move.time_s - at) < 0.2  # measured 0.004 s (the midpoint of the two frames around it)
    assert abs(move.shift_mm - 5.0) < 1.0  # the jump the LED made at the LED's range, measured 5.3 mm
    assert len(cal.camera_moves.segments) == 2


def test_a_2_mm_knock_that_stands_out_of_the_batch_s_jumps_is_found(tmp_path, repo_params):
    """With an arm that does what its encoders say (bench/camera_moves.py --motion clean --cases t2, seed 102):
    the jump's statistic, 8.8, is under the bar of 10, but the jump is 2.95 times the batch's largest other one
    (fixed cameras: at most 1.98 over 48 batches), which passes at 8."""
    xyz = tuple(float(v) for v in np.array([-0.84715869, -0.42385286, 0.32042300]) * 0.002)
    at = 8.819776
    _, cal, _ = _fit(_knocked_while_moving(tmp_path, xyz, at, clean=True, seed=102), repo_params)
    assert cal.camera_moves is not None and len(cal.camera_moves.moves) == 1
    move = cal.camera_moves.moves[0]
    assert move.kind == "motion" and move.threshold == 8.0 and 8.0 <= move.statistic < 10.0
    assert abs(move.time_s - at) < 0.2 and abs(move.shift_mm - 2.0) < 0.5  # measured 0.004 s, 2.03 mm


def test_a_burst_of_wrong_detections_while_the_arm_moves_is_not_a_move(miscalibrated, repo_params, monkeypatch):
    """12 frames in a row during a move, their LED 6 mm off in one direction (the tracker on something else for
    0.4 s): a jump there and one back, which the motion test leaves alone; without the jump back it would not."""
    import pipeline.calibration.moves as moves
    from pipeline.geometry.transforms import apply_transform
    from pipeline.params import first_pass_params
    from pipeline.run.chain import process_batch
    from pipeline.stages.calibrate import fit_calibration, input_from_result
    from pipeline.stages.locate import CAMERA_COLUMNS

    robot = repo_params.load_robot()
    (result,) = pandas_of(process_batch([miscalibrated], first_pass_params(repo_params), robot))
    optical = np.array(result.led_optical_m, dtype=np.float64)
    world = np.asarray(result.samples[list(CAMERA_COLUMNS)], dtype=np.float64)
    speed = np.r_[0.0, np.linalg.norm(np.diff(world, axis=0), axis=1)]
    good = (result.samples["status"] == "accepted").to_numpy() & (speed > 0.001)  # moving, usable for the fit
    runs = np.convolve(good, np.ones(12, dtype=int), mode="valid") == 12
    start = int(np.flatnonzero(runs & (np.arange(len(runs)) > len(runs) // 3))[0])
    burst = np.arange(start, start + 12)
    optical[burst] += np.array([0.004, -0.003, 0.0035])
    samples = result.samples.copy()
    o2w = np.asarray(result.summary.camera.optical2world, dtype=np.float64)
    samples.loc[burst, list(CAMERA_COLUMNS)] = apply_transform(o2w, optical[burst])
    result = dataclasses.replace(result, samples=samples, led_optical_m=optical)
    inputs = [input_from_result(result)]
    assert fit_calibration(inputs, repo_params, robot).camera_moves is None
    monkeypatch.setattr(moves, "MOTION_RETURN_S", 0.0)  # the jump back not looked for
    found = fit_calibration(inputs, repo_params, robot).camera_moves
    assert found is not None and [m.kind for m in found.moves] == ["motion"]
