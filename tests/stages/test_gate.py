"""Stage gate: each frame's status follows the CONTRACT's precedence from its own columns, RMSE is the
CONTRACT's formula, and the statuses agree with the simulator's truth; after a calibration, a second light is
told from this arm's LED by where the calibrated FK through the calibrated camera puts it."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from frames import pandas_of

from pipeline.io.tables import load_schema
from pipeline.params import allow_rmse_m
from pipeline.stages.gate import gate_stage
from pipeline.stages.ingest import ingest_stage
from pipeline.stages.locate import locate_stage
from pipeline.stages.sync import sync_stage

ROOT = Path(__file__).resolve().parents[2]


def test_gate_statuses_follow_the_contract_and_the_truth(small_session, repo_params):
    p, robot = repo_params, repo_params.load_robot()
    ing = ingest_stage(small_session, p, robot)
    synced = pandas_of(sync_stage(ing, p.sync))
    located = pandas_of(locate_stage(ing, p.depth, p.camera, detect=p.detect))
    samples = pandas_of(gate_stage(ing, synced, located, robot, p.gate, p.camera.world_frame))
    assert list(samples.columns) == load_schema("samples").names and len(samples) == len(ing.frames)
    fk = samples[["end_effector_x", "end_effector_y", "end_effector_z"]].to_numpy()
    cam = samples[["depth_3D_x", "depth_3D_y", "depth_3D_z"]].to_numpy()
    rmse = np.sqrt(((fk - cam) ** 2).sum(axis=1) / 3)
    assert np.allclose(samples["rmse"], rmse, equal_nan=True, rtol=0, atol=1e-15)
    expected = np.select(
        [
            ~located.table["led_found"].to_numpy(bool),
            ~located.table["depth_ok"].to_numpy(bool),
            ~synced.table["joints_ok"].to_numpy(bool),
            cam[:, 0] > p.gate.x_range,
            ~(rmse <= allow_rmse_m(p.gate)),  # auto: 25 mm before a calibration exists
        ],
        ["led_not_found", "depth_invalid", "no_joint_state", "x_out_of_range", "rmse_above_gate"],
        "accepted",
    )
    assert (samples["status"].to_numpy() == expected).all()
    truth = pd.read_parquet(small_session.with_suffix(".truth.parquet"))
    m = samples.merge(truth, on="stamp_ns", suffixes=("", "_true"))
    clear = ~m["near_gate"].to_numpy(bool) if "near_gate" in m else np.ones(len(m), bool)
    agree = (m["status"] == m["expected_status"]).to_numpy()[clear]
    assert agree.mean() >= 0.98  # measured 1.0 on this session


# --- the other arm's LED against the calibrated references (stages.gate._calibrated_check) ---------------------
# Measured (bench/second_led.py --seeds 1 3 5 6 7 --duration 12, params.yaml; seeds 2 and 4 keep the nominal arm):
# the true LED's miss from where the calibrated FK through the calibrated camera puts it, accepted frames: p99.9
# 3.2-4.8 px per session (7.6 px pooled, seed 7's last second outside the calibrated support: up to 8.3 px); the
# second LED never nearer that place than 14.1 px. Seed 1: main accepts 303 of the 307 frames the truth makes
# usable (recall 0.987), this check 307 (4 frames the first pass had dropped recovered).
CLEAN_MAX_ERR_PX = 0.114  # the clean scene's largest accepted pixel error (seeds 1-7, 12 s; tests/vision/test_expected)


@pytest.fixture(scope="module")
def second_led_session(tmp_path_factory):
    """A 12 s session with the other arm's LED (seed 1, whose batch of one adopts the calibration), its truth, the
    first pass's result and the calibration (fitted and written as ``armpipe run`` does)."""
    from pipeline.calibration.fit import load_calibration
    from pipeline.params import first_pass_params, load_params
    from pipeline.run.chain import calibrate_and_apply, process_batch
    from pipeline.simulate import SimConfig, simulate_session

    tmp = tmp_path_factory.mktemp("second_led")
    rec = tmp / "second_1.mcap"
    sim = simulate_session(rec, SimConfig.from_cli_options(duration=12.0, seed=1, second_led=True))
    params = load_params(ROOT / "params.yaml")
    robot = params.load_robot()
    (first,) = process_batch([rec], first_pass_params(params), robot)
    (gated,) = calibrate_and_apply([first], params, robot, tmp / "out")
    first, gated = pandas_of(first), pandas_of(gated)
    return SimpleNamespace(
        rec=rec,
        truth=pd.read_parquet(sim.truth),
        params=params,
        robot=robot,
        first=first,
        gated=gated,
        calibration=load_calibration(tmp / "out"),
    )


