"""Stage chain (recording): each frame's contact-sheet evidence is its own crop, thumbnail and depth window."""

from __future__ import annotations

import numpy as np

from pipeline.ingest.evidence import CROP_PX
from pipeline.run.recording import process_recording


def test_evidence_of_each_frame_is_cut_at_its_detection(small_session, repo_params):
    result = process_recording(small_session, repo_params, repo_params.load_robot())
    samples = result.samples.set_index("frame_index")
    assert set(result.evidence) == set(samples.index)
    for idx, ev in result.evidence.items():
        assert ev.crop.shape == (CROP_PX, CROP_PX, 3)
        u, v = samples.loc[idx, "led_u"], samples.loc[idx, "led_v"]
        if np.isfinite(u):
            assert ev.crop_origin == (round(u) - CROP_PX // 2, round(v) - CROP_PX // 2)
        if samples.loc[idx, "status"] == "accepted":
            assert ev.depth_window_m is not None and np.isfinite(ev.depth_window_m).any()
        assert ev.thumbnail is not None and ev.thumbnail.shape == (30, 40, 3)
