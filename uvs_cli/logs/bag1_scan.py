"""A ROS 1 bag read record by record, without its index: what ``rosbag reindex`` recovers.

A ROS 1 bag (format 2.0) writes its index (connection and chunk info records) at its end, after
the last chunk, and points to it from the bag header. A recording stopped by a crash, a power
cut or a full disk (``rosbag record`` leaves ``NAME.bag.active``) has no index, and rosbags does
not open it. Every message is in the chunks before it, though: each chunk holds the connection
records of its topics and the message data records, in the order they were recorded.

Layout (ROS wiki, Bags/Format/2.0): the magic line ``#ROSBAG V2.0\\n``, then records, each a
uint32 header length, the header (fields: uint32 length, then ``name=value``, value binary),
a uint32 data length and the data. The header's ``op`` says what the record is: 0x03 the bag
header, 0x05 a chunk (``compression`` none, bz2 or lz4; its data the records it holds), 0x07 a
connection (``conn``, ``topic``; its data the connection header: ``type``, ``md5sum``,
``message_definition``, ``callerid``, ``latching``), 0x02 a message (``conn``, ``time`` as
uint32 sec and nsec; its data the serialised message), 0x04 index data and 0x06 chunk info.

``Scan`` yields every message up to where the file ends or its records stop making sense: the
last chunk of a file cut mid-write is read up to its last whole record when it is not
compressed (``rosbag record``'s default), and lost whole when it is; a chunk damaged inside (a
bit flip) is passed over, its plain records before the damage kept, and the scan goes on.
"""

from __future__ import annotations

import bz2
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

__all__ = ["Connection", "Scan", "has_bag_header"]

MAGIC = b"#ROSBAG V2.0\n"
OP_MESSAGE, OP_BAG_HEADER, OP_INDEX, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, 6, 7
_U32 = struct.Struct("<I")
MAX_RECORD = 1 << 31      # a length beyond this is garbage where the file was cut, not a record


@dataclass(frozen=True)
class Connection:
    """One topic's connection record: what a message's ``conn`` refers to."""
    id: int
    topic: str
    msgtype: str            # e.g. sensor_msgs/Image
    md5sum: str
    msgdef: str             # the full message definition, as recorded
    callerid: str = ""
    latching: str = ""


class _Cut(Exception):
    """The bytes end, or stop making sense, here."""


