"""pipeline.stages.recording (one ingested recording through sync -> locate -> gate): each frame's contact-sheet
evidence is its own crop, thumbnail and depth window."""

from __future__ import annotations

import numpy as np
import pandas as pd
from frames import pandas_of

from pipeline.ingest.evidence import CROP_PX
from pipeline.simulate import truth_path_for
from pipeline.stages.ingest import ingest_stage
from pipeline.stages.recording import finish_recording


def test_evidence_of_each_frame_is_cut_at_its_detection(small_session, repo_params):
    robot = repo_params.load_robot()
    result = pandas_of(finish_recording(ingest_stage(small_session, repo_params, robot), repo_params, robot))
    truth = pd.read_parquet(truth_path_for(small_session)).set_index("frame_index")
    samples = result.samples.set_index("frame_index")
    assert set(result.evidence) == set(samples.index) == set(truth.index)
    cut_at_led = with_depth = 0
    for idx, ev in result.evidence.items():
        assert ev.crop.shape == (CROP_PX, CROP_PX, 3)
        u, v = samples.loc[idx, "led_u"], samples.loc[idx, "led_v"]
        if np.isfinite(u):
            assert ev.crop_origin == (round(u) - CROP_PX // 2, round(v) - CROP_PX // 2)
            cut_at_led += 1
        if samples.loc[idx, "status"] == "accepted":
            assert ev.depth_window_m is not None and np.isfinite(ev.depth_window_m).any()
            with_depth += 1
        assert ev.thumbnail is not None and ev.thumbnail.shape == (30, 40, 3)
    # the branches above ran for every frame the simulator made so: the LED found where it is visible (80 of
    # the session's 90 frames), accepted where the truth says so (65)
    assert cut_at_led == int((truth["expected_status"] != "led_not_found").sum()) > len(truth) // 2
    assert with_depth == int((truth["expected_status"] == "accepted").sum()) > len(truth) // 2
