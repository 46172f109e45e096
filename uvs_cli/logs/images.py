"""Image messages -> numpy images (gray or BGR uint8), for the four image types of the issue.

``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` in cdr or ros1, ``foxglove.RawImage``
and ``foxglove.CompressedImage`` in json or protobuf (protobuf read by a small wire-format
parser, with field numbers taken from the schema's own FileDescriptorSet). Everything here is a
top-level function of picklable arguments so it runs in worker processes.

16-bit images (mono16, 16UC1, 16-bit PNG) are mapped to 8 bit for detection by a per-frame
min-max stretch: ``out = ((x - lo) * 255 + span // 2) // span`` with lo, hi the frame's min and
max and span = hi - lo (a constant frame maps to 0). That keeps 10/12-bit sensors, whose data
sits in the low bits of 16, as contrasty as an 8-bit camera. (A 16-bit colour PNG keeps its
high bytes.) Alpha is dropped (BGRA, RGBA -> BGR); Bayer mosaics are demosaiced with OpenCV's
bilinear method, YUV 4:2:2 converted with OpenCV's BT.601 tables.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from ..status import Status
from .libjpeg import damage, imdecode_jpeg
from .schemas import full_name, typestore_from_schema

OK, BAD = Status.OK, Status.BAD_IMAGE


@dataclass(frozen=True)
class ImageMsg:
    """The fields of an image message that matter, whichever type and encoding it came in."""

    stamp_ns: int
    frame_id: str
    compressed: bool
    encoding: str          # raw: pixel encoding; compressed: the format string
    width: int = 0
    height: int = 0
    step: int = 0
    is_bigendian: bool = False
    data: bytes | memoryview | np.ndarray = b""


def image_kind(schema_name: str | None) -> str | None:
    """"raw", "compressed" or None (not an image type) from a schema name."""
    if not schema_name:
        return None
    name = schema_name.replace(".", "/")
    last = name.split("/")[-1]
    if last in ("Image", "RawImage"):
        return "raw"
    if last == "CompressedImage":
        return "compressed"
    return None


# -- message parsing ---------------------------------------------------------------------------

def parse_image_message(schema_name: str, schema_encoding: str, schema_data: bytes,
                        message_encoding: str, data: bytes, log_time: int) -> ImageMsg:
    """Decode an image message's fields (raises on malformed data; callers map that to bad_image).

    Stamp: the header's (or foxglove ``timestamp``), the log time when that is zero/missing.
    """
    kind = image_kind(schema_name)
    if kind is None:
        raise ValueError(f"{schema_name!r} is not an image type")
    if message_encoding in ("cdr", "ros1"):
        ros1 = message_encoding == "ros1"
        ts = typestore_from_schema(schema_name, bytes(schema_data), ros1, schema_encoding)
        name = full_name(schema_name)
        msg = ts.deserialize_ros1(data, name) if ros1 else ts.deserialize_cdr(data, name)
        hdr = msg.header
        stamp = int(hdr.stamp.sec) * 1_000_000_000 + int(hdr.stamp.nanosec)
        stamp = stamp or log_time
        if kind == "compressed":
            return ImageMsg(stamp, hdr.frame_id, True, msg.format, data=msg.data)
        return ImageMsg(stamp, hdr.frame_id, False, msg.encoding, int(msg.width), int(msg.height),
                        int(msg.step), bool(msg.is_bigendian), msg.data)
    if message_encoding == "json":
        return _from_dict(json.loads(data), kind, log_time, b64=True)
    if message_encoding == "protobuf":
        fields = _proto_field_numbers(schema_name, bytes(schema_data))
        return _from_dict(_parse_proto(data, fields), kind, log_time, b64=False)
    raise ValueError(f"unsupported message encoding {message_encoding!r}")


def _from_dict(d: dict, kind: str, log_time: int, b64: bool) -> ImageMsg:
    if "header" in d:  # ROS-shaped json (uvs simulate --format mcap in the json family)
        hdr = d["header"]
        stamp_d, frame_id = hdr.get("stamp", {}), hdr.get("frame_id", "")
    else:  # foxglove
        stamp_d, frame_id = d.get("timestamp") or {}, d.get("frame_id", "")
    stamp = int(stamp_d.get("sec", 0)) * 1_000_000_000 + int(stamp_d.get("nanosec", stamp_d.get("nsec", 0)))
    stamp = stamp or log_time
    raw = d.get("data", b"")
    if isinstance(raw, str):
        raw = base64.b64decode(raw)
    elif isinstance(raw, list):
        raw = bytes(raw)
    if kind == "compressed":
        return ImageMsg(stamp, frame_id, True, d.get("format", ""), data=raw)
    return ImageMsg(stamp, frame_id, False, d.get("encoding", ""), int(d.get("width", 0)),
                    int(d.get("height", 0)), int(d.get("step", 0)), bool(d.get("is_bigendian", False)), raw)


# -- protobuf (wire format; the handful of fields of foxglove RawImage / CompressedImage) -------

_FOXGLOVE_FIELDS = {  # field name -> number, foxglove schemas v1
    "foxglove.RawImage": {"timestamp": 1, "frame_id": 7, "width": 2, "height": 3, "encoding": 4, "step": 5, "data": 6},
    "foxglove.CompressedImage": {"timestamp": 1, "frame_id": 4, "data": 2, "format": 3},
}


def _varint(buf: bytes | memoryview, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")


def proto_fields(buf: bytes | memoryview) -> list[tuple[int, int, object]]:
    """(field number, wire type, value) of one protobuf message; bytes for length-delimited."""
    out = []
    pos, n = 0, len(buf)
    while pos < n:
        key, pos = _varint(buf, pos)
        num, wt = key >> 3, key & 7
        if wt == 0:
            val, pos = _varint(buf, pos)
        elif wt == 1:
            val = struct.unpack_from("<Q", buf, pos)[0]
            pos += 8
        elif wt == 2:
            ln, pos = _varint(buf, pos)
            if pos + ln > n:
                raise ValueError("length-delimited field runs past the end of the message")
            val = bytes(buf[pos:pos + ln])
            pos += ln
        elif wt == 5:
            val = struct.unpack_from("<I", buf, pos)[0]
            pos += 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wt}")
        out.append((num, wt, val))
    return out


@lru_cache(maxsize=32)
def _proto_field_numbers(schema_name: str, schema_data: bytes) -> dict[str, int]:
    """Field name -> number of ``schema_name`` from a FileDescriptorSet, foxglove's on failure."""
    default = dict(_FOXGLOVE_FIELDS.get(schema_name, _FOXGLOVE_FIELDS["foxglove.CompressedImage"]
                                        if "Compressed" in schema_name else _FOXGLOVE_FIELDS["foxglove.RawImage"]))
    try:
        for num, _, fdp in proto_fields(schema_data):  # FileDescriptorSet.file = 1
            if num != 1:
                continue
            fd = proto_fields(fdp)
            package = next((v.decode() for n, _, v in fd if n == 2), "")
            for n, _, dp in fd:
                if n != 4:  # FileDescriptorProto.message_type
                    continue
                d = proto_fields(dp)
                name = next((v.decode() for k, _, v in d if k == 1), "")
                if f"{package}.{name}".lstrip(".") != schema_name:
                    continue
                found = {}
                for k, _, f in d:
                    if k == 2:  # DescriptorProto.field
                        ff = proto_fields(f)
                        fname = next((v.decode() for j, _, v in ff if j == 1), None)
                        fnum = next((v for j, _, v in ff if j == 3), None)
                        if fname and fnum:
                            found[fname] = fnum
                if found:
                    return found
    except (ValueError, IndexError, struct.error, UnicodeDecodeError):
        pass
    return default


