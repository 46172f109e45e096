"""One message of an intact MCAP found through its summary and message indexes: only the chunk
that holds it is read. `desired: last` on a long log would otherwise read the whole log once
more before the replay starts.

The answer is the one the sequential read (logs.reader) would give:
chunks in file order, or by start time when they overlap, and within a chunk by log time in
record order. Whenever the index cannot answer exactly that — no summary (a cut file), messages
outside chunks, a damaged chunk to be read — it says so (None) and the caller reads the log.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Chunk, ChunkIndex, Message, MessageIndex

from ..status import DesiredKind
from .mcap_chunks import RawMessage, at_or_after, chunks_overlap, inflate_chunk, names_everything, raw_of, reason_of


@dataclass(frozen=True, slots=True)
class IndexEntry:
    """One message as the index knows it."""
    key: tuple            # its place in the sequential read order
    log_time: int
    channel_id: int
    chunk: ChunkIndex
    offset: int           # of its record in the decompressed chunk


class _NoAnswer(Exception):
    """The index cannot stand in for a read of the log."""


def find_indexed(path: Path, summary, topic: str, kind: str, seconds: float | None,
                 validate_crc: bool = True) -> tuple[RawMessage | None] | None:
    """``(message,)`` — first / last on ``topic``, or the first at or after ``seconds`` of log
    time from the log start (``(None,)`` when there is none) — or None when the index cannot
    answer and the log must be read. ``summary``: the file's summary section (None: cut short)."""
    try:
        with open(path, "rb") as f:
            entries = indexed_entries(f, summary)
            wanted = {cid for cid, ch in summary.channels.items() if ch.topic == topic}
            hit = _pick(sorted(entries, key=lambda e: e.key), wanted, kind, seconds, f, validate_crc)
            return (None if hit is None else _read(f, summary, hit, validate_crc),)
    except Exception:  # noqa: BLE001 - _NoAnswer, or an index malformed in a way not foreseen:
        return None    # the index only saves time, and the read handles damage with warnings


def indexed_entries(f, summary) -> list[IndexEntry]:
    """Every indexed message of an intact file whose messages all sit in chunks (sorted by .key they are in the read order);
    raises when the index cannot say that (see find_indexed)."""
    if summary is None or not summary.chunk_indexes or summary.statistics is None:
        raise _NoAnswer
    if not names_everything(summary):  # (repeat_channels / repeat_schemas off): only the
        raise _NoAnswer                # chunks' own records say which channel is which
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    overlapping = chunks_overlap(chunks)
    if overlapping:  # the merged read opens chunks by start time
        chunks = sorted(chunks, key=lambda c: (c.message_start_time, c.chunk_start_offset))
    entries: list[IndexEntry] = []
    for rank, ci in enumerate(chunks):
        for cid, (log_time, offset) in _chunk_index_entries(f, ci):
            # an entry that cannot be right (a flipped byte in an index, outside every CRC): the
            # index is not trusted at all, and the log is read record by record instead, whose
            # messages carry their own channel and time (a wrong time would reorder the frames,
            # a wrong offset or channel reads another record)
            if cid not in summary.channels or not (ci.message_start_time <= log_time <= ci.message_end_time) \
                    or not 0 <= offset < ci.uncompressed_size:
                raise _NoAnswer
            key = (log_time, rank, offset) if overlapping else (rank, log_time, offset)
            entries.append(IndexEntry(key, log_time, cid, ci, offset))
    if len({(e.chunk.chunk_start_offset, e.offset) for e in entries}) != len(entries):
        raise _NoAnswer     # two entries at one place: one of them is damaged
    if len(entries) != summary.statistics.message_count:  # some messages outside chunks
        raise _NoAnswer
    return entries


def _chunk_index_entries(f, ci: ChunkIndex) -> list[tuple[int, tuple[int, int]]]:
    """(channel id, (log time, offset)) of every message of one chunk, from its message indexes."""
    if ci.message_index_length == 0 and ci.uncompressed_size > 0:
        raise _NoAnswer  # a writer that skipped message indexes: only reading tells
    f.seek(ci.chunk_start_offset + ci.chunk_length)
    block = f.read(ci.message_index_length)
    out = []
    pos = 0
    while pos < len(block):
        if len(block) - pos < 9:
            raise _NoAnswer
        opcode, length = block[pos], struct.unpack_from("<Q", block, pos + 1)[0]
        body = block[pos + 9: pos + 9 + length]
        pos += 9 + length
        if opcode != Opcode.MESSAGE_INDEX or len(body) != length:
            raise _NoAnswer
        index = MessageIndex.read(ReadDataStream(io.BytesIO(body)))
        # a channel's messages lie in the chunk in the order they were written, and its index
        # lists them so: offsets that do not grow mean a damaged index (or a writer that sorted
        # it otherwise): the log is read record by record instead, which costs only time
        offsets = [o for _, o in index.records]
        if any(b <= a for a, b in zip(offsets, offsets[1:])):
            raise _NoAnswer
        out += [(index.channel_id, rec) for rec in index.records]
    return out


def _pick(entries: list[IndexEntry], wanted: set[int], kind: str, seconds: float | None,
          f, validate_crc: bool) -> IndexEntry | None:
    on_topic = [e for e in entries if e.channel_id in wanted]
    if not on_topic:
        return None
    if kind == DesiredKind.FIRST:
        return on_topic[0]
    if kind == DesiredKind.LAST:
        return on_topic[-1]
    if kind != DesiredKind.TIME or seconds is None:
        raise _NoAnswer
    start = entries[0]
    _chunk_records(f, start.chunk, validate_crc)  # the log start must be intact, as in the read
    return next((e for e in on_topic if at_or_after(e.log_time - start.log_time, seconds)), None)


