"""Stage calibrate: `armpipe run` with the calibration switches fits a calibration (camera clock 30 ms late,
/tf_static a few mm and half a degree off) and re-gates with it, against the simulator's truth.

Two sessions. ``clean_arm`` is an arm that does what its encoders report (a perturbed DH, no servo lag,
wiggle, ringing or gravity sag): the issue's premise, where the clock offset is what the data define, so the
estimate, the joints at the sense time and the statuses are held near the issue's targets. conftest's
``miscalibrated`` has the simulator's default physics: the encoders report the command, the arm follows it
4 ms late and sits off it by a per-dwell servo wiggle and gravity sag that no DH can model. The offset the LED
data define is then the clock offset plus that servo lag, and the wiggle and sag add a per-session error of
several ms on a 12 s session (bench/e2e_calibrate.py --motion default --factors measures both causes).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from frames import pandas_of

from pipeline.params import params_from_dict
from pipeline.run.chain import run_batch

ROOT = Path(__file__).resolve().parents[2]
TRUE_OFFSET_S = 0.030
SWITCHES = {"sync": {"camera_time_offset_s": "calibrated"}, "calibrate": {"enabled": True}}
# the earlier defaults, pinned (the calibrated references are the default now: tests/calibration/test_adopt.py)
NOMINAL = {"camera": {"source": "tf_static"}, "gate": {"model": "nominal", "allow_rmse": 0.025}}
PINNED_NOMINAL = {**NOMINAL, "sync": {"camera_time_offset_s": 0.0}}


def _config(**physics):
    from pipeline.simulate import SimConfig

    return SimConfig(
        duration_s=20.0,
        seed=11,
        width=320,
        height=240,
        camera_time_offset_s=TRUE_OFFSET_S,
        tf_static_error_xyz=(0.004, -0.002, 0.003),
        tf_static_error_rpy=(0.0, 0.0087, 0.0),
        **physics,
    )


def _clean_config():
    from pipeline.simulate.motion import MotionConfig

    return _config(sag_rad_per_m=(0.0,) * 6, motion=MotionConfig(wiggle_rad=0.0, ring_fraction=0.0, servo_lag_s=0.0))


@pytest.fixture(scope="module")
def clean_arm(tmp_path_factory):
    """20 s rendered, the camera 30 ms late and /tf_static off; the arm does what its encoders report."""
    from pipeline.simulate import simulate_session

    out = tmp_path_factory.mktemp("clean_arm") / "clean_arm.mcap"
    simulate_session(out, _clean_config())
    return out


@pytest.fixture(scope="module")
def clean_arm_run(clean_arm, tmp_path_factory):
    """``armpipe run`` with the offset calibrated (gate.model nominal, camera from /tf_static)."""
    out = tmp_path_factory.mktemp("clean_arm_run") / "out"
    outcome = run_batch([clean_arm], params_from_dict({**SWITCHES, **NOMINAL}, ROOT), out, skip_train=True)
    return outcome, json.loads((out / "calibration" / "calibration.json").read_text())


def test_offset_is_found_within_a_millisecond_when_the_arm_does_what_its_encoders_say(clean_arm, clean_arm_run):
    _, cal = clean_arm_run
    error_ms = abs(cal["camera_time_offset_s"][clean_arm.stem] - TRUE_OFFSET_S) * 1000.0
    # measured 0.33 ms here (seeds 12, 13 of this config: 0.25, 0.30 ms; 12 s sessions: 0.3-1.2 ms)
    assert error_ms < 0.7, error_ms


def test_the_pipeline_adds_no_time_bias_to_the_true_led(clean_arm, clean_arm_run, repo_params):
    """The same fit with the detected, deprojected LED replaced by the simulator's true LED (same frames,
    statuses, /tf_static pose and joints) gives the same offset: detection, depth pairing and stamps add no lag."""
    from pipeline.calibration.fit import calibrate, observations_from_samples
    from pipeline.geometry.transforms import apply_transform
    from pipeline.simulate.session import plan_session

    outcome, _ = clean_arm_run
    rec = clean_arm.stem
    plan = plan_session(_clean_config(), recording=rec)
    order = [plan.joint_names.index(name) for name in plan.robot.joint_names]
    streams = {rec: (plan.joint_stamp_ns, plan.joint_position[:, order])}
    pose = np.asarray(outcome.summary.recording(rec).camera.optical2world, dtype=np.float64)
    measured = observations_from_samples(outcome.samples, streams, pose, repo_params.split)[0]
    truth = plan.truth.set_index("stamp_ns").loc[measured.frame_stamp_ns]
    true_optical = apply_transform(plan.camera.world2optical, truth[["led_world_x", "led_world_y", "led_world_z"]])
    led = apply_transform(pose, true_optical)
    led[~np.isfinite(measured.led_world_m).all(axis=1)] = np.nan
    params = params_from_dict(SWITCHES, ROOT).calibrate
    a = calibrate([measured], plan.robot, params).camera_time_offset_s[rec]
    b = calibrate([dataclasses.replace(measured, led_world_m=led)], plan.robot, params).camera_time_offset_s[rec]
    # measured 0.34 ms here (the true LED has no depth noise); bench/e2e_calibrate.py --factors: 0.00-0.08 ms
    assert abs(a - b) * 1000.0 < 0.7, (a, b)
    # the detected LED does not lag the true one: pixel error regressed on the LED's image velocity
    m = pandas_of(outcome.samples).merge(plan.truth, on="stamp_ns", suffixes=("", "_true"))
    t = m["sense_stamp_ns"].to_numpy(np.int64) * 1e-9
    err = np.c_[m["led_u"] - m["led_u_true"], m["led_v"] - m["led_v_true"]].astype(np.float64)
    vel = np.c_[np.gradient(m["led_u_true"].to_numpy(float), t), np.gradient(m["led_v_true"].to_numpy(float), t)]
    ok = np.isfinite(err).all(axis=1)
    assert ok.sum() > 500 and np.abs(err[ok]).max() < 0.5
    lag_s = -float(np.sum(err[ok] * vel[ok]) / np.sum(vel[ok] ** 2))
    assert abs(lag_s) < 5e-5, lag_s  # measured 0.00-0.01 ms


def test_joints_and_statuses_match_the_truth_with_the_calibrated_offset(clean_arm, clean_arm_run):
    from frames import read_parquet

    from pipeline.io.tables import STATUSES

    outcome, _ = clean_arm_run
    truth = read_parquet(clean_arm.with_suffix(".truth.parquet"))
    encoder = [f"encoder_joint_{i}" for i in range(1, 7)]
    m = pandas_of(outcome.samples).merge(truth[["stamp_ns", "expected_status", "near_gate", *encoder]], on="stamp_ns")
    assert len(m) == len(truth)
    q = m[[f"joint_{i}" for i in range(1, 7)]].to_numpy(dtype=float)
    ok = np.isfinite(q).all(axis=1)
    p99 = np.percentile(np.abs(q[ok] - m[encoder].to_numpy(dtype=float)[ok]).max(axis=1), 99)
    assert p99 < 0.0016, p99  # measured 0.00079 rad (target 2e-3; 0.031-0.035 rad with the offset at 0)
    far = ~m["near_gate"].astype(bool)
    reasons = [s for s in STATUSES if ((m["expected_status"] == s) & far).any()]
    assert {"accepted", "no_joint_state", "led_not_found", "depth_invalid"} <= set(reasons)
    for status in reasons:
        expected = (m["expected_status"] == status) & far
        recall = float((m["status"][expected] == status).mean())
        assert recall >= 0.99, (status, recall)  # measured 1.000 each (target 0.99)
    accepted = (m["status"] == "accepted") & far
    assert float((m["expected_status"][accepted] == "accepted").mean()) >= 0.99  # measured 1.000


def test_run_with_calibration_switches_fits_and_applies_a_calibration(miscalibrated, tmp_path):
    from pipeline.simulate.motion import MotionConfig

    params = params_from_dict(PINNED_NOMINAL, ROOT)
    p = params_from_dict({"camera": {"source": "calibrated"}, **SWITCHES}, ROOT)
    outcome = run_batch([miscalibrated], p, tmp_path / "out", skip_train=True)
    cal = json.loads((tmp_path / "out" / "calibration" / "calibration.json").read_text())
    offset = cal["camera_time_offset_s"][miscalibrated.stem]
    # The simulator's default physics: the arm follows the reported joints 4 ms late (servo lag the encoders do
    # not see), so the delay the LED data define is the clock offset plus that lag; its servo wiggle and sag add
    # a per-session error (12 s sessions: std about 9 ms over seeds, bench/e2e_calibrate.py --factors).
    # Measured 37.98 ms on this session, 3.98 ms from clock + lag (the same session under another file name holds
    # out other trajectories and gives 35.45 ms: that is how loosely such a session pins it); asserted at 2x.
    seen_delay = TRUE_OFFSET_S + MotionConfig().servo_lag_s
    assert abs(offset - seen_delay) < 0.008, offset
    rec = outcome.summary.recording(miscalibrated.stem)
    assert rec.camera.source == "calibrated"
    assert rec.calibration_applied.camera_time_offset_s == pytest.approx(offset)
    nominal = run_batch([miscalibrated], params, tmp_path / "nominal", skip_train=True)
    base = nominal.summary.recording(miscalibrated.stem).rmse_accepted_mm.median
    assert rec.rmse_accepted_mm.median < base, (rec.rmse_accepted_mm, base)
    assert (tmp_path / "out" / "calibration" / "robot.yaml").is_file()


def test_the_dvc_stages_calibrate_and_gate_as_armpipe_run_does(miscalibrated, tmp_path, monkeypatch):
    """calibrate fits from ingest, sync and locate alone and gate applies it: the same calibration.json, samples
    and qa/summary.json as ``armpipe run`` with every calibration switch on."""
    import shutil

    from pipeline.commands.calibrate import dvc_calibrate
    from pipeline.commands.gate import dvc_gate
    from pipeline.commands.ingest import dvc_ingest
    from pipeline.commands.locate import dvc_locate
    from pipeline.commands.report import dvc_report
    from pipeline.commands.split import dvc_split
    from pipeline.commands.sync import dvc_sync

    monkeypatch.chdir(tmp_path)
    (tmp_path / "rec").mkdir()
    shutil.copy2(miscalibrated, tmp_path / "rec" / miscalibrated.name)
    rec = Path("rec") / miscalibrated.name  # relative, as both paths record it
    p = params_from_dict({"camera": {"source": "calibrated"}, "gate": {"model": "calibrated"}, **SWITCHES}, ROOT)
    run_batch([rec], p, Path("run"), skip_train=True)

    data = Path("data")
    dvc_ingest([rec], p, data / "ingest")
    dvc_sync(data / "ingest", p, data / "sync")
    dvc_locate(data / "ingest", p, data / "locate")
    dvc_calibrate(data / "ingest", data / "sync", data / "locate", p, data)
    dvc_gate(data / "ingest", data / "sync", data / "locate", p, data / "gated.parquet", data / "calibration")
    dvc_split(data / "gated.parquet", p, data)
    dvc_report(data, p, Path("qa"), None)

    # the fit's time is logged, not written: calibration.json is byte-identical too
    for name in ("calibration/calibration.json", "calibration/robot.yaml", "samples.parquet", "splits/train.parquet"):
        assert (data / name).read_bytes() == (Path("run") / name).read_bytes(), name
    for name in ("summary.json", "report.html"):
        assert (Path("qa") / name).read_bytes() == (Path("run/qa") / name).read_bytes(), name
    entry = json.loads(Path("qa/summary.json").read_text())["recordings"][miscalibrated.stem]
    assert entry["calibration_applied"]["gate_model"] == "calibrated" and entry["camera"]["source"] == "calibrated"
