"""Ingest: one pass over a recording, decoding each image once.

Small streams (joint_states, camera_info, tf_static, the online node's points) are kept whole. Images are
reduced on the fly to what later stages need: per color frame the LED detection, a 32x32 crop around it and
a JPEG thumbnail, plus a small window of its depth partner around the LED. Decoding and thumbnails run on a
small thread pool (OpenCV and numpy release the GIL); detection runs on one thread of its own, frame after
frame in the recording's order, because the detector tracks the LED from the frame before
(:class:`pipeline.vision.detect.LedTracker`): the detections never depend on thread timing. A bounded number of
frames is in flight, so memory does not grow with the recording's length, and decompression overlaps
decoding and detection.
"""

from __future__ import annotations

from array import array
from bisect import bisect_left
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from functools import partial
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from pipeline.errors import DataError, DecodeError, PipelineError
from pipeline.geometry.robot import Robot
from pipeline.ingest.evidence import (
    CROP_PX,
    THUMBNAIL_SCALE,
    WINDOW_HALF_PX,
    crop_from_image,
    encode_crop,
    encode_thumbnail,
    thumbnail_from_image,
)
from pipeline.io.frame import Frame, objects
from pipeline.params import REQUIRED_TOPIC_ROLES, CameraParams, SyncParams, TopicsParams
from pipeline.readers import messages as msgs
from pipeline.readers import open_recording, recording_name, recording_size
from pipeline.readers.readahead import READ_AHEAD, ReadAhead
from pipeline.records import CameraModel, IngestResult, TransformEdge
from pipeline.sync.stamps import DepthPairer
from pipeline.textsafe import safe_text
from pipeline.vision.depth import depth_window, distortion_problem
from pipeline.vision.detect import DetectParams, LedDetection, LedTracker
from pipeline.vision.imagesize import size_problem
from pipeline.vision.projection import LedProjection

MAX_IN_FLIGHT = 8  # image jobs queued on the pool at once
# The FK hint takes the joints at the frame's header stamp from samples at most this far from it. It reads no
# sync params, so that ingest's output (and the DVC ingest stage) does not depend on them: a camera time
# offset of a few tens of ms moves the hint by less than its window (the arm's LED moves ~1 cm in 30 ms).
HINT_MAX_JOINT_GAP_NS = 100_000_000
MAX_PENDING_DEPTH = 64  # depth frames held while waiting for their color partner

_IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_EXPECTED_TYPES = {
    "joint_states": ("sensor_msgs/msg/JointState",),
    "color": _IMAGE_TYPES,
    "depth": _IMAGE_TYPES,
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "deprojected": ("geometry_msgs/msg/PointStamped",),
    "tf_static": ("tf2_msgs/msg/TFMessage",),
}


_BLANK_CROP = encode_crop(np.zeros((CROP_PX, CROP_PX, 3), np.uint8))  # a frame that could not be decoded


def _camera_problem(camera: CameraModel) -> str | None:
    """Why a camera_info cannot place the LED (no focal length, a mirrored axis, values that are not numbers, a
    distortion it cannot undo); None when it can."""
    k = np.asarray(camera.K, dtype=np.float64)
    if not np.all(np.isfinite(k)):
        return "CameraInfo K holds values that are not finite numbers"
    fx, fy = float(k[0, 0]), float(k[1, 1])
    if fx <= 0.0 or fy <= 0.0:
        return f"CameraInfo K has focal lengths fx={fx:g}, fy={fy:g}; both must be > 0 (an uncalibrated camera?)"
    return distortion_problem(camera)  # refused here, naming the recording, not later in locate


def _size_of(camera: CameraModel | None) -> tuple[int, int] | None:
    """camera_info's (width, height), None when unknown (no camera_info yet, or a size of 0)."""
    if camera is None or camera.width <= 0 or camera.height <= 0:
        return None
    return int(camera.width), int(camera.height)


def _frame(name: str) -> str:
    text = safe_text(name)
    return text if len(text) <= 60 else text[:59] + "…"


