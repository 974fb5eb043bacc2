"""The baseline of bench/bench_pipeline.py: the script a lab user would write for LED-vs-FK samples.

Straightforward code of the usual kind, not deliberately slow: rosbags' AnyReader over the recording
(MCAP, ROS 1 bag or rosbag2), every message deserialised, and per color frame an HSV threshold for red
(cv2.cvtColor + two cv2.inRange) with the brightest red pixel (cv2.minMaxLoc) as the LED, the depth
pixel under it from the depth frame with the same header stamp, the nearest joint sample by header
stamp and forward kinematics per frame with numpy 4x4 matrices. One thread, no batching.

Run:  .venv/bin/python bench/naive_script.py REC [--robot robots/hex7bot_left.yaml] [--out samples.csv]
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import cv2
import numpy as np
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

ROOT = Path(__file__).resolve().parents[1]
JOINTS = "/left_arm/joint_states"
COLOR = "/camera/color/image_raw"
DEPTH = "/camera/aligned_depth_to_color/image_raw"
CAMERA_INFO = "/camera/color/camera_info"
TF_STATIC = "/tf_static"
ALLOW_RMSE_M = 0.025
X_RANGE_M = 1.0
KEEP_DEPTH_FRAMES = 10  # depth frames kept while their color frame may still come


def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def dh_link(a: float, alpha: float, d: float, theta: float) -> np.ndarray:
    """Modified DH: RotX(alpha) TransX(a) RotZ(theta) TransZ(d)."""
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -sa * d],
            [st * sa, ct * sa, ca, ca * d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def xyz_rpy_matrix(xyz, rpy) -> np.ndarray:
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3] = rz @ ry @ rx
    m[:3, 3] = xyz
    return m


def quaternion_matrix(t) -> np.ndarray:
    x, y, z, w = t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = [t.translation.x, t.translation.y, t.translation.z]
    return m


def fk_position(robot: dict, q: np.ndarray) -> np.ndarray:
    m = xyz_rpy_matrix(robot["base"]["xyz"], robot["base"]["rpy"])
    for joint, angle in zip(robot["joints"], q, strict=True):
        m = m @ dh_link(joint["a"], joint["alpha"], joint["d"], angle + joint["offset"])
    m = m @ xyz_rpy_matrix(robot["tool"]["xyz"], robot["tool"]["rpy"])
    return m[:3, 3]


def find_led(msg, msgtype: str) -> tuple[int, int] | None:
    """The brightest red pixel (u, v), or None."""
    if msgtype.endswith("CompressedImage"):
        bgr = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    else:
        img = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, 3)
        hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV if msg.encoding == "bgr8" else cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, (0, 70, 60), (10, 255, 255)) | cv2.inRange(hsv, (170, 70, 60), (180, 255, 255))
    _, max_value, _, max_loc = cv2.minMaxLoc(hsv[:, :, 2], mask)
    return max_loc if max_value > 0 else None


def depth_m(msg, u: int, v: int) -> float:
    if msg.encoding == "32FC1":
        return float(np.frombuffer(msg.data, np.float32).reshape(msg.height, msg.width)[v, u])
    return float(np.frombuffer(msg.data, np.uint16).reshape(msg.height, msg.width)[v, u]) / 1000.0


def process(path: str | Path, robot_path: str | Path = ROOT / "robots" / "hex7bot_left.yaml") -> list[dict]:
    """One row per color frame: stamp, LED pixel, depth, camera and FK positions, RMSE, status."""
    robot = yaml.safe_load(Path(robot_path).read_text())
    names = [j["name"] for j in robot["joints"]]
    joint_stamps, joint_positions = [], []
    leds = {}  # color stamp -> (u, v) or None
    depths = {}  # color stamp -> depth (m)
    recent_depth = {}  # depth stamp -> message
    camera_k = None
    tf = {}
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            topic = connection.topic
            if topic == JOINTS:
                index = {n: i for i, n in enumerate(msg.name)}
                joint_stamps.append(stamp_ns(msg.header))
                joint_positions.append([msg.position[index[n]] for n in names])
            elif topic == COLOR:
                stamp = stamp_ns(msg.header)
                leds[stamp] = find_led(msg, connection.msgtype)
                if leds[stamp] is not None and stamp in recent_depth:
                    u, v = leds[stamp]
                    depths[stamp] = depth_m(recent_depth[stamp], u, v)
            elif topic == DEPTH:
                stamp = stamp_ns(msg.header)
                recent_depth[stamp] = msg
                if len(recent_depth) > KEEP_DEPTH_FRAMES:
                    del recent_depth[next(iter(recent_depth))]
                if leds.get(stamp) is not None and stamp not in depths:
                    u, v = leds[stamp]
                    depths[stamp] = depth_m(msg, u, v)
            elif topic == CAMERA_INFO and camera_k is None:
                camera_k = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=float).reshape(3, 3)
            elif topic == TF_STATIC:
                for t in msg.transforms:
                    tf[(t.header.frame_id, t.child_frame_id)] = quaternion_matrix(t.transform)
    world2link = tf.get(("world", "camera_link"), xyz_rpy_matrix([0.0, 0.018, 0.435], [0.0, 0.0, 0.0]))
    optical2world = world2link @ tf.get(("camera_link", "camera_color_optical_frame"), np.eye(4))
    order = np.argsort(joint_stamps)
    joint_stamps = np.asarray(joint_stamps)[order]
    joint_positions = np.asarray(joint_positions)[order]
    fx, fy, cx, cy = camera_k[0, 0], camera_k[1, 1], camera_k[0, 2], camera_k[1, 2]
    rows = []
    for stamp in sorted(leds):
        i = int(np.searchsorted(joint_stamps, stamp))
        i = min(range(max(i - 1, 0), min(i + 1, len(joint_stamps))), key=lambda k: abs(joint_stamps[k] - stamp))
        fk = fk_position(robot, joint_positions[i])
        row = {"stamp_ns": stamp, "fk_x": fk[0], "fk_y": fk[1], "fk_z": fk[2]}
        led, z = leds[stamp], depths.get(stamp, 0.0)
        if led is None:
            row["status"] = "led_not_found"
        elif not z > 0:
            row["status"] = "depth_invalid"
        else:
            u, v = led
            cam = optical2world @ np.array([(u - cx) * z / fx, (v - cy) * z / fy, z, 1.0])
            rmse = math.sqrt(float(np.sum((cam[:3] - fk) ** 2)) / 3.0)
            row.update(u=u, v=v, depth_m=z, cam_x=cam[0], cam_y=cam[1], cam_z=cam[2], rmse=rmse)
            row["status"] = "x_out_of_range" if cam[0] > X_RANGE_M else "accepted" if rmse <= ALLOW_RMSE_M else "rmse"
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recording")
    parser.add_argument("--robot", default=str(ROOT / "robots" / "hex7bot_left.yaml"))
    parser.add_argument("--out", help="CSV to write")
    args = parser.parse_args()
    rows = process(args.recording, args.robot)
    if args.out:
        with open(args.out, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=sorted({k for r in rows for k in r}))
            writer.writeheader()
            writer.writerows(rows)
    accepted = sum(r["status"] == "accepted" for r in rows)
    print(f"{len(rows)} frames, {accepted} accepted")


if __name__ == "__main__":
    main()
