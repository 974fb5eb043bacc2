"""Issue 23 (1, 2, 7): the calibrated references are the default, with ``gate.allow_rmse: auto``; a batch that
cannot support a calibration falls back to nominal and says why; pinned switches keep the old behaviour.

Measured figures are in the comments (bench/e2e_calibrate.py --sample prints the sample's); the asserts hold
about twice them against the simulator's truth.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from frames import pandas_of, read_parquet

from pipeline.calibration.adopt import AUTO_GATE_FLOOR_M, auto_gate, rejection
from pipeline.gate.checks import NEIGHBOUR_FLOOR_M
from pipeline.params import NOMINAL_ALLOW_RMSE_M, GateParams, allow_rmse_m, params_from_dict
from pipeline.run.chain import run_batch

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "recordings" / "lab_session_demo.mcap"
# the CONTRACT's params keys without gate.allow_rmse (a file that pins 0.025 gets the tighter of it and auto)
CONTRACT_ONLY = {
    "robot": "robots/hex7bot_left.yaml",
    "topics": {
        "joint_states": "/left_arm/joint_states",
        "color": "/camera/color/image_raw",
        "depth": "/camera/aligned_depth_to_color/image_raw",
        "camera_info": "/camera/color/camera_info",
        "deprojected": "/camera/deprojection_position",
    },
    "camera": {"world_to_camera_link": {"xyz": [0.0, 0.018, 0.435], "rpy": [0.0, 0.0, 0.0]}},
    "sync": {"max_joint_gap_s": 0.1},
    "gate": {"x_range": 1.0},
    "split": {"fractions": {"train": 0.8, "val": 0.1, "test": 0.1}, "seed": 42},
}
PINNED_NOMINAL = {
    "camera": {"source": "tf_static"},
    "sync": {"camera_time_offset_s": 0.0},
    "gate": {"model": "nominal", "allow_rmse": 0.025},
}
USABLE = ("accepted", "rmse_above_gate")  # truth: LED, depth and joints right (the nominal gate aside)


def _distance_mm(samples: pd.DataFrame) -> np.ndarray:
    fk = samples[["end_effector_x", "end_effector_y", "end_effector_z"]].to_numpy(float)
    cam = samples[["depth_3D_x", "depth_3D_y", "depth_3D_z"]].to_numpy(float)
    return np.linalg.norm(fk - cam, axis=1) * 1000.0


@pytest.fixture(scope="module")
def sample_run(repo_params, tmp_path_factory):
    out = tmp_path_factory.mktemp("sample_default") / "out"
    outcome = pandas_of(run_batch([SAMPLE], repo_params, out, skip_train=True))
    return outcome, out


def test_the_sample_with_the_projects_params_accepts_every_usable_frame(sample_run):
    outcome, out = sample_run
    truth = read_parquet(SAMPLE.with_name("lab_session_demo.truth.parquet"))
    m = outcome.samples.merge(truth[["stamp_ns", "expected_status"]], on="stamp_ns")
    usable = m["expected_status"].isin(USABLE)
    accepted = m["status"] == "accepted"
    assert int(usable.sum()) == 391 and (accepted == usable).all()  # measured 391 of 450 (280 with nominal)
    rmse_mm = m.loc[accepted, "rmse"].to_numpy(float) * 1000.0
    assert np.median(rmse_mm) < 0.4, np.median(rmse_mm)  # measured 0.18 mm (target 1 mm; 19 mm nominal)
    labels_mm = np.median(_distance_mm(m[accepted]))
    assert labels_mm < 0.6, labels_mm  # measured 0.31 mm: labels (calibrated FK) against the camera's LED
    cal = json.loads((out / "qa" / "summary.json").read_text())["calibration"]
    assert cal["status"] == "calibrated" and cal["fallbacks"] == [] and cal["fit_to_train"]["ok"]
    # the auto gate: 5 robust sigma of the held-out residuals (measured 1.97 mm): below a 5 mm error's 2.89 mm
    assert AUTO_GATE_FLOOR_M <= cal["gate"]["allow_rmse_m"] < 0.005 / np.sqrt(3.0)
    assert set(cal["holdout_before"]["per_axis_mm"]) == {"x", "y", "z"}
    assert cal["holdout_after"]["distance_median_mm"] < 1.0  # measured 0.51 mm (32 mm before)
    assert "lab_session_demo" in cal["camera_time_offset_s"]
    about = json.loads((out / "calibration" / "calibration.json").read_text())["about"]  # the file explains itself
    assert "xyz metres, rpy radians" in about and "camera_time_offset_s per recording stem in seconds" in about
    assert "kind (dwell" in about and "/tf_static places the camera elsewhere" in about
    html = (out / "qa" / "report.html").read_text(encoding="utf-8")
    assert "Used by this run: calibrated" in html
    # the neighbour check ran and took no good frame (measured: good frames at most 0.77 mm off their neighbours)
    applied = outcome.summary.recordings["lab_session_demo"].calibration_applied
    assert applied.neighbour_allow_rmse_m == NEIGHBOUR_FLOOR_M and applied.off_neighbours_frames == 0
    assert "Neighbour check: residuals off their neighbours&#39; by more than 1.50 mm RMSE" in html


def test_pinned_switches_keep_the_nominal_behaviour(repo_params, tmp_path):
    """A params file pinning tf_static, offset 0, the nominal model and 0.025: the CONTRACT's statuses exactly."""
    outcome = pandas_of(run_batch([SAMPLE], params_from_dict(PINNED_NOMINAL, ROOT), tmp_path / "out", skip_train=True))
    counts = outcome.samples["status"].value_counts().to_dict()
    # main's params.yaml before this change gave these (its samples.parquet byte for byte, measured)
    assert counts == {
        "accepted": 280,
        "rmse_above_gate": 111,
        "depth_invalid": 27,
        "led_not_found": 18,
        "no_joint_state": 14,
    }
    assert outcome.summary.calibration is None and not (tmp_path / "out" / "calibration").exists()


