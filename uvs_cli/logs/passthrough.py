"""Copy an intact MCAP's data section into OUT as it is: its chunks are not decompressed, split,
re-encoded or compressed again, only read and written (with their CRCs checked).

The input's records (schemas, channels, chunks with their message indexes, attachments,
metadata) are written byte for byte after OUT's own header, and OUT's summary lists them with
their new offsets next to the derived channels' chunks. Every input message therefore stays
byte-identical, with its channel id, times and sequence, and OUT keeps the input's compression
(an uncompressed log gives an uncompressed copy). A chunk whose CRC (or decompression) fails is
left out with the warning the reader gives, as the record-by-record copy leaves its messages out.

Only an input the summary describes completely qualifies (``plan`` says None otherwise, and the
messages are copied one by one as before): one file, a summary with statistics and chunk
indexes naming every channel, every message in a chunk with message indexes, channel and schema
ids 1..n (the mcap writer numbers the derived ones from there), and no input topic under /uvs/
(those are renamed on copy, and a copied channel record cannot be).

mcap's Writer writes no ready-made chunk, so ``Splicer`` hands it the copied records' indexes
through its private state (name-mangled attributes of mcap 1.6, pinned in constraints.txt;
``plan`` refuses if they are not there).
"""

from __future__ import annotations

import os
import struct
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

from mcap.opcode import Opcode

from .mcap_chunks import resume_at
from .mcap_index import indexed_entries
from .mcap_stream import SKIPPED_CHUNK, SKIPPED_RECORDS
from .times import iso_utc

_PRIVATE = ("_Writer__channels", "_Writer__schemas", "_Writer__statistics", "_Writer__chunk_indices",
            "_Writer__attachment_indexes", "_Writer__metadata_indexes")
COPY_BLOCK = 8 << 20  # bytes of non-chunk records read at a time


@dataclass
class Plan:
    """What ``splice`` needs of the input, from its summary (read once by the caller)."""
    path: Path
    data_start: int                 # first record after the header
    data_end: int                   # the DataEnd record
    summary: object
    per_chunk: dict[int, Counter]   # chunk offset -> messages per channel
    times: dict[int, list[int]]     # chunk offset -> log times of its messages


def plan(path: Path, summary, writer=None) -> Plan | None:
    """A Plan when the input qualifies for a copy as it is (module docstring), else None."""
    try:
        if summary is None or summary.statistics is None or not summary.chunk_indexes:
            return None
        if writer is not None and not all(hasattr(writer, a) for a in _PRIVATE):
            return None
        if any(ch.topic.startswith("/uvs/") for ch in summary.channels.values()):
            return None
        if sorted(summary.channels) != list(range(1, len(summary.channels) + 1)):
            return None
        if sorted(summary.schemas) != list(range(1, len(summary.schemas) + 1)):
            return None
        with open(path, "rb") as f:
            entries = indexed_entries(f, summary)  # every message in an indexed chunk, or it raises
            f.seek(8)
            op, length = struct.unpack("<BQ", f.read(9))
            if op != Opcode.HEADER:
                return None
            data_start = 8 + 9 + length
            f.seek(-8 - 9 - 20, 2)  # the footer: opcode, length, summary start, offset start, crc
            op, length, summary_start = struct.unpack("<BQQ", f.read(17))
            if op != Opcode.FOOTER or summary_start == 0:
                return None
            data_end = summary_start - 13  # DataEnd: opcode, length, crc
            f.seek(data_end)
            if f.read(1)[0] != Opcode.DATA_END:
                return None
    except Exception:  # noqa: BLE001 - anything unforeseen: copy message by message instead
        return None
    per_chunk: dict[int, Counter] = {}
    times: dict[int, list[int]] = {}
    for e in entries:
        per_chunk.setdefault(e.chunk.chunk_start_offset, Counter())[e.channel_id] += 1
        times.setdefault(e.chunk.chunk_start_offset, []).append(e.log_time)
    return Plan(Path(path), data_start, data_end, summary, per_chunk, times)


