"""`uvs info LOG`: topics, types, counts, rates, image sizes and encodings, time range."""

from __future__ import annotations

from array import array
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .images import header_size, image_kind, parse_image_message, pixels
from .mcap_chunks import reason_of
from .reader import open_log


def _size_bytes(path: Path) -> int:
    """The bytes a log takes: the file, or every file of a ROS 2 bag directory."""
    path = Path(path)
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def _log_format(path: Path) -> str:
    path = Path(path)
    if path.is_dir():
        return "rosbag2"
    with open(path, "rb") as f:
        head = f.read(13)
    return "rosbag1" if head.startswith(b"#ROSBAG V2.0") else "mcap"


REGULAR_SPREAD = 0.25    # a topic is regular when its intervals' median deviation is at most this share of their median
GAP_FACTOR = 2.5         # ... and an interval this many times the median is a gap (a frame or more lost)


def topic_rate(log_times: Sequence[int]) -> dict:
    """{"frequency_hz", "regular", "gaps"} of one topic's log times (ns, in the order read).

    A camera's frames come at one interval with some jitter: its rate is 1 / the median
    interval, and the intervals over GAP_FACTOR times it are counted as gaps (frames lost,
    a pause), which the mean rate would fold into a lower one. A topic whose intervals spread
    more than REGULAR_SPREAD of their median (an event topic such as /uvs/camera_info, written
    at each new camera estimate) has no rate of its own: its mean is given, with regular
    False. Two messages: their rate, regular. Fewer: None."""
    t = np.sort(np.asarray(log_times, dtype=np.int64))
    if len(t) < 2 or t[-1] <= t[0]:
        return {"frequency_hz": None, "regular": None, "gaps": 0}
    mean = (len(t) - 1) / ((int(t[-1]) - int(t[0])) * 1e-9)
    dt = np.diff(t).astype(float)
    med = float(np.median(dt))
    if len(dt) < 2:
        return {"frequency_hz": mean, "regular": True, "gaps": 0}
    if med <= 0 or float(np.median(np.abs(dt - med))) > REGULAR_SPREAD * med:
        return {"frequency_hz": mean, "regular": False, "gaps": 0}
    return {"frequency_hz": 1e9 / med, "regular": True, "gaps": int(np.sum(dt > GAP_FACTOR * med))}


def _utc(ns: int | None) -> str | None:
    """ISO 8601 UTC of a log time, to the nanosecond (log times are ns since the Unix epoch)."""
    if ns is None:
        return None
    from .times import iso_utc

    return iso_utc(ns)


