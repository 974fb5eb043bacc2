"""pipeline.ingest.evidence: thumbnails kept small (JPEG) that decode to the frame they show; the stored
evidence survives pickling."""

from __future__ import annotations

import numpy as np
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
