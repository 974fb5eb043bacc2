"""pipeline.ingest.evidence: thumbnails and crops kept small (JPEG) that decode to the frame they show; the stored
evidence survives pickling; evidence left on disk reads back as ingest kept it."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from frames import pandas_of

from pipeline.stages.ingest import ingest_stage


def test_thumbnails_are_kept_small_and_decode_to_the_frame_they_show(small_session, repo_params):
    from pipeline.ingest.evidence import StoredFrameEvidence, decode_thumbnail, encode_thumbnail, thumbnail_from_image
    from pipeline.stages.recording import frame_evidence

    ing = pandas_of(ingest_stage(small_session, repo_params, repo_params.load_robot()))
    sizes = ing.frames["thumbnail"].map(len).to_numpy()
    raw = int(np.prod(ing.thumbnail_shape))
    assert sizes.min() > 0 and sizes.mean() <= raw / 2  # JPEG: measured 837 of the raw 3600 bytes (40x30x3)
    evidence = frame_evidence(ing)
    # frame 0's thumbnail is the recorded frame 0, downscaled, within JPEG's error
    from pipeline.readers import messages as msgs
    from pipeline.readers import open_recording

    with open_recording(small_session) as reader:
        message = next(iter(reader.messages([repo_params.topics.roles()["color"]])))
        recorded = thumbnail_from_image(msgs.color_image(message.msg, message.msgtype))
    shown = evidence[0]
    assert isinstance(shown, StoredFrameEvidence) and shown.thumbnail.shape == ing.thumbnail_shape
    error = np.abs(shown.thumbnail.astype(int) - recorded)
    assert error.mean() <= 1.8 and error.max() <= 40  # measured 0.97 mean, 23 at most (levels)
    # the encoding round trip keeps the pixels within a few levels; raw thumbnails (older hand-offs) still read
    rng = np.random.default_rng(3)
    image = np.clip(rng.normal(30, 3, (240, 320, 3)), 0, 255).astype(np.uint8)
    image[100:104, 200:204] = (255, 60, 40)
    thumb = thumbnail_from_image(image)
    decoded = decode_thumbnail(encode_thumbnail(thumb), thumb.shape)
    assert decoded is not None
    error = np.abs(decoded.astype(int) - thumb)
    assert error.mean() <= 1.2 and error.max() <= 40  # measured 0.58 levels, 20 at the 1-px red spot
    assert np.array_equal(decode_thumbnail(thumb.tobytes(), thumb.shape), thumb)
    assert decode_thumbnail(b"not an image", thumb.shape) is None
    import pickle

    again = pickle.loads(pickle.dumps(shown))
    assert np.array_equal(again.thumbnail, shown.thumbnail) and np.array_equal(again.crop, shown.crop)


def test_the_crop_centres_the_led_pixel_pads_outside_the_frame_and_greys_a_mono_frame():
    from pipeline.ingest.evidence import CROP_PX, crop_from_image, crop_origin

    rgb = np.zeros((120, 160, 3), np.uint8)
    rgb[40, 100] = (255, 10, 20)
    crop = crop_from_image(rgb, 99.6, 40.4)  # rounds to the LED's pixel
    assert crop.shape == (CROP_PX, CROP_PX, 3) and tuple(crop[CROP_PX // 2, CROP_PX // 2]) == (255, 10, 20)
    assert crop_origin(160, 120, float("nan"), 3.0) == (80 - CROP_PX // 2, 60 - CROP_PX // 2)  # no LED: the centre
    rgb[:] = 9
    corner = crop_from_image(rgb, 1.0, 118.0)
    inside = corner[: CROP_PX // 2 + 2, CROP_PX // 2 - 1 :]  # rows 102..119, columns 0..16 of the frame
    assert (inside == 9).all() and not corner[:, : CROP_PX // 2 - 1].any() and not corner[CROP_PX // 2 + 2 :].any()
    mono = np.arange(120 * 160, dtype=np.uint32).reshape(120, 160).astype(np.uint8)
    grey = crop_from_image(mono, 50.0, 50.0)
    assert (grey[..., 0] == grey[..., 1]).all() and (grey[..., 1] == grey[..., 2]).all()
    assert grey[CROP_PX // 2, CROP_PX // 2, 0] == mono[50, 50]


def test_crops_are_kept_as_jpeg_that_decodes_to_the_crop_of_the_frame(small_session, repo_params):
    """Crops are JPEG like the thumbnails (what every frame keeps grows with the recording's length)."""
    from pipeline.ingest.evidence import CROP_PX, crop_from_image
    from pipeline.readers import messages as msgs
    from pipeline.readers import open_recording
    from pipeline.stages.recording import frame_evidence

    ing = ingest_stage(small_session, repo_params, repo_params.load_robot())
    sizes = np.array([len(c) for c in ing.frames["crop"]])
    assert sizes.min() > 0 and sizes.mean() <= CROP_PX * CROP_PX * 3 / 2  # measured 1137 of the raw 3072 bytes
    evidence = frame_evidence(ing)
    errors = []
    with open_recording(small_session) as reader:
        for i, message in enumerate(reader.messages([repo_params.topics.roles()["color"]])):
            rgb = msgs.color_image(message.msg, message.msgtype)
            cut = crop_from_image(rgb, float(ing.frames["led_u"][i]), float(ing.frames["led_v"][i]))
            errors.append(np.abs(evidence[i].crop.astype(int) - cut))
    assert len(errors) == len(ing.frames)
    assert max(e.mean() for e in errors) <= 4.8 and max(e.max() for e in errors) <= 30  # measured 2.4, 15 levels


def test_evidence_left_on_disk_is_the_evidence_ingest_kept(small_session, repo_params, tmp_path, caplog):
    """read_ingest(evidence=False) leaves the crops, thumbnails and depth windows in the file; the report's
    pick of frames reads them back equal to what ingest kept."""
    from pipeline.ingest.evidence import EVIDENCE_COLUMNS, BatchEvidence, EvidenceOnDisk
    from pipeline.io.store import read_ingest, write_ingest
    from pipeline.stages.recording import frame_evidence

    ing = ingest_stage(small_session, repo_params, repo_params.load_robot())
    kept = frame_evidence(ing)
    folder = write_ingest(ing, tmp_path / "ingest" / ing.recording)
    light = read_ingest(folder, evidence=False)
    assert not set(EVIDENCE_COLUMNS) & set(light.frames.columns)
    assert light.evidence_file == str(folder / "frames.parquet")
    assert set(EVIDENCE_COLUMNS) <= set(read_ingest(folder).frames.columns)
    on_disk = frame_evidence(light)
    assert isinstance(on_disk, EvidenceOnDisk) and sorted(on_disk) == sorted(kept) and len(on_disk) == len(kept)
    back = dict(on_disk.items())
    assert sorted(back) == sorted(kept)
    for i, ev in kept.items():
        got = back[i]
        assert np.array_equal(got.crop, ev.crop) and np.array_equal(got.thumbnail, ev.thumbnail)
        assert got.crop_origin == ev.crop_origin and got.window_origin == ev.window_origin
        assert (got.depth_window_m is None) == (ev.depth_window_m is None)
        if ev.depth_window_m is not None:
            assert np.array_equal(got.depth_window_m, ev.depth_window_m, equal_nan=True)
    batch = BatchEvidence({ing.recording: on_disk, "other": kept})
    keys = [("other", 5), (ing.recording, 7), ("missing", 1), (ing.recording, 10_000), (ing.recording, 2)]
    picked = batch.pick(keys)
    assert list(picked) == [("other", 5), (ing.recording, 7), (ing.recording, 2)]
    assert np.array_equal(picked[(ing.recording, 7)].crop, kept[7].crop) and picked[("other", 5)] is kept[5]
    assert (ing.recording, 3) in batch and ("missing", 1) not in batch and len(batch) == 2 * len(kept)
    with pytest.raises(KeyError):
        on_disk[10_000]
    (folder / "frames.parquet").unlink()  # an entry removed meanwhile: no images, a warning, no failure
    with caplog.at_level(logging.WARNING, logger="pipeline.ingest.evidence"):
        assert on_disk.pick([1, 2]) == {}
    assert "frame evidence cannot be read" in caplog.text


def test_a_cached_run_holds_no_evidence_in_memory(small_session, repo_params, tmp_path):
    """With the cache, each recording's result keeps its evidence in the cache entry, not in memory."""
    from pipeline.ingest.evidence import EvidenceOnDisk
    from pipeline.io.cache import RecordingCache
    from pipeline.params import first_pass_params
    from pipeline.run.chain import process_batch

    (result,) = process_batch(
        [small_session], first_pass_params(repo_params), repo_params.load_robot(), cache=RecordingCache(tmp_path)
    )
    assert isinstance(result.evidence, EvidenceOnDisk) and Path(result.evidence.path).is_relative_to(tmp_path)
    assert len(result.evidence.pick([0, 1])) == 2
