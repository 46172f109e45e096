"""An MCAP's messages read in file order (chunk by chunk) or, where its chunks overlap in log time,
merged by the summary's chunk index: below logs.sources, which picks one for each file.

The file-order read survives damage: a cut file gives every message up to the cut, a chunk that
fails its CRC or does not decompress is skipped, and where the file has an intact summary its
chunk index says where each chunk starts and ends, so a chunk whose own length field is damaged
(a bit flip) is read where the index says, and a damaged record elsewhere is passed over to the
next chunk the index knows. Every case is said in a warning.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Callable, Iterator

from .mcap_chunks import (RawMessage, chunks_overlap, cut_chunk, inflate_chunk, names_everything, raw_of, reason_of,
                          resume_at)
from .times import iso_utc

__all__ = ["CUT_SHORT", "SKIPPED_CHUNK", "SKIPPED_RECORDS", "PASSED_OVER", "LOST_MESSAGES", "says_messages_lost", "READ_AHEAD", "iter_mcap", "iter_mcap_merged", "overlapping"]

# in the warning of a log whose reading stopped at damage, after the count of messages recovered
# (LogReader.cut_short looks for it)
CUT_SHORT = "messages up to the"
# ... and in the warnings of messages lost elsewhere (LogReader.damaged looks for these too)
SKIPPED_CHUNK = "skipped a damaged chunk"
SKIPPED_RECORDS = "skipped damaged records"
PASSED_OVER = "were passed over"
LOST_MESSAGES = (CUT_SHORT, SKIPPED_CHUNK, SKIPPED_RECORDS, PASSED_OVER)


def says_messages_lost(warning: str) -> bool:
    """Whether a reader's warning says damage cost messages (LOST_MESSAGES)."""
    return any(words in warning for words in LOST_MESSAGES)
READ_AHEAD = 1  # chunks decompressed + CRC-checked ahead in a thread (2 measured no faster)
_CHUNK_OPCODE = 0x06


def _split_chunk(chunk) -> list:
    """Records of an inflated chunk (mcap's own parser; no second CRC)."""
    from mcap.stream_reader import breakup_chunk

    return breakup_chunk(chunk, validate_crc=False)