class _TfChecks:
    """/tf_static edges as ingest keeps them: an edge with values that are not finite, or one that closes a
    cycle (its two frames are already joined by other edges, so it would silently replace the real chain), is
    left out with a problem; the camera pose then comes from the edges kept, or from params as when an edge is
    missing. A republished edge (same parent and child) replaces its earlier self, as tf does."""

    def __init__(self) -> None:
        self.root: dict[str, str] = {}
        self.known: set[tuple[str, str]] = set()
        self.problems: dict[str, None] = {}  # unique, in order

    def _find(self, frame: str) -> str:
        root = self.root.setdefault(frame, frame)
        while root != self.root[root]:
            root = self.root[root]
        self.root[frame] = root
        return root

    def edges(self, msg: Any) -> list[TransformEdge]:
        kept: list[TransformEdge] = []
        for transform in list(getattr(msg, "transforms", []) or []):
            try:
                edges = msgs.tf_edges(SimpleNamespace(transforms=[transform]))
            except Exception:  # a value the transform maths cannot take (a NaN or zero quaternion)
                parent = str(getattr(getattr(transform, "header", None), "frame_id", "?")).lstrip("/")
                child = str(getattr(transform, "child_frame_id", "?")).lstrip("/")
                self.problems[
                    f"transform {_frame(parent)} -> {_frame(child)} is not a rigid transform (values that are not "
                    "finite, or a zero quaternion); it is ignored"
                ] = None
                continue
            for edge in edges:
                name = f"{_frame(edge.parent)} -> {_frame(edge.child)}"
                if not np.all(np.isfinite(edge.child2parent)):
                    self.problems[f"transform {name} holds values that are not finite (NaN); it is ignored"] = None
                    continue
                key = (edge.parent, edge.child)
                if key not in self.known:
                    a, b = self._find(edge.parent), self._find(edge.child)
                    if a == b:
                        self.problems[
                            f"transform {name} closes a cycle (the two frames are already joined); it is ignored"
                        ] = None
                        continue
                    self.root[a] = b
                    self.known.add(key)
                kept.append(edge)
        return kept


def _bomb(msg: Any, msgtype: str, camera_size: tuple[int, int] | None) -> str | None:
    """Why a compressed image must not be decoded (it declares far more pixels than any camera gives)."""
    if not msgtype.endswith("CompressedImage"):
        return None  # a raw Image's size is checked against its data (width x height x channels = bytes)
    data = getattr(msg, "data", None)
    if data is None:
        return None
    try:
        view = memoryview(data).cast("B")
    except TypeError:
        view = memoryview(bytes(data))
    return size_problem(view, camera_size)


def _decode_job(
    msg: Any, msgtype: str, camera_size: tuple[int, int] | None = None
) -> tuple[np.ndarray | None, bytes, tuple[int, ...], str | None]:
    """Decode one color image and make its thumbnail (JPEG bytes, and the pixel shape). Runs on the pool."""
    problem = _bomb(msg, msgtype, camera_size)
    if problem is not None:
        return None, b"", (), problem
    try:
        rgb = msgs.color_image(msg, msgtype)
    except PipelineError as err:
        return None, b"", (), err.problem
    thumb = thumbnail_from_image(rgb, THUMBNAIL_SCALE)
    return rgb, encode_thumbnail(thumb), thumb.shape, None


def _detect_job(
    decoded: Future, tracker: LedTracker, hint: Callable[[], tuple[float, float] | None] | None = None
) -> tuple[LedDetection | None, bytes, bytes, tuple[int, ...], str | None, bool]:
    """Detect the LED in a decoded frame and cut the crop (bytes: with the thumbnail, all that is kept of the
    frame), and whether the frame was single-channel (mono: no red halo to find). Runs on the detection
    thread, in frame order: the tracker carries the LED from frame to frame."""
    rgb, thumb, thumb_shape, err = decoded.result()
    if rgb is None:
        return None, _BLANK_CROP, b"", (), err, False
    det = tracker.detect(rgb, hint)
    u, v = (det.u, det.v) if det.found else (float("nan"), float("nan"))
    return det, encode_crop(crop_from_image(rgb, u, v, size_px=CROP_PX)), thumb, thumb_shape, None, rgb.ndim == 2


def _known(value: tuple[float, float]) -> tuple[float, float]:
    return value


