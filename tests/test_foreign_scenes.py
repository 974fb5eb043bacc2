"""The detector and the whole command on recordings drawn by an independent renderer (tests/foreign_scenes.py:
a lit room, a red cup with a specular streak, a white arm, JPEG, Bayer noise, depth holes ...), at 424x240 and
4 s (the LED-off session 6 s) so the file runs in about 25 s of CPU; bench/bench_foreign_scenes.py measures the
full-size scenes.

Measured on these same scenes (figures in the comments and MEASURED): the asserts hold about twice them.
Before this file the detector found the LED in about a third of the lit-room frames (the contrast test), lost
it behind a cup's specular streak (the streak filled the candidate slots and passed as two LEDs), and a batch
whose only light was the cup's glint was "calibrated" into an arm that stayed put with it.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from foreign_scenes import (
    ROBOT_FILE,
    SCENES,
    ForeignScene,
    Renderer,
    at_test_size,
    contract_params,
    load_robot,
    plan_motion,
    score,
    write_scene,
)

from pipeline.params import DetectParams
from pipeline.vision.detect import detect_led

REPO = Path(__file__).resolve().parents[1]
# one batch through `armpipe run` as a process: raw colour topic, mcap (joint gap) / rosbag2 sqlite3 (no
# /tf_static) / ROS 1 bag (white arm)
BATCH = ("d435_848_rgb8", "d435_424_sqlite", "d435_640_white_arm_bag")


def _armpipe_run(recordings: Path, params: Path, out: Path) -> None:
    command = [sys.executable, "-m", "pipeline", "run", str(recordings), "--params", str(params)]
    done = subprocess.run(
        [*command, "--out", str(out), "--skip-train"],
        cwd=REPO,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin", "HOME": str(out.parent)},
        check=False,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.fixture(scope="module")
def batch(tmp_path_factory) -> dict[str, dict]:
    """The BATCH scenes written into one folder and run together, scored per recording."""
    folder = tmp_path_factory.mktemp("foreign")
    recordings = folder / "recordings"
    recordings.mkdir()
    robot = load_robot(ROBOT_FILE)
    truths = {}
    for name in BATCH:
        path, truth = write_scene(at_test_size(name), recordings, robot)
        truths[path.name.split(".")[0]] = (at_test_size(name), truth)
    params = contract_params(at_test_size(BATCH[0]), folder)  # one rig: the same camera pose and topics
    _armpipe_run(recordings, params, folder / "out")
    samples = pd.read_parquet(folder / "out" / "samples.parquet")
    return {
        name: {**score(scene, samples[samples["recording"] == name], truth), "truth": truth}
        for name, (scene, truth) in truths.items()
    }


def _one(tmp_path: Path, scene: ForeignScene) -> tuple[dict, pd.DataFrame]:
    """One scene through the in-process batch chain (what `armpipe run` runs), scored."""
    from pipeline.params import load_params
    from pipeline.run.chain import run_batch

    path, truth = write_scene(scene, tmp_path)
    params = load_params(contract_params(scene, tmp_path))
    run_batch([path], params, tmp_path / "out", skip_train=True)
    samples = pd.read_parquet(tmp_path / "out" / "samples.parquet")
    return score(scene, samples, truth), samples


def test_the_scenes_hold_every_effect(batch: dict[str, dict]) -> None:
    truths = pd.concat([b["truth"] for b in batch.values()])
    assert (~truths["in_view"]).sum() >= 5  # the LED out of view
    assert (truths["occluded_fraction"] > 0.5).sum() >= 3  # hidden behind a link
    assert (~truths["depth_frame"]).sum() >= 2  # depth frames missing
    assert (truths["joint_gap_true_s"] > 0.1).sum() >= 5  # a joint_states gap
    assert truths["arm_glint"].sum() >= 20  # glints on the links
    assert truths["expected_accepted"].mean() >= 0.4


# measured (this batch, at 424x240, 4 s): precision, recall, LED px p95, px max, optical-frame mm p95. No accepted
# frame was off the LED. The 848 scene's misses of precision are frames with more than half the LED's white core
# behind a link, accepted (docs/method.md, foreign scenes: not flagged, ~1 px off).
MEASURED = {
    "d435_848_rgb8": (0.953, 0.911, 0.51, 0.79, 1.93),
    "d435_424_sqlite": (1.0, 1.0, 0.29, 0.38, 0.91),
    "d435_640_white_arm_bag": (1.0, 0.983, 0.44, 0.63, 1.55),
}


@pytest.mark.parametrize("name", BATCH)
def test_the_command_accepts_the_led_frames_and_only_them(batch: dict[str, dict], name: str) -> None:
    figures, (precision, recall, *_) = batch[name], MEASURED[name]
    assert figures["expected"] >= 40
    assert figures["precision"] >= 1.0 - 2.0 * (1.0 - precision) - 0.03, figures
    assert figures["recall"] >= 1.0 - 2.0 * (1.0 - recall) - 0.03, figures
    assert figures["off_led"] == 0, figures


@pytest.mark.parametrize("name", BATCH)
def test_accepted_leds_are_sub_pixel_and_millimetre(batch: dict[str, dict], name: str) -> None:
    figures, (*_, px_p95, px_max, mm_p95) = batch[name], MEASURED[name]
    assert figures["px_p95"] <= 2.0 * px_p95, figures
    assert figures["px_max"] <= 2.0 * px_max, figures
    assert figures["cam_mm_p95"] <= 2.0 * mm_p95, figures


def test_a_jpeg_session_in_a_brighter_room_is_read_and_found(tmp_path: Path) -> None:
    """CompressedImage ('rgb8; jpeg compressed bgr8') on /camera/color/image_raw/compressed, room 1.3x brighter.
    Measured: precision 1.0, recall 0.90 (JPEG's chroma subsampling dims a small white core: the
    lit-background contrast test fails by a few levels), px p95 0.21."""
    figures, _ = _one(tmp_path, at_test_size("d435_640_jpeg"))
    assert figures["expected"] >= 30
    assert figures["precision"] >= 0.98 and figures["recall"] >= 0.77, figures
    assert figures["off_led"] == 0 and figures["px_p95"] <= 0.45, figures


def test_a_session_with_the_led_off_accepts_nothing(tmp_path: Path) -> None:
    """Only the cup's glint and the links' glints are lit. Before: the glint was taken for the LED in every
    frame, the calibration shrank the arm until FK stayed on it, and every frame was accepted."""
    figures, samples = _one(tmp_path, at_test_size("d435_424_led_off"))
    assert figures["accepted"] == 0, figures
    assert (samples["status"] != "accepted").all()


def _frame(name: str, t_s: float, gain: float = 1.0):
    scene = SCENES[name]
    rng = np.random.default_rng(scene.seed)
    robot = load_robot(ROBOT_FILE)
    renderer = Renderer(scene, robot, rng)
    plan = plan_motion(robot, renderer.camera, scene, rng)
    return renderer.frame(t_s, plan.joints, gain, 0.012), renderer


def test_a_cup_streak_does_not_hide_the_led() -> None:
    """640x480, the red cup's specular streak: a white core with red around it, longer than the detector's
    cut. It filled all six candidate slots (the LED was not analysed) and passed as two LEDs 17 px apart."""
    art, renderer = _frame("d435_640_jpeg", 0.6)
    assert art.in_view and art.occluded_fraction == 0.0
    det = detect_led(art.color, DetectParams())
    assert det.found and math.hypot(det.u - art.led_u, det.v - art.led_v) <= 0.5
    streak = next((u, v) for kind, u, v in renderer.room.distractors if kind == "cup_glint")
    assert not np.isfinite(det.alt_u) or math.hypot(det.alt_u - streak[0], det.alt_v - streak[1]) > 20


def test_an_led_before_a_lit_wall_is_found() -> None:
    """424x240: the wall's lowest channel is 100-150, so no core stands the 150 of core_min_contrast above it;
    the core must climb 0.8 of the headroom instead. Before: not found (confidence 0.25-0.4)."""
    scene = SCENES["d435_424_sqlite"]
    rng = np.random.default_rng(scene.seed)
    robot = load_robot(ROBOT_FILE)
    renderer = Renderer(scene, robot, rng)
    plan = plan_motion(robot, renderer.camera, scene, rng)
    lit = 0
    for t_s in np.arange(0.2, 6.0, 0.4):
        art = renderer.frame(t_s, plan.joints, 1.0, 0.012)
        if not (art.in_view and art.occluded_fraction == 0.0):
            continue
        u, v = round(art.led_u), round(art.led_v)
        lowest = art.color[v - 7 : v + 8, u - 7 : u + 8].min(axis=2).astype(float)
        border = np.concatenate([lowest[0], lowest[-1], lowest[1:-1, 0], lowest[1:-1, -1]])
        if lowest.max() - np.median(border) >= DetectParams().core_min_contrast:
            continue  # not a lit-background frame
        lit += 1
        det = detect_led(art.color, DetectParams())
        # the chosen detection or its runner-up: one frame cannot tell the cup's static glint from the LED
        # (cross_frame_checks does); the LED had failed the per-frame tests
        assert det.found and min(_off(det.u, det.v, art), _off(det.alt_u, det.alt_v, art)) <= 0.5, t_s
    assert lit >= 2


def _off(u: float, v: float, art) -> float:
    return math.hypot(u - art.led_u, v - art.led_v) if math.isfinite(u) else math.inf