def iter_mcap(path: Path, topics: set[str] | None, warn: Callable[[str], None],
              validate_crcs: bool = True, summary=None) -> Iterator[RawMessage]:
    """Messages of one MCAP chunk by chunk in file order (each chunk in log-time order),
    surviving truncation and bad chunks (with warnings).

    Chunks are opened READ_AHEAD ahead in threads; records that order matters for (schemas,
    channels, messages outside chunks) first drain the chunks read before them.
    """
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    count = 0
    pending: deque = deque()
    data_ended = False      # the data section read to its end: whatever fails after is the summary

    # the summary's channels and schemas, for messages whose own (in an earlier chunk, most
    # often the first) were lost to damage: the file names them twice
    known_ch = dict(summary.channels) if summary is not None and names_everything(summary) else {}
    known_sch = dict(summary.schemas) if known_ch else {}

    def emit(rec):
        ch = channels.get(rec.channel_id) or known_ch.get(rec.channel_id)
        if ch is None or (topics is not None and ch.topic not in topics):
            return None
        return raw_of(ch, schemas.get(ch.schema_id) or known_sch.get(ch.schema_id), rec)

    def note(rec):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec

    def emit_counted(rec):
        nonlocal count
        raw = emit(rec)
        if raw is not None:
            count += 1
        return raw

    def drain(keep: int):
        nonlocal count
        while len(pending) > keep:
            chunk, fut = pending.popleft()
            try:
                inner = _split_chunk(fut.result())
            except Exception as exc:  # noqa: BLE001 - CRC or decompression error
                warn(f"{path}: {SKIPPED_CHUNK} of the messages from {iso_utc(chunk.message_start_time)} "
                     f"to {iso_utc(chunk.message_end_time)} "
                     f"({reason_of(exc)})")
                continue
            for raw in _messages_of(inner, note, emit):
                count += 1
                yield raw

    # where the summary's chunk index says each chunk starts, and its length (None: no summary)
    chunk_at = {ci.chunk_start_offset: ci for ci in summary.chunk_indexes} if summary is not None else {}

    def stream_from(f, at: int | None):
        """The records from byte ``at`` on (None: from the file's start, its magic first)."""
        if at is not None:
            f.seek(at)
        return StreamReader(f, skip_magic=at is not None, emit_chunks=True, record_size_limit=1 << 34).records

    pool = ThreadPoolExecutor(READ_AHEAD, thread_name_prefix="mcap-read-ahead")
    try:
        with open(path, "rb") as f:
            records = stream_from(f, None)
            last_chunk, tried = -1, set()      # where the last chunk read begins; chunks resumed at
            while True:
                at = f.tell()       # the next record's first byte (mcap's stream reads unbuffered)
                ci = chunk_at.get(at)
                # (an index entry too short to be a chunk is damaged itself: not followed, so the
                # read always moves on)
                if ci is not None and ci.chunk_length > 9 and _damaged_length(f, at, ci):
                    # the chunk's own length field is damaged (a bit flip): the index says where it
                    # ends, and its data reads there (its fields carry their own lengths)
                    chunk = _chunk_at(f, at)
                    warn(f"{path}: the chunk at byte {at} has a damaged length field; its length in the "
                         f"file's index was used" + ("" if chunk is not None else ", and the chunk is lost")
                         + f" (the messages from {iso_utc(ci.message_start_time)})")
                    last_chunk = max(last_chunk, at)
                    if chunk is not None:
                        pending.append((chunk, pool.submit(inflate_chunk, chunk, validate_crcs)))
                        yield from drain(READ_AHEAD)
                    records = stream_from(f, at + ci.chunk_length)
                    continue
                try:
                    rec = next(records)
                except StopIteration:
                    break
                except (McapError, EOFError, struct.error, ValueError, OSError, MemoryError, KeyError) as exc:
                    yield from drain(0)
                    later = resume_at(chunk_at, last_chunk, tried)
                    if later is not None and not data_ended:
                        # a damaged record between chunks: go on at the next chunk the index knows
                        warn(f"{path}: {SKIPPED_RECORDS} at byte {at} ({reason_of(exc)}); read on "
                             f"from the next chunk in the file's index")
                        records = stream_from(f, later)
                        continue
                    if data_ended:
                        warn(f"{path}: the MCAP's summary (its index, after the messages) is cut short or "
                             f"damaged ({reason_of(exc)}); every message was read ({count})")
                        break
                    before = count
                    yield from _whole_records(f, at, note, emit_counted)
                    part = count - before
                    warn(f"{path}: truncated or damaged MCAP ({reason_of(exc)}): recovered {count} "
                         f"{CUT_SHORT} last intact record"
                         + (f" ({part} of them the whole records of the chunk it cuts, whose CRC cannot be "
                            f"checked)" if part else ""))
                    break
                if isinstance(rec, Chunk):
                    # a chunk whose inner lengths are damaged ends elsewhere than its record says:
                    # what it read is its CRC's to judge, and the read goes on where the index
                    # says the chunk ends, not where the damage left the stream
                    if ci is not None and ci.chunk_length > 9 and f.tell() != at + ci.chunk_length \
                            and not _record_starts(f, f.tell()) and _record_starts(f, at + ci.chunk_length):
                        records = stream_from(f, at + ci.chunk_length)
                    last_chunk = max(last_chunk, at)
                    pending.append((rec, pool.submit(inflate_chunk, rec, validate_crcs)))
                    yield from drain(READ_AHEAD)
                elif isinstance(rec, (Message, Schema, Channel)):
                    yield from drain(0)
                    if isinstance(rec, Message):
                        raw = emit(rec)
                        if raw is not None:
                            count += 1
                            yield raw
                    else:
                        note(rec)
                elif isinstance(rec, DataEnd):
                    data_ended = True
                elif isinstance(rec, Footer):
                    break
            yield from drain(0)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _whole_records(f, at: int, note, emit) -> Iterator[RawMessage]:
    """The messages of the whole records of a chunk cut short at byte ``at`` (a file that ends
    inside its last chunk: mcap_chunks.cut_chunk), in log-time order; none when the record
    there is no chunk."""
    f.seek(at)
    head = f.read(9)
    if len(head) < 9 or head[0] != _CHUNK_OPCODE:
        return
    chunk = cut_chunk(f.read())
    if chunk is None or not chunk.data:
        return
    try:
        inner = _split_chunk(chunk)
    except Exception:  # noqa: BLE001 - its records do not parse: nothing of it is trusted
        return
    yield from _messages_of(inner, note, emit)