def _depth_job(
    msg: Any, msgtype: str, camera_size: tuple[int, int] | None = None
) -> tuple[np.ndarray | None, float, str | None]:
    problem = _bomb(msg, msgtype, camera_size)
    if problem is not None:
        return None, 1.0, problem
    try:
        raw, scale = msgs.depth_image(msg, msgtype)
    except PipelineError as err:
        return None, 1.0, err.problem
    if camera_size is not None and (raw.shape[1], raw.shape[0]) != tuple(camera_size):
        # depth aligned to color has the color image's size: any other is not read at color pixels
        return (
            None,
            1.0,
            (
                f"depth image is {raw.shape[1]} x {raw.shape[0]}, the color camera_info {camera_size[0]} x "
                f"{camera_size[1]}: not aligned to color"
            ),
        )
    return raw, scale, None


_WINDOW_SIDE = 2 * WINDOW_HALF_PX + 1


def _done(value: Any) -> Future:
    """A future already holding ``value``: work done on this thread keeps its place in the in-flight queue."""
    future: Future = Future()
    future.set_result(value)
    return future


def _window_m(raw: np.ndarray, scale: float, u: float, v: float) -> tuple[np.ndarray, int, int]:
    """The depth window around (u, v) in metres (float32, NaN invalid) and its top-left pixel.

    A window the frame's border clips is padded with NaN at its end (see :func:`depth_window`); one that
    fits is converted in place (three numpy calls: this runs for every frame, holding the GIL)."""
    win = depth_window(raw, u, v, WINDOW_HALF_PX)
    if win.shape == (_WINDOW_SIDE, _WINDOW_SIDE):
        out = win.astype(np.float32)
        out *= np.float32(scale)
    else:
        out = np.full((_WINDOW_SIDE, _WINDOW_SIDE), np.nan, np.float32)
        out[: win.shape[0], : win.shape[1]] = win.astype(np.float32) * np.float32(scale)
    out[~(out > 0)] = np.nan  # not above 0 (0, negative or NaN): invalid
    u0 = round(u) - WINDOW_HALF_PX
    v0 = round(v) - WINDOW_HALF_PX
    return out, max(u0, 0), max(v0, 0)


_NAN = float("nan")
_FLOAT_COLUMNS = (
    "led_u",
    "led_v",
    "led_confidence",
    "led_peak",
    "led_halo_ratio",
    "led_asymmetry",
    "led_alt_u",
    "led_alt_v",
)


class _FrameColumns:
    """What is kept per color frame, column by column in compact arrays (a few hundred bytes a frame
    besides the crop), so that memory grows as little as possible with the recording's length."""

    def __init__(self) -> None:
        self.stamp_ns = array("q")
        self.log_time_ns = array("q")
        self.led_found = bytearray()
        self.decoded = bytearray()
        self.floats = {name: array("d") for name in _FLOAT_COLUMNS}
        self.led_core_area_px = array("q")
        # where the nominal FK through the recording's camera pose puts the LED (the tracker's hint; NaN: none)
        self.hint_u = array("d")
        self.hint_v = array("d")
        self.hint_depth_m = array("d")
        self.led_flags = bytearray()  # bit 0: occluded, bit 1: the runner-up occluded (detect.LedDetection)
        self.crops: list[bytes] = []  # in frame (arrival) order, filled as detections come back
        self.thumbnails: list[bytes] = []  # likewise, JPEG (pipeline.ingest.evidence.encode_thumbnail)
        self.thumbnail_shape: tuple[int, ...] = ()
        # depth partner, set when paired
        self.has_depth = bytearray()
        self.depth_stamp_ns = array("q")
        self.window_u0 = array("q")
        self.window_v0 = array("q")
        self.windows: list[bytes] = []
        # the depth window around the detector's runner-up (frame -> (window, u0, v0)), for the frames that
        # have one: the locate stage's cross-frame checks may take the runner-up instead
        self.alt_windows: dict[int, tuple[bytes, int, int]] = {}

    def __len__(self) -> int:
        return len(self.stamp_ns)

    def add(self, stamp_ns: int, log_time_ns: int) -> int:
        self.stamp_ns.append(stamp_ns)
        self.log_time_ns.append(log_time_ns)
        self.led_found.append(0)
        self.decoded.append(1)
        for column in self.floats.values():
            column.append(_NAN)
        self.led_core_area_px.append(0)
        self.hint_u.append(_NAN)
        self.hint_v.append(_NAN)
        self.hint_depth_m.append(_NAN)
        self.led_flags.append(0)
        self.has_depth.append(0)
        self.depth_stamp_ns.append(0)
        self.window_u0.append(-1)
        self.window_v0.append(-1)
        self.windows.append(b"")
        return len(self.stamp_ns) - 1

    def set_detection(self, idx: int, det: LedDetection) -> None:
        self.led_found[idx] = bool(det.found)
        values = (det.u, det.v, det.confidence, det.peak_value, det.halo_red_ratio, det.asymmetry, det.alt_u, det.alt_v)
        for name, value in zip(_FLOAT_COLUMNS, values, strict=True):
            self.floats[name][idx] = float(value)
        self.led_core_area_px[idx] = int(det.core_area_px)
        self.led_flags[idx] = int(bool(det.occluded)) | (int(bool(det.alt_occluded)) << 1)

    def set_hint(self, idx: int, uvz: tuple[float, float, float]) -> None:
        self.hint_u[idx], self.hint_v[idx], self.hint_depth_m[idx] = uvz

    def set_depth(self, idx: int, window: bytes, u0: int, v0: int, depth_stamp_ns: int) -> None:
        self.has_depth[idx] = 1
        self.depth_stamp_ns[idx] = depth_stamp_ns
        self.window_u0[idx] = u0
        self.window_v0[idx] = v0
        self.windows[idx] = window