def _chunk_ok(record: bytes) -> str:
    """'' when a Chunk record's data decompresses and matches its CRC, else the reason, worded
    as the reader words it (the same warning either way)."""
    import io

    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk

    from .mcap_chunks import inflate_chunk, reason_of

    try:
        inflate_chunk(Chunk.read(ReadDataStream(io.BytesIO(memoryview(record)[9:]))), True)
        return ""
    except Exception as exc:  # noqa: BLE001
        return reason_of(exc)


def _copy_range(src: int, offset: int, dst: int, length: int) -> None:
    """``length`` bytes of file ``src`` from ``offset`` appended to ``dst`` (at its position),
    copied in the kernel; plain reads and writes where copy_file_range is not available."""
    while length > 0:
        try:
            n = os.copy_file_range(src, dst, length, offset)
        except (AttributeError, OSError):
            n = 0
        if n <= 0:
            data = os.pread(src, min(length, COPY_BLOCK), offset)
            if not data:
                raise EOFError("the log ended inside a record")
            n = os.write(dst, data)
        offset += n
        length -= n


class Splicer:
    """Writes the input's data section into ``stream`` (the writer's, just after its header) in
    order, up to a given input offset at a time, so the copy keeps pace with the derived messages
    written between (OUT stays in log-time order chunk by chunk, and nothing waits in memory).
    ``finish`` copies the rest and registers everything with ``writer`` (mcap Writer): schemas,
    channels, statistics and indexes at their new offsets."""

    def __init__(self, writer, stream, p: Plan, warn: Callable[[str], None]) -> None:
        self.writer, self.stream, self.p, self.warn = writer, stream, p, warn
        self.chunks = {ci.chunk_start_offset: ci for ci in p.summary.chunk_indexes}
        self.moved: dict[int, int] = {}  # input offset of each record copied -> its offset in OUT
        self.copied: Counter = Counter()
        self.kept_times: list[int] = []
        self.pos = p.data_start
        self._skip_to = -1               # end of a damaged chunk's message indexes
        self._f = open(p.path, "rb")
        self._f.seek(p.data_start)
        self.count = 0
        self.checked: dict[int, str] = {}  # chunk offset -> '' or why damaged, by the frame readers
        self._last_chunk = -1               # where the last chunk copied begins
        self._tried: set[int] = set()       # chunks the copy went on at, past damage

    def note_checked(self, checked: dict[int, str]) -> None:
        """Chunks whose CRC the replay's frame readers checked already (offset -> '' when
        intact, else the reason): they are copied by the kernel (os.copy_file_range) without
        being read here again, or left out."""
        self.checked.update(checked)

    def copy_until(self, offset: int) -> None:
        """Copy every input record that starts before ``offset``."""
        f, stream = self._f, self.stream
        end = min(offset, self.p.data_end)
        while self.pos < end:
            pos = self.pos
            head = f.read(9)
            if len(head) < 9:
                raise EOFError(f"{self.p.path}: the log ended inside a record")
            op, length = struct.unpack("<BQ", head)
            ci = self.chunks.get(pos)
            fixed = op == Opcode.CHUNK and ci is not None and 9 + length != ci.chunk_length
            if fixed:
                # the record's own length field is damaged (a bit flip): the summary says where
                # the chunk ends, and the frame readers read its data there; the copy gets the
                # length the summary gives, so that OUT reads
                length = ci.chunk_length - 9
                head = struct.pack("<BQ", op, length)
                self.warn(f"{self.p.path}: the chunk at byte {pos} has a damaged length field; "
                          f"its length in the file's index was used (its messages read intact)")
            elif pos + 9 + length > self.p.data_end:
                # a damaged length of another record: go on at the next chunk the summary knows
                # that the copy has not reached, as the read does
                after = resume_at(self.chunks, self._last_chunk, self._tried)
                self.warn(f"{self.p.path}: {SKIPPED_RECORDS} at byte {pos} (a record length "
                          f"beyond the data's end)")
                self.pos = after if after is not None else end
                f.seek(self.pos)
                continue
            self.pos = pos + 9 + length
            if op == Opcode.CHUNK:
                self._last_chunk = max(self._last_chunk, pos)
            if op == Opcode.CHUNK and self.checked.get(pos) == "" and ci is not None:
                self.copied.update(self.p.per_chunk.get(pos, {}))
                self.kept_times += self.p.times.get(pos, [])
                stream.flush()
                self.moved[pos] = stream.tell()
                if fixed:
                    stream.write(head)
                    stream.flush()
                    _copy_range(f.fileno(), pos + 9, stream.fileno(), length)
                else:
                    _copy_range(f.fileno(), pos, stream.fileno(), 9 + length)
                stream.seek(0, 2)
                f.seek(self.pos)
                continue
            if op == Opcode.CHUNK:
                ci = self.chunks.get(pos)
                known = self.checked.get(pos)
                if known:
                    f.seek(length, 1)
                    record, why = b"", known
                else:
                    record = head + f.read(length)
                    why = _chunk_ok(record) if ci is not None else "not in the index"
                if why:
                    self.warn(f"{self.p.path}: {SKIPPED_CHUNK} of the messages from "
                              f"{iso_utc(ci.message_start_time) + ' to ' + iso_utc(ci.message_end_time) if ci else '?'}"
                              f" ({why})")
                    self._skip_to = pos + ci.chunk_length + ci.message_index_length if ci else self.pos
                    continue
                self.copied.update(self.p.per_chunk.get(pos, {}))
                self.kept_times += self.p.times.get(pos, [])
                self.moved[pos] = stream.tell()
                stream.write(record)
            elif pos < self._skip_to:  # a damaged chunk's message indexes
                f.seek(length, 1)
            else:
                self.moved[pos] = stream.tell()
                stream.write(head)
                left = length
                while left:
                    block = f.read(min(left, COPY_BLOCK))
                    if not block:
                        raise EOFError(f"{self.p.path}: the log ended inside a record")
                    stream.write(block)
                    left -= len(block)

    def finish(self) -> int:
        """Copy the rest; register it all with the writer. Returns the messages copied."""
        self.copy_until(self.p.data_end)
        self._f.close()
        w, s = self.writer, self.p.summary
        channels, schemas, stats = (getattr(w, a) for a in _PRIVATE[:3])
        for sid in sorted(s.schemas):
            schemas.setdefault(sid, s.schemas[sid])
        for cid in sorted(s.channels):
            channels.setdefault(cid, s.channels[cid])
        chunk_indices = getattr(w, _PRIVATE[3])
        kept = 0
        for ci in sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset):
            if ci.chunk_start_offset not in self.moved:
                continue
            shift = self.moved[ci.chunk_start_offset] - ci.chunk_start_offset
            chunk_indices.append(replace(ci, chunk_start_offset=ci.chunk_start_offset + shift,
                                         message_index_offsets={k: v + shift for k, v in ci.message_index_offsets.items()}))
            kept += 1
        for a in s.attachment_indexes:
            if a.offset in self.moved:
                getattr(w, _PRIVATE[4]).append(replace(a, offset=self.moved[a.offset]))
        for m in s.metadata_indexes:
            if m.offset in self.moved:
                getattr(w, _PRIVATE[5]).append(replace(m, offset=self.moved[m.offset]))
        n = sum(self.copied.values())
        stats.message_count += n
        stats.chunk_count += kept
        stats.attachment_count += len(s.attachment_indexes)
        stats.metadata_count += len(s.metadata_indexes)
        for cid, k in self.copied.items():
            stats.channel_message_counts[cid] += k
        if self.kept_times:
            lo, hi = min(self.kept_times), max(self.kept_times)
            has = stats.message_count > n
            stats.message_start_time = min(lo, stats.message_start_time) if has else lo
            stats.message_end_time = max(hi, stats.message_end_time) if has else hi
        self.count = n
        return n

    def close(self) -> None:
        self._f.close()


def reserve_ids(writer, p: Plan) -> None:
    """Give the writer the input's schemas and channels (ids 1..n) before anything else, so the
    derived ones are numbered after them; their records are in the copied chunks already."""
    channels, schemas, stats = (getattr(writer, a) for a in _PRIVATE[:3])  # _PRIVATE order
    s = p.summary
    for sid in sorted(s.schemas):
        schemas[sid] = s.schemas[sid]
    for cid in sorted(s.channels):
        channels[cid] = s.channels[cid]
    stats.schema_count += len(s.schemas)
    stats.channel_count += len(s.channels)


__all__ = ["Plan", "Splicer", "plan", "reserve_ids"]