def _parse_proto(data: bytes, fields: dict[str, int]) -> dict:
    by_num = {num: name for name, num in fields.items()}
    d: dict = {}
    for num, _, val in proto_fields(data):
        name = by_num.get(num)
        if name is None:
            continue
        if name == "timestamp":
            ts = {n: v for n, _, v in proto_fields(val)}
            d["timestamp"] = {"sec": ts.get(1, 0), "nsec": ts.get(2, 0)}
        elif name in ("frame_id", "encoding", "format"):
            d[name] = val.decode()
        else:
            d[name] = val
    return d


# -- pixels ------------------------------------------------------------------------------------

# ROS bayer names -> OpenCV codes (OpenCV names the pattern from the second row; as cv_bridge)
_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerBG2BGR, "bayer_bggr8": cv2.COLOR_BayerRG2BGR,
    "bayer_gbrg8": cv2.COLOR_BayerGR2BGR, "bayer_grbg8": cv2.COLOR_BayerGB2BGR,
}
_YUV = {"yuv422": cv2.COLOR_YUV2BGR_UYVY, "uyvy": cv2.COLOR_YUV2BGR_UYVY,
        "yuyv": cv2.COLOR_YUV2BGR_YUY2, "yuv422_yuy2": cv2.COLOR_YUV2BGR_YUY2}