def _cut_depth_windows(frames: _FrameColumns, idx: int, depth: tuple[np.ndarray, float], depth_stamp: int) -> None:
    """What ingest keeps of a color frame's depth partner: the window at the LED (and at its runner-up)."""
    raw, scale = depth
    if frames.led_found[idx]:
        win, u0, v0 = _window_m(raw, scale, frames.floats["led_u"][idx], frames.floats["led_v"][idx])
        frames.set_depth(idx, win.tobytes(), u0, v0, depth_stamp)
        alt_u, alt_v = frames.floats["led_alt_u"][idx], frames.floats["led_alt_v"][idx]
        if np.isfinite(alt_u) and np.isfinite(alt_v):
            alt, alt_u0, alt_v0 = _window_m(raw, scale, alt_u, alt_v)
            frames.alt_windows[idx] = (alt.tobytes(), alt_u0, alt_v0)
    else:
        frames.set_depth(idx, b"", -1, -1, depth_stamp)


def _with_context(err: PipelineError, path: str, topic: str | None) -> PipelineError:
    if err.path:
        return err
    return type(err)(err.problem, path=path, topic=err.topic or topic)


def check_topics(topics: dict[str, Any], roles: dict[str, str], path: str) -> list[str]:
    """Raise for a missing or mistyped required topic; return notes for absent optional ones."""
    notes = []
    for role, name in roles.items():
        info = topics.get(name)
        expected = _EXPECTED_TYPES.get(role)
        if info is None:
            if role in REQUIRED_TOPIC_ROLES:
                raise DataError(f"missing configured topic {name} ({role})", path=path)
            notes.append(f"optional topic {name} ({role}) not recorded")
            continue
        if expected and info.msgtype not in expected:
            raise DecodeError(
                f"has type {info.msgtype}, expected {' or '.join(expected)} for {role}", path=path, topic=name
            )
        if info.count == 0 and role in REQUIRED_TOPIC_ROLES:
            raise DataError(f"configured topic {name} ({role}) has no messages", path=path)
    return notes


