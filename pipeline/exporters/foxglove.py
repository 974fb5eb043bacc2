"""A run as one MCAP file for the Foxglove app: what the pipeline saw and decided, frame by frame.

Written with the Foxglove SDK (``foxglove-sdk``: its message schemas, protobuf-encoded, and its MCAP writer).
Every message is stamped with the color frame's header stamp (log time = header stamp), so all topics line up
on Foxglove's timeline. Topics:

- ``/camera/color/image/compressed`` (``foxglove.CompressedImage`` jpeg, the default) or ``/camera/color/image``
  (``foxglove.RawImage`` rgb8, ``image_format="raw"``) and ``/camera/color/camera_info``
  (``foxglove.CameraCalibration``), in the camera's optical frame;
- ``/camera/color/annotations`` (``foxglove.ImageAnnotations``): the detected LED (a circle, green when the frame
  was accepted, orange otherwise), the FK prediction projected into the image (a blue cross) with a line from the
  detection to it, and the status, RMSE and frame as text;
- ``/tf`` (``foxglove.FrameTransforms``): world -> camera optical frame and world -> arm base (static, logged
  with the first frame), and per frame the arm's links base -> link_1 ... link_6 -> led_fk from the joints;
- ``/armpipe/points`` (``foxglove.SceneUpdate``): the camera-derived LED position and the FK position as spheres
  in the world frame, joined by a line (the residual);
- ``/armpipe/frame`` (JSON, schema inline): per frame recording, frame index, status (and its code in the
  CONTRACT's order), RMSE, the residual camera minus FK per axis, the LED pixel, split; plottable.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.exporters._run import (
    Camera,
    ExportError,
    Run,
    RunRecording,
    camera_of,
    iter_frames,
    load_run,
)
from pipeline.geometry.robot import Robot
from pipeline.geometry.transforms import FloatArray
from pipeline.io.atomic import atomic_path
from pipeline.io.tables import CAMERA_COLUMNS, JOINT_COLUMNS, POSE_COLUMNS

STATUSES = ("led_not_found", "depth_invalid", "no_joint_state", "x_out_of_range", "rmse_above_gate", "accepted")
WORLD_FRAME = "world"
BASE_FRAME = "arm_base"
LINK_FRAMES = tuple(f"arm_link_{i}" for i in range(1, 7))
LED_FK_FRAME = "led_fk"
TOPIC_IMAGE = "/camera/color/image"
TOPIC_CAMERA_INFO = "/camera/color/camera_info"
TOPIC_ANNOTATIONS = "/camera/color/annotations"
TOPIC_TF = "/tf"
TOPIC_POINTS = "/armpipe/points"
TOPIC_FRAME = "/armpipe/frame"
IMAGE_FORMATS = ("jpeg", "raw")

FRAME_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "armpipe.Frame",
    "description": "One color frame of an armpipe run: what the gate decided and the figures it used.",
    "properties": {
        "recording": {"type": "string"},
        "frame_index": {"type": "integer"},
        "stamp_ns": {"type": "integer"},
        "status": {"type": "string", "enum": list(STATUSES)},
        "status_code": {"type": "integer", "description": "index in " + ", ".join(STATUSES)},
        "accepted": {"type": "boolean"},
        "rmse_m": {"type": ["number", "null"]},
        "residual_x_m": {"type": ["number", "null"], "description": "camera minus FK, world x"},
        "residual_y_m": {"type": ["number", "null"]},
        "residual_z_m": {"type": ["number", "null"]},
        "led_u_px": {"type": ["number", "null"]},
        "led_v_px": {"type": ["number", "null"]},
        "split": {"type": ["string", "null"]},
        "trajectory_id": {"type": ["string", "null"], "description": "64-bit hash, as text"},
    },
}


@dataclass(frozen=True)
class FoxgloveExport:
    """What ``export_foxglove`` wrote."""

    path: Path
    recordings: tuple[str, ...]
    frames: int


def export_foxglove(
    run_dir: Path,
    out: Path,
    robot: Robot | None,
    *,
    recordings: Sequence[str] | None = None,
    search: Sequence[Path] = (),
    image_format: str = "jpeg",
    jpeg_quality: int = 90,
) -> FoxgloveExport:
    """Write ``out`` (.mcap) from a run directory; ``robot`` (None: no link frames) gives the arm's frames."""
    foxglove = _import_foxglove()
    if image_format not in IMAGE_FORMATS:
        raise ExportError(f"unknown image format {image_format!r} (expected {' or '.join(IMAGE_FORMATS)})")
    run = load_run(run_dir)
    recs = run.recordings(recordings, search)
    _check_no_overlap(recs)
    run.refuse_output(Path(out), recs)
    out = Path(out)
    frames = 0
    with atomic_path(out) as tmp:
        context = foxglove.Context()  # a context of our own: nothing reaches the SDK's global sinks
        writer = foxglove.open_mcap(tmp, allow_overwrite=True, context=context)
        try:
            channels = _Channels(foxglove, context, image_format)
            for rec in recs:
                frames += _write_recording(channels, run, rec, robot, image_format, jpeg_quality)
        finally:
            writer.close()
    return FoxgloveExport(out, tuple(r.name for r in recs), frames)


