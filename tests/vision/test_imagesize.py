"""pipeline.vision.imagesize: the size a PNG or JPEG declares, read from its header without decoding, and the
frames that must not be decoded (not PNG or JPEG, past the pixel limit, far past camera_info)."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from pipeline.vision.imagesize import COMPRESSED_DEPTH_HEADER_BYTES, declared_size, size_problem


def _image(width: int, height: int) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 255, (height, width, 3), dtype=np.uint8)


@pytest.mark.parametrize(
    ("ext", "flags"),
    [(".png", []), (".jpg", []), (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])],
    ids=["png", "jpeg", "progressive-jpeg"],
)
def test_the_declared_size_is_the_encoded_images_width_and_height(ext, flags):
    ok, data = cv2.imencode(ext, _image(37, 23), flags)
    assert ok
    assert declared_size(data.tobytes()) == (37, 23)
    assert size_problem(data.tobytes(), (37, 23)) is None


def test_a_compressed_depth_png_is_read_behind_its_config_header():
    ok, png = cv2.imencode(".png", np.zeros((20, 30), np.uint16))
    assert ok
    assert declared_size(b"\0" * COMPRESSED_DEPTH_HEADER_BYTES + png.tobytes()) == (30, 20)


def test_a_header_declaring_a_decompression_bomb_is_not_decoded():
    ok, png = cv2.imencode(".png", _image(8, 8))
    assert ok
    bomb = bytearray(png.tobytes())
    bomb[16:24] = struct.pack(">II", 20000, 20000)
    assert declared_size(bytes(bomb)) == (20000, 20000)
    assert size_problem(bytes(bomb)) == "the image's header declares 20000 x 20000 pixels, past the limit; not decoded"


def test_a_frame_far_larger_than_camera_info_is_not_decoded():
    ok, jpeg = cv2.imencode(".jpg", _image(640, 480))
    assert ok
    assert size_problem(jpeg.tobytes(), (320, 240)) is None  # 4x camera_info's pixels: allowed
    assert size_problem(jpeg.tobytes(), (160, 120)) == (
        "the image's header declares 640 x 480 pixels, camera_info 160 x 120; not decoded"
    )


def test_other_formats_are_refused_and_unreadable_headers_left_to_the_decoder():
    ok, tiff = cv2.imencode(".tiff", _image(8, 8))
    assert ok
    assert size_problem(tiff.tobytes()) == "compressed image data is neither PNG nor JPEG; not decoded"
    assert declared_size(tiff.tobytes()) is None
    assert declared_size(b"\xff\xd8\xff") is None and size_problem(b"\xff\xd8\xff") is None  # cut JPEG