def ingest_recording(
    path: str | Path,
    topics: TopicsParams,
    sync: SyncParams,
    detect: DetectParams,
    joint_names: tuple[str, ...],
    *,
    threads: int = 2,
    progress: Callable[[int], None] | None = None,
    robot: Robot | None = None,
    camera_params: CameraParams | None = None,
) -> IngestResult:
    """Read one recording once and reduce it to an :class:`IngestResult`.

    With ``robot`` and ``camera_params``, the LED tracker also searches where forward kinematics puts the LED
    (the joints read so far at the frame's header stamp, the recording's /tf_static camera pose else params')
    before it falls back to a full-frame search (:class:`pipeline.vision.projection.LedProjection`)."""
    path = Path(path)
    where = str(path)
    roles = topics.roles()
    det_params = detect
    frames_kept = _FrameColumns()
    pairer = DepthPairer(
        int(sync.depth_tolerance_s * 1e9),
        int(sync.pairing_window_s * 1e9),
        lambda idx, depth, stamp: _cut_depth_windows(frames_kept, idx, depth, stamp),
        max_pending=MAX_PENDING_DEPTH,
    )

    joints_stamp = array("q")
    joints_log = array("q")
    joints_pos = array("d")  # row-major [M, len(joint_names)]
    nan_joint_samples = 0
    incomplete_joint_samples = 0
    first_incomplete: str | None = None
    camera: CameraModel | None = None
    tf_edges: list[TransformEdge] = []
    tf_checks = _TfChecks()
    camera_problem: str | None = None  # why the first camera_info that could not be used was refused
    deproj: list[tuple[int, int, str, float, float, float]] = []
    stamps_by_role: dict[str, tuple[array, array]] = {r: (array("q"), array("q")) for r in roles}  # stamp, log
    color_decode_errors: list[str] = []
    mono_frames = 0  # decoded color frames with one channel: the red LED cannot be told from white there
    depth_decode_errors: list[str] = []
    depth_stamps = array("q")
    inflight: deque[tuple[str, int, int, int, Future]] = deque()
    tracker = LedTracker(det_params)
    hints = robot is not None and camera_params is not None
    projection: LedProjection | None = None
    tf_keys: set[tuple[str, str]] = set()  # distinct tf_static edges: the projection is remade when one is new
    projection_keys = -1
    # the last hint's joints and pixel: the joints at a frame's stamp repeat while the arm dwells (both
    # samples around it equal), and the same joints through the same projection give the same pixel
    last_hint: tuple[Any, Any, Any] = (None, None, None)

    def handle(kind: str, idx: int, stamp: int, log_ns: int, fut: Future) -> None:
        nonlocal mono_frames
        if kind == "color":
            det, crop, thumb, thumb_shape, err, mono = fut.result()
            mono_frames += mono
            if det is None:
                color_decode_errors.append(err or "decode failed")
                frames_kept.decoded[idx] = 0
            else:
                frames_kept.set_detection(idx, det)
                if not frames_kept.thumbnail_shape:
                    frames_kept.thumbnail_shape = thumb_shape
                elif thumb_shape != frames_kept.thumbnail_shape:
                    thumb = b""  # a frame of another size: no thumbnail rather than a wrong one
            frames_kept.crops.append(crop)
            frames_kept.thumbnails.append(thumb)
            pairer.add_color(idx, stamp, log_ns)
        else:
            raw, scale, err = fut.result()
            if raw is None:
                depth_decode_errors.append(err or "decode failed")
            else:
                pairer.add_depth(stamp, (raw, scale), log_ns)
        pairer.expire(log_ns)

    def drain(limit: int) -> None:
        while len(inflight) > limit:
            handle(*inflight.popleft())

    try:
        reader_cm = open_recording(path)
    except PipelineError as err:
        raise _with_context(err, where, None) from err
    with (
        reader_cm as reader,
        ThreadPoolExecutor(max_workers=max(threads, 1), thread_name_prefix="armpipe-decode") as pool,
        ThreadPoolExecutor(max_workers=1, thread_name_prefix="armpipe-detect") as detector,
    ):
        topics = reader.topics()
        notes = check_topics(topics, roles, where)
        wanted = {name: role for role, name in roles.items() if name in topics}
        n_color = 0
        topic = None
        read_ahead = ReadAhead(reader.messages(list(wanted)), READ_AHEAD)
        try:
            for message in read_ahead:
                topic = message.topic
                role = wanted[topic]
                m = message.msg
                stamp = msgs.header_stamp_ns(m) if role != "tf_static" else 0
                stamp = int(stamp or 0)
                role_stamps, role_logs = stamps_by_role[role]
                role_stamps.append(stamp)
                role_logs.append(message.log_time_ns)
                if role == "color":
                    idx = frames_kept.add(stamp, message.log_time_ns)
                    n_color += 1
                    # one detection thread, fed in frame order: frame i is tracked from frame i - 1
                    camera_size = _size_of(camera)
                    decoded = pool.submit(_decode_job, m, message.msgtype, camera_size)
                    hint = None
                    if hints and camera is not None:
                        if projection_keys != len(tf_keys):  # (a republished /tf_static adds no key)
                            projection = _projection(robot, camera, tf_edges, camera_params)
                            projection_keys = len(tf_keys)
                        q = _joints_at(joints_stamp, joints_pos, len(joint_names), stamp, HINT_MAX_JOINT_GAP_NS)
                        key = None if q is None else array("d", q).tobytes()  # the exact bits (-0.0 is not 0.0)
                        if key is None or projection is None:
                            expected = None
                        elif last_hint[0] == key and last_hint[1] is projection:
                            expected = last_hint[2]
                        else:
                            expected = projection.pixel_depth(q)
                            last_hint = (key, projection, expected)
                        # kept for the locate stage's check (vision.expected) where joint samples lie on both
                        # sides within HINT_MAX_JOINT_GAP_NS (across a gap, the hint is a guess)
                        if expected is not None:
                            hint = partial(_known, (expected[0], expected[1]))
                            if _bracketed(joints_stamp, stamp, HINT_MAX_JOINT_GAP_NS):
                                frames_kept.set_hint(idx, expected)
                    fut = detector.submit(_detect_job, decoded, tracker, hint)
                    inflight.append(("color", idx, stamp, message.log_time_ns, fut))
                    if progress is not None:
                        progress(1)
                elif role == "depth":
                    depth_stamps.append(stamp)
                    # raw depth is a view of the message (no work worth a pool hand-off); compressed is decoded
                    # on the pool
                    fut = (
                        _done(_depth_job(m, message.msgtype, _size_of(camera)))
                        if msgs.is_raw_image(message.msgtype)
                        else pool.submit(_depth_job, m, message.msgtype, _size_of(camera))
                    )
                    inflight.append(("depth", -1, stamp, message.log_time_ns, fut))
                elif role == "joint_states":
                    try:
                        pos = msgs.joint_positions(m, joint_names)
                    except DataError as err:  # a sample lacking a robot joint is skipped, not the recording
                        incomplete_joint_samples += 1
                        first_incomplete = first_incomplete or err.problem
                        continue
                    if not np.all(np.isfinite(pos)):
                        nan_joint_samples += 1
                        continue
                    joints_stamp.append(stamp)
                    joints_log.append(message.log_time_ns)
                    joints_pos.extend(pos)
                elif role == "camera_info":
                    if camera is None:
                        candidate = msgs.camera_model(m)
                        bad_camera = _camera_problem(candidate)
                        if bad_camera is None:
                            camera = candidate
                        else:
                            camera_problem = camera_problem or bad_camera
                elif role == "deprojected":
                    frame_id, xyz = msgs.point_xyz(m)
                    deproj.append((stamp, message.log_time_ns, frame_id, *map(float, xyz)))
                elif role == "tf_static":
                    edges = tf_checks.edges(m)
                    tf_edges.extend(edges)
                    tf_keys.update((edge.parent, edge.child) for edge in edges)
                drain(MAX_IN_FLIGHT)
            drain(0)
            pairer.expire(0, final=True)
        except PipelineError as err:
            for *_, fut in inflight:
                fut.cancel()
            raise _with_context(err, where, topic) from err
        finally:
            read_ahead.close()
        problems = list(reader.problems) + notes
        truncated = bool(reader.truncated)
        fmt = reader.format

    if n_color == 0:
        raise DataError(f"no color frames on {roles['color']}", path=where)
    if color_decode_errors and len(color_decode_errors) == n_color:
        raise DecodeError(color_decode_errors[0], path=where, topic=roles["color"])
    if color_decode_errors:
        problems.append(
            f"{len(color_decode_errors)} color frames could not be decoded (first: {color_decode_errors[0]}); "
            "they are led_not_found"
        )
    if mono_frames:
        problems.append(
            f"topic {roles['color']} (color): {mono_frames} frames are single-channel (mono): the LED is found by "
            "its red halo, which mono frames do not show, so they are led_not_found"
        )
    if depth_decode_errors:
        problems.append(
            f"{len(depth_decode_errors)} depth frames could not be decoded (first: {depth_decode_errors[0]})"
        )
    if nan_joint_samples:
        problems.append(f"{nan_joint_samples} joint_states samples with NaN positions were skipped")
    if incomplete_joint_samples:
        if not joints_stamp:
            raise DataError(
                first_incomplete or "no complete joint_states sample", path=where, topic=roles["joint_states"]
            )
        problems.append(
            f"topic {roles['joint_states']}: {incomplete_joint_samples} joint_states samples lacking robot joints "
            f"were skipped (first: {first_incomplete})"
        )
    if not joints_pos:
        raise DataError("no usable joint_states samples (all missing or NaN)", path=where, topic=roles["joint_states"])
    if camera is None:
        raise DataError(camera_problem or "no camera_info message", path=where, topic=roles["camera_info"])
    if camera_problem:
        problems.append(f"topic {roles['camera_info']}: {camera_problem}; a later camera_info was used")
    problems.extend(f"topic {roles['tf_static']}: {p}" for p in tf_checks.problems)

    frames = _frames_table(frames_kept)
    rates = {
        roles[role]: _median_rate_hz(np.array(stamps, dtype=np.int64))
        for role, (stamps, _) in stamps_by_role.items()
        if role != "tf_static"
    }
    inventory = {
        "format": fmt,
        "size_bytes": recording_size(path),
        "topics": [
            {"name": t.name, "type": t.msgtype, "count": int(t.count), "median_rate_hz": rates.get(t.name)}
            for t in sorted(topics.values(), key=lambda t: t.name)
        ],
    }
    latency = {}
    for role, (role_stamps, role_logs) in stamps_by_role.items():
        if role_stamps and role != "tf_static":
            from pipeline.sync.stamps import latency_figures

            latency[role] = latency_figures(np.array(role_stamps, dtype=np.int64), np.array(role_logs, dtype=np.int64))
    all_stamps = np.asarray(frames["stamp_ns"])
    inventory["duration_s"] = float((all_stamps.max() - all_stamps.min()) * 1e-9) if all_stamps.size else 0.0
    deprojected = _deprojected_table(deproj)
    return IngestResult(
        recording=recording_name(path),
        path=where,
        format=fmt,
        inventory=inventory,
        frames=frames,
        joints_stamp_ns=np.array(joints_stamp, dtype=np.int64),
        joints_log_ns=np.array(joints_log, dtype=np.int64),
        joints=np.array(joints_pos, dtype=np.float64).reshape(-1, len(joint_names)),
        camera=camera,
        tf_edges=tf_edges,
        deprojected=deprojected,
        latency=latency,
        depth_stamps_ns=np.array(depth_stamps, dtype=np.int64),
        problems=problems,
        truncated=truncated,
        thumbnail_shape=tuple(frames_kept.thumbnail_shape),
    )


