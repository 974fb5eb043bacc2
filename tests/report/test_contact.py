"""The contact sheet's helpers: the frames it shows, crops around the LED, world points onto the image."""

from __future__ import annotations

import numpy as np
from report_fakes import CAMERA, fake_samples

from pipeline.io.tables import STATUSES
from pipeline.report import crop_from_image, select_contact_sheet_frames, world_to_pixels


def test_world_to_pixels_inverts_the_depth_deprojection() -> None:
    from pipeline.records import CameraModel
    from pipeline.vision.depth import optical_from_pixels

    camera = dict(CAMERA, D=[0.08, -0.05, 0.001, -0.002, 0.01])
    model = CameraModel(640, 480, np.array(camera["K"]), np.array(camera["D"]), "plumb_bob")
    u, v = np.array([5.0, 320.0, 600.0]), np.array([7.0, 240.0, 470.0])
    optical = optical_from_pixels(u, v, np.array([0.5, 0.9, 1.4]), model)
    o2w = np.array(camera["optical2world"])
    world = optical @ o2w[:3, :3].T + o2w[:3, 3]
    back = world_to_pixels(camera, world)
    assert np.abs(back - np.column_stack([u, v])).max() < 1e-3
    assert np.isnan(world_to_pixels(CAMERA, np.array([[0.2, 0.1, 1.5]]))).all()  # behind the camera
    assert world_to_pixels({"K": "bad"}, world) is None


def test_contact_sheet_selection_is_deterministic_spread_and_ignores_row_order() -> None:
    samples = fake_samples({"long": 2000, "short": 100}, seed=8)
    picked = select_contact_sheet_frames(samples, per_status=8, seed=0)
    assert picked == select_contact_sheet_frames(samples.sample(frac=1.0, random_state=1), per_status=8, seed=0)
    assert picked != select_contact_sheet_frames(samples, per_status=8, seed=1)
    status = samples.set_index(["recording", "frame_index"])["status"]
    for s in STATUSES:
        mine = [k for k in picked if status[k] == s]
        available = int((samples["status"] == s).sum())
        assert len(mine) == min(8, available)
        if (samples[samples["status"] == s]["recording"] == "short").sum() >= 4:
            assert sum(k[0] == "short" for k in mine) == 4  # round-robin: half from the short recording
    assert [status[k] for k in picked] == sorted((status[k] for k in picked), key=STATUSES.index)
    assert select_contact_sheet_frames(samples.iloc[:0]) == []


def test_crop_from_image_centres_the_led_and_pads_outside_the_image() -> None:
    image = np.zeros((480, 640, 3), np.uint8)
    image[100, 200] = (255, 0, 0)
    image[2, 637] = (0, 255, 0)
    assert tuple(crop_from_image(image, 200.2, 99.8)[24, 24]) == (255, 0, 0)
    corner = crop_from_image(image, 637.0, 2.0, size_px=48)
    assert corner.shape == (48, 48, 3) and tuple(corner[24, 24]) == (0, 255, 0)
    assert not corner[:20].any() and not corner[:, 28:].any()  # outside the image: black
    gray = np.full((480, 640), 7, np.uint8)
    assert crop_from_image(gray, np.nan, np.nan).shape == (48, 48, 3)
