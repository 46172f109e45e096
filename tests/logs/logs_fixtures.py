"""Small test logs built with the real writers (mcap Writer, rosbags rosbag1/rosbag2 Writers)
and images whose decoded form is known independently of the code under test."""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_typestore

TS2 = get_typestore(Stores.ROS2_HUMBLE)
TS1 = get_typestore(Stores.ROS1_NOETIC)
IMAGE = "sensor_msgs/msg/Image"
CIMAGE = "sensor_msgs/msg/CompressedImage"
STRING = "std_msgs/msg/String"

RAW_ENCODINGS = ["mono8", "8UC1", "mono16", "16UC1", "mono16_be", "rgb8", "bgr8", "rgba8", "bgra8",
                 "8UC3", "bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8", "yuv422", "uyvy",
                 "yuyv"]
COMPRESSED_FORMATS = ["png", "jpeg", "png16"]
KINDS = ["mcap-ros2", "mcap-ros1", "mcap-json", "mcap-protobuf", "bag1", "bag2-sqlite3", "bag2-mcap"]


@dataclass
class TestImage:
    encoding: str          # as stored in the message
    width: int
    height: int
    step: int
    is_bigendian: bool
    data: bytes
    expected: np.ndarray   # gray or BGR uint8 the reader must return
    tol: int = 0           # max abs difference allowed (0: pixel-equal)
    compressed: bool = False


def _stretch_ref(x: np.ndarray) -> np.ndarray:
    lo, hi = float(x.min()), float(x.max())
    if hi == lo:
        return np.zeros(x.shape, np.uint8)  # the documented map of a constant frame
    return np.floor((x.astype(np.float64) - lo) * 255.0 / (hi - lo) + 0.5).astype(np.uint8)