def test_the_calibrated_check_never_accepts_the_other_led_and_recovers_the_frames_the_first_pass_dropped(
    second_led_session,
):
    s = second_led_session
    assert s.gated.summary.calibration_applied.arm == "calibrated"  # the check runs only with the calibration
    samples, truth = s.gated.samples, s.truth
    err = np.hypot(samples["led_u"] - truth["led_u"], samples["led_v"] - truth["led_v"]).to_numpy()
    to_other = np.hypot(samples["led_u"] - truth["second_led_u"], samples["led_v"] - truth["second_led_v"])
    accepted = (samples["status"] == "accepted").to_numpy()
    on_other = (err > 3.0) & (to_other.to_numpy() < err)
    assert not (accepted & on_other).any()
    assert err[accepted].max() <= 2 * CLEAN_MAX_ERR_PX  # measured 0.10 px
    usable = (truth["expected_status"] == "accepted").to_numpy()
    recall = accepted[usable].mean()
    assert recall >= 0.995 and usable[accepted].mean() >= 0.99, recall  # measured 1.000, 1.000 (main: 0.987)
    assert accepted.sum() >= 305  # measured 307; main (the first pass's check alone): 303
    first_dropped = (s.first.samples["status"] == "led_not_found").to_numpy()
    assert (accepted & first_dropped).sum() >= 2  # measured 4: frames the first pass had dropped, recovered
    # the first pass's other-arm drops say so (not "static_false_led", which is the static check's)
    first_detail = s.first.samples["status_detail"].to_numpy()
    n_first = s.first.summary.detection.second_light_ambiguous_frames + s.first.summary.detection.off_expected_frames
    assert (first_detail == "second_light").sum() == n_first > 0
    detection = s.gated.summary.detection
    assert detection.calibrated_checked_frames > 300  # measured 349
    assert detection.calibrated_recovered_frames >= 2 and detection.calibrated_ambiguous_frames == 0  # 4, 0
    assert detection.calibrated_off_expected_frames <= 5  # measured 0


def test_two_lights_or_none_where_the_calibrated_fk_puts_the_led_are_not_found_and_counted(second_led_session):
    """On 20 accepted frames the runner-up moved to 2 px from the chosen light (both where the LED must be:
    ambiguous), on 10 others the chosen light moved 30 px off with no runner-up (none there: off expected): those
    frames are led_not_found, counted and said in the problems; every other frame keeps its status."""
    from pipeline.stages.gate import apply_calibration

    s = second_led_session
    accepted = np.flatnonzero((s.gated.samples["status"] == "accepted").to_numpy())
    picked = accepted[::10][:30]
    two, none = picked[:20], picked[20:]
    cands = s.first.led_candidates.copy()
    u, v = s.gated.samples["led_u"].to_numpy(), s.gated.samples["led_v"].to_numpy()
    cands.loc[two, "cand_a_u"], cands.loc[two, "cand_a_v"] = u[two], v[two]
    cands.loc[two, "cand_b_u"], cands.loc[two, "cand_b_v"] = u[two] + 2.0, v[two]
    cands.loc[none, "cand_a_u"], cands.loc[none, "cand_a_v"] = u[none] + 30.0, v[none]
    cands.loc[none, ["cand_b_u", "cand_b_v"]] = np.nan
    result = dataclasses.replace(s.first, led_candidates=cands)
    gated = pandas_of(apply_calibration(result, s.params, s.robot, s.calibration))
    status = gated.samples["status"].to_numpy()
    assert (status[picked] == "led_not_found").all()
    assert (gated.samples["status_detail"].to_numpy()[picked] == "second_light").all()  # not a static false LED
    assert gated.samples.loc[picked, "led_u"].isna().all()
    others = np.setdiff1d(np.arange(len(status)), picked)
    assert (status[others] == s.gated.samples["status"].to_numpy()[others]).all()
    before = s.gated.summary.detection
    assert gated.summary.detection.calibrated_ambiguous_frames == before.calibrated_ambiguous_frames + 20
    assert gated.summary.detection.calibrated_off_expected_frames == before.calibrated_off_expected_frames + 10
    line = "frames led_not_found by where the calibrated FK through the calibrated camera puts this arm's LED"
    assert any(line in p and "20 with two lights within 10 px" in p for p in gated.summary.problems)


