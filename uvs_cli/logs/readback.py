"""Read the derived channels of an output back into plain dicts, with the file's own schemas."""

from __future__ import annotations

import base64
import json
from pathlib import Path

from mcap.reader import make_reader

from ..errors import LogError
from .sources import MCAP_MAGIC
from .schemas import full_name, to_plain, typestore_from_schema

DERIVED_PREFIXES = ("/uvs/", "/sim/")


def decode_message(schema_name: str, schema_encoding: str, schema_data: bytes,
                   message_encoding: str, data: bytes) -> dict:
    """One message as a dict mirroring the ROS 2 field structure (uint8[] as bytes).

    ROS 1 messages lose the ROS 1-only ``header.seq``; json base64 fields become bytes.
    """
    if message_encoding == "json":
        d = json.loads(data)
        if schema_encoding == "jsonschema" and schema_data:
            _unbase64(d, json.loads(schema_data))
        return d
    if message_encoding not in ("cdr", "ros1"):
        raise ValueError(f"cannot decode message encoding {message_encoding!r}")
    ros1 = message_encoding == "ros1"
    ts = typestore_from_schema(schema_name, bytes(schema_data), ros1, schema_encoding)
    name = full_name(schema_name)
    msg = ts.deserialize_ros1(data, name) if ros1 else ts.deserialize_cdr(data, name)
    d = to_plain(msg)
    if ros1:
        _ros2_shape(d)
    return d


def _unbase64(d, schema: dict) -> None:
    props = schema.get("properties", {}) if isinstance(schema, dict) else {}
    if not isinstance(d, dict):
        return
    for k, sub in props.items():
        if k not in d:
            continue
        if sub.get("contentEncoding") == "base64" and isinstance(d[k], str):
            d[k] = base64.b64decode(d[k])
        elif sub.get("type") == "object":
            _unbase64(d[k], sub)


def _ros2_shape(d) -> None:
    if isinstance(d, dict):
        if "stamp" in d and "frame_id" in d:
            d.pop("seq", None)
        for k in [k for k in d if k in ("D", "K", "R", "P")]:  # CameraInfo
            d[k.lower()] = d.pop(k)
        for v in d.values():
            _ros2_shape(v)
    elif isinstance(d, list):
        for v in d:
            _ros2_shape(v)


def read_derived(path: Path | str, prefixes: tuple[str, ...] = DERIVED_PREFIXES,
                 with_times: bool = False) -> dict[str, list[dict]]:
    """{topic: [message dict, ...]} of the /uvs/* and /sim/* channels, in log-time order.

    ``with_times`` adds ``_log_time_ns`` to every dict. LogError when the file can't be read.
    """
    path = Path(path)
    if path.is_dir() or path.suffix == ".bag":
        return _read_derived_bag(path, prefixes, with_times)
    try:
        with open(path, "rb") as f:
            if f.read(8) != MCAP_MAGIC:
                raise LogError(f"{path}: not an MCAP file (bad magic), nor a ROS 1 .bag or a ROS 2 bag folder")
            f.seek(0)
            out: dict[str, list[dict]] = {}
            reader = make_reader(f)
            for sch, ch, m in reader.iter_messages(log_time_order=True):
                if not ch.topic.startswith(prefixes):
                    continue
                d = decode_message(sch.name if sch else "", sch.encoding if sch else "",
                                   sch.data if sch else b"", ch.message_encoding, m.data)
                if with_times:
                    d["_log_time_ns"] = m.log_time
                out.setdefault(ch.topic, []).append(d)
    except FileNotFoundError:
        raise LogError(f"{path}: no such file") from None
    except LogError:
        raise
    except Exception as exc:  # noqa: BLE001
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if not _ends_whole(path):
            # the parser's own words ("CHUNK record has length 2233454509399898044 that exceeds
            # limit") describe the bytes where the file was cut, not the file
            raise LogError(f"{path}: truncated MCAP (it does not end with MCAP's closing magic: cut short, "
                           f"by a crash, a full disk or a copy not finished?), so its derived channels "
                           f"cannot be read; replay the log again") from None
        raise LogError(f"{path}: damaged MCAP, cannot read derived channels ({reason})") from None
    return out


def _read_derived_bag(path: Path, prefixes: tuple[str, ...], with_times: bool) -> dict[str, list[dict]]:
    """read_derived of an output written as a ROS 1 .bag or a ROS 2 bag folder, through the
    log reader (its warnings and one-line errors, for a cut or damaged bag, included)."""
    from .reader import open_log

    rows = []
    for raw in open_log(path).iter_raw():
        if raw.topic.startswith(prefixes):
            rows.append(raw)
    rows.sort(key=lambda r: r.log_time)          # a stable sort: file order within a time
    out: dict[str, list[dict]] = {}
    for raw in rows:
        d = decode_message(raw.schema_name, raw.schema_encoding, raw.schema_data, raw.message_encoding, raw.data)
        if with_times:
            d["_log_time_ns"] = raw.log_time
        out.setdefault(raw.topic, []).append(d)
    return out


def _ends_whole(path: Path) -> bool:
    """Whether the file ends with MCAP's magic, as every finished MCAP does."""
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            if f.tell() < 2 * len(MCAP_MAGIC):
                return False
            f.seek(-len(MCAP_MAGIC), 2)
            return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


def channel_metadata(path: Path | str, topic: str) -> dict[str, str]:
    """Metadata of a channel (e.g. /uvs/state: uvs_version, estimator, sha256s); {} when absent
    (always for a ROS 1 bag, whose connections carry none)."""
    path = Path(path)
    if path.is_dir() or path.suffix == ".bag":
        from .reader import open_log

        for raw in open_log(path).iter_raw():
            if raw.topic == topic:
                return dict(raw.channel_metadata or {})
        return {}
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    for ch in (summary.channels.values() if summary else []):
        if ch.topic == topic:
            return dict(ch.metadata)
    return {}
