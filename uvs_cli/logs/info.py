"""`uvs info LOG`: topics, types, counts, rates, image sizes and encodings, time range."""

from __future__ import annotations

from pathlib import Path

from .images import image_kind, parse_image_message, pixels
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


def _utc(ns: int | None) -> str | None:
    """ISO 8601 UTC of a log time, to the nanosecond (log times are ns since the Unix epoch)."""
    if ns is None:
        return None
    from .times import iso_utc

    return iso_utc(ns)


def log_info(path: Path) -> dict:
    """{"path", "format", "size_bytes", "profile", "message_encodings", "duration_s", "start_ns",
    "end_ns", "start", "end" (ISO 8601 UTC), "warnings", "topics": [{"topic", "type",
    "message_encoding", "count", "frequency_hz", "width", "height", "encoding"}]}.

    Image size and encoding come from the topic's first message (for compressed images the
    encoding is the format string and the size that of the decoded first frame). Frequency is
    (count - 1) / (last - first log time), None for fewer than two messages.
    """
    reader = open_log(path)
    topics: dict[str, dict] = {}
    first_raw: dict = {}
    times: dict[str, list[int]] = {}
    for raw in reader.iter_raw():
        t = topics.get(raw.topic)
        if t is None:
            topics[raw.topic] = t = {"topic": raw.topic, "type": raw.schema_name,
                                     "message_encoding": raw.message_encoding, "count": 0,
                                     "frequency_hz": None, "width": None, "height": None,
                                     "encoding": None}
            times[raw.topic] = [raw.log_time, raw.log_time]
            first_raw[raw.topic] = raw
        t["count"] += 1
        lo_hi = times[raw.topic]
        lo_hi[0] = min(lo_hi[0], raw.log_time)
        lo_hi[1] = max(lo_hi[1], raw.log_time)
    for name, t in topics.items():
        lo, hi = times[name]
        if t["count"] > 1 and hi > lo:
            t["frequency_hz"] = (t["count"] - 1) / ((hi - lo) * 1e-9)
        raw = first_raw[name]
        if image_kind(raw.schema_name):
            try:
                msg = parse_image_message(raw.schema_name, raw.schema_encoding, raw.schema_data,
                                          raw.message_encoding, raw.data, raw.log_time)
                t["encoding"] = msg.encoding
                if msg.compressed:
                    img = pixels(msg)
                    t["height"], t["width"] = int(img.shape[0]), int(img.shape[1])
                else:
                    t["width"], t["height"] = msg.width, msg.height
            except Exception:  # noqa: BLE001 - info reports what it can
                t["encoding"] = t["encoding"] or "undecodable"
    start = min((v[0] for v in times.values()), default=None)
    end = max((v[1] for v in times.values()), default=None)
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
        "warnings": list(reader.warnings),
    }