def test_without_a_second_light_the_calibrated_check_does_not_run(tmp_path, repo_params, monkeypatch):
    """The same seed without the other LED: locate keeps no candidates, the check is never called, the summary
    holds none of its counts (the bundled sample's samples.parquet is byte-identical to before it)."""
    import pipeline.stages.gate as gate_module
    from pipeline.params import first_pass_params
    from pipeline.run.chain import calibrate_and_apply, process_batch
    from pipeline.simulate import SimConfig, simulate_session

    rec = tmp_path / "clean_1.mcap"
    simulate_session(rec, SimConfig.from_cli_options(duration=12.0, seed=1))
    robot = repo_params.load_robot()
    (first,) = process_batch([rec], first_pass_params(repo_params), robot)
    assert first.led_candidates is None

    def never(*args, **kwargs):
        raise AssertionError("the calibrated check ran without a second light")

    monkeypatch.setattr(gate_module, "_calibrated_check", never)
    (gated,) = calibrate_and_apply([first], repo_params, robot, tmp_path / "out")
    assert gated.summary.calibration_applied.arm == "calibrated"
    assert not any(k.startswith("calibrated_") for k in gated.summary.detection.to_dict())


def test_the_dvc_gate_takes_the_same_lights_as_armpipe_run(second_led_session, tmp_path, monkeypatch):
    """The DVC stages (locate's table keeps both lights; gate reads them) give ``armpipe run``'s samples to the
    byte with a second light in view."""
    import shutil

    from pipeline.commands.calibrate import dvc_calibrate
    from pipeline.commands.gate import dvc_gate
    from pipeline.commands.ingest import dvc_ingest
    from pipeline.commands.locate import dvc_locate
    from pipeline.commands.sync import dvc_sync
    from pipeline.run.chain import run_batch

    s = second_led_session
    monkeypatch.chdir(tmp_path)
    (tmp_path / "rec").mkdir()
    shutil.copy2(s.rec, tmp_path / "rec" / s.rec.name)
    rec = Path("rec") / s.rec.name
    outcome = run_batch([rec], s.params, Path("run"), skip_train=True)
    data = Path("data")
    dvc_ingest([rec], s.params, data / "ingest")
    dvc_sync(data / "ingest", s.params, data / "sync")
    dvc_locate(data / "ingest", s.params, data / "locate")
    dvc_calibrate(data / "ingest", data / "sync", data / "locate", s.params, data)
    dvc_gate(data / "ingest", data / "sync", data / "locate", s.params, data / "gated.parquet", data / "calibration")
    gated = pd.read_parquet(data / "gated.parquet")
    run = pd.read_parquet(Path("run") / "samples.parquet")
    same = [c for c in run.columns if c not in ("trajectory_id", "split")]  # the split stage's
    assert gated[same].equals(run[same])
    assert outcome.summary.recording(s.rec.stem).detection.calibrated_recovered_frames >= 2


def test_on_a_hard_scene_the_other_led_is_never_accepted(tmp_path, repo_params):
    """A hard scene (SceneEffects.hard(), 320x240, JPEG q75) with the other arm's LED, seed 2: there the first
    pass's check and the gate left 7 accepted frames on the other LED (its two lights held the other LED and not
    this one, 5-8 px off); with the calibrated check none (bench/second_led.py --hard --seeds 2 --duration 12)."""
    from pipeline.params import first_pass_params
    from pipeline.run.chain import calibrate_and_apply, process_batch
    from pipeline.simulate import SceneEffects, SimConfig, simulate_session

    rec = tmp_path / "hard_second_2.mcap"  # the bench's name (the held-out trajectories follow the name)
    config = SimConfig.from_cli_options(
        duration=12.0, seed=2, width=320, height=240, color="jpeg", second_led=True, jpeg_quality=75,
        effects=SceneEffects.hard(),
    )  # fmt: skip
    sim = simulate_session(rec, config)
    robot = repo_params.load_robot()
    (first,) = process_batch([rec], first_pass_params(repo_params), robot)
    (gated,) = calibrate_and_apply([first], repo_params, robot, tmp_path / "out")
    assert gated.summary.calibration_applied.arm == "calibrated"
    samples, truth = pandas_of(gated.samples), pd.read_parquet(sim.truth)
    err = np.hypot(samples["led_u"] - truth["led_u"], samples["led_v"] - truth["led_v"]).to_numpy()
    to_other = np.hypot(samples["led_u"] - truth["second_led_u"], samples["led_v"] - truth["second_led_v"]).to_numpy()
    accepted = (samples["status"] == "accepted").to_numpy()
    assert not (accepted & (err > 3.0) & (to_other < err)).any()
    assert err[accepted].max() <= 3.0  # measured 1.40 px (the hard scene alone: up to 2.49 px)
    assert accepted.sum() >= 256  # measured 268; before the calibrated check 244
    assert gated.summary.detection.calibrated_off_expected_frames >= 18  # measured 37