# encoding -> (channels, bytes per channel)
_LAYOUT = {"mono8": (1, 1), "8uc1": (1, 1), "mono16": (1, 2), "16uc1": (1, 2),
           "rgb8": (3, 1), "bgr8": (3, 1), "8uc3": (3, 1), "rgba8": (4, 1), "bgra8": (4, 1),
           "8uc4": (4, 1), **{k: (1, 1) for k in _BAYER}, **{k: (2, 1) for k in _YUV}}
_TO_BGR = {"rgb8": cv2.COLOR_RGB2BGR, "rgba8": cv2.COLOR_RGBA2BGR, "bgra8": cv2.COLOR_BGRA2BGR,
           "8uc4": cv2.COLOR_BGRA2BGR}


def stretch16(img: np.ndarray) -> np.ndarray:
    """16-bit -> 8-bit by the frame's min-max stretch (module docstring)."""
    lo, hi = int(img.min()), int(img.max())
    span = hi - lo
    if span == 0:
        return np.zeros(img.shape, np.uint8)
    x = img.astype(np.uint32) - lo
    return ((x * 255 + span // 2) // span).astype(np.uint8)


def raw_pixels(encoding: str, width: int, height: int, step: int, is_bigendian: bool,
               data) -> np.ndarray:
    """Gray or BGR uint8 image of a raw image message; ValueError saying why it can't be."""
    enc = encoding.strip()
    key = enc.lower()
    if key not in _LAYOUT:
        raise ValueError(f"unsupported encoding {enc!r}")
    ch, depth = _LAYOUT[key]
    if width <= 0 or height <= 0:
        raise ValueError(f"image size {width}x{height}")
    row = width * ch * depth
    step = step or row
    if step < row:
        raise ValueError(f"step {step} < width*bytes per pixel {row}")
    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.view(np.uint8).reshape(-1)
    need = step * (height - 1) + row
    if buf.size < need:
        raise ValueError(f"data has {buf.size} bytes, {need} needed for {width}x{height} {enc} with step {step}")
    if buf.size >= step * height:
        rows = buf[: step * height].reshape(height, step)[:, :row]
    else:  # last row unpadded
        rows = np.lib.stride_tricks.as_strided(buf, (height, row), (step, 1))
    if depth == 2:
        px = np.ascontiguousarray(rows).view(">u2" if is_bigendian else "<u2").reshape(height, width)
        return stretch16(px)
    if key in _BAYER:
        return cv2.cvtColor(np.ascontiguousarray(rows), _BAYER[key])
    if key in _YUV:
        if width % 2:
            raise ValueError(f"{enc} needs an even width, got {width}")
        return cv2.cvtColor(np.ascontiguousarray(rows).reshape(height, width, 2), _YUV[key])
    img = rows.reshape(height, width, ch) if ch > 1 else rows
    if key in _TO_BGR:
        return cv2.cvtColor(np.ascontiguousarray(img), _TO_BGR[key])
    # own the pixels: views into the message buffer are read-only and keep the message alive
    return np.array(img, copy=True, order="C")


def is_jpeg(head: bytes | np.ndarray) -> bool:
    """Whether data starting with ``head`` is a JPEG (its start-of-image marker)."""
    return len(head) >= 2 and int(head[0]) == 0xFF and int(head[1]) == 0xD8


_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}   # start-of-frame markers (not DHT, JPG, DAC)


def header_size(msg: "ImageMsg") -> tuple[int, int] | None:
    """(w, h) of an image message without decoding its pixels: a raw image's header fields, a
    JPEG's start-of-frame segment or a PNG's IHDR; None for other data, or data too damaged
    to say."""
    if not msg.compressed:
        return int(msg.width), int(msg.height)
    data = bytes(memoryview(msg.data)[:65536]) if msg.data is not None else b""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    if not is_jpeg(data[:2]):
        return None
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:                  # fill byte
            i += 1
            continue
        if marker in _JPEG_SOF:
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return (int(w), int(h)) if w and h else None
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:   # no length
            i += 2
            continue
        i += 2 + struct.unpack(">H", data[i + 2:i + 4])[0]
    return None


def read_image_file(path: Path | str) -> np.ndarray | None:
    """An image file's pixels as a replay reads a desired image file: a JPEG decoded to grey
    directly (as a log's JPEG frames are, so one saved from the log is that very frame), any
    other format as stored; None when OpenCV cannot read it. ValueError for a JPEG whose data
    libjpeg finds damaged (libjpeg.damage)."""
    import cv2

    try:
        with open(path, "rb") as f:
            jpeg = is_jpeg(f.read(2))
            data = f.read() if jpeg else b""
    except OSError:
        return None
    if not jpeg:
        return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    img, said = imdecode_jpeg(np.frombuffer(b"\xff\xd8" + data, np.uint8), cv2.IMREAD_GRAYSCALE)
    why = damage(said)
    if why:
        raise ValueError(f"JPEG data is damaged (libjpeg: {why})")
    return img


def read_image_file_or_say(path: Path | str, what: str) -> np.ndarray:
    """read_image_file, or UvsError naming the file and ``what`` it was to be ("desired image",
    "--desired"): it cannot be read, or it is a JPEG libjpeg finds damaged."""
    from uvs_cli.errors import UvsError

    try:
        img = read_image_file(path)
    except ValueError as ex:
        raise UvsError(f"{path}: {what}: {ex}") from None
    if img is None:
        raise UvsError(f"{path}: {what}: cannot be read as an image")
    return img


def compressed_pixels(fmt: str, data, gray: bool = False) -> np.ndarray:
    """Gray or BGR uint8 image of jpeg/png data; ValueError for compressedDepth or bad data.
    ``gray``: a JPEG is decoded to grey directly (its luma, for a third less work: the BGR
    decode's grey differs from it by rounding, and by a few levels at colour edges, where the
    chroma is subsampled); other data as without."""
    if "compresseddepth" in fmt.lower().replace(" ", ""):
        raise ValueError(f"compressedDepth images are not supported (format {fmt!r}: depth, not intensity)")
    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.view(np.uint8).reshape(-1)
    if buf.size == 0:
        raise ValueError("empty compressed image data")
    if is_jpeg(buf[:2]):
        img, said = imdecode_jpeg(buf, cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_UNCHANGED)
        why = damage(said)
        if why:     # decoded as far as it goes, the rest garbage or grey: not an image to trust
            raise ValueError(f"JPEG data is damaged (libjpeg: {why})")
    else:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{fmt or 'compressed'} data does not decode")
    if img.dtype == np.uint16:
        img = stretch16(img) if img.ndim == 2 else (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ValueError(f"compressed image of depth {img.dtype} is not supported")
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img


def pixels(msg: ImageMsg, gray: bool = False) -> np.ndarray:
    """The message's image (compressed_pixels' ``gray``: a JPEG decoded to grey)."""
    if msg.compressed:
        return compressed_pixels(msg.encoding, msg.data, gray)
    return raw_pixels(msg.encoding, msg.width, msg.height, msg.step, msg.is_bigendian, msg.data)