def _messages_of(inner: list, note, emit) -> Iterator[RawMessage]:
    """A chunk's records: its schemas and channels noted, then its messages (those ``emit``
    lets out) in log-time order."""
    from mcap.records import Message

    for r in inner:
        if not isinstance(r, Message):
            note(r)
    for r in _by_log_time([r for r in inner if isinstance(r, Message)]):
        raw = emit(r)
        if raw is not None:
            yield raw


# what follows a chunk: its message indexes, another chunk, a schema, channel or message outside
# chunks, attachments, metadata, the end of the data section
_AFTER_CHUNK = {0x03, 0x04, 0x05, 0x06, 0x07, 0x09, 0x0C, 0x0F}


def _damaged_length(f, at: int, ci) -> bool:
    """Is the chunk record at byte ``at``'s own length field damaged: other than its index
    entry's, landing where no record begins, while the entry's lands where one does? (Where the
    record's own length lands on a record, the index entry is the damaged one, and is not
    followed.)"""
    head = f.read(9)
    f.seek(at)
    if len(head) < 9:
        return False
    op, length = struct.unpack("<BQ", head)
    if op != _CHUNK_OPCODE or 9 + length == ci.chunk_length:
        return False
    return not _record_starts(f, at + 9 + length) and _record_starts(f, at + ci.chunk_length)


def _record_starts(f, pos: int) -> bool:
    """Whether a record that can follow a chunk begins at byte ``pos`` (its opcode, and a length
    that fits in the file)."""
    here = f.tell()
    try:
        size = f.seek(0, 2)
        if pos + 9 > size:
            return False
        f.seek(pos)
        op, length = struct.unpack("<BQ", f.read(9))
        return op in _AFTER_CHUNK and pos + 9 + length <= size
    finally:
        f.seek(here)


def _chunk_at(f, at: int):
    """The Chunk record at byte ``at`` read from its fields (not its length field); None when
    they do not read either."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk

    try:
        f.seek(at + 9)
        return Chunk.read(ReadDataStream(f))
    except Exception:  # noqa: BLE001 - the chunk's own fields damaged too
        return None


def _by_log_time(msgs: list) -> list:
    """A chunk's messages in log-time order (stable; recorders usually wrote them so already)."""
    if all(a.log_time <= b.log_time for a, b in zip(msgs, msgs[1:])):
        return msgs
    return sorted(msgs, key=lambda m: m.log_time)


def overlapping(summary):
    """``summary`` when its MCAP's chunks overlap in log time, else None (then file
    order, chunk by chunk, is log-time order). Also None when the summary does not name every
    channel and schema (a writer with repeat_channels / repeat_schemas off): the merged read
    resolves messages through the summary alone, so the chunks are read in file order instead,
    each sorted — nothing is lost, but overlapping chunks then come one after the other."""
    if summary is None or not summary.chunk_indexes or not names_everything(summary):
        return None
    return summary if chunks_overlap(summary.chunk_indexes) else None


def iter_mcap_merged(path: Path, summary, topics: set[str] | None, warn: Callable[[str], None],
                      validate_crcs: bool = True) -> Iterator[RawMessage]:
    """Log-time order across overlapping chunks: chunks are opened by start time and a message
    is let out once no unopened chunk can start before it (the chunk index says when)."""
    import heapq

    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message

    chunks = sorted(summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset))
    heap: list = []
    k = 0
    with open(path, "rb") as f:
        while k < len(chunks) or heap:
            while k < len(chunks) and (not heap or chunks[k].message_start_time <= heap[0][0]):
                ci = chunks[k]
                try:
                    f.seek(ci.chunk_start_offset + 1 + 8)
                    records = _split_chunk(inflate_chunk(Chunk.read(ReadDataStream(f)), validate_crcs))
                except Exception as exc:  # noqa: BLE001
                    warn(f"{path}: {SKIPPED_CHUNK} of the messages from {iso_utc(ci.message_start_time)} "
                         f"to {iso_utc(ci.message_end_time)} "
                         f"({reason_of(exc)})")
                    records = []
                for i, r in enumerate(records):
                    if isinstance(r, Message):
                        ch = summary.channels.get(r.channel_id)
                        if ch is not None and (topics is None or ch.topic in topics):
                            heapq.heappush(heap, (r.log_time, k, i, ch, r))
                k += 1
            if heap:
                _, _, _, ch, r = heapq.heappop(heap)
                yield raw_of(ch, summary.schemas.get(ch.schema_id), r)