def _projection(
    robot: Robot, camera: CameraModel, tf_edges: list[TransformEdge], camera_params: CameraParams
) -> LedProjection | None:
    """The FK hint's projection, or None (no hints) when the camera pose or intrinsics give none: the hint
    only speeds the search up, so what is wrong with them is the locate stage's to report."""
    try:
        return LedProjection.for_camera(robot, camera, tf_edges, camera_params)
    except (PipelineError, ValueError):
        return None


def _joints_at(stamps: array, positions: array, n_joints: int, t_ns: int, max_gap_ns: int) -> tuple[float, ...] | None:
    """The joints at ``t_ns`` from the samples read so far (``positions`` row-major): linear between the two
    around it, else the nearest; None when no sample is within ``max_gap_ns``. For a search hint only (sync
    interpolates the dataset's joints from all the samples)."""
    i = bisect_left(stamps, t_ns)  # stamps[i - 1] < t_ns <= stamps[i] where those exist, sorted or not
    if 0 < i < len(stamps):
        before, after = stamps[i - 1], stamps[i]
        if min(t_ns - before, after - t_ns) > max_gap_ns:
            return None
        w = (t_ns - before) / (after - before)
        previous, following = positions[(i - 1) * n_joints : i * n_joints], positions[i * n_joints : (i + 1) * n_joints]
        return tuple(a + w * (b - a) for a, b in zip(previous, following, strict=True))
    if not stamps:
        return None
    k = 0 if i == 0 else len(stamps) - 1
    return tuple(positions[k * n_joints : (k + 1) * n_joints]) if abs(stamps[k] - t_ns) <= max_gap_ns else None