def log_info(path: Path) -> dict:
    """{"path", "format", "size_bytes", "profile", "message_encodings", "duration_s", "start_ns",
    "end_ns", "start", "end" (ISO 8601 UTC), "warnings", "topics": [{"topic", "type",
    "message_encoding", "count", "frequency_hz", "regular", "gaps", "width", "height",
    "encoding"}]}.

    Image size and encoding come from the topic's first message that decodes, of its first
    SIZE_FROM_FRAMES (for compressed images the encoding is the format string and the size that
    of the decoded frame; a warning says so when the first ones do not decode). Frequency:
    topic_rate's (a regular stream's rate from its median interval, with its gaps counted, so a
    hole in a 10 Hz camera does not read as 6.6 Hz; an irregular topic's mean, flagged); None for
    fewer than two messages.
    """
    reader = open_log(path)
    topics: dict[str, dict] = {}
    tried: dict[str, int] = {}          # image topics: frames tried for the size, until one decodes
    why: dict[str, str] = {}            # ... and why the last one tried did not
    sizes: dict[str, dict[tuple[int, int], list[int]]] = {}   # image topics: (w, h) -> [count, first frame]
    times: dict[str, list[int]] = {}
    notes: list[str] = []
    for raw in reader.iter_raw():
        t = topics.get(raw.topic)
        if t is None:
            topics[raw.topic] = t = {"topic": raw.topic, "type": raw.schema_name,
                                     "message_encoding": raw.message_encoding, "count": 0,
                                     "frequency_hz": None, "width": None, "height": None,
                                     "encoding": None}
            times[raw.topic] = array("q")
            if image_kind(raw.schema_name):
                tried[raw.topic] = 0
        t["count"] += 1
        times[raw.topic].append(raw.log_time)
        k = tried.get(raw.topic)
        if k is None:
            continue
        size = _header_size(raw)
        if size is not None:
            seen = sizes.setdefault(raw.topic, {}).setdefault(size, [0, t["count"] - 1])
            seen[0] += 1
        if k < SIZE_FROM_FRAMES:
            why[raw.topic] = _read_size(t, raw)
            tried[raw.topic] = SIZE_FROM_FRAMES if not why[raw.topic] else k + 1
            if k and tried[raw.topic] == SIZE_FROM_FRAMES and t["width"] is not None:
                notes.append(f"{path}: {raw.topic}: its first {k} frame(s) do not decode; "
                             f"size and encoding from frame {k} (counted from 0)")
    for name, k in tried.items():
        t = topics[name]
        if t["width"] is None:
            n = min(t["count"], SIZE_FROM_FRAMES)
            notes.append(f"{path}: {name}: none of its first {n} frame(s) decodes ({why.get(name) or 'no image'}): "
                         f"its size is not known")
        mixed = sizes.get(name, {})
        if len(mixed) > 1:
            notes.append(f"{path}: {name}: its frames are of {len(mixed)} sizes: " + ", ".join(
                f"{w}×{h} px ({c} frame{'s' if c > 1 else ''}, the first frame {first})"
                for (w, h), (c, first) in sorted(mixed.items(), key=lambda kv: (-kv[1][0], kv[1][1])))
                + "; a replay refuses the frames of another size than the desired image's (bad_image)")
            (w, h), _ = max(mixed.items(), key=lambda kv: (kv[1][0], -kv[1][1]))
            t["width"], t["height"] = w, h      # the size most frames have
    for name, t in topics.items():
        t.update(topic_rate(times[name]))
    start = min((min(v) for v in times.values()), default=None)
    end = max((max(v) for v in times.values()), default=None)
    return {
        "path": str(path),
        "format": _log_format(path),
        "size_bytes": _size_bytes(path),
        "profile": reader.profile,
        "message_encodings": sorted({t["message_encoding"] for t in topics.values()}),
        "start_ns": start,
        "end_ns": end,
        "start": _utc(start),
        "end": _utc(end),
        "duration_s": (end - start) * 1e-9 if start is not None else 0.0,
        "topics": sorted(topics.values(), key=lambda t: t["topic"]),
        "warnings": list(reader.warnings) + notes,
    }


SIZE_FROM_FRAMES = 30   # frames of an image topic tried at most for its size, past undecodable ones


def _read_size(t: dict, raw: Any) -> str:
    """The image size and encoding of topic row ``t`` from one of its messages: "" when it
    decodes (the row filled in), else why not (the encoding says "undecodable" meanwhile)."""
    try:
        msg = parse_image_message(raw.schema_name, raw.schema_encoding, raw.schema_data,
                                  raw.message_encoding, raw.data, raw.log_time)
    except Exception as exc:  # noqa: BLE001 - info reports what it can
        t["encoding"] = t["encoding"] or "undecodable"
        return reason_of(exc)
    t["encoding"] = msg.encoding    # the format string of a compressed image, even where it fails
    try:
        if msg.compressed:
            img = pixels(msg)
            h, w = int(img.shape[0]), int(img.shape[1])
        else:
            w, h = int(msg.width), int(msg.height)
    except Exception as exc:  # noqa: BLE001 - info reports what it can
        return reason_of(exc)
    t["width"], t["height"] = w, h
    return ""


def _header_size(raw: Any) -> tuple[int, int] | None:
    """(w, h) of one image message from its header alone (images.header_size), or None."""
    try:
        return header_size(parse_image_message(raw.schema_name, raw.schema_encoding, raw.schema_data,
                                               raw.message_encoding, raw.data, raw.log_time))
    except Exception:  # noqa: BLE001 - info reports what it can
        return None
