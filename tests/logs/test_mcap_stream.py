"""The file-order MCAP read with an intact summary: a chunk whose own length field is damaged is
read where the file's chunk index says it ends, and a damaged record between chunks is passed
over to the next chunk the index knows, so `uvs info` and every reader of the log see what the
replay's indexed read sees."""

import struct

import pytest
from mcap.reader import make_reader
from test_logs_damaged import N, write_long

from uvs_cli.logs.reader import open_log


def _chunk_offsets(path) -> list[tuple[int, int]]:
    """(start offset, length) of each chunk, from the intact file's summary."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)


def _read(path):
    reader = open_log(path)
    got = [(r.log_time, r.data) for r in reader.iter_raw()]
    return got, reader.warnings


@pytest.mark.parametrize("new_length", ["huge", "one more", "one less"])
def test_a_chunk_with_a_damaged_length_field_is_read_where_the_index_says(tmp_path, new_length):
    full = tmp_path / "full.mcap"
    sent = write_long(full)
    chunks = _chunk_offsets(full)
    assert len(chunks) >= 3
    at, length = chunks[1]
    blob = bytearray(full.read_bytes())
    stored = struct.unpack_from("<Q", blob, at + 1)[0]
    assert 9 + stored == length
    bad = {"huge": stored | (1 << 62), "one more": stored + 1, "one less": stored - 1}[new_length]
    struct.pack_into("<Q", blob, at + 1, bad)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(blob))
    got, warnings = _read(damaged)
    assert got == sent, f"{len(got)} of {N} messages"          # every message, byte for byte, in order
    if new_length != "one less":
        assert [w for w in warnings if "damaged length field" in w and f"byte {at}" in w], warnings
    # (one byte less: the chunk's own fields carry its true size, so the read lands where the next
    # record begins by itself, and there is nothing to mend)
    assert not any("recovered" in w for w in warnings), warnings


def test_a_damaged_record_between_chunks_is_passed_over_to_the_next_chunk(tmp_path):
    """The record after the second chunk (its message index) given a length beyond the file: the
    chunks after it are still read."""
    full = tmp_path / "full.mcap"
    sent = write_long(full)
    chunks = _chunk_offsets(full)
    at = chunks[1][0] + chunks[1][1]              # the record right after the second chunk
    blob = bytearray(full.read_bytes())
    assert blob[at] != 0x06                        # not a chunk: the chunk's message index
    struct.pack_into("<Q", blob, at + 1, 1 << 40)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(blob))
    got, warnings = _read(damaged)
    assert got == sent
    assert any(f"skipped damaged records at byte {at}" in w for w in warnings), warnings


def test_without_a_summary_a_damaged_length_ends_the_read_as_before(tmp_path):
    """No summary (a recording cut short): nothing says where the chunk ends, so the read stops
    there and says how much it recovered."""
    full = tmp_path / "full.mcap"
    sent = write_long(full)
    at, _ = _chunk_offsets(full)[1]
    blob = bytearray(full.read_bytes())
    struct.pack_into("<Q", blob, at + 1, 1 << 62)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bytes(blob[:len(blob) * 3 // 4]))
    got, warnings = _read(cut)
    assert got == sent[:len(got)] and 0 < len(got) < N
    assert any(f"recovered {len(got)} messages" in w for w in warnings), warnings


def _one_big_chunk(path, compression, n=100):
    """n frames of a 64x64 mono8 camera of random pixels (4 kB each, poorly compressible), all in
    one chunk: zstd and lz4 then write it in several blocks."""
    return write_long(path, compression=compression, n=n, size=(64, 64), chunk_size=1 << 30, seed=3)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_a_file_cut_inside_its_last_chunk_keeps_that_chunks_whole_records(tmp_path, compression):
    """Cut at 70 % of a one-chunk file: the chunk's data decompresses as far as it goes, and
    its whole records are messages too, byte for byte and in order; the warning says how many
    came from the cut chunk (its CRC, over the whole chunk, cannot be checked)."""
    from mcap.writer import CompressionType

    full = tmp_path / "full.mcap"
    sent = _one_big_chunk(full, {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                                 "none": CompressionType.NONE}[compression])
    blob = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(blob[:int(len(blob) * 0.7)])
    got, warnings = _read(cut)
    assert got == sent[:len(got)]
    assert 0.4 * len(sent) < len(got) < 0.75 * len(sent), len(got)
    assert any(f"recovered {len(got)} messages" in w and f"({len(got)} of them the whole records of the chunk"
               in w for w in warnings), warnings


def test_a_damaged_first_chunk_loses_its_messages_only(tmp_path):
    """The first chunk holds the file's schema and channel records; one whose CRC fails takes
    them with it, but the summary names them again: every message of the other chunks is read
    (uvs info once said nothing could be read)."""
    full = tmp_path / "full.mcap"
    sent = write_long(full)
    at, length = _chunk_offsets(full)[0]
    blob = bytearray(full.read_bytes())
    blob[at + length - 20] ^= 0xFF                       # inside its compressed data
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(blob))
    got, warnings = _read(damaged)
    assert 0 < len(got) < N and got == sent[N - len(got):]
    assert any("skipped a damaged chunk" in w for w in warnings), warnings


def test_a_damaged_chunk_index_entry_is_not_followed(tmp_path):
    """The summary's entry for a chunk gives a wrong length (the damage is in the index, not the
    chunk): the chunk's own length lands on a record and the index's does not, so the index is
    the one not trusted, and every message is read."""
    full = tmp_path / "full.mcap"
    sent = write_long(full)
    at, length = _chunk_offsets(full)[1]
    blob = bytearray(full.read_bytes())
    entry = bytes(blob).rindex(struct.pack("<QQ", at, length))     # (chunk_start_offset, chunk_length)
    struct.pack_into("<Q", blob, entry + 8, length + 5)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(blob))
    got, warnings = _read(damaged)
    assert got == sent, f"{len(got)} of {N}"
    assert not any("recovered" in w or "skipped" in w for w in warnings), warnings


def test_a_chunk_whose_inner_data_length_is_damaged_is_read_past(tmp_path):
    """A chunk's inner 'records length' field made larger (its record length intact): the
    stream reads past the chunk's end; the read goes on where the index says the chunk ends."""
    full = tmp_path / "full.mcap"
    sent = write_long(full)
    at, _ = _chunk_offsets(full)[1]
    blob = bytearray(full.read_bytes())
    n = struct.unpack_from("<I", blob, at + 9 + 28)[0]              # the compression string's length
    where = at + 9 + 32 + n                                          # its records' length (u64)
    struct.pack_into("<Q", blob, where, struct.unpack_from("<Q", blob, where)[0] + 300)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(blob))
    got, warnings = _read(damaged)
    assert got == sent, f"{len(got)} of {N}: {warnings}"         # the chunk after it too
    assert not any("skipped" in w for w in warnings), warnings


def test_a_damaged_header_length_does_not_carry_the_read_past_the_first_chunk(tmp_path):
    """The header record's length made larger: the read lands inside the first chunk and fails
    there; it goes on at the first chunk not read yet, not at the next one after where it
    failed (which lost the first chunk's messages)."""
    full = tmp_path / "full.mcap"
    sent = write_long(full)
    blob = bytearray(full.read_bytes())
    first, _ = _chunk_offsets(full)[0]
    length = struct.unpack_from("<Q", blob, 9)[0]
    struct.pack_into("<Q", blob, 9, length + (first - 8) + 40)     # into the first chunk
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(blob))
    got, warnings = _read(damaged)
    assert got == sent, f"{len(got)} of {N}: {warnings}"
