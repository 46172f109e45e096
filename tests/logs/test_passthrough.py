"""The input copied as it is (--compression auto): every input message byte-identical, OUT a valid
MCAP for mcap, rosbags and spec_check, the input's chunk compression kept, a damaged chunk left
out with the reader's warning, and inputs the summary cannot describe copied message by message."""

from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from uvs_testing import run_spec_check

from uvs_cli.logs.reader import open_log

pipeline = pytest.importorskip("uvs_cli.replay.run")
from uvs_cli.config import load_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"


def rewrite(src: Path, dst: Path, compression: CompressionType, chunk_size: int = 200_000,
            rename: dict | None = None) -> None:
    """The same messages in another MCAP (other chunking and compression, topics renamed)."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        w = Writer(g, chunk_size=chunk_size, compression=compression)
        w.start(r.get_header().profile, "tests")
        ids: dict = {}
        for sch, ch, m in r.iter_messages(log_time_order=False):
            if ch.id not in ids:
                sid = w.register_schema(sch.name, sch.encoding, sch.data) if sch else 0
                topic = (rename or {}).get(ch.topic, ch.topic)
                ids[ch.id] = w.register_channel(topic, ch.message_encoding, sid, ch.metadata)
            w.add_message(ids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()


@pytest.fixture
def LOG(short_logs) -> Path:
    """The approach fixture's first frames (its channels, schemas and zstd chunks): every copy
    property below holds or fails alike on 12 frames as on 101."""
    return short_logs()


def _input_messages(out: Path) -> list[tuple]:
    return [(r.topic, r.schema_name, r.data, r.log_time, r.publish_time, r.sequence)
            for r in open_log(out).iter_raw() if not r.topic.startswith("/uvs/")]


def _replay(log: Path, out: Path, **kw):
    return pipeline.replay(pipeline.ReplayOptions(log=log, config=load_config(CONFIG), out=out,
                                                  jobs=1, **kw))


def _chunk_compressions(path: Path) -> set[str]:
    with open(path, "rb") as f:
        return {ci.compression for ci in make_reader(f).get_summary().chunk_indexes}


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.LZ4])
def test_chunks_copied_as_they_are_keep_every_message(tmp_path, compression, LOG):
    log = tmp_path / "in.mcap"
    rewrite(LOG, log, compression)
    s = _replay(log, tmp_path / "out.mcap")
    want = [(r.topic, r.schema_name, r.data, r.log_time, r.publish_time, r.sequence)
            for r in open_log(log).iter_raw()]
    assert _input_messages(s.out) == want
    # the input's chunks, bytes and all, and the derived chunks zstd
    assert _chunk_compressions(s.out) == {"lz4" if compression == CompressionType.LZ4 else "", "zstd"}
    with open(s.out, "rb") as f:
        r = make_reader(f)
        stats = r.get_summary().statistics
        assert stats.message_count == sum(1 for _ in r.iter_messages())
    from rosbags.highlevel import AnyReader

    with AnyReader([s.out]) as ar:
        assert sum(1 for _ in ar.messages()) == stats.message_count
    res = run_spec_check(s.out, log)
    assert res.returncode == 0, res.stdout + res.stderr


def test_derived_channels_take_ids_after_the_inputs(tmp_path, LOG):
    """approach.mcap has 4 channels on 3 schemas: the derived ones must not reuse their ids."""
    s = _replay(LOG, tmp_path / "out.mcap")
    with open(LOG, "rb") as f:
        src = make_reader(f).get_summary()
    with open(s.out, "rb") as f:
        out = make_reader(f).get_summary()
    for cid, ch in src.channels.items():
        assert out.channels[cid].topic == ch.topic
        assert out.schemas[out.channels[cid].schema_id].name == src.schemas[ch.schema_id].name
    counts = out.statistics.channel_message_counts
    assert all(counts[cid] == n for cid, n in src.statistics.channel_message_counts.items())
    assert _input_messages(s.out) == _input_messages(LOG)


def test_explicit_compression_writes_every_chunk_anew(tmp_path, LOG):
    log = tmp_path / "in.mcap"
    rewrite(LOG, log, CompressionType.NONE)
    s = _replay(log, tmp_path / "out.mcap", compression="lz4")
    assert _chunk_compressions(s.out) == {"lz4"}
    assert _input_messages(s.out) == _input_messages(log)


def test_damaged_chunk_is_left_out_with_the_readers_warning(tmp_path, LOG):
    log = tmp_path / "in.mcap"
    rewrite(LOG, log, CompressionType.NONE, chunk_size=100_000)
    with open(log, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    ci = chunks[len(chunks) // 2]
    blob = bytearray(log.read_bytes())
    blob[ci.chunk_start_offset + ci.chunk_length - 100] ^= 0xFF  # inside its records: CRC fails
    log.write_bytes(bytes(blob))
    expected = open_log(log)
    kept = [(r.topic, r.data, r.log_time) for r in expected.iter_raw()]
    assert expected.warnings and "damaged chunk" in expected.warnings[0]
    s = _replay(log, tmp_path / "out.mcap")
    assert [(t, d, lt) for t, _, d, lt, _, _ in _input_messages(s.out)] == kept
    assert expected.warnings[0] in s.warnings
    assert open_log(s.out).warnings == []  # OUT itself is intact
    res = run_spec_check(s.out)
    assert res.returncode == 0, res.stdout + res.stderr


def test_a_damaged_chunk_length_field_is_mended_from_the_index(tmp_path, LOG):
    """A bit flip in one chunk record's length field (its data and CRC intact): the index still
    says where the chunk ends, so the replay reads every frame, and the copy, which trusted the
    field (a copy of 2^64 bytes: exit 3), writes the chunk with the index's length and says so;
    OUT is a valid MCAP with every input message."""
    import struct

    log = tmp_path / "in.mcap"
    rewrite(LOG, log, CompressionType.ZSTD, chunk_size=100_000)
    with open(log, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3
    ci = chunks[1]
    intact = _input_messages(_replay(log, tmp_path / "intact.mcap").out)
    blob = bytearray(log.read_bytes())
    blob[ci.chunk_start_offset + 1: ci.chunk_start_offset + 9] = struct.pack("<Q", 2 ** 64 - 906822)
    log.write_bytes(bytes(blob))
    s = _replay(log, tmp_path / "out.mcap")
    assert s.valid == s.frames and _input_messages(s.out) == intact
    assert any("damaged length field" in w and str(ci.chunk_start_offset) in w for w in s.warnings), s.warnings
    assert open_log(s.out).warnings == []
    res = run_spec_check(s.out)
    assert res.returncode == 0, res.stdout + res.stderr


def test_input_derived_topics_are_renamed_so_copied_message_by_message(tmp_path, LOG):
    log = tmp_path / "in.mcap"
    rewrite(LOG, log, CompressionType.NONE)
    again = _replay(log, tmp_path / "first.mcap")   # an output holds /uvs/* ...
    s = _replay(again.out, tmp_path / "second.mcap")  # ... which a second replay moves aside
    topics = {r.topic for r in open_log(s.out).iter_raw()}
    assert "/input/uvs/cmd" in topics and "/uvs/cmd" in topics
    assert _chunk_compressions(s.out) == {"zstd"}
