"""What a damaged log's warnings and errors say: the failures the real parsers raise on damaged
bytes are named in words about the file, not in the parser's own ("unpack requires a buffer of 8
bytes", "crc validation failed in Chunk, expected: …")."""

import bz2
import io
import struct

import lz4.frame
import pytest
import zstandard
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from test_logs_damaged import write_long

from uvs_cli.logs.mcap_chunks import inflate_chunk, reason_of
from uvs_cli.logs.reader import open_log


def _failure(fn):
    try:
        fn()
    except Exception as exc:  # noqa: BLE001 - what the library raises is what is tested
        return exc
    raise AssertionError("no failure")


def _records(data: bytes):
    return list(StreamReader(io.BytesIO(data), emit_chunks=True, record_size_limit=1 << 34).records)


@pytest.fixture(scope="module")
def mcap_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("w") / "a.mcap"
    write_long(path)
    return path.read_bytes()


def _first_chunk_at(data: bytes) -> int:
    """Offset of the first Chunk record (opcode 0x06) after the header."""
    off = 8
    while True:
        op, length = data[off], struct.unpack_from("<Q", data, off + 1)[0]
        if op == 0x06:
            return off
        off += 9 + length


def test_cut_short_reads_as_an_end_inside_a_record(mcap_bytes):
    exc = _failure(lambda: _records(mcap_bytes[:_first_chunk_at(mcap_bytes) + 20]))
    assert "unpack" in str(exc) or isinstance(exc, EOFError) or type(exc).__name__ == "EndOfFile"
    assert reason_of(exc) == "it ends in the middle of a record"


def test_a_length_field_claiming_too_much_names_the_record(mcap_bytes):
    off = _first_chunk_at(mcap_bytes)
    bad = bytearray(mcap_bytes)
    bad[off + 1:off + 9] = struct.pack("<Q", 1 << 40)
    exc = _failure(lambda: _records(bytes(bad)))
    assert reason_of(exc) == "a chunk's stated length is damaged: more bytes than the file holds"


def test_a_flipped_byte_in_a_chunk_is_a_crc_mismatch(mcap_bytes):
    chunk = next(r for r in _records(mcap_bytes) if isinstance(r, Chunk))
    plain = inflate_chunk(chunk)
    flipped = bytearray(plain.data)
    flipped[len(flipped) // 2] ^= 0xFF
    exc = _failure(lambda: inflate_chunk(type(plain)(**{**plain.__dict__, "data": bytes(flipped)})))
    assert reason_of(exc) == "the CRC of a chunk does not match: bytes changed after writing"


@pytest.mark.parametrize("decompress, words", [
    (lambda b: zstandard.decompress(b, 100), "its zstd-compressed data does not decompress"),
    (lambda b: lz4.frame.decompress(b), "its lz4-compressed data does not decompress"),
    (lambda b: bz2.decompress(b), "its bz2-compressed data does not decompress"),
])
def test_compressed_data_that_does_not_decompress(decompress, words):
    garbage = bytes(range(7, 250, 3)) * 4
    header = {"its zstd": b"\x28\xb5\x2f\xfd", "its lz4-": b"\x04\x22\x4d\x18", "its bz2-": b"BZh9"}[words[:8]]
    exc = _failure(lambda: decompress(header + garbage))
    assert reason_of(exc) == words


def test_other_failures_keep_their_own_first_line():
    assert reason_of(ValueError("not a valid MCAP file, invalid magic: b'abc'\nmore")) == \
        "not a valid MCAP file, invalid magic: b'abc'"
    assert reason_of(OSError("no space left on device")) == "no space left on device"


def test_rosbags_failures_on_a_damaged_bag_in_words():
    """What rosbags raises on a ROS 1 bag's damaged records (a bare KeyError of a connection id,
    an AssertionError, its own words) is said as damage."""
    assert reason_of(KeyError(253)) == "a record refers to something the file does not hold (a connection, a field): damaged"
    assert reason_of(AssertionError()) == "a record does not read as one: damaged"
    assert reason_of(ValueError("Expected to find message data.")) == \
        "a message record has no data where its header says: damaged"


def test_a_cut_log_warns_in_those_words(tmp_path, mcap_bytes):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(mcap_bytes[:len(mcap_bytes) // 2])
    reader = open_log(cut)
    assert list(reader.iter_raw())
    assert any("it ends in the middle of a record" in w for w in reader.warnings), reader.warnings
    assert not any("unpack requires" in w for w in reader.warnings), reader.warnings


def test_a_log_cut_in_its_summary_says_every_message_was_read(tmp_path, mcap_bytes):
    """Cut after its data section (in the summary, the index at the end): nothing is lost, and
    the warning says so instead of "recovered N messages up to the last intact record"."""
    whole = tmp_path / "whole.mcap"
    whole.write_bytes(mcap_bytes)
    n = len(list(open_log(whole).iter_raw()))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(mcap_bytes[:-30])          # into the footer
    reader = open_log(cut)
    assert len(list(reader.iter_raw())) == n
    assert any(f"every message was read ({n})" in w for w in reader.warnings), reader.warnings
    assert not any("up to the last intact record" in w for w in reader.warnings), reader.warnings
