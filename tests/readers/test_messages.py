"""Message decoding to numpy, for objects from every decoder: rosbags (ROS 2 and ROS 1 Noetic types,
deserialised from the bytes a writer produced) and mcap_ros2 / mcap_ros1 (decoded from MCAP files)."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory as Ros1DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from recording_writers import MESSAGE_JOINT_ORDER, START_NS, Builder, Event, sample_stream, write_recording

from pipeline.errors import DataError, DecodeError
from pipeline.geometry.transforms import invert_transform, transform_from_quaternion, transform_from_xyz_rpy
from pipeline.readers.messages import (
    TransformTree,
    camera_model,
    color_image,
    compressed_to_array,
    depth_image,
    header_stamp_ns,
    image_to_array,
    joint_positions,
    point_xyz,
    tf_edges,
)
from pipeline.records import TransformEdge

FLAVOURS = ("rosbags-ros2", "rosbags-ros1", "mcap_ros2", "mcap_ros1")
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
RNG = np.random.default_rng(11)


def decoded(events: list[Event], flavour: str, folder: Path) -> list[Any]:
    """``events`` as message objects of one decoder."""
    if flavour.startswith("rosbags"):
        builder = Builder(ros1=flavour.endswith("ros1"))
        deserialize = builder.store.deserialize_ros1 if builder.ros1 else builder.store.deserialize_cdr
        return [deserialize(memoryview(builder.serialize(e)), e.msgtype) for e in events]
    fmt = "mcap-ros1" if flavour == "mcap_ros1" else "mcap-ros2"
    factory = Ros1DecoderFactory() if flavour == "mcap_ros1" else Ros2DecoderFactory()
    path = write_recording(events, folder / f"{flavour}.mcap", fmt)
    with path.open("rb") as stream:
        return [
            item.decoded_message for item in make_reader(stream, decoder_factories=[factory]).iter_decoded_messages()
        ]


def event(msgtype: str, fields: dict[str, Any], index: int = 0) -> Event:
    return Event("/t", msgtype, START_NS + index, {"stamp": START_NS - 5, "frame": "cam", **fields})


@pytest.fixture(params=FLAVOURS)
def flavour(request: pytest.FixtureRequest) -> str:
    return request.param


def one(fields: dict[str, Any], flavour: str, folder: Path, msgtype: str = IMAGE) -> Any:
    return decoded([event(msgtype, fields)], flavour, folder)[0]


# -- stamps and joints -----------------------------------------------------------------------------------
def test_header_stamp_reads_every_decoder(flavour: str, tmp_path: Path) -> None:
    events = sample_stream(duration_s=0.1)
    messages = decoded(events, flavour, tmp_path)
    for e, msg in zip(events, messages, strict=True):
        assert header_stamp_ns(msg) == e.fields.get("stamp")  # TFMessage has no header: None


def test_joint_positions_are_picked_by_name_whatever_the_order(flavour: str, tmp_path: Path) -> None:
    positions = np.array([0.5, -1.0, 1.25, np.nan, 0.0, 2.0, -0.75])  # MESSAGE_JOINT_ORDER, gripper first
    fields = {"names": list(MESSAGE_JOINT_ORDER), "position": positions}
    msg = one(fields, flavour, tmp_path, "sensor_msgs/msg/JointState")
    by_name = dict(zip(MESSAGE_JOINT_ORDER, positions, strict=True))
    names = ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"]
    got = joint_positions(msg, names)
    assert got.dtype == np.float64 and got.shape == (6,)
    np.testing.assert_array_equal(got, [by_name[n] for n in names])  # NaN stays NaN
    with pytest.raises(DataError, match="lacks joints joint_7, elbow"):
        joint_positions(msg, ["joint_1", "joint_7", "elbow"])


def test_a_joint_named_twice_is_refused_not_one_of_its_positions_picked(flavour: str, tmp_path: Path) -> None:
    names = ["joint_1", "joint_2", "joint_3", "joint_1", "joint_4", "joint_5", "joint_6", "gripper", "gripper"]
    fields = {"names": names, "position": np.arange(len(names), dtype=np.float64)}
    msg = one(fields, flavour, tmp_path, "sensor_msgs/msg/JointState")
    with pytest.raises(DataError, match=r"^JointState names joint_1 more than once \(it has joint_1, joint_2, "):
        joint_positions(msg, [f"joint_{i}" for i in range(1, 7)])
    np.testing.assert_array_equal(joint_positions(msg, ["joint_2", "joint_3"]), [1.0, 2.0])  # gripper twice: no matter


# -- raw images ------------------------------------------------------------------------------------------
def test_rgb8_is_returned_without_copying(flavour: str, tmp_path: Path) -> None:
    pixels = RNG.integers(0, 256, (6, 5, 3), dtype=np.uint8)
    msg = one({"encoding": "rgb8", "pixels": pixels}, flavour, tmp_path)
    got = image_to_array(msg)
    np.testing.assert_array_equal(got, pixels)
    assert not got.flags.owndata
    assert np.shares_memory(got, np.frombuffer(msg.data, np.uint8) if isinstance(msg.data, bytes) else msg.data)


def test_padded_rows_are_honoured(flavour: str, tmp_path: Path) -> None:
    pixels = RNG.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    depth = RNG.integers(0, 60000, (4, 5), dtype=np.uint16)
    color_msg = one({"encoding": "rgb8", "pixels": pixels, "step": 5 * 3 + 9}, flavour, tmp_path)
    depth_msg = decoded([event(IMAGE, {"encoding": "16UC1", "pixels": depth, "step": 5 * 2 + 6})], flavour, tmp_path)[0]
    np.testing.assert_array_equal(image_to_array(color_msg), pixels)
    np.testing.assert_array_equal(image_to_array(depth_msg), depth)


def test_bgr8_comes_back_as_rgb(flavour: str, tmp_path: Path) -> None:
    rgb = RNG.integers(0, 256, (3, 4, 3), dtype=np.uint8)
    msg = one({"encoding": "bgr8", "pixels": rgb[..., ::-1]}, flavour, tmp_path)
    np.testing.assert_array_equal(image_to_array(msg), rgb)
    np.testing.assert_array_equal(color_image(msg, IMAGE), rgb)


def test_rgba_and_bgra_drop_alpha(tmp_path: Path) -> None:
    rgb = RNG.integers(0, 256, (3, 4, 3), dtype=np.uint8)
    alpha = np.full((3, 4, 1), 255, np.uint8)
    rgba = one({"encoding": "rgba8", "pixels": np.concatenate([rgb, alpha], axis=2)}, "rosbags-ros2", tmp_path)
    bgra = one(
        {"encoding": "bgra8", "pixels": np.concatenate([rgb[..., ::-1], alpha], axis=2)}, "rosbags-ros2", tmp_path
    )
    np.testing.assert_array_equal(image_to_array(rgba), rgb)
    np.testing.assert_array_equal(image_to_array(bgra), rgb)


def test_mono8_is_two_dimensional(flavour: str, tmp_path: Path) -> None:
    gray = RNG.integers(0, 256, (5, 7), dtype=np.uint8)
    msg = one({"encoding": "mono8", "pixels": gray}, flavour, tmp_path)
    got = color_image(msg, IMAGE)
    assert got.shape == (5, 7)
    np.testing.assert_array_equal(got, gray)


def test_16uc1_little_endian_is_a_view_in_millimetres(flavour: str, tmp_path: Path) -> None:
    depth = RNG.integers(0, 65536, (4, 6), dtype=np.uint16)
    msg = one({"encoding": "16UC1", "pixels": depth.astype("<u2")}, flavour, tmp_path)
    got, metres_per_unit = depth_image(msg, IMAGE)
    assert got.dtype == np.uint16 and metres_per_unit == 0.001
    np.testing.assert_array_equal(got, depth)
    assert not got.flags.owndata


def test_16uc1_big_endian_is_converted_to_native_order(flavour: str, tmp_path: Path) -> None:
    depth = RNG.integers(0, 65536, (4, 6), dtype=np.uint16)
    msg = one({"encoding": "16UC1", "pixels": depth.astype(">u2"), "is_bigendian": 1}, flavour, tmp_path)
    got = image_to_array(msg)
    assert got.dtype == np.dtype(np.uint16)  # native
    np.testing.assert_array_equal(got, depth)


def test_32fc1_is_metres_with_nan_kept(flavour: str, tmp_path: Path) -> None:
    depth = RNG.uniform(0.2, 3.0, (3, 5)).astype(np.float32)
    depth[1, 2] = np.nan
    msg = one({"encoding": "32FC1", "pixels": depth}, flavour, tmp_path)
    got, metres_per_unit = depth_image(msg, "sensor_msgs/Image")  # ROS 1 spelling of the type is accepted
    assert got.dtype == np.float32 and metres_per_unit == 1.0
    np.testing.assert_array_equal(got, depth)


def _ros2_image(**fields: Any) -> Any:
    builder = Builder(ros1=False)
    defaults = {
        "height": 2,
        "width": 3,
        "encoding": "rgb8",
        "is_bigendian": 0,
        "step": 9,
        "data": np.zeros(18, np.uint8),
    }
    defaults.update(fields)
    return builder.types[IMAGE](header=builder.header(0, "cam"), **defaults)


def test_image_size_mismatch_and_unknown_encoding_raise_decode_error() -> None:
    with pytest.raises(DecodeError, match=r"3x2 rgb8 image: 17 bytes of data, step x height needs 18"):
        image_to_array(_ros2_image(data=np.zeros(17, np.uint8)))
    with pytest.raises(DecodeError, match="step 8 is less than a row"):
        image_to_array(_ros2_image(step=8))
    with pytest.raises(DecodeError, match="unsupported image encoding 'yuv422'"):
        image_to_array(_ros2_image(encoding="yuv422"))
    with pytest.raises(DecodeError, match="expected a color image, got encoding '16UC1'"):
        color_image(_ros2_image(encoding="16UC1", step=6, data=np.zeros(12, np.uint8)), IMAGE)
    with pytest.raises(DecodeError, match="expected a depth image"):
        depth_image(_ros2_image(), IMAGE)
    with pytest.raises(DecodeError, match="unsupported color image type"):
        color_image(_ros2_image(), "sensor_msgs/msg/PointCloud2")


# -- compressed images ------------------------------------------------------------------------------------
def _encoded(extension: str, image: np.ndarray) -> np.ndarray:
    ok, data = cv2.imencode(extension, image)
    assert ok
    return data.reshape(-1)


def test_jpeg_and_png_color_come_back_as_rgb(flavour: str, tmp_path: Path) -> None:
    yy, xx = np.mgrid[0:16, 0:24]
    rgb = np.stack([xx * 10, yy * 15, 255 - xx * 10], axis=2).astype(np.uint8)
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    jpeg, png = decoded(
        [
            event(COMPRESSED, {"format": "rgb8; jpeg compressed bgr8", "data": _encoded(".jpg", bgr)}, 0),
            event(COMPRESSED, {"format": "png", "data": _encoded(".png", bgr)}, 1),
        ],
        flavour,
        tmp_path,
    )
    got = color_image(jpeg, COMPRESSED)
    assert got.shape == (16, 24, 3) and got.dtype == np.uint8
    assert np.abs(got.astype(int) - rgb).mean() < 4
    np.testing.assert_array_equal(compressed_to_array(png), rgb)


def test_mono_png_stays_single_channel(tmp_path: Path) -> None:
    gray = RNG.integers(0, 256, (6, 8), dtype=np.uint8)
    msg = one(
        {"format": "mono8; png compressed mono8", "data": _encoded(".png", gray)}, "mcap_ros2", tmp_path, COMPRESSED
    )
    np.testing.assert_array_equal(color_image(msg, COMPRESSED), gray)


def test_16bit_png_depth_is_millimetres(flavour: str, tmp_path: Path) -> None:
    depth = RNG.integers(0, 65536, (6, 8), dtype=np.uint16)
    msg = one({"format": "16UC1; png compressed", "data": _encoded(".png", depth)}, flavour, tmp_path, COMPRESSED)
    got, metres_per_unit = depth_image(msg, COMPRESSED)
    assert got.dtype == np.uint16 and metres_per_unit == 0.001
    np.testing.assert_array_equal(got, depth)


def _compressed_depth_payload(png: np.ndarray, quant_a: float = 0.0, quant_b: float = 0.0) -> np.ndarray:
    header = struct.pack("<iff", 0, quant_a, quant_b)  # ConfigHeader: format INV_DEPTH, depthParam[2]
    return np.concatenate([np.frombuffer(header, np.uint8), png])


def test_compressed_depth_16uc1_skips_its_config_header(flavour: str, tmp_path: Path) -> None:
    depth = RNG.integers(0, 65536, (5, 9), dtype=np.uint16)
    payload = _compressed_depth_payload(_encoded(".png", depth))
    msg = one({"format": "16UC1; compressedDepth", "data": payload}, flavour, tmp_path, COMPRESSED)
    got, metres_per_unit = depth_image(msg, COMPRESSED)
    assert metres_per_unit == 0.001
    np.testing.assert_array_equal(got, depth)


def test_compressed_depth_32fc1_undoes_the_inverse_depth_quantisation(tmp_path: Path) -> None:
    depth_max, depth_quantization = 10.0, 100.0  # compressed_depth_image_transport's defaults
    quant_a = np.float32(depth_quantization * (depth_quantization + 1.0))
    quant_b = np.float32(1.0 - quant_a / depth_max)
    depth = RNG.uniform(0.3, 3.0, (5, 9)).astype(np.float32)
    depth[2, 3] = np.nan
    inverse = np.where(np.isfinite(depth), quant_a / depth + quant_b, 0).astype(np.uint16)
    payload = _compressed_depth_payload(_encoded(".png", inverse), float(quant_a), float(quant_b))
    msg = one({"format": "32FC1; compressedDepth png", "data": payload}, "rosbags-ros2", tmp_path, COMPRESSED)
    got, metres_per_unit = depth_image(msg, COMPRESSED)
    assert got.dtype == np.float32 and metres_per_unit == 1.0
    assert np.isnan(got[2, 3])
    valid = np.isfinite(depth)
    np.testing.assert_allclose(got[valid], depth[valid], rtol=0.002)


def test_undecodable_compressed_images_raise_decode_error(tmp_path: Path) -> None:
    builder = Builder(ros1=False)

    def compressed(fmt: str, data: np.ndarray) -> Any:
        return builder.types[COMPRESSED](header=builder.header(0, ""), format=fmt, data=data)

    png16 = _encoded(".png", np.zeros((2, 2), np.uint16))
    with pytest.raises(DecodeError, match="RVL codec"):
        compressed_to_array(compressed("16UC1; compressedDepth rvl", _compressed_depth_payload(png16)), depth=True)
    with pytest.raises(DecodeError, match="JPEG"):
        compressed_to_array(compressed("jpeg", _encoded(".jpg", np.zeros((2, 2), np.uint8))), depth=True)
    with pytest.raises(DecodeError, match="cannot be decoded as an image"):
        compressed_to_array(compressed("jpeg", np.arange(64, dtype=np.uint8)))
    with pytest.raises(DecodeError, match="expected a 16-bit single-channel PNG"):
        compressed_to_array(compressed("png", _encoded(".png", np.zeros((2, 2), np.uint8))), depth=True)
    with pytest.raises(DecodeError, match="no PNG after the config header"):
        compressed_to_array(compressed("16UC1; compressedDepth", np.arange(40, dtype=np.uint8)), depth=True)


# -- camera, points, transforms --------------------------------------------------------------------------
def test_camera_model_reads_k_and_d_in_either_spelling(flavour: str, tmp_path: Path) -> None:
    k = [600.0, 0.0, 320.5, 0.0, 601.0, 240.25, 0.0, 0.0, 1.0]
    fields = {"width": 640, "height": 480, "k": k, "d": [0.1, -0.2, 0.001, 0.002, 0.03]}
    model = camera_model(one(fields, flavour, tmp_path, "sensor_msgs/msg/CameraInfo"))
    assert (model.width, model.height, model.frame_id, model.distortion_model) == (640, 480, "cam", "plumb_bob")
    np.testing.assert_array_equal(model.K, np.reshape(k, (3, 3)))
    np.testing.assert_array_equal(model.D, [0.1, -0.2, 0.001, 0.002, 0.03])
    assert (model.fx, model.fy, model.cx, model.cy) == (600.0, 601.0, 320.5, 240.25)


def test_point_xyz_gives_frame_and_position(flavour: str, tmp_path: Path) -> None:
    msg = one({"frame": "world", "xyz": [0.25, -0.5, 1.125]}, flavour, tmp_path, "geometry_msgs/msg/PointStamped")
    frame, xyz = point_xyz(msg)
    assert frame == "world"
    np.testing.assert_array_equal(xyz, [0.25, -0.5, 1.125])


def test_tf_edges_turn_transforms_into_child2parent_matrices(flavour: str, tmp_path: Path) -> None:
    q = [0.0, 0.0, np.sin(0.25), np.cos(0.25)]
    fields = {
        "transforms": [
            (5, "/world", "camera_link", [0.1, 0.2, 0.3], q),
            (5, "camera_link", "optical", [0, 0, 0], [0, 0, 0, 1]),
        ]
    }
    edges = tf_edges(one(fields, flavour, tmp_path, "tf2_msgs/msg/TFMessage"))
    assert [(e.parent, e.child) for e in edges] == [("world", "camera_link"), ("camera_link", "optical")]
    np.testing.assert_allclose(edges[0].child2parent, transform_from_quaternion([0.1, 0.2, 0.3], q))


def test_transform_tree_chains_frames_in_either_direction() -> None:
    world2link = transform_from_xyz_rpy([0.0, 0.018, 0.435], [0.0, 0.1, 0.2])
    optical2link = transform_from_xyz_rpy([0.0, 0.015, 0.0], [-np.pi / 2, 0.0, -np.pi / 2])
    tree = TransformTree()
    tree.add(TransformEdge("world", "camera_link", invert_transform(world2link)))  # link2world
    tree.add(TransformEdge("camera_link", "camera_color_optical_frame", optical2link))
    tree.add(TransformEdge("world", "table", transform_from_xyz_rpy([1, 0, 0], [0, 0, 0])))
    optical2world = tree.lookup("world", "camera_color_optical_frame")
    np.testing.assert_allclose(optical2world, invert_transform(world2link) @ optical2link, atol=1e-12)
    np.testing.assert_allclose(
        tree.lookup("camera_color_optical_frame", "world"), invert_transform(optical2world), atol=1e-12
    )
    np.testing.assert_allclose(
        tree.lookup("table", "camera_color_optical_frame"),
        invert_transform(transform_from_xyz_rpy([1, 0, 0], [0, 0, 0])) @ optical2world,
        atol=1e-12,
    )
    np.testing.assert_array_equal(tree.lookup("world", "world"), np.eye(4))
    assert tree.frames() == {"world", "camera_link", "camera_color_optical_frame", "table"}


def test_transform_tree_says_when_no_chain_exists() -> None:
    tree = TransformTree()
    tree.add(TransformEdge("world", "camera_link", np.eye(4)))
    tree.add(TransformEdge("base", "tool", np.eye(4)))
    with pytest.raises(DataError, match="unknown frame camera_color_optical_frame"):
        tree.lookup("world", "camera_color_optical_frame")
    with pytest.raises(DataError, match="no transform chain from tool to world"):
        tree.lookup("world", "tool")


def test_a_later_edge_replaces_an_earlier_one() -> None:
    tree = TransformTree()
    tree.add(TransformEdge("world", "camera_link", transform_from_xyz_rpy([1, 0, 0], [0, 0, 0])))
    tree.add(TransformEdge("camera_link", "world", transform_from_xyz_rpy([0, 2, 0], [0, 0, 0])))  # reversed
    np.testing.assert_allclose(tree.lookup("camera_link", "world"), transform_from_xyz_rpy([0, 2, 0], [0, 0, 0]))


def test_jpeg_decodes_straight_to_rgb_and_grayscale_jpeg_to_three_equal_channels(tmp_path: Path) -> None:
    rgb = np.zeros((16, 24, 3), np.uint8)
    rgb[:, :8] = (250, 10, 10)  # red on the left, as RGB
    rgb[:, 16:] = (10, 10, 250)
    jpeg = _encoded(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    msg = one({"format": "jpeg", "data": jpeg}, "mcap_ros2", tmp_path, COMPRESSED)
    got = color_image(msg, COMPRESSED)
    np.testing.assert_array_equal(got, cv2.cvtColor(cv2.imdecode(jpeg, cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB))
    assert got[8, 2, 0] > 200 and got[8, 2, 2] < 60

    gray_jpeg = _encoded(".jpg", rgb[:, :, 0])
    gray = one({"format": "mono8; jpeg compressed mono8", "data": gray_jpeg}, "mcap_ros2", tmp_path, COMPRESSED)
    got = color_image(gray, COMPRESSED)
    assert got.shape == (16, 24, 3)
    np.testing.assert_array_equal(got[:, :, 0], cv2.imdecode(gray_jpeg, cv2.IMREAD_UNCHANGED))
    np.testing.assert_array_equal(got[:, :, 0], got[:, :, 2])