def _import_foxglove() -> Any:
    try:
        import foxglove
        import foxglove.channels
        import foxglove.messages
    except ImportError as err:
        raise ExportError(f"the Foxglove SDK is not installed ({err}): pip install 'armpipe[export]'") from err
    return foxglove


def _check_no_overlap(recs: Sequence[RunRecording]) -> None:
    spans = sorted((int(r.rows["stamp_ns"].min()), int(r.rows["stamp_ns"].max()), r.name) for r in recs if len(r.rows))
    for (_, end_a, a), (start_b, _, b) in itertools.pairwise(spans):
        if start_b <= end_a:
            raise ExportError(f"recordings {a} and {b} overlap in time; export one at a time with --recording NAME")


class _Channels:
    """The SDK's typed channels, one per topic."""

    def __init__(self, foxglove: Any, context: Any, image_format: str) -> None:
        ch = foxglove.channels
        self.m = foxglove.messages
        if image_format == "raw":
            self.image = ch.RawImageChannel(TOPIC_IMAGE, context=context)
        else:
            self.image = ch.CompressedImageChannel(TOPIC_IMAGE + "/compressed", context=context)
        self.camera_info = ch.CameraCalibrationChannel(TOPIC_CAMERA_INFO, context=context)
        self.annotations = ch.ImageAnnotationsChannel(TOPIC_ANNOTATIONS, context=context)
        self.tf = ch.FrameTransformsChannel(TOPIC_TF, context=context)
        self.points = ch.SceneUpdateChannel(TOPIC_POINTS, context=context)
        self.frame = foxglove.Channel(TOPIC_FRAME, schema=FRAME_SCHEMA, context=context)