def _chunk_records(f, ci: ChunkIndex, validate_crc: bool) -> bytes:
    try:
        f.seek(ci.chunk_start_offset + 1 + 8)  # opcode + record length
        return inflate_chunk(Chunk.read(ReadDataStream(f)), validate_crc).data
    except Exception:  # noqa: BLE001 - damaged: the read skips it with a warning, so read
        raise _NoAnswer from None


def _read(f, summary, e: IndexEntry, validate_crc: bool) -> RawMessage:
    data = _chunk_records(f, e.chunk, validate_crc)
    rec = _record_at(data, e.offset)
    if rec is None or (rec.channel_id, rec.log_time) != (e.channel_id, e.log_time):
        raise _NoAnswer         # an index that does not match its chunk: the log is read
    ch = summary.channels[rec.channel_id]
    return raw_of(ch, summary.schemas.get(ch.schema_id), rec)


# ---------------------------------------------------------------- frames read by locator
# A replay's workers read their own frames of an intact MCAP: the main process hands each one the
# places of its frames (a few numbers each), not the frames (1.4 MB each for 800×600 rgb8, whose
# trip through a pipe cost more than detecting them).

@dataclass(frozen=True, slots=True)
class Located:
    """Where one message lies: its chunk (offset and record length in the file, compression,
    CRC) and its record's offset in the decompressed chunk; its channel and log time."""
    chunk_offset: int
    chunk_length: int
    offset: int
    channel_id: int
    log_time: int


def locate(path: Path, summary, topic: str) -> list[Located] | None:
    """Every message on ``topic`` in the sequential read order, or None when the index cannot
    say exactly that (see find_indexed)."""
    try:
        with open(path, "rb") as f:
            entries = indexed_entries(f, summary)
    except Exception:  # noqa: BLE001 - as in find_indexed: the read handles whatever this cannot
        return None
    wanted = {cid for cid, ch in summary.channels.items() if ch.topic == topic}
    return [Located(e.chunk.chunk_start_offset, e.chunk.chunk_length, e.offset, e.channel_id, e.log_time)
            for e in sorted(entries, key=lambda e: e.key) if e.channel_id in wanted]


def channel_records(summary, ids) -> dict:
    """channel id -> (channel, schema) records (picklable) for read_located."""
    return {cid: (summary.channels[cid], summary.schemas.get(summary.channels[cid].schema_id)) for cid in ids}


INDEX_MISMATCH = "the file's message index does not match its chunk there"


def read_located(path: Path, locs: list[Located], channels: dict, validate_crc: bool = True,
                 checked: dict | None = None):
    """(RawMessage or None, reason) for each of ``locs`` in order; None with the reason when its
    chunk is damaged (the sequential read skips such a chunk, with a warning). Consecutive
    messages of one chunk decompress it once. ``checked`` (when CRCs are validated) gets each
    chunk's offset -> '' or why it is damaged."""
    cache: tuple[int, bytes | None, str] = (-1, None, "")
    out = []
    with open(path, "rb") as f:
        for loc in locs:
            if cache[0] != loc.chunk_offset:
                try:
                    f.seek(loc.chunk_offset + 1 + 8)
                    data, why = inflate_chunk(Chunk.read(ReadDataStream(f)), validate_crc).data, ""
                except Exception as exc:  # noqa: BLE001 - damaged chunk
                    data, why = None, reason_of(exc)
                cache = (loc.chunk_offset, data, why)
                if checked is not None and validate_crc:
                    checked[loc.chunk_offset] = why
            data = cache[1]
            if data is None:
                out.append((None, cache[2]))
                continue
            rec = _message_at(data, loc)
            if rec is None:     # the index's entry does not match its chunk's record there
                out.append((None, INDEX_MISMATCH))
                continue
            ch, sch = channels[rec.channel_id]
            out.append((raw_of(ch, sch, rec), ""))
    return out


def _message_at(data: bytes, loc: Located):
    """The Message record at ``loc.offset`` of a decompressed chunk, when it is one with the
    channel and time the index gave; where it is not (the index damaged where no CRC checks it),
    the one message of the chunk with that channel and time, found by walking its records, or,
    where none has that time, the record at the offset if it is of that channel; else None."""
    rec = at = _record_at(data, loc.offset)
    if rec is not None and (rec.channel_id, rec.log_time) == (loc.channel_id, loc.log_time):
        return rec
    found, pos = [], 0
    while pos + 9 <= len(data):
        opcode, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if opcode == Opcode.MESSAGE:
            rec = _record_at(data, pos)
            if rec is not None and (rec.channel_id, rec.log_time) == (loc.channel_id, loc.log_time):
                found.append(rec)
        pos += 9 + length
    if len(found) == 1:
        return found[0]
    # no message has the index's time: the time is what was damaged, and the record the offset
    # points at, of the index's channel, is the one (its own time is the message's)
    return at if not found and at is not None and at.channel_id == loc.channel_id else None


def _record_at(data: bytes, pos: int):
    """The Message record at ``pos`` of a decompressed chunk, or None where there is none."""
    try:
        opcode, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if opcode != Opcode.MESSAGE or pos + 9 + length > len(data):
            return None
        return Message.read(ReadDataStream(io.BytesIO(data[pos + 9: pos + 9 + length])), length)
    except Exception:  # noqa: BLE001 - whatever a damaged index points at
        return None
