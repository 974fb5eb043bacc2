"""Stage ingest: one row per color frame, the LED found where the simulator put it, and the evidence kept."""

from __future__ import annotations

import numpy as np
import pandas as pd
from frames import pandas_of

from pipeline.ingest.evidence import CROP_PX, THUMBNAIL_SCALE, decode_crop
from pipeline.stages.ingest import ingest_stage


def test_ingest_keeps_every_frame_its_detection_and_its_evidence(small_session, repo_params):
    ing = pandas_of(ingest_stage(small_session, repo_params, repo_params.load_robot()))
    truth = pd.read_parquet(small_session.with_suffix(".truth.parquet"))
    frames = ing.frames
    assert len(frames) == len(truth) and frames["frame_index"].tolist() == list(range(len(frames)))
    assert ing.thumbnail_shape == (round(240 * THUMBNAIL_SCALE), round(320 * THUMBNAIL_SCALE), 3)
    assert all(decode_crop(c).shape == (CROP_PX, CROP_PX, 3) and c[:2] == b"\xff\xd8" for c in frames["crop"])  # JPEG
    m = frames.merge(truth, on="stamp_ns", suffixes=("", "_true"))
    visible = m["led_visible"].to_numpy(bool)
    found = m["led_found"].to_numpy(bool)
    assert found[visible].mean() > 0.9  # measured 1.0 on this session
    err = np.hypot(m["led_u"] - m["led_u_true"], m["led_v"] - m["led_v_true"]).to_numpy()[found & visible]
    assert np.median(err) < 0.1  # measured about 0.02 px


def test_ingest_gives_the_tracker_the_fk_hint(small_session, repo_params, monkeypatch):
    """With the robot and the camera params, ingest hands the tracker where FK puts the LED, from the joints
    read before each frame: near the simulator's LED pixel from the second frame on (measured 19.0 px median, 19.7 at
    most: the simulated arm is off its robot file by a few mm and mrad, as a real one), and used (1 frame on
    this session, one full-frame search fewer), with no detection changed."""
    import pipeline.ingest.single_pass as ingest
    from pipeline.vision.detect import LedTracker

    trackers: list[LedTracker] = []
    hints: list[tuple[float, float] | None] = []

    class Recorded(LedTracker):
        def __init__(self, params) -> None:
            super().__init__(params)
            trackers.append(self)

        def detect(self, rgb, hint=None):
            hints.append(None if hint is None else hint())
            return super().detect(rgb, hint)

    monkeypatch.setattr(ingest, "LedTracker", Recorded)
    robot, p = repo_params.load_robot(), repo_params
    args = (small_session, p.topics, p.sync, p.detect, robot.joint_names)
    hinted = pandas_of(ingest.ingest_recording(*args, robot=robot, camera_params=p.camera).frames)
    with_hints = hints[:]
    plain = pandas_of(ingest.ingest_recording(*args).frames)
    assert trackers[0].hinted >= 1 and trackers[1].hinted == 0
    assert trackers[0].full_searches < trackers[1].full_searches
    # no detection changed; the hint itself is kept (for the locate stage's check, vision.expected) only with one
    hint_columns = ["led_hint_u", "led_hint_v", "led_hint_depth_m"]
    pd.testing.assert_frame_equal(hinted.drop(columns=hint_columns), plain.drop(columns=hint_columns))
    assert plain[hint_columns].isna().all().all() and hinted["led_hint_u"].notna().sum() > len(hinted) // 2
    # the hints, frame by frame, against the truth (the tracker sees frames in log order: here stamp order too)
    truth = pd.read_parquet(small_session.with_suffix(".truth.parquet"))
    assert len(with_hints) == len(truth) and (np.diff(hinted["log_time_ns"].to_numpy()) > 0).all()
    visible = truth["led_visible"].to_numpy(bool) & (truth["expected_status"] != "no_joint_state").to_numpy()
    uv = np.array([h if h is not None else (np.nan, np.nan) for h in with_hints])
    error = np.hypot(uv[:, 0] - truth["led_u"].to_numpy(), uv[:, 1] - truth["led_v"].to_numpy())[visible]
    assert np.isfinite(error[1:]).all()  # the first frame comes before any camera_info: no hint
    assert np.median(error[1:]) <= 40.0 and error[1:].max() <= 40.0
    kept = hinted["led_hint_u"].notna().to_numpy()  # what is kept is the tracker's hint, where it was bracketed
    assert np.array_equal(hinted[["led_hint_u", "led_hint_v"]].to_numpy()[kept], uv[kept])
