"""The camera's pose in the world, and where forward kinematics puts the LED in the color image.

The pose is what the locate stage deprojects with (``camera.source``: the recording's /tf_static, params, or a
calibration). Ingest takes the recording's /tf_static pose (else params'), the robot and the camera's
intrinsics to give the LED tracker (:class:`pipeline.vision.detect.LedTracker`) a second window to search before it
falls back to a full-frame search: the LED's FK projection at the frame's stamp.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import DataError
from pipeline.geometry.kinematics import tool2world
from pipeline.geometry.robot import Robot
from pipeline.geometry.transforms import FloatArray, invert_transform, optical2link_transform, transform_from_xyz_rpy
from pipeline.params import CameraParams, Pose
from pipeline.readers.messages import TransformTree
from pipeline.records import CameraModel, TransformEdge

MIN_DEPTH_M = 0.01  # a projected LED nearer than this to the camera (or behind it) has no pixel


def optical2world_from_pose(pose: Pose) -> FloatArray:
    """The optical frame in the world from a world -> camera_link pose (ROS camera_link convention)."""
    return transform_from_xyz_rpy(pose.xyz, pose.rpy) @ optical2link_transform()


def camera_optical2world(
    camera_model: CameraModel | None,
    tf_edges: Sequence[TransformEdge],
    camera: CameraParams,
    calibrated: Pose | None = None,
) -> tuple[FloatArray, str, list[str]]:
    """The optical frame in the world, where it came from, and a problem line when it fell back to params.

    ``camera_model`` names the optical frame (its camera_info's frame_id, else ``camera.optical_frame``);
    ``tf_edges`` are the recording's /tf_static transforms."""
    if camera.source == "calibrated":
        if calibrated is not None:
            return optical2world_from_pose(calibrated), "calibrated", []
        # before a calibration exists (the first pass), the measured pose: /tf_static, else params
        camera = dataclasses.replace(camera, source="tf_static")
    problems: list[str] = []
    if camera.source == "tf_static":
        optical = (camera_model.frame_id if camera_model and camera_model.frame_id else "") or camera.optical_frame
        if tf_edges:
            tree = TransformTree()
            for edge in tf_edges:
                tree.add(edge)
            try:
                return tree.lookup(camera.world_frame, optical), "tf_static", []
            except DataError:
                problems.append(
                    f"/tf_static has no {camera.world_frame} -> {optical} chain: camera pose taken from params "
                    "camera.world_to_camera_link"
                )
        else:
            problems.append(
                "no /tf_static in the recording: camera pose taken from params camera.world_to_camera_link "
                "(set camera.source: params to make this the intent)"
            )
    return optical2world_from_pose(camera.world_to_camera_link), "params", problems


@dataclass(frozen=True)
class LedProjection:
    """The LED's pixel for joint values: nominal FK, the camera pose, the pinhole intrinsics.

    Lens distortion is left out: the pixel is the centre of a search window (``detect.HINT_WINDOW_SCALE``
    times ``detect.track_window_px``: 80 px), and a RealSense color stream's distortion moves a pixel by far
    less; a wrong camera pose or a miscalibrated arm only makes the window miss, and the tracker then
    searches the whole frame."""

    robot: Robot = field(repr=False)
    world2optical: FloatArray = field(repr=False)  # [4, 4]
    K: FloatArray = field(repr=False)  # [3, 3]
    width: int
    height: int

    @classmethod
    def for_camera(
        cls, robot: Robot, camera_model: CameraModel, tf_edges: Sequence[TransformEdge], camera: CameraParams
    ) -> LedProjection:
        """The projection through the recording's /tf_static camera pose, else params'
        ``camera.world_to_camera_link``, whatever ``camera.source`` says: a calibrated pose is not known while
        ingesting, and reading only the frame names and that pose keeps ingest's output (and the DVC ingest
        stage's params) independent of ``camera.source``, which the locate stage reads."""
        optical2world, _, _ = camera_optical2world(
            camera_model, tf_edges, dataclasses.replace(camera, source="tf_static")
        )
        return cls(
            robot,
            invert_transform(optical2world),
            np.asarray(camera_model.K, dtype=np.float64).reshape(3, 3),
            int(camera_model.width),
            int(camera_model.height),
        )

    def pixel(self, joints_rad: Sequence[float]) -> tuple[float, float] | None:
        """(u, v) of the LED for these joints, or None when it projects behind the camera or off the image."""
        found = self.pixel_depth(joints_rad)
        return None if found is None else (found[0], found[1])

    def pixel_depth(self, joints_rad: Sequence[float]) -> tuple[float, float, float] | None:
        """(u, v, depth along the optical axis in m) of the LED for these joints, or None as :meth:`pixel`."""
        led_world = tool2world(self.robot, np.asarray(joints_rad, dtype=np.float64)[None, :])[0, :3, 3]
        x, y, z = self.world2optical[:3, :3] @ led_world + self.world2optical[:3, 3]
        if not z >= MIN_DEPTH_M:  # (NaN joints give NaN: no pixel either)
            return None
        K = self.K
        u = float(K[0, 0] * x / z + K[0, 1] * y / z + K[0, 2])
        v = float(K[1, 1] * y / z + K[1, 2])
        if not (math.isfinite(u) and math.isfinite(v) and 0.0 <= u < self.width and 0.0 <= v < self.height):
            return None
        return u, v, float(z)