def _fields(header: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos < len(header):
        if pos + 4 > len(header):
            raise _Cut
        (n,) = _U32.unpack_from(header, pos)
        field = header[pos + 4: pos + 4 + n]
        if len(field) != n or b"=" not in field:
            raise _Cut
        name, _, value = field.partition(b"=")
        out[name.decode("ascii", "replace")] = value
        pos += 4 + n
    return out


def _records(buf: bytes) -> Iterator[tuple[dict[str, bytes], bytes]]:
    """(header fields, data) of each record in ``buf`` (a chunk's body); _Cut where one is not
    whole (a chunk cut mid-record, or damaged inside)."""
    end = 0
    for fields, data, whole, end in _top(buf, 0):
        if not whole:
            raise _Cut
        yield fields, data
    if end != len(buf):
        raise _Cut


def _records_past_damage(buf: bytes, counts: dict[str, int]) -> Iterator[tuple[dict[str, bytes], bytes]]:
    """_records of an uncompressed chunk's body where a record's header fields are damaged but
    its two lengths are not: that record is passed over (``counts["records"]`` += 1) when the
    record after it reads, or it ends the body exactly; otherwise the walk stops there, as
    _records does (_Cut). So a flipped byte inside one message's header costs that message,
    not the rest of the chunk."""
    pos = 0
    while pos < len(buf):
        nxt = _next_record(buf, pos)
        if nxt is None:
            raise _Cut
        fields, data, end = nxt
        if fields is None:
            after = _next_record(buf, end) if end < len(buf) else ("end",)
            if after is None or (after[0] is None and end < len(buf)):
                raise _Cut
            counts["records"] = counts.get("records", 0) + 1
        else:
            yield fields, data
        pos = end


def _next_record(buf: bytes, pos: int) -> tuple[dict[str, bytes] | None, bytes, int] | None:
    """(header fields or None where they do not read, data, where the next begins) of the whole
    record at ``pos``; None where its lengths do not fit in ``buf``."""
    if pos + 4 > len(buf):
        return None
    (hlen,) = _U32.unpack_from(buf, pos)
    if hlen > MAX_RECORD or pos + 8 + hlen > len(buf):
        return None
    (dlen,) = _U32.unpack_from(buf, pos + 4 + hlen)
    begin = pos + 8 + hlen
    if dlen > MAX_RECORD or begin + dlen > len(buf):
        return None
    try:
        fields: dict[str, bytes] | None = _fields(buf[pos + 4: pos + 4 + hlen])
    except _Cut:
        fields = None
    return fields, buf[begin:begin + dlen], begin + dlen


def _connection(fields: dict[str, bytes], data) -> Connection:
    head = _fields(bytes(data))
    text = {k: v.decode("utf-8", "replace") for k, v in head.items()}
    return Connection(_U32.unpack(fields["conn"])[0], fields["topic"].decode("utf-8", "replace"),
                      text.get("type", ""), text.get("md5sum", ""), text.get("message_definition", ""),
                      text.get("callerid", ""), text.get("latching", ""))


def _inflate(fields: dict[str, bytes], data: bytes) -> bytes:
    kind = fields.get("compression", b"none").decode("ascii", "replace")
    if kind == "none":
        return bytes(data)
    if kind == "bz2":
        return bz2.decompress(data)
    if kind == "lz4":
        import lz4.frame    # a dependency already, for MCAP chunks

        return lz4.frame.decompress(data)
    raise _Cut


def _top(view, start: int = len(MAGIC)) -> Iterator[tuple[dict[str, bytes], bytes, bool, int]]:
    """(header fields, data, whole, end) of each record of ``view`` from ``start`` (the file's
    bytes, an mmap, or a chunk's body: slices are copies of just those bytes), ``end`` where the
    next begins. The last one's data may be cut (``whole`` False), which only an uncompressed
    chunk can still give messages from; the walk stops before a length that cannot be."""
    pos = start
    while pos + 4 <= len(view):
        (hlen,) = _U32.unpack_from(view, pos)
        if hlen > MAX_RECORD or pos + 8 + hlen > len(view):
            return
        fields = _fields(view[pos + 4: pos + 4 + hlen])
        (dlen,) = _U32.unpack_from(view, pos + 4 + hlen)
        begin = pos + 8 + hlen
        if dlen > MAX_RECORD:
            return
        if begin + dlen > len(view):
            yield fields, view[begin:], False, len(view)
            return
        pos = begin + dlen
        yield fields, view[begin:pos], True, pos


class Scan:
    """The messages of the bag at ``path``: iterate for (connection, log time in ns, message
    bytes), in the order recorded, up to where the file ends or is damaged (module docstring);
    afterwards ``complete`` says whether it ended where a record ended, with the index the bag
    header points at written (nothing was cut), ``count`` how many messages were read and
    ``skipped`` how many chunks were passed over, damaged inside (their framing intact: the
    scan goes on at the next record, having kept a plain chunk's whole records before it)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.complete = False
        self.count = 0
        self.skipped = 0
        self.skipped_records = 0    # records of plain chunks whose header was damaged, passed over
        self.data_whole = False     # the walk got whole to the index the header points at: no message lost
        self._walked = 0            # where the last whole record of the walk ended

    def __iter__(self) -> Iterator[tuple[Connection, int, bytes]]:
        import mmap

        self.complete, self.count, self.skipped, self.skipped_records = False, 0, 0, 0
        self.data_whole, self._walked = False, 0
        with open(self.path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                return
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                for msg in self._messages(mm):
                    self.count += 1
                    yield msg
                at = _index_pos(mm)
                self.data_whole = self.complete or 0 < at <= self._walked

    def _messages(self, view) -> Iterator[tuple[Connection, int, bytes]]:
        conns: dict[int, Connection] = {}

        def inner(fields: dict[str, bytes], data: bytes) -> Iterator[tuple[Connection, int, bytes]]:
            op = fields.get("op", b"\x00")[0]
            if op == OP_CONNECTION:
                c = _connection(fields, data)
                conns.setdefault(c.id, c)
            elif op == OP_MESSAGE:
                conn = _U32.unpack(fields["conn"])[0]
                sec, nsec = struct.unpack("<II", fields["time"])
                if conn in conns:
                    yield conns[conn], sec * 1_000_000_000 + nsec, bytes(data)

        def chunk(fields: dict[str, bytes], data: bytes, whole: bool) -> Iterator[tuple[Connection, int, bytes]]:
            plain = fields.get("compression", b"none") == b"none"
            if not whole and not plain:
                return                  # a compressed chunk cut short: lost whole
            counts: dict[str, int] = {}
            try:
                body = data if plain else _inflate(fields, data)
                walk = _records_past_damage(body, counts) if plain and whole else _records(body)
                for f, d in walk:
                    op = f.get("op", b"\x00")[0]
                    try:
                        got = list(inner(f, d))
                    except (KeyError, struct.error, IndexError):
                        got = None          # its header's fields do not read: damaged
                    if got or (got is not None and op == OP_CONNECTION):
                        yield from got
                    else:               # a message of no known connection, a record of no kind a
                        self.skipped_records += 1      # chunk holds: its header is damaged
            except Exception:  # noqa: BLE001 - damaged inside (bz2 and lz4 raise kinds of their own)
                if whole:               # the rest of it lost
                    self.skipped += 1
            self.skipped_records += counts.get("records", 0)

        end = len(MAGIC)
        try:
            for fields, data, whole, end in _top(view):
                op = fields.get("op", b"\x00")[0]
                if op == OP_CHUNK:
                    yield from chunk(fields, data, whole)
                elif op in (OP_CONNECTION, OP_MESSAGE):
                    yield from inner(fields, data)
                elif op not in (OP_BAG_HEADER, OP_INDEX, OP_CHUNK_INFO):
                    return
                if not whole:
                    return
                self._walked = end
        except (_Cut, KeyError, struct.error, IndexError):
            return
        # every record whole up to the file's end, and the index the header points at written
        self.complete = end == len(view) and _index_written(view)


def _index_written(view) -> bool:
    """Whether the bag header points at an index inside the file (0: the recorder never wrote
    it; beyond the end: the file was cut before it)."""
    return 0 < _index_pos(view) < len(view)


def _index_pos(view) -> int:
    """Where the bag header says the index begins (every chunk before it); 0 when it says
    nothing (never written) or does not read."""
    try:
        fields = next(_top(view))[0]
        (pos,) = struct.unpack("<Q", fields["index_pos"])
    except (StopIteration, KeyError, struct.error, _Cut):
        return 0
    return int(pos)


def has_bag_header(path: Path | str) -> bool:
    """Whether the file's first record (after the magic line) is a whole bag header record:
    the least a bag to be read record by record must have."""
    with open(path, "rb") as f:
        head = f.read(len(MAGIC) + 8192)        # the header record: ~4 kB, padding included
    if not head.startswith(MAGIC):
        return False
    try:
        fields = next(_top(head))[0]
    except (StopIteration, _Cut, struct.error):
        return False
    return fields.get("op") == bytes([OP_BAG_HEADER])
