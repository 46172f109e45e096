"""Small MCAP rewrites for the simulator's fixtures and tests (record-level, bytes untouched).

A simulated log holds the simulator's own /uvs/* channels; the shipped fixtures are *recordings*
(camera images and /sim/* ground truth) that `uvs replay` turns into /uvs/*, so those are dropped
from them — and the tests drop or garble channels to show what the controller path reads.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

__all__ = ["rewrite_mcap", "DERIVED_PREFIX"]

DERIVED_PREFIX = "/uvs/"


def rewrite_mcap(src: Path, dst: Path, drop: Callable[[str], bool] = lambda topic: False,
                 transform: Callable[[str, bytes], bytes] | None = None,
                 compression: str = "zstd") -> int:
    """Copy every message of ``src`` to ``dst`` but those whose topic ``drop`` rejects; each kept
    message keeps its channel, schema, metadata, times and sequence, and its bytes unless
    ``transform(topic, data)`` replaces them. Returns the number of messages written."""
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    n = 0
    tmp = Path(dst).with_name(Path(dst).name + ".tmp")
    with open(src, "rb") as fi, open(tmp, "wb") as fo:
        reader = make_reader(fi)
        header = reader.get_header()
        w = Writer(fo, compression=comp)
        w.start(profile=header.profile, library=header.library)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if drop(channel.topic):
                continue
            if channel.id not in channels:
                sid = 0
                if schema is not None:
                    if schema.id not in schemas:
                        schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                    sid = schemas[schema.id]
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          sid, dict(channel.metadata))
            data = msg.data if transform is None else transform(channel.topic, msg.data)
            w.add_message(channels[channel.id], msg.log_time, data, msg.publish_time, msg.sequence)
            n += 1
        w.finish()
    tmp.replace(dst)
    return n