def _write_recording(
    ch: _Channels, run: Run, rec: RunRecording, robot: Robot | None, image_format: str, jpeg_quality: int
) -> int:
    import cv2

    m = ch.m
    camera = camera_of(rec, run)
    rows = rec.rows
    links = _link_transforms(robot, rows)
    fk_uv = camera.project(rows[list(POSE_COLUMNS[:3])].to_numpy(np.float64))
    n = 0
    for frame in iter_frames(rec, run.topics):
        row = rows.iloc[frame.row]
        t_ns = frame.stamp_ns
        ts = _timestamp(m, t_ns)
        if n == 0:
            ch.tf.log(m.FrameTransforms(transforms=_static_transforms(m, ts, camera, robot)), log_time=t_ns)
        ch.camera_info.log(_calibration(m, ts, camera), log_time=t_ns)
        image = frame.image
        if image_format == "raw":
            msg = m.RawImage(
                timestamp=ts,
                frame_id=camera.model.frame_id,
                width=image.shape[1],
                height=image.shape[0],
                encoding="rgb8",
                step=image.shape[1] * 3,
                data=image.tobytes(),
            )
        else:
            ok, buf = cv2.imencode(".jpg", image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
            if not ok:
                raise ExportError(f"recording {rec.name}: frame {row['frame_index']}: JPEG encoding failed")
            msg = m.CompressedImage(timestamp=ts, frame_id=camera.model.frame_id, data=buf.tobytes(), format="jpeg")
        ch.image.log(msg, log_time=t_ns)
        ch.annotations.log(_annotations(m, ts, rec.name, row, fk_uv[frame.row]), log_time=t_ns)
        if links is not None and np.all(np.isfinite(links[frame.row])):
            ch.tf.log(m.FrameTransforms(transforms=_arm_transforms(m, ts, links[frame.row])), log_time=t_ns)
        ch.points.log(_scene(m, ts, row), log_time=t_ns)
        ch.frame.log(_frame_record(rec.name, row), log_time=t_ns)
        n += 1
    return n


def _timestamp(m: Any, t_ns: int) -> Any:
    return m.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _finite(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _frame_record(recording: str, row: pd.Series) -> dict[str, Any]:
    status = str(row["status"])
    residual = [
        None if a is None or b is None else a - b
        for a, b in (
            (_finite(row.get(led)), _finite(row.get(fk)))
            for led, fk in zip(CAMERA_COLUMNS, POSE_COLUMNS[:3], strict=True)
        )
    ]
    trajectory = row.get("trajectory_id")
    split = row.get("split")
    return {
        "recording": recording,
        "frame_index": int(row["frame_index"]),
        "stamp_ns": int(row["stamp_ns"]),
        "status": status,
        "status_code": STATUSES.index(status) if status in STATUSES else -1,
        "accepted": status == "accepted",
        "rmse_m": _finite(row.get("rmse")),
        "residual_x_m": residual[0],
        "residual_y_m": residual[1],
        "residual_z_m": residual[2],
        "led_u_px": _finite(row.get("led_u")),
        "led_v_px": _finite(row.get("led_v")),
        "split": split if isinstance(split, str) else None,
        "trajectory_id": None if trajectory is None or pd.isna(trajectory) else str(int(trajectory)),
    }


def _color(m: Any, r: float, g: float, b: float, a: float = 1.0) -> Any:
    return m.Color(r=r, g=g, b=b, a=a)


def _status_color(m: Any, status: str) -> Any:
    return _color(m, 0.2, 0.85, 0.3) if status == "accepted" else _color(m, 1.0, 0.55, 0.1)


def _annotations(m: Any, ts: Any, recording: str, row: pd.Series, fk_uv: FloatArray) -> Any:
    status = str(row["status"])
    circles, points = [], []
    led_u, led_v = _finite(row.get("led_u")), _finite(row.get("led_v"))
    fk_ok = bool(np.all(np.isfinite(fk_uv)))
    if led_u is not None and led_v is not None:
        circles.append(
            m.CircleAnnotation(
                timestamp=ts,
                position=m.Point2(x=led_u, y=led_v),
                diameter=14.0,
                thickness=2.0,
                fill_color=_color(m, 0, 0, 0, 0),
                outline_color=_status_color(m, status),
            )
        )
    if fk_ok:
        u, v, r = float(fk_uv[0]), float(fk_uv[1]), 6.0
        corners = ((u - r, v - r), (u + r, v + r), (u - r, v + r), (u + r, v - r))  # two strokes of an X
        cross = [m.Point2(x=x, y=y) for x, y in corners]
        if led_u is not None and led_v is not None:
            cross += [m.Point2(x=led_u, y=led_v), m.Point2(x=u, y=v)]
        points.append(
            m.PointsAnnotation(
                timestamp=ts,
                type=m.PointsAnnotationType.LineList,
                points=cross,
                outline_color=_color(m, 0.25, 0.55, 1.0),
                thickness=2.0,
            )
        )
    rmse = _finite(row.get("rmse"))
    text = f"{recording} #{int(row['frame_index'])}  {status}"
    if rmse is not None:
        text += f"  rmse {rmse * 1000:.1f} mm"
    if led_u is None:
        text += "  (no detection)"
    texts = [
        m.TextAnnotation(
            timestamp=ts,
            position=m.Point2(x=6.0, y=18.0),
            text=text,
            font_size=14.0,
            text_color=_color(m, 1, 1, 1),
            background_color=_color(m, 0, 0, 0, 0.6),
        )
    ]
    return m.ImageAnnotations(circles=circles, points=points, texts=texts)


def _vector(m: Any, xyz: Any) -> Any:
    return m.Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _quaternion(m: Any, rotation: FloatArray) -> Any:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return m.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _transform(m: Any, ts: Any, parent: str, child: str, child2parent: FloatArray) -> Any:
    return m.FrameTransform(
        timestamp=ts,
        parent_frame_id=parent,
        child_frame_id=child,
        translation=_vector(m, child2parent[:3, 3]),
        rotation=_quaternion(m, child2parent[:3, :3]),
    )


def _static_transforms(m: Any, ts: Any, camera: Camera, robot: Robot | None) -> list[Any]:
    out = [_transform(m, ts, WORLD_FRAME, camera.model.frame_id, camera.optical2world)]
    if robot is not None:
        out.append(_transform(m, ts, WORLD_FRAME, BASE_FRAME, robot.base2world))
    return out


def _link_transforms(robot: Robot | None, rows: pd.DataFrame) -> FloatArray | None:
    """[N, 7, 4, 4]: link_1 in base, link_i in link_(i-1), led_fk in link_6 (NaN rows without joints)."""
    if robot is None:
        return None
    from pipeline.geometry.kinematics import link_transforms

    q = rows[list(JOINT_COLUMNS)].to_numpy(np.float64)
    links = link_transforms(robot.dh_table(), q)
    tool = np.broadcast_to(robot.tool2flange, (len(rows), 1, 4, 4))
    return np.concatenate([links, tool], axis=1)


def _arm_transforms(m: Any, ts: Any, links: FloatArray) -> list[Any]:
    frames = (BASE_FRAME, *LINK_FRAMES, LED_FK_FRAME)
    return [_transform(m, ts, frames[i], frames[i + 1], links[i]) for i in range(len(frames) - 1)]


def _calibration(m: Any, ts: Any, camera: Camera) -> Any:
    k = camera.model.K
    p = [k[0, 0], 0.0, k[0, 2], 0.0, 0.0, k[1, 1], k[1, 2], 0.0, 0.0, 0.0, 1.0, 0.0]
    return m.CameraCalibration(
        timestamp=ts,
        frame_id=camera.model.frame_id,
        width=camera.model.width,
        height=camera.model.height,
        distortion_model=camera.model.distortion_model,
        D=[float(x) for x in camera.model.D],
        K=[float(x) for x in k.reshape(-1)],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[float(x) for x in p],
    )


def _sphere(m: Any, xyz: Sequence[float], color: Any, size_m: float = 0.015) -> Any:
    return m.SpherePrimitive(
        pose=m.Pose(position=_vector(m, xyz), orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
        size=m.Vector3(x=size_m, y=size_m, z=size_m),
        color=color,
    )


def _scene(m: Any, ts: Any, row: pd.Series) -> Any:
    """Two entities replaced every frame (same ids): the camera-derived LED and the FK position, with the line
    between them on the camera entity. A missing position leaves its entity empty (nothing shown)."""
    led = [_finite(row.get(c)) for c in CAMERA_COLUMNS]
    fk = [_finite(row.get(c)) for c in POSE_COLUMNS[:3]]
    have_led, have_fk = all(v is not None for v in led), all(v is not None for v in fk)
    status = str(row["status"])
    camera_entity: dict[str, Any] = {"spheres": [], "lines": []}
    if have_led:
        camera_entity["spheres"].append(_sphere(m, led, _status_color(m, status)))  # type: ignore[arg-type]
        if have_fk:
            camera_entity["lines"].append(
                m.LinePrimitive(
                    type=m.LinePrimitiveLineType.LineStrip,
                    pose=m.Pose(position=m.Vector3(x=0.0, y=0.0, z=0.0), orientation=m.Quaternion(x=0, y=0, z=0, w=1)),
                    thickness=2.0,
                    scale_invariant=True,
                    points=[m.Point3(x=led[0], y=led[1], z=led[2]), m.Point3(x=fk[0], y=fk[1], z=fk[2])],
                    color=_color(m, 1, 1, 1, 0.8),
                )
            )
    fk_spheres = [_sphere(m, fk, _color(m, 0.25, 0.55, 1.0))] if have_fk else []  # type: ignore[arg-type]
    return m.SceneUpdate(
        entities=[
            m.SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id="led_camera", frame_locked=False, **camera_entity),
            m.SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id="led_fk", frame_locked=False, spheres=fk_spheres),
        ]
    )
