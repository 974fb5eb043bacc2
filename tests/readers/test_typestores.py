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


def test_stores_generate_only_the_code_that_reading_asks_for_and_the_same_code_as_rosbags():
    """rosbags makes thirteen functions per type on first use; armpipe's stores make each one when asked for
    (decoding a message needs its deserialiser and its nested types' sizes): what they make is rosbags' own, so
    every message decodes, and encodes, byte for byte as through a plain rosbags store."""
    from dataclasses import fields

    from rosbags.interfaces import Msgdef

    from pipeline.readers import _typestores

    types = MessageTypes("cdr", [Definition(READING, READING_MSG, "msg")])
    raw = _serialized_reading(-7.25)
    msg = types.decoder(READING)(raw)
    msgdef = types.embedded.get_msgdef(READING)
    assert isinstance(msgdef, _typestores._LazyMsgdef)
    made = set(vars(msgdef))
    assert "deserialize_cdr_le" in made
    assert not made & {"serialize_cdr_le", "serialize_ros1", "deserialize_ros1", "cdr_to_ros1", "ros1_to_cdr"}
    # every field of rosbags' Msgdef is there on demand, and behaves as rosbags' own
    plain = get_typestore(Stores.ROS2_HUMBLE)
    plain.register(get_types_from_msg(READING_MSG, READING))
    reference = plain.get_msgdef(READING)
    for f in fields(Msgdef):
        assert getattr(msgdef, f.name) is not None
    assert msgdef.size_cdr == reference.size_cdr and msgdef.size_ros1 == reference.size_ros1
    assert types.embedded.serialize_cdr(msg, READING) == raw
    assert types.embedded.serialize_cdr(msg, READING, little_endian=False) == plain.serialize_cdr(
        msg, READING, little_endian=False
    )
    ros1 = plain.cdr_to_ros1(raw, READING)
    assert types.embedded.cdr_to_ros1(raw, READING) == ros1
    assert types.embedded.ros1_to_cdr(ros1, READING) == raw
    as_ros1 = types.embedded.serialize_ros1(msg, READING)
    assert as_ros1 == plain.serialize_ros1(msg, READING)
    again = types.embedded.deserialize_ros1(as_ros1, READING)
    assert again.value == -7.25 and again.counts.tolist() == [1, 2, 3] and again.header.frame_id == "camera"
    # the built-in store is lazy too
    assert isinstance(_typestores.builtin_typestore("cdr"), _typestores._LazyTypestore)
