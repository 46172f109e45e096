"""foxglove_msgs/msg/ImageAnnotations, diagnostic_msgs/msg/DiagnosticStatus,
geometry_msgs/msg/TwistStamped and uvs_msgs/msg/ServoState in CDR (little endian), written
directly from the message dict (Foxglove schemas 2.1: a root timestamp, metadata lists): byte
for byte what rosbags' serialize_cdr gives (tests/logs/test_annotations_cdr.py), at a fraction
of the cost (a TwistStamped 7 µs against 19, a ServoState 16 against 30). A frame's annotations hold
~100 circles and lines; building rosbags' message objects for them and serialising those cost
~2 ms a frame, the main process's largest share of a replay after the controller. Its quality
record's 40-odd key-value pairs cost 0.25 ms that way, 0.085 ms here.

Layout (OMG CDR, ROS 2): a 4-byte encapsulation header, then every field in order, each
primitive aligned to its size counted from the end of the header; a sequence is a uint32 count
then its elements; a string is a uint32 length counting its NUL, the bytes and the NUL.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

_HEADER = b"\x00\x01\x00\x00"  # CDR_LE
_D2 = struct.Struct("<2d")
_D4 = struct.Struct("<4d")
_TIME = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_CIRCLE = struct.Struct("<12d")  # position x y, diameter, thickness, fill rgba, outline rgba


class _Out:
    __slots__ = ("b",)

    def __init__(self) -> None:
        self.b = bytearray(_HEADER)

    def align(self, n: int) -> None:
        pad = -(len(self.b) - 4) % n
        if pad:
            self.b += b"\x00" * pad

    def time(self, t: dict) -> None:
        self.align(4)
        self.b += _TIME.pack(int(t["sec"]), int(t["nsec"] if "nsec" in t else t["nanosec"]))

    def u32(self, v: int) -> None:
        self.align(4)
        self.b += _U32.pack(v)

    def color(self, c: dict) -> None:
        self.align(8)
        self.b += _D4.pack(c["r"], c["g"], c["b"], c["a"])

    def point(self, p: dict) -> None:
        self.align(8)
        self.b += _D2.pack(p["x"], p["y"])

    def f64(self, v: float) -> None:
        self.align(8)
        self.b += struct.pack("<d", v)

    def string(self, text: Any) -> None:
        data = str(text).encode() + b"\x00"
        self.u32(len(data))
        self.b += data

    def metadata(self, pairs: Any) -> None:
        """foxglove_msgs/KeyValuePair[] (Foxglove schemas 2.1): a count, then key, value each."""
        pairs = pairs or ()
        self.u32(len(pairs))
        for kv in pairs:
            self.string(kv["key"])
            self.string(kv["value"])


def encode_image_annotations(ann: dict[str, Any]) -> bytes:
    """The CDR bytes of one ImageAnnotations dict (foxglove json shape: times {sec, nsec}, or
    ROS shape {sec, nanosec})."""
    o = _Out()
    o.time(ann.get("timestamp", {"sec": 0, "nsec": 0}))
    circles = ann.get("circles", ())
    o.u32(len(circles))
    b = o.b
    for c in circles:   # o.time, o.align(8), the doubles, o.metadata: inlined (~50 a frame)
        t = c["timestamp"]
        if len(b) % 4:          # after a string of the metadata before (the header is 4 long)
            b += b"\x00" * (4 - len(b) % 4)
        b += _TIME.pack(int(t["sec"]), int(t["nsec"] if "nsec" in t else t["nanosec"]))
        if len(b) % 8 != 4:
            b += b"\x00\x00\x00\x00"
        p, f, k = c["position"], c["fill_color"], c["outline_color"]
        b += _CIRCLE.pack(p["x"], p["y"], c["diameter"], c["thickness"], f["r"], f["g"], f["b"],
                          f["a"], k["r"], k["g"], k["b"], k["a"])
        if c.get("metadata"):
            o.metadata(c["metadata"])
        else:
            b += b"\x00\x00\x00\x00"
    points = ann.get("points", ())
    o.u32(len(points))
    for q in points:
        o.time(q["timestamp"])
        o.b.append(int(q["type"]) & 0xFF)
        pts = q.get("points", ())
        o.u32(len(pts))
        for p in pts:
            o.point(p)
        o.color(q["outline_color"])
        cols = q.get("outline_colors", ())
        o.u32(len(cols))
        for c in cols:
            o.color(c)
        o.color(q["fill_color"])
        o.f64(q["thickness"])
        o.metadata(q.get("metadata"))
    texts = ann.get("texts", ())
    o.u32(len(texts))
    for t in texts:
        o.time(t["timestamp"])
        o.point(t["position"])
        o.string(t["text"])
        o.f64(t["font_size"])
        o.color(t["text_color"])
        o.color(t["background_color"])
        o.metadata(t.get("metadata"))
    o.metadata(ann.get("metadata"))
    return bytes(o.b)


def encode_diagnostic_status(status: dict[str, Any]) -> bytes:
    """The CDR bytes of one diagnostic_msgs/DiagnosticStatus dict {level, name, message,
    hardware_id, values: [{key, value}]} (a missing field is its default)."""
    level = status.get("level", 0)
    b = bytearray(_HEADER)
    b.append((level[0] if isinstance(level, (bytes, bytearray)) else int(level)) & 0xFF)
    pack = _U32.pack
    values = status.get("values") or ()
    texts = [status.get("name", ""), status.get("message", ""), status.get("hardware_id", "")]
    for text in texts + [None] + [t for kv in values for t in (kv["key"], kv["value"])]:
        # every field here is a uint32 (a string's length, the pairs' count) 4-aligned from the
        # end of the header, then bytes
        pad = -(len(b) - 4) % 4
        if pad:
            b += b"\x00" * pad
        if text is None:        # after the three strings: the count of key-value pairs
            b += pack(len(values))
            continue
        data = str(text).encode()
        b += pack(len(data) + 1)
        b += data
        b.append(0)
    return bytes(b)


_D3 = struct.Struct("<3d")


def _header(o: _Out, header: dict[str, Any]) -> None:
    """std_msgs/Header at the start of a message: stamp (int32 sec, uint32 nanosec), frame_id."""
    o.time(header["stamp"])
    o.string(header.get("frame_id", ""))


def encode_twist_stamped(msg: dict[str, Any]) -> bytes:
    """The CDR bytes of one geometry_msgs/TwistStamped dict {header, twist: {linear, angular}}."""
    o = _Out()
    _header(o, msg["header"])
    o.align(8)
    lin, ang = msg["twist"]["linear"], msg["twist"]["angular"]
    o.b += _D3.pack(lin["x"], lin["y"], lin["z"])
    o.b += _D3.pack(ang["x"], ang["y"], ang["z"])
    return bytes(o.b)


def _doubles(o: _Out, values: Any) -> None:
    """float64s, 8-aligned (a fixed-size array; a sequence's count goes before)."""
    o.align(8)
    o.b += np.ascontiguousarray(values, dtype="<f8").tobytes()


def encode_servo_state(msg: dict[str, Any], fixed: dict[str, int]) -> bytes:
    """The CDR bytes of one uvs_msgs/ServoState dict (ServoState.to_ros_dict's, with its
    header); ``fixed``: the fixed-size arrays and their sizes (messages.STATE_SIZES)."""
    o = _Out()
    _header(o, msg["header"])
    o.b.append(1 if msg["valid"] else 0)
    o.string(msg["status"])

    def arrays(names: tuple[str, ...]) -> None:
        # consecutive float64 fields lie back to back once the first is 8-aligned: one pack
        parts = [np.asarray(msg[n], dtype=np.float64).reshape(-1) for n in names]
        for n, v in zip(names, parts):
            if n in fixed and len(v) != fixed[n]:
                raise ValueError(f"ServoState.{n}: length {len(v)}, expected {fixed[n]}")
        _doubles(o, np.concatenate(parts))
    arrays(("e", "q0", "qv", "rbar", "alpha", "points"))
    vp = np.asarray(msg["vanishing_points"], dtype=np.float64).reshape(-1)
    o.u32(len(vp))
    if len(vp):
        _doubles(o, vp)
    arrays(("phi1", "phi2", "phi3"))
    return bytes(o.b)