def _bracketed(stamps: array, t_ns: int, max_gap_ns: int) -> bool:
    """Whether the samples read so far have one at most ``max_gap_ns`` before ``t_ns`` and one at most that
    after it (``stamps`` in the order read: sorted where it matters, as :func:`_joints_at` reads them)."""
    i = bisect_left(stamps, t_ns)
    return 0 < i < len(stamps) and max(t_ns - stamps[i - 1], stamps[i] - t_ns) <= max_gap_ns


def _median_rate_hz(stamps_ns: np.ndarray) -> float | None:
    """Median rate from header stamps (sorted, duplicates ignored); None with fewer than two distinct stamps."""
    steps = np.diff(np.unique(stamps_ns[stamps_ns > 0]))
    return float(1e9 / np.median(steps)) if steps.size else None


def _deprojected_table(rows: list[tuple]) -> Frame:
    """The online node's points (stamp, log time, frame_id, x, y, z per message) as columns."""
    cols = list(zip(*rows, strict=True)) if rows else [()] * 6
    return Frame(
        {
            "stamp_ns": np.array(cols[0], dtype=np.int64),
            "log_time_ns": np.array(cols[1], dtype=np.int64),
            "frame_id": objects(cols[2]),
            "x": np.array(cols[3], dtype=np.float64),
            "y": np.array(cols[4], dtype=np.float64),
            "z": np.array(cols[5], dtype=np.float64),
        },
        length=len(rows),
    )


