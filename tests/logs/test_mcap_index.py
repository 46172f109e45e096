"""The desired image found through an intact MCAP's index (logs.mcap_index) is the message a
read of the whole log finds, and damaged or unindexed files fall back to that read."""

import tempfile
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from uvs_cli.logs.mcap_index import find_indexed
from uvs_cli.logs.reader import open_log

STEP = 10**8  # 0.1 s between log-time ticks


def write(path: Path, msgs: list[tuple[str, int]], chunk_size: int = 1 << 20,
          compression: CompressionType = CompressionType.NONE, chunked: bool = True,
          **writer_options) -> Path:
    """``msgs`` = (topic, tick) in write order; every message's data says which one it is."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=compression, use_chunking=chunked,
                   **writer_options)
        w.start()
        sid = w.register_schema("T", "jsonschema", b"{}")
        chans: dict[str, int] = {}
        for k, (topic, tick) in enumerate(msgs):
            if topic not in chans:
                chans[topic] = w.register_channel(topic, "json", sid)
            w.add_message(chans[topic], log_time=tick * STEP, data=b"%d" % k, publish_time=tick * STEP)
        w.finish()
    return path


def summary_of(path: Path):
    """What LogReader passes to find_indexed: the file's summary section, read once."""
    return open_log(path)._source.summary(path)


def scan(path: Path, topic: str, kind: str, seconds: float | None = None):
    return open_log(path)._scan_for(topic, kind, seconds)


logs = st.lists(st.tuples(st.sampled_from(["/cam", "/imu"]), st.integers(0, 30)), min_size=1, max_size=40)


@settings(max_examples=120, deadline=None)
@given(msgs=logs, chunk_size=st.sampled_from([1, 40, 1 << 20]),
       compression=st.sampled_from([CompressionType.NONE, CompressionType.ZSTD]),
       seconds=st.floats(0, 3.5))
def test_index_answers_as_a_read_of_the_log_would(msgs, chunk_size, compression, seconds):
    # out-of-order times, equal times, overlapping chunks, a topic with no messages: all included
    with tempfile.TemporaryDirectory() as d:
        path = write(Path(d) / "log.mcap", msgs, chunk_size, compression)
        for topic in ("/cam", "/imu"):
            for kind, s in (("first", None), ("last", None), ("time", seconds)):
                found = find_indexed(path, summary_of(path), topic, kind, s)
                assert found is not None, (topic, kind)
                assert found[0] == scan(path, topic, kind, s), (topic, kind, s)


def _damage(path: Path, pick) -> None:
    with open(path, "rb") as f:
        victim = pick(sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset))
    blob = bytearray(path.read_bytes())
    blob[victim.chunk_start_offset + victim.chunk_length - 2] ^= 0xFF  # inside its last message
    path.write_bytes(bytes(blob))


def test_a_damaged_chunk_elsewhere_is_not_read(tmp_path):
    path = write(tmp_path / "log.mcap", [("/cam", t) for t in range(10)], chunk_size=1)
    _damage(path, lambda chunks: chunks[4])
    for kind in ("first", "last"):
        found = find_indexed(path, summary_of(path), "/cam", kind, None)
        assert found is not None and found[0] == scan(path, "/cam", kind)
    assert found[0].data == b"9"


def test_a_damaged_chunk_holding_the_answer_falls_back_to_reading(tmp_path):
    path = write(tmp_path / "log.mcap", [("/cam", t) for t in range(10)], chunk_size=1)
    _damage(path, lambda chunks: chunks[-1])
    assert find_indexed(path, summary_of(path), "/cam", "last", None) is None
    reader = open_log(path)
    assert reader.find_raw("/cam", "last").data == b"8"  # what the read recovers
    _damage(path, lambda chunks: chunks[0])
    assert find_indexed(path, summary_of(path), "/cam", "time", 0.3) is None  # the log start itself is damaged
    assert open_log(path).find_raw("/cam", "time", 0.3) == scan(path, "/cam", "time", 0.3)


def test_cut_unchunked_or_summary_without_channels_files_are_read(tmp_path):
    msgs = [("/cam", t) for t in range(10)]
    cut = write(tmp_path / "cut.mcap", msgs, chunk_size=1)
    cut.write_bytes(cut.read_bytes()[:-200])  # summary and footer gone
    flat = write(tmp_path / "flat.mcap", msgs, chunked=False)
    bare = write(tmp_path / "bare.mcap", msgs, chunk_size=1, repeat_channels=False)
    no_schemas = write(tmp_path / "no_schemas.mcap", msgs, chunk_size=1, repeat_schemas=False)
    for path in (cut, flat, bare, no_schemas):
        assert find_indexed(path, summary_of(path), "/cam", "last", None) is None
        assert open_log(path).find_raw("/cam", "last") == scan(path, "/cam", "last")
        assert open_log(path).find_raw("/cam", "first").data == b"0"


def test_no_such_message(tmp_path):
    path = write(tmp_path / "log.mcap", [("/cam", t) for t in range(5)])
    assert find_indexed(path, summary_of(path), "/cam", "time", 9.0) == (None,)
    assert find_indexed(path, summary_of(path), "/nothing", "last", None) == (None,)
    assert open_log(path).find_raw("/cam", "time", 9.0) is None


def test_an_index_that_points_at_the_wrong_record_falls_back_to_reading(tmp_path):
    path = write(tmp_path / "log.mcap", [("/cam", t) for t in range(4)] + [("/imu", 9)])
    with open(path, "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[0]
    blob = bytearray(path.read_bytes())
    # the message index's last entry is the /imu message's (log time, offset): shift its offset
    # by one byte, into the middle of a record
    end = ci.chunk_start_offset + ci.chunk_length + ci.message_index_length
    blob[end - 8] ^= 0x01
    path.write_bytes(bytes(blob))
    assert find_indexed(path, summary_of(path), "/imu", "last", None) is None
    assert open_log(path).find_raw("/imu", "last").data == b"4"
