"""pipeline.readers._typestores: a recording's own message definitions decode its messages, standard types they
lack come from the built-in store, and what cannot be parsed or is unknown is said, not raised."""

from __future__ import annotations

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from pipeline.readers._typestores import Definition, MessageTypes, normalized_msgtype

READING = "lab_msgs/msg/Reading"
READING_MSG = "std_msgs/Header header\nfloat64 value\nuint16[] counts\n"


def _serialized_reading(value: float) -> bytes:
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(READING_MSG, READING))
    Reading, Header, Time = (store.types[n] for n in (READING, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    msg = Reading(Header(Time(12, 345), "camera"), value, np.array([1, 2, 3], np.uint16))
    return store.serialize_cdr(msg, READING)


def test_ros1_names_are_normalised_and_ros2_names_kept():
    assert normalized_msgtype("sensor_msgs/Image") == "sensor_msgs/msg/Image"
    assert normalized_msgtype("sensor_msgs/msg/Image") == "sensor_msgs/msg/Image"


def test_an_embedded_definition_decodes_with_the_standard_types_it_lacks_filled_in():
    types = MessageTypes("cdr", [Definition(READING, READING_MSG, "msg")])  # no std_msgs/Header text in the file
    decode = types.decoder(READING)
    assert decode is not None and types.problems == []
    msg = decode(_serialized_reading(2.5))
    assert msg.value == 2.5 and msg.header.frame_id == "camera" and msg.header.stamp.nanosec == 345
    assert msg.counts.tolist() == [1, 2, 3]
    assert types.has_header(READING) and types.decoder(READING) is decode  # built once
    assert not types.has_header("std_msgs/msg/String")


def test_unknown_types_have_no_decoder_and_bad_definitions_are_problems_not_errors():
    types = MessageTypes("cdr", [Definition("lab_msgs/msg/Broken", "float64[ value\n", "msg")])
    assert len(types.problems) == 1
    assert "message definition of lab_msgs/msg/Broken cannot be parsed" in types.problems[0]
    assert types.decoder("lab_msgs/msg/Broken") is None and types.decoder("lab_msgs/msg/Nothing") is None
    assert not types.has_header("lab_msgs/msg/Nothing")
    assert MessageTypes("cdr", []).decoder("sensor_msgs/msg/JointState") is not None  # the built-in store's
