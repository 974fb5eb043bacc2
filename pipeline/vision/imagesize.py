"""The pixel size a compressed image declares in its header, read before it is decoded.

A PNG or JPEG of a megabyte may declare 20000 x 20000 pixels (a decompression bomb): decoded, one such frame
takes gigabytes. Ingest reads the declared size first and refuses a frame larger than
:data:`MAX_IMAGE_PIXELS`, or far larger than the recording's camera_info, with a problem that says so; data
that is neither PNG nor JPEG (the formats a CompressedImage carries) is not handed to the decoder at all.
"""

from __future__ import annotations

import struct

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8"
COMPRESSED_DEPTH_HEADER_BYTES = 12  # compressed_depth_image_transport's config header before its PNG
MAX_IMAGE_SIDE = 16384  # pixels: past any RGB-D camera (RealSense: 1920 x 1080 color, 1280 x 720 depth)
MAX_IMAGE_PIXELS = 8192 * 8192
CAMERA_SLACK = 4  # a frame may hold up to this many times camera_info's pixels (binning, a second stream)

# JPEG start-of-frame markers (baseline, extended, progressive, lossless, arithmetic ...): they hold the size
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def declared_size(data: bytes | memoryview) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR or a JPEG's start-of-frame segment (also behind a compressedDepth
    header); None when the header is neither or cannot be read (the decoder then says what is wrong)."""
    head = bytes(data[: COMPRESSED_DEPTH_HEADER_BYTES + 32])
    if head[COMPRESSED_DEPTH_HEADER_BYTES : COMPRESSED_DEPTH_HEADER_BYTES + 8] == PNG_MAGIC:
        head = head[COMPRESSED_DEPTH_HEADER_BYTES:]
    if head[:8] == PNG_MAGIC and head[12:16] == b"IHDR" and len(head) >= 24:
        width, height = struct.unpack(">II", head[16:24])
        return int(width), int(height)
    if head[:2] == JPEG_MAGIC:
        return _jpeg_size(data)
    return None


def _jpeg_size(data: bytes | memoryview) -> tuple[int, int] | None:
    view = memoryview(data)
    i, n = 2, len(view)
    for _ in range(4096):  # segments before the frame header; a real JPEG has a handful
        while i < n and view[i] == 0xFF and i + 1 < n and view[i + 1] == 0xFF:
            i += 1  # fill bytes
        if i + 4 > n or view[i] != 0xFF:
            return None
        marker = view[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = (view[i + 2] << 8) | view[i + 3]
        if marker in _SOF:
            if i + 9 > n:
                return None
            height = (view[i + 5] << 8) | view[i + 6]
            width = (view[i + 7] << 8) | view[i + 8]
            return width, height
        if marker == 0xDA or length < 2:  # the scan starts before any frame header: not a readable JPEG
            return None
        i += 2 + length
    return None


def _png_or_jpeg(data: bytes | memoryview) -> bool:
    head = bytes(data[: COMPRESSED_DEPTH_HEADER_BYTES + 8])
    return head[:8] == PNG_MAGIC or head[:2] == JPEG_MAGIC or head[COMPRESSED_DEPTH_HEADER_BYTES:] == PNG_MAGIC


def size_problem(data: bytes | memoryview, camera_size: tuple[int, int] | None = None) -> str | None:
    """Why a compressed image must not be decoded (not PNG or JPEG, whose size cannot be read first: OpenCV
    would decode TIFF, WebP and others as well; or its declared size), or None when it may be."""
    if len(data) and not _png_or_jpeg(data):
        return "compressed image data is neither PNG nor JPEG; not decoded"
    size = declared_size(data)
    if size is None:
        return None
    width, height = size
    if width > MAX_IMAGE_SIDE or height > MAX_IMAGE_SIDE or width * height > MAX_IMAGE_PIXELS:
        return f"the image's header declares {width} x {height} pixels, past the limit; not decoded"
    known = camera_size is not None and camera_size[0] > 0 and camera_size[1] > 0
    if known and width * height > CAMERA_SLACK * camera_size[0] * camera_size[1]:  # type: ignore[index]
        return (
            f"the image's header declares {width} x {height} pixels, camera_info {camera_size[0]} x "  # type: ignore[index]
            f"{camera_size[1]}; not decoded"  # type: ignore[index]
        )
    return None
