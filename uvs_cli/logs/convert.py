"""MCAP -> ROS 1 .bag / ROS 2 bag directory with rosbags' writers (same messages, for fixtures).

Only ROS channels (cdr or ros1) can go into bags; json/protobuf channels are left out and
counted. CDR is converted to ROS 1 serialization with rosbags (``cdr_to_ros1``) using the type
store built from each channel's own schema.
"""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

from ..errors import LogError, io_failed
from .reader import open_log
from .schemas import full_name, typestore_from_schema


def mcap_to_rosbag1(src: Path | str, dst: Path | str, shown_as: Path | str | None = None) -> int:
    """Write every ROS message of ``src`` into the ROS 1 bag ``dst``; returns the number skipped.
    ``shown_as``: the name write errors give, when ``dst`` is a staging path the user never named."""
    from rosbags.rosbag1 import Writer

    src, dst = Path(src), Path(dst)
    if dst.exists():
        raise LogError(f"{dst}: already exists")
    reader = open_log(src)
    conns: dict[tuple, object] = {}
    skipped = 0
    tmp = dst.with_name(f".{dst.name}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        with Writer(tmp) as writer:
            for raw in reader.iter_raw():
                if raw.message_encoding not in ("cdr", "ros1"):
                    skipped += 1
                    continue
                name = full_name(raw.schema_name)
                ts_src = typestore_from_schema(raw.schema_name, raw.schema_data, raw.message_encoding == "ros1",
                                              raw.schema_encoding)
                key = (raw.topic, name)
                if key not in conns:
                    # definitions for ROS 1 come from the ROS 1 store (plus the file's own types)
                    from .schemas import typestore

                    ts1 = typestore("ros1")
                    if name not in ts1.fielddefs:
                        ts1.register({name: ts_src.fielddefs[name]})
                    conns[key] = writer.add_connection(raw.topic, name, typestore=ts1,
                                                       callerid=raw.channel_metadata.get("callerid"))
                data = raw.data if raw.message_encoding == "ros1" else ts_src.cdr_to_ros1(raw.data, name)
                writer.write(conns[key], raw.log_time, bytes(data))
        tmp.replace(dst)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        _raise_write_error(Path(shown_as or dst), exc)
    return skipped


def mcap_to_rosbag2(src: Path | str, dst_dir: Path | str, storage: str = "sqlite3",
                    shown_as: Path | str | None = None) -> int:
    """Write every cdr message of ``src`` into a ROS 2 bag directory (sqlite3 or mcap storage);
    returns the number skipped. ``shown_as`` as for :func:`mcap_to_rosbag1`."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    src, dst_dir = Path(src), Path(dst_dir)
    if dst_dir.exists():
        raise LogError(f"{dst_dir}: already exists")
    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}.get(storage)
    if plugin is None:
        raise LogError(f"{dst_dir}: unknown ROS 2 storage {storage!r} (sqlite3 or mcap)")
    reader = open_log(src)
    conns: dict[tuple, object] = {}
    skipped = 0
    try:
        with Writer(dst_dir, version=8, storage_plugin=plugin) as writer:
            for raw in reader.iter_raw():
                if raw.message_encoding != "cdr":
                    skipped += 1
                    continue
                name = full_name(raw.schema_name)
                key = (raw.topic, name)
                if key not in conns:
                    ts = typestore_from_schema(raw.schema_name, raw.schema_data, False, raw.schema_encoding)
                    conns[key] = writer.add_connection(raw.topic, name, typestore=ts)
                writer.write(conns[key], raw.log_time, raw.data)
    except BaseException as exc:
        shutil.rmtree(dst_dir, ignore_errors=True)
        _raise_write_error(Path(shown_as or dst_dir), exc)
    return skipped


def _raise_write_error(dst: Path, exc: BaseException) -> None:
    """Re-raise ``exc``; a full disk or an I/O error (sqlite's own for ROS 2 bags) as one line
    naming the bag, the user's to fix, not an internal error."""
    if isinstance(exc, (OSError, sqlite3.Error)):
        raise io_failed(dst, "cannot write", exc) from None
    raise exc