def _yuv_ref(y: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """BT.601 (OpenCV's YUV422 convention: limited-range luma) in float, rounded."""
    yy = (y.astype(np.float64) - 16.0) * 1.164
    uu, vv = u.astype(np.float64) - 128.0, v.astype(np.float64) - 128.0
    b = yy + 2.018 * uu
    g = yy - 0.813 * vv - 0.391 * uu
    r = yy + 1.596 * vv
    return np.clip(np.rint(np.stack([b, g, r], -1)), 0, 255).astype(np.uint8)


def make_image(encoding: str, w: int = 8, h: int = 6, pad: int = 3, seed: int = 0) -> TestImage:
    """An image message payload in ``encoding`` with rows padded by ``pad`` bytes."""
    rng = np.random.default_rng(seed)
    bgr = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    gray = rng.integers(0, 256, (h, w), dtype=np.uint8)

    def padded(rows: np.ndarray) -> tuple[bytes, int]:
        rows = rows.reshape(h, -1)
        step = rows.shape[1] + pad
        out = np.full((h, step), 0xAB, np.uint8)
        out[:, : rows.shape[1]] = rows
        return out.tobytes(), step

    enc = encoding
    if enc in ("mono8", "8UC1"):
        data, step = padded(gray)
        return TestImage(enc, w, h, step, False, data, gray)
    if enc in ("mono16", "16UC1", "mono16_be"):
        x = rng.integers(100, 4096, (h, w)).astype(np.uint16)  # a 12-bit sensor
        be = enc.endswith("_be")
        raw = x.astype(">u2" if be else "<u2").view(np.uint8)
        data, step = padded(raw)
        return TestImage("mono16" if be else enc, w, h, step, be, data, _stretch_ref(x))
    if enc in ("bgr8", "8UC3"):
        data, step = padded(bgr)
        return TestImage(enc, w, h, step, False, data, bgr)
    if enc == "rgb8":
        data, step = padded(bgr[..., ::-1].copy())
        return TestImage(enc, w, h, step, False, data, bgr)
    if enc in ("rgba8", "bgra8"):
        a = rng.integers(0, 256, (h, w, 1), dtype=np.uint8)
        px = np.concatenate([bgr[..., ::-1] if enc == "rgba8" else bgr, a], -1)
        data, step = padded(px)
        return TestImage(enc, w, h, step, False, data, bgr)
    if enc.startswith("bayer_"):
        # a uniform colour: any demosaic must give it back exactly, and only the right pattern
        # mapping does (a wrong one swaps or mixes R and B)
        b, g, r = 30, 120, 220
        pattern = enc[6:10]  # e.g. "rggb": the 2x2 cell, row-major
        val = {"r": r, "g": g, "b": b}
        mosaic = np.empty((h, w), np.uint8)
        for k, c in enumerate(pattern):
            mosaic[k // 2 :: 2, k % 2 :: 2] = val[c]
        data, step = padded(mosaic)
        return TestImage(enc, w, h, step, False, data, np.full((h, w, 3), (b, g, r), np.uint8))
    if enc in ("yuv422", "uyvy", "yuyv"):
        y = rng.integers(16, 236, (h, w), dtype=np.uint8)
        u = rng.integers(16, 241, (h, w // 2), dtype=np.uint8)
        v = rng.integers(16, 241, (h, w // 2), dtype=np.uint8)
        px = np.empty((h, w * 2), np.uint8)
        if enc == "yuyv":
            px[:, 0::4], px[:, 1::4], px[:, 2::4], px[:, 3::4] = y[:, 0::2], u, y[:, 1::2], v
        else:
            px[:, 0::4], px[:, 1::4], px[:, 2::4], px[:, 3::4] = u, y[:, 0::2], v, y[:, 1::2]
        data, step = padded(px)
        exp = _yuv_ref(y, np.repeat(u, 2, 1), np.repeat(v, 2, 1))
        return TestImage(enc, w, h, step, False, data, exp, tol=2)
    if enc == "png":
        ok, buf = cv2.imencode(".png", bgr)
        return TestImage("png", w, h, 0, False, buf.tobytes(), bgr, compressed=True)
    if enc == "png16":
        x = rng.integers(0, 65536, (h, w)).astype(np.uint16)
        ok, buf = cv2.imencode(".png", x)
        return TestImage("16UC1; png compressed", w, h, 0, False, buf.tobytes(), _stretch_ref(x), compressed=True)
    if enc == "jpeg":
        smooth = np.zeros((h * 4, w * 4, 3), np.uint8)
        smooth[..., 0] = np.linspace(0, 255, w * 4, dtype=np.uint8)[None, :]
        smooth[..., 1] = 128
        smooth[..., 2] = np.linspace(255, 0, h * 4, dtype=np.uint8)[:, None]
        ok, buf = cv2.imencode(".jpg", smooth, [cv2.IMWRITE_JPEG_QUALITY, 100])
        return TestImage("jpeg", w * 4, h * 4, 0, False, buf.tobytes(), smooth, tol=8, compressed=True)
    raise ValueError(enc)


# -- ROS messages ------------------------------------------------------------------------------

def ros_image_msg(ts, img: TestImage, stamp_ns: int, frame_id: str = "cam"):
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    sec, nsec = divmod(stamp_ns, 10**9)
    kw = {"stamp": Time(sec=sec, nanosec=nsec), "frame_id": frame_id}
    hdr = Header(**kw) if ts is TS2 else Header(seq=0, **kw)
    data = np.frombuffer(img.data, np.uint8)
    if img.compressed:
        return CIMAGE, ts.types[CIMAGE](header=hdr, format=img.encoding, data=data)
    return IMAGE, ts.types[IMAGE](header=hdr, height=img.height, width=img.width, encoding=img.encoding,
                                  is_bigendian=int(img.is_bigendian), step=img.step, data=data)


def ros_string(ts, text: str):
    return STRING, ts.types[STRING](data=text)


# -- protobuf, hand-encoded ---------------------------------------------------------------------

def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def pb_field(num: int, wt: int, value) -> bytes:
    key = _varint((num << 3) | wt)
    if wt == 0:
        return key + _varint(value)
    if wt == 2:
        value = value.encode() if isinstance(value, str) else bytes(value)
        return key + _varint(len(value)) + value
    if wt == 5:
        return key + struct.pack("<I", value)
    raise ValueError(wt)


FOXGLOVE_RAW = {"timestamp": 1, "frame_id": 7, "width": 2, "height": 3, "encoding": 4, "step": 5, "data": 6}
FOXGLOVE_COMPRESSED = {"timestamp": 1, "frame_id": 4, "data": 2, "format": 3}
_PB_TYPES = {"timestamp": (11, ".google.protobuf.Timestamp"), "frame_id": (9, None), "width": (7, None),
             "height": (7, None), "encoding": (9, None), "step": (7, None), "data": (12, None),
             "format": (9, None)}


def file_descriptor_set(message: str, numbers: dict[str, int]) -> bytes:
    """FileDescriptorSet of foxglove.<message> with the given field numbers + Timestamp."""
    fields = b""
    for name, num in numbers.items():
        typ, type_name = _PB_TYPES[name]
        f = pb_field(1, 2, name) + pb_field(3, 0, num) + pb_field(4, 0, 1) + pb_field(5, 0, typ)
        if type_name:
            f += pb_field(6, 2, type_name)
        fields += pb_field(2, 2, f)
    desc = pb_field(1, 2, message) + fields
    fox = (pb_field(1, 2, f"foxglove/{message}.proto") + pb_field(2, 2, "foxglove")
           + pb_field(3, 2, "google/protobuf/timestamp.proto") + pb_field(4, 2, desc) + pb_field(12, 2, "proto3"))
    ts_desc = pb_field(1, 2, "Timestamp") + pb_field(2, 2, pb_field(1, 2, "seconds") + pb_field(3, 0, 1) + pb_field(5, 0, 3)) \
        + pb_field(2, 2, pb_field(1, 2, "nanos") + pb_field(3, 0, 2) + pb_field(5, 0, 5))
    gts = pb_field(1, 2, "google/protobuf/timestamp.proto") + pb_field(2, 2, "google.protobuf") + pb_field(4, 2, ts_desc)
    return pb_field(1, 2, gts) + pb_field(1, 2, fox)


def foxglove_pb(img: TestImage, stamp_ns: int, numbers: dict[str, int] | None = None) -> tuple[str, bytes, bytes]:
    """(schema name, schema data, message bytes) of a foxglove image in protobuf."""
    sec, nsec = divmod(stamp_ns, 10**9)
    stamp = pb_field(1, 0, sec) + pb_field(2, 0, nsec)
    if img.compressed:
        n = numbers or FOXGLOVE_COMPRESSED
        msg = pb_field(n["timestamp"], 2, stamp) + pb_field(n["frame_id"], 2, "cam") \
            + pb_field(n["data"], 2, img.data) + pb_field(n["format"], 2, img.encoding)
        return "foxglove.CompressedImage", file_descriptor_set("CompressedImage", n), msg
    n = numbers or FOXGLOVE_RAW
    msg = (pb_field(n["timestamp"], 2, stamp) + pb_field(n["frame_id"], 2, "cam") + pb_field(n["width"], 5, img.width)
           + pb_field(n["height"], 5, img.height) + pb_field(n["encoding"], 2, img.encoding)
           + pb_field(n["step"], 5, img.step) + pb_field(n["data"], 2, img.data))
    return "foxglove.RawImage", file_descriptor_set("RawImage", n), msg


def foxglove_json(img: TestImage, stamp_ns: int) -> tuple[str, bytes, bytes]:
    sec, nsec = divmod(stamp_ns, 10**9)
    d = {"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": "cam", "data": base64.b64encode(img.data).decode()}
    if img.compressed:
        d["format"] = img.encoding
        name = "foxglove.CompressedImage"
    else:
        d.update(width=img.width, height=img.height, encoding=img.encoding, step=img.step)
        name = "foxglove.RawImage"
    schema = {"type": "object", "title": name, "properties": {k: {} for k in d}}
    return name, json.dumps(schema).encode(), json.dumps(d).encode()


# -- logs ---------------------------------------------------------------------------------------

STAMPS = [1_700_000_000_000_000_000 + k * 33_333_333 for k in range(3)]


def write_log(kind: str, path: Path, img: TestImage, topic: str = "/camera/image",
              n: int = 3, compression: CompressionType = CompressionType.ZSTD, chunk_size: int = 1024 * 1024) -> Path:
    """A log of ``kind`` (KINDS) with ``n`` copies of ``img`` on ``topic`` and a /chatter string topic.

    Returns the log path (a directory for ROS 2 bags). Log time = header stamp + 1 ms.
    """
    stamps = STAMPS[:n] if n <= len(STAMPS) else [STAMPS[0] + k * 33_333_333 for k in range(n)]
    if kind.startswith("mcap-"):
        enc = kind[5:]
        with open(path, "wb") as f:
            w = Writer(f, compression=compression, chunk_size=chunk_size)
            w.start(profile={"ros2": "ros2", "ros1": "ros1"}.get(enc, ""), library="tests")
            if enc in ("ros2", "ros1"):
                ts = TS2 if enc == "ros2" else TS1
                v = 2 if enc == "ros2" else 1
                for t in stamps:
                    for tp, (name, msg) in ((topic, ros_image_msg(ts, img, t)), ("/chatter", ros_string(ts, f"hello {t}"))):
                        ch = _ros_channel(w, ts, tp, name, v)
                        data = ts.serialize_cdr(msg, name) if v == 2 else ts.serialize_ros1(msg, name)
                        w.add_message(ch, log_time=t + 1_000_000, data=bytes(data), publish_time=t)
            else:
                chans = {}
                for t in stamps:
                    name, sdata, data = foxglove_pb(img, t) if enc == "protobuf" else foxglove_json(img, t)
                    if topic not in chans:
                        sid = w.register_schema(name, "protobuf" if enc == "protobuf" else "jsonschema", sdata)
                        chans[topic] = w.register_channel(topic, "protobuf" if enc == "protobuf" else "json", sid,
                                                          {"source": "tests"})
                        sid2 = w.register_schema("Chatter", "jsonschema", b'{"type":"object"}')
                        chans["/chatter"] = w.register_channel("/chatter", "json", sid2)
                    w.add_message(chans[topic], log_time=t + 1_000_000, data=data, publish_time=t)
                    w.add_message(chans["/chatter"], log_time=t + 1_000_000, data=json.dumps({"t": t}).encode(),
                                  publish_time=t)
            w.finish()
        return path
    if kind == "bag1":
        from rosbags.rosbag1 import Writer as Bag1Writer

        with Bag1Writer(path) as w:
            conns = {}
            for t in stamps:
                for tp, (name, msg) in ((topic, ros_image_msg(TS1, img, t)), ("/chatter", ros_string(TS1, f"hi {t}"))):
                    if tp not in conns:
                        conns[tp] = w.add_connection(tp, name, typestore=TS1)
                    w.write(conns[tp], t + 1_000_000, TS1.serialize_ros1(msg, name))
        return path
    if kind.startswith("bag2-"):
        from rosbags.rosbag2 import StoragePlugin, Writer as Bag2Writer

        plugin = StoragePlugin.SQLITE3 if kind.endswith("sqlite3") else StoragePlugin.MCAP
        with Bag2Writer(path, version=8, storage_plugin=plugin) as w:
            conns = {}
            for t in stamps:
                for tp, (name, msg) in ((topic, ros_image_msg(TS2, img, t)), ("/chatter", ros_string(TS2, f"hi {t}"))):
                    if tp not in conns:
                        conns[tp] = w.add_connection(tp, name, typestore=TS2)
                    w.write(conns[tp], t + 1_000_000, TS2.serialize_cdr(msg, name))
        return path
    raise ValueError(kind)


def _ros_channel(w: Writer, ts, topic: str, name: str, version: int) -> int:
    cache = w.__dict__.setdefault("_test_channels", {})
    if topic not in cache:
        text, _ = ts.generate_msgdef(name, ros_version=version)
        sname = name if version == 2 else name.replace("/msg/", "/")
        sid = w.register_schema(sname, "ros2msg" if version == 2 else "ros1msg", text.encode())
        cache[topic] = w.register_channel(topic, "cdr" if version == 2 else "ros1", sid, {"note": "test"})
    return cache[topic]


def mcap_messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    """(topic, log_time, publish_time, data) of every message, by the mcap library alone."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.publish_time, m.data) for _, c, m in make_reader(f).iter_messages()]
