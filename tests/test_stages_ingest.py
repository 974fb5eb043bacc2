"""Stage ingest: one row per color frame, the LED found where the simulator put it, and the evidence kept."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.evidence import CROP_PX, THUMBNAIL_SCALE
from pipeline.stages.ingest import ingest_stage


def test_ingest_keeps_every_frame_its_detection_and_its_evidence(small_session, repo_params):
    ing = ingest_stage(small_session, repo_params, repo_params.load_robot().joint_names)
    truth = pd.read_parquet(small_session.with_suffix(".truth.parquet"))
    frames = ing.frames
    assert len(frames) == len(truth) and frames["frame_index"].tolist() == list(range(len(frames)))
    assert ing.thumbnail_shape == (round(240 * THUMBNAIL_SCALE), round(320 * THUMBNAIL_SCALE), 3)
    assert all(len(c) == CROP_PX * CROP_PX * 3 for c in frames["crop"])
    m = frames.merge(truth, on="stamp_ns", suffixes=("", "_true"))
    visible = m["led_visible"].to_numpy(bool)
    found = m["led_found"].to_numpy(bool)
    assert found[visible].mean() > 0.9  # measured 1.0 on this session
    err = np.hypot(m["led_u"] - m["led_u_true"], m["led_v"] - m["led_v_true"]).to_numpy()[found & visible]
    assert np.median(err) < 0.1  # measured about 0.02 px