def _perturbed_session(path: Path, servo_wiggle: bool = False) -> Path:
    """``servo_wiggle``: the simulator's default physics (servos off their readings by a different amount at
    each dwell, 4 ms lag, ringing, gravity sag), which no DH describes; else an arm that does what its encoders
    say (its DH perturbed: arm_errors)."""
    from pipeline.simulate import SimConfig, simulate_session
    from pipeline.simulate.motion import MotionConfig

    clean = {
        "sag_rad_per_m": (0.0,) * 6,
        "motion": MotionConfig(wiggle_rad=0.0, ring_fraction=0.0, servo_lag_s=0.0),
    }
    config = SimConfig(
        duration_s=20.0,
        seed=23,
        width=320,
        height=240,
        camera_time_offset_s=0.030,
        tf_static_error_xyz=(0.004, -0.002, 0.003),
        tf_static_error_rpy=(0.0, 0.0087, 0.0),
        **({} if servo_wiggle else clean),
    )
    simulate_session(path, config)
    return path


@pytest.mark.parametrize(
    ("allow_rmse", "servo_wiggle"),
    [(None, False), (0.025, False), (None, True)],
    ids=["no-allow_rmse", "contract-0.025", "servo-wiggle"],
)
def test_contract_only_params_accept_exactly_the_right_frames_and_no_wrong_detection(
    tmp_path, allow_rmse, servo_wiggle
):
    """Perturbed arm, /tf_static a few mm off, a 30 ms clock; wrong detections 5-20 mm off injected into the
    first pass: precision and recall of `accepted` against the truth, and no wrong detection accepted, whether
    the file leaves allow_rmse out or copies the CONTRACT's 0.025 (a ceiling against the calibrated arm), and
    with servos that sit off their readings at each dwell (the gate widens; the neighbour check catches them)."""
    from pipeline.geometry.transforms import apply_transform
    from pipeline.params import first_pass_params
    from pipeline.run.chain import calibrate_and_apply, process_batch
    from pipeline.stages.batch import combine
    from pipeline.stages.locate import CAMERA_COLUMNS

    rec = _perturbed_session(tmp_path / "perturbed.mcap", servo_wiggle)
    contract = (
        CONTRACT_ONLY if allow_rmse is None else {**CONTRACT_ONLY, "gate": {"x_range": 1.0, "allow_rmse": allow_rmse}}
    )
    params = params_from_dict(contract, ROOT)
    robot = params.load_robot()
    (result,) = pandas_of(process_batch([rec], first_pass_params(params), robot))
    truth = read_parquet(rec.with_suffix(".truth.parquet"))
    assert (result.samples["stamp_ns"].to_numpy() == truth["stamp_ns"].to_numpy()).all()
    # wrong detections: the measured LED moved 5-20 mm in a random direction on 5 % of the usable frames
    rng = np.random.default_rng(7)
    usable = np.flatnonzero(truth["expected_status"].isin(USABLE).to_numpy())
    wrong = np.sort(rng.choice(usable, size=len(usable) // 20, replace=False))
    direction = rng.normal(size=(len(wrong), 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    shift = direction * rng.uniform(0.005, 0.020, size=(len(wrong), 1))
    optical = np.array(result.led_optical_m, dtype=np.float64)
    optical[wrong] += shift
    o2w = np.asarray(result.summary.camera.optical2world, dtype=np.float64)
    samples = result.samples.copy()
    samples.loc[wrong, list(CAMERA_COLUMNS)] = apply_transform(o2w, optical[wrong])
    result = dataclasses.replace(result, samples=samples, led_optical_m=optical)

    (gated,) = pandas_of(calibrate_and_apply([result], params, robot, tmp_path / "out"))
    status = gated.samples["status"].to_numpy()
    right = truth["expected_status"].isin(USABLE).to_numpy().copy()
    right[wrong] = False
    accepted = status == "accepted"
    precision = float(right[accepted].mean())
    recall = float(accepted[right].mean())
    # measured 1.000 / 1.000 (493 accepted); servo wiggle (calibrated since the overfit rule and the gate's p95 term,
    # gate 13.1 mm; 25 mm at nominal before): 0.998 / 0.996 on the session without the injected ones
    assert precision >= 0.99 and recall >= 0.99, (precision, recall)
    assert not accepted[wrong].any()  # none of the wrong detections (5-20 mm) passes the auto gate
    assert (status[wrong] == "rmse_above_gate").all()
    if servo_wiggle:  # the gate alone is wide here: it is the neighbour check that rejects them
        applied = gated.summary.calibration_applied
        assert applied.gate_allow_rmse_m > 0.005 and applied.neighbour_allow_rmse_m < 0.003, applied
        detail = gated.samples["status_detail"].to_numpy()
        assert (detail[wrong] == "off_neighbours").sum() >= len(wrong) // 2
        assert applied.off_neighbours_frames == int((detail == "off_neighbours").sum())
        unchecked = params_from_dict({**contract, "gate": {"x_range": 1.0, "neighbour_check": False}}, ROOT)
        (without,) = pandas_of(calibrate_and_apply([result], unchecked, robot, tmp_path / "unchecked"))
        assert (without.samples["status"].to_numpy()[wrong] == "accepted").sum() >= len(wrong) // 2
        assert without.summary.calibration_applied.neighbour_allow_rmse_m is None
        return
    outcome = combine([gated], params)
    from pipeline.calibration.adopt import add_summary

    cal = add_summary(outcome.summary, tmp_path / "out" / "calibration", params).calibration
    assert cal["status"] == "calibrated", cal["line"]
    # the summary, the console line and the gate agree on the threshold used (the residuals' bound, not 25 mm)
    used = gated.summary.calibration_applied.gate_allow_rmse_m
    assert used < 0.005 and cal["gate"]["allow_rmse_m"] == used and f"gate {used * 1000:.2f} mm" in cal["line"]
    offset = cal["camera_time_offset_s"][rec.stem]
    assert abs(offset - 0.030) < 0.0005, offset  # measured +0.16 ms (bench --wrong, 3 seeds: +0.14, +0.09, -0.30)


def test_a_tiny_session_falls_back_to_nominal_and_says_why(small_session, tmp_path):
    """3 s, the LED nearly still: the run does not fail; the samples are the pinned-nominal run's."""
    outcome = pandas_of(run_batch([small_session], params_from_dict({}, ROOT), tmp_path / "auto", skip_train=True))
    cal = outcome.summary.calibration
    assert cal["status"] == "nominal" and cal["arm"] == "nominal" and cal["camera"] == "nominal"
    assert cal["fallbacks"] and all(":" in line for line in cal["fallbacks"])
    assert cal["gate"]["allow_rmse_m"] == NOMINAL_ALLOW_RMSE_M and not cal["fit_to_train"]["ok"]
    assert cal["line"].startswith("calibration: nominal;")
    summary = json.loads((tmp_path / "auto" / "qa" / "summary.json").read_text())
    assert summary["calibration"]["fallbacks"] == cal["fallbacks"]
    html = (tmp_path / "auto" / "qa" / "report.html").read_text(encoding="utf-8")
    assert "calibration: " + cal["fallbacks"][0].split(":")[0] in html  # a verdict reason
    pinned = pandas_of(
        run_batch([small_session], params_from_dict(PINNED_NOMINAL, ROOT), tmp_path / "nominal", skip_train=True)
    )
    cols = ["stamp_ns", "status", "rmse", "end_effector_x", "depth_3D_x", "joint_1"]
    pd.testing.assert_frame_equal(outcome.samples[cols], pinned.samples[cols])


def test_rejection_rules():
    good = {
        "holdout": {
            "before": {"frames": 50, "distance_mm": {"median": 30.0}},
            "after": {"frames": 50, "distance_mm": {"median": 0.5}},
        },
        "fitted": {"after": {"frames": 300, "distance_mm": {"median": 0.3}}},
        "observability": {"condition_number_fitted": 3000.0},
    }
    assert rejection(good) is None
    few = json.loads(json.dumps(good))
    few["holdout"]["after"]["frames"] = 5
    assert "held-out frames" in rejection(few)
    ill = json.loads(json.dumps(good))
    ill["observability"]["condition_number_fitted"] = 1e9
    assert "ill-conditioned" in rejection(ill)
    overfit = json.loads(json.dumps(good))
    overfit["holdout"]["after"]["distance_mm"]["median"] = 16.0  # misses held-out frames; barely beats nominal's 30
    assert "does not generalise" in rejection(overfit)
    # the same gap, but a sixth of nominal's held-out error: used (servos off their readings, default physics)
    overfit["holdout"]["after"]["distance_mm"]["median"] = 5.0
    assert rejection(overfit) is None
    worse = json.loads(json.dumps(good))
    worse["holdout"]["before"]["distance_mm"]["median"] = 0.4
    assert "no better than nominal" in rejection(worse)


def test_auto_gate_rule_and_numbers_still_work():
    hold = {"holdout": {"after": {"robust_sigma_mm": 0.4}}}
    assert auto_gate(hold, True)["allow_rmse_m"] == pytest.approx(0.002)
    assert auto_gate({"holdout": {"after": {"robust_sigma_mm": 0.01}}}, True)["allow_rmse_m"] == AUTO_GATE_FLOOR_M
    assert auto_gate({"holdout": {"after": {"robust_sigma_mm": 40.0}}}, True)["allow_rmse_m"] == NOMINAL_ALLOW_RMSE_M
    assert auto_gate(hold, False)["allow_rmse_m"] == NOMINAL_ALLOW_RMSE_M
    # a dwell where the servo sat off its reading: good frames 5-6 mm off the model, in the fitted frames' tail
    tail = {"holdout": {"after": {"robust_sigma_mm": 0.4, "gate_rmse_local_mm": {"p95": 1.1}}}}
    tail["fitted"] = {"after": {"gate_rmse_local_mm": {"p95": 3.0}}}
    assert auto_gate(tail, True)["allow_rmse_m"] == pytest.approx(0.0078)
    tail["fitted"]["after"]["gate_rmse_local_mm"]["p95"] = 0.5  # the held-out tail alone: 2.6 x 1.1 mm
    assert auto_gate(tail, True)["allow_rmse_m"] == pytest.approx(0.00286)
    # against the calibrated arm a number is a ceiling (the CONTRACT's 0.025 does not pass a detection 2 cm off)
    assert allow_rmse_m(GateParams(allow_rmse=0.01), 0.002) == 0.002
    assert allow_rmse_m(GateParams(allow_rmse=0.001), 0.002) == 0.001
    assert allow_rmse_m(GateParams(allow_rmse=0.01, bound_by_residuals=False), 0.002) == 0.01
    assert allow_rmse_m(GateParams(allow_rmse=0.01)) == 0.01  # the nominal arm: no bound, the number as given
    assert allow_rmse_m(GateParams(allow_rmse="auto"), 0.002) == 0.002
    assert allow_rmse_m(GateParams(allow_rmse="auto")) == NOMINAL_ALLOW_RMSE_M


def test_a_batch_with_no_usable_frame_is_a_reason_not_a_crash(small_session, tmp_path):
    """No frame with an LED, depth and joints (all led_not_found here): nothing can be estimated."""
    from pipeline.params import first_pass_params
    from pipeline.run.chain import calibrate_and_apply, process_batch

    params = params_from_dict({}, ROOT)
    robot = params.load_robot()
    (result,) = pandas_of(process_batch([small_session], first_pass_params(params), robot))
    samples = result.samples.assign(status="led_not_found")
    result = dataclasses.replace(result, samples=samples)
    (gated,) = pandas_of(calibrate_and_apply([result], params, robot, tmp_path / "out"))
    cal = json.loads((tmp_path / "out" / "calibration" / "calibration.json").read_text())
    assert cal["adopted"]["status"] == "nominal"
    (line,) = cal["adopted"]["fallbacks"]
    assert line.startswith("calibration not estimated (calibration needs at least 20 usable frames"), line
    assert gated.summary.calibration_applied.gate_allow_rmse_m == NOMINAL_ALLOW_RMSE_M


def test_fk_labels_are_trained_and_scored_with_the_runs_arm(sample_run, repo_params):
    """train.label_source fk with gate.model calibrated: synthetic rows, ik.onnx's refinement and evaluate use
    the arm the samples' labels are FK of (calibration/robot.yaml beside the splits), not the nominal file."""
    from pipeline.geometry.kinematics import forward_pose
    from pipeline.learning.train import label_robot

    outcome, out = sample_run
    nominal = repo_params.load_robot()
    robot = label_robot(repo_params.train, repo_params, out / "splits", nominal)
    assert robot.source == "calibration/robot.yaml"  # the model card names it as the run writes it
    accepted = outcome.samples[outcome.samples["status"] == "accepted"]
    q = accepted[[f"joint_{i}" for i in range(1, 7)]].to_numpy(float)
    labels = accepted[["end_effector_x", "end_effector_y", "end_effector_z"]].to_numpy(float)
    assert np.abs(forward_pose(robot, q)[:, :3] - labels).max() < 1e-9
    assert np.median(np.linalg.norm(forward_pose(nominal, q)[:, :3] - labels, axis=1)) > 0.01  # nominal: cm off
    pinned = params_from_dict(PINNED_NOMINAL, ROOT)
    assert label_robot(pinned.train, pinned, out / "splits", nominal) is nominal


def test_detections_that_do_not_follow_the_arm_are_not_calibrated_on(miscalibrated, repo_params) -> None:
    """A static light taken for the LED in every frame (tests/foreign_scenes.py's LED-off session: a cup's glint):
    fitted, the arm shrank its upper arm and forearm until FK stayed on the glint and every frame was accepted. The
    detected LED's spread against the nominal FK's says it first (1.02-1.23 on the simulator's sessions)."""
    from pipeline.calibration.adopt import static_detections
    from pipeline.params import first_pass_params
    from pipeline.run.chain import process_batch
    from pipeline.stages.calibrate import fit_calibration, input_from_result
    from pipeline.stages.locate import CAMERA_COLUMNS

    assert static_detections((0.047, 0.045)) is None and static_detections(None) is None
    assert static_detections((0.003, 0.045)) == (
        "calibration not used: the detections do not follow the arm (the LED they found spans 3 mm where the "
        "arm's FK spans 45 mm); check them in qa/report.html (a static light taken for the LED?)"
    )
    robot = repo_params.load_robot()
    (result,) = pandas_of(process_batch([miscalibrated], first_pass_params(repo_params), robot))
    moving = fit_calibration([input_from_result(result)], repo_params, robot)
    assert moving.adopted["status"] == "calibrated"
    samples = result.samples.copy()
    found = samples[list(CAMERA_COLUMNS)].notna().all(axis=1)
    rng = np.random.default_rng(3)
    samples.loc[found, list(CAMERA_COLUMNS)] = np.array([0.25, 0.05, 0.1]) + rng.normal(0, 0.0005, (found.sum(), 3))
    static = fit_calibration([input_from_result(dataclasses.replace(result, samples=samples))], repo_params, robot)
    assert static.adopted["status"] == "nominal"
    assert any("do not follow the arm" in line for line in static.adopted["fallbacks"])
