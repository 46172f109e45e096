"""What reading MCAP chunks needs, below both the sequential read (logs.reader) and the indexed
one (logs.mcap_index): the RawMessage of a Message record, a chunk decompressed and CRC-checked,
why a record failed to read, and what a summary section says about the read order."""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

from .crc import crc32


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One message exactly as stored, with what is needed to copy it byte for byte."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    channel_metadata: dict
    data: bytes
    log_time: int
    publish_time: int
    sequence: int = 0


def reason_of(exc: Exception) -> str:
    """What went wrong in words about the file: for the failures damage causes (data that ends
    inside a record, a CRC that does not match, a length field that claims more than there is,
    compressed data that does not decompress) what they mean; else the first line of what
    ``exc`` says (its type when it says nothing). At most 200 characters."""
    words = _damage_words(exc)
    if words:
        return words
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    # rosbags words some errors with the args tuple of the one it caught: "...: ('Header could
    # not be read from file.',)"; the text inside is what the user needs
    text = re.sub(r"""\((['"])(.*?)\1,\)""", r"\2", text)
    return text[:200]


def _damage_words(exc: Exception) -> str:
    """The plain words for a parser's failure on damaged data ("unpack requires a buffer of 8
    bytes", "crc validation failed in Chunk, expected: …"), or "" for any other failure."""
    name, module = type(exc).__name__, type(exc).__module__ or ""
    text = str(exc)
    if isinstance(exc, (struct.error, EOFError)) or name == "EndOfFile":
        return "it ends in the middle of a record"
    if name == "CRCValidationError":
        what = type(getattr(exc, "record", None)).__name__.lower()
        return f"the CRC of {'a ' + what if what != 'nonetype' else 'its data'} does not match: bytes changed after writing"
    if name == "RecordLengthLimitExceeded":
        m = re.match(r"(\S+) record has length", text)
        return f"{'a ' + m.group(1).lower() if m else 'a record'}'s stated length is damaged: more bytes than the file holds"
    if module.startswith("zstandard") or "zstd" in text.lower():
        return "its zstd-compressed data does not decompress"
    if module.startswith("lz4") or text.startswith("LZ4F_"):
        return "its lz4-compressed data does not decompress"
    if "field size is too large" in text:     # rosbags' words on a ROS 1 record header
        return "a record header's field sizes are damaged"
    if "Invalid data stream" in text:       # bz2's words (a ROS 1 bag's bz2 chunk)
        return "its bz2-compressed data does not decompress"
    if "Expected to find message data" in text:      # rosbags', on a ROS 1 message record
        return "a message record has no data where its header says: damaged"
    if isinstance(exc, KeyError):
        return "a record refers to something the file does not hold (a connection, a field): damaged"
    if isinstance(exc, AssertionError):
        return "a record does not read as one: damaged"
    if isinstance(exc, UnicodeDecodeError):
        return "a name or text field is not UTF-8: damaged"
    return ""


def raw_of(channel, schema, message) -> RawMessage:
    """The RawMessage of an mcap Message record on ``channel`` (``schema`` None: schemaless)."""
    return RawMessage(channel.topic, schema.name if schema else "", schema.encoding if schema else "",
                      schema.data if schema else b"", channel.message_encoding, channel.metadata,
                      message.data, message.log_time, message.publish_time, message.sequence)


def at_or_after(elapsed_ns: int, seconds: float) -> bool:
    """``desired: <seconds>``: is a message ``elapsed_ns`` after the log start at or after
    ``seconds``? Compared in whole nanoseconds, by the scan and the index alike."""
    return elapsed_ns >= round(seconds * 1e9)


def chunks_overlap(chunk_indexes) -> bool:
    """Do the chunks, in file order, overlap in log time (so file order is not log-time order)?"""
    latest = None
    for ci in sorted(chunk_indexes, key=lambda c: c.chunk_start_offset):
        if latest is not None and ci.message_start_time < latest:
            return True
        latest = ci.message_end_time if latest is None else max(latest, ci.message_end_time)
    return False


def inflate_chunk(chunk, validate_crc: bool = True):
    """The chunk decompressed and CRC-checked, as an uncompressed Chunk (runs in the read-ahead
    thread, one chunk ahead of the consumer). Splitting the records is pure Python and stays with
    the consumer, so the thread holds the GIL as little as possible. The CRC is zlib-ng's (see
    .crc): with the standard library's it cost the reader ~1.3× bare iteration."""
    from dataclasses import replace

    from mcap.stream_reader import CRCValidationError

    if chunk.compression == "zstd":
        import zstandard
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame
        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unsupported chunk compression {chunk.compression!r}")
    if validate_crc and chunk.uncompressed_crc != 0:
        crc = crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
    return replace(chunk, compression="", data=data)


def cut_chunk(body: bytes):
    """The whole records of a Chunk record cut short (``body``: its bytes after the opcode and
    length, up to the end of the file), as an uncompressed Chunk: its compressed data
    decompressed as far as it goes (zstd and lz4 frames give their whole blocks) and kept up to
    the last whole record. Its CRC covers the whole chunk, so it cannot be checked (0). None when
    not even the chunk's fields are there, or the data does not decompress."""
    from mcap.records import Chunk

    if len(body) < 32:
        return None
    start, end, _, _, n = struct.unpack_from("<QQQII", body, 0)
    if 32 + n + 8 > len(body):
        return None
    compression = body[32:32 + n].decode("utf-8", "replace")
    size = struct.unpack_from("<Q", body, 32 + n)[0]
    data = body[40 + n:40 + n + size]
    try:
        if compression == "zstd":
            import zstandard
            data = zstandard.ZstdDecompressor().decompressobj().decompress(data)
        elif compression == "lz4":
            import lz4.frame
            data = lz4.frame.LZ4FrameDecompressor().decompress(data)
        elif compression != "":
            return None
    except Exception:  # noqa: BLE001 - damaged as well as cut: nothing of it is trusted
        return None
    whole = 0
    while whole + 9 <= len(data):
        length = struct.unpack_from("<Q", data, whole + 1)[0]
        if whole + 9 + length > len(data):
            break
        whole += 9 + length
    return Chunk(compression="", data=bytes(data[:whole]), message_start_time=start, message_end_time=end,
                 uncompressed_crc=0, uncompressed_size=whole)


def resume_at(starts, last_chunk: int, tried: set[int]) -> int | None:
    """Where a read (or the copy of the input) goes on past damage: the first of the chunk
    ``starts`` the file's index knows that it has not reached, after ``last_chunk`` (where the
    last chunk it took begins), not after where the damage left it (a damaged length before a
    chunk can have carried it past that chunk's start); each start once (``tried``, updated), so
    it always moves on. None when there is none."""
    later = [c for c in starts if c > last_chunk and c not in tried]
    if not later:
        return None
    tried.add(min(later))
    return min(later)


def names_everything(summary) -> bool:
    """Does the summary hold the channel (and schema) record of every message it counts or
    indexes? Without statistics or message indexes nothing says which channels exist: no."""
    ids = {cid for ci in summary.chunk_indexes for cid in ci.message_index_offsets}
    if summary.statistics is not None:
        ids |= {cid for cid, n in summary.statistics.channel_message_counts.items() if n}
    elif not ids:
        return False
    if any(cid not in summary.channels for cid in ids):
        return False
    return all(ch.schema_id == 0 or ch.schema_id in summary.schemas for ch in summary.channels.values())