def _frames_table(kept: _FrameColumns) -> Frame:
    n = len(kept)
    df = Frame(
        {
            "stamp_ns": np.array(kept.stamp_ns, dtype=np.int64),
            "log_time_ns": np.array(kept.log_time_ns, dtype=np.int64),
            "led_found": np.frombuffer(kept.led_found, dtype=np.uint8).astype(bool),
            "decoded": np.frombuffer(kept.decoded, dtype=np.uint8).astype(bool),
        }
    )
    for col in _FLOAT_COLUMNS:
        df[col] = np.array(kept.floats[col], dtype=np.float64)
    df["led_core_area_px"] = np.array(kept.led_core_area_px, dtype=np.int64)
    df["led_hint_u"] = np.array(kept.hint_u, dtype=np.float64)
    df["led_hint_v"] = np.array(kept.hint_v, dtype=np.float64)
    df["led_hint_depth_m"] = np.array(kept.hint_depth_m, dtype=np.float64)
    flags = np.frombuffer(kept.led_flags, dtype=np.uint8)
    df["led_occluded"] = (flags & 1).astype(bool)
    df["led_alt_occluded"] = (flags & 2).astype(bool)
    df["has_depth"] = np.frombuffer(kept.has_depth, dtype=np.uint8).astype(bool)
    df["depth_stamp_ns"] = np.array(kept.depth_stamp_ns, dtype=np.int64)
    df["window_u0"] = np.array(kept.window_u0, dtype=np.int64)
    df["window_v0"] = np.array(kept.window_v0, dtype=np.int64)
    df["depth_window"] = objects(kept.windows)
    alt = [kept.alt_windows.get(i, (b"", -1, -1)) for i in range(n)]
    df["alt_depth_window"] = objects([w for w, _, _ in alt])
    df["alt_window_u0"] = np.array([u0 for _, u0, _ in alt], dtype=np.int64)
    df["alt_window_v0"] = np.array([v0 for _, _, v0 in alt], dtype=np.int64)
    df["crop"] = objects(kept.crops if len(kept.crops) == n else [b""] * n)
    df["thumbnail"] = objects(kept.thumbnails if len(kept.thumbnails) == n else [b""] * n)
    # frame_index: color frames in header-stamp order (log order breaks ties)
    order = np.lexsort((df["log_time_ns"], df["stamp_ns"]))
    df = df.take(order)
    return Frame({"frame_index": np.arange(n, dtype=np.int32), **{k: df[k] for k in df.columns}}, length=n)
