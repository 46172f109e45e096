"""Type stores for decoding: a log's own schema text, when it defines every type it refers to,
gives a store of exactly those types (no stock ROS store built, ~0.1 s a process); otherwise the
stock store fills the gaps. Either way the bytes decode to the same message."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from uvs_cli.logs.schemas import SEPARATOR, schema_record, typestore_from_schema

IMAGE = "sensor_msgs/msg/Image"


def _image_bytes(stock, ros1: bool) -> bytes:
    T = stock.types
    stamp = T["builtin_interfaces/msg/Time"](sec=12, nanosec=345)
    if ros1:
        header = T["std_msgs/msg/Header"](seq=7, stamp=stamp, frame_id="cam")
    else:
        header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="cam")
    msg = T[IMAGE](header=header, height=2, width=3, encoding="mono8", is_bigendian=0, step=3,
                   data=np.arange(6, dtype=np.uint8))
    return bytes(stock.serialize_ros1(msg, IMAGE) if ros1 else stock.serialize_cdr(msg, IMAGE))


def _decode(ts, data: bytes, ros1: bool):
    return ts.deserialize_ros1(data, IMAGE) if ros1 else ts.deserialize_cdr(data, IMAGE)


@pytest.mark.parametrize("family", ["ros2", "ros1"])
def test_a_self_contained_schema_decodes_with_its_own_types(family):
    ros1 = family == "ros1"
    stock = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    name, encoding, text = schema_record(IMAGE, family)
    assert b"MSG:" in text  # the recorder's form: the message, then each dependency
    typestore_from_schema.cache_clear()
    ts = typestore_from_schema(name, text, ros1, encoding)
    assert "geometry_msgs/msg/Twist" not in ts.fielddefs  # not the stock store
    data = _image_bytes(stock, ros1)
    got, want = _decode(ts, data, ros1), _decode(stock, data, ros1)
    assert (got.header.stamp.sec, got.header.stamp.nanosec, got.header.frame_id) == (12, 345, "cam")
    assert (got.height, got.width, got.encoding, got.step) == (want.height, want.width, want.encoding, want.step)
    assert np.array_equal(got.data, want.data)


def test_a_schema_that_omits_its_dependencies_falls_back_to_the_stock_store():
    stock = get_typestore(Stores.ROS2_HUMBLE)
    name, encoding, text = schema_record(IMAGE, "ros2")
    main_only = text.decode().split(SEPARATOR)[0].encode()  # Header's definition left out
    typestore_from_schema.cache_clear()
    ts = typestore_from_schema(name, main_only, False, encoding)
    assert "geometry_msgs/msg/Twist" in ts.fielddefs
    got = _decode(ts, _image_bytes(stock, False), False)
    assert (got.header.frame_id, got.width) == ("cam", 3)


def test_a_schema_that_redefines_a_stock_type_is_decoded_by_its_own_definition():
    """A file whose Header differs from the stock one (another distribution's): its own
    definition wins, since the bytes were written with it."""
    name, encoding, text = schema_record(IMAGE, "ros2")
    parts = text.decode().split(SEPARATOR)
    changed = [p.replace("string frame_id", "uint32 seq\nstring frame_id") if "MSG: std_msgs/Header" in p
               else p for p in parts]
    assert changed != parts
    typestore_from_schema.cache_clear()
    ts = typestore_from_schema(name, SEPARATOR.join(changed).encode(), False, encoding)
    assert [f for f, _ in ts.fielddefs["std_msgs/msg/Header"][1]] == ["stamp", "seq", "frame_id"]
