"""Whatever options an MCAP was written with (mcap's Writer: chunking, compression, which indexes,
summary records, statistics, CRCs), the reader yields every message, counts the topics right and
finds the desired frame as a plain read would. Found necessary: a summary without channel records
once made a log look empty."""

import tempfile
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType, IndexType, Writer

from uvs_cli.logs.reader import open_log

options = st.fixed_dictionaries({
    "chunk_size": st.sampled_from([1, 60, 1 << 20]),
    "compression": st.sampled_from([CompressionType.NONE, CompressionType.ZSTD, CompressionType.LZ4]),
    "index_types": st.sampled_from([IndexType.ALL, IndexType.NONE, IndexType.CHUNK,
                                    IndexType.CHUNK | IndexType.MESSAGE]),
    "repeat_channels": st.booleans(),
    "repeat_schemas": st.booleans(),
    "use_chunking": st.booleans(),
    "use_statistics": st.booleans(),
    "use_summary_offsets": st.booleans(),
    "enable_crcs": st.booleans(),
})
messages = st.lists(st.tuples(st.sampled_from(["/cam", "/imu"]), st.integers(0, 20)), min_size=1, max_size=25)


@settings(max_examples=150, deadline=None)
@given(opts=options, msgs=messages)
def test_every_writer_option_reads_back_whole(opts, msgs):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "log.mcap"
        with open(path, "wb") as f:
            w = Writer(f, **opts)
            w.start("", "tests")
            chans: dict[str, int] = {}
            for k, (topic, t) in enumerate(msgs):
                if topic not in chans:
                    chans[topic] = w.register_channel(topic, "json", w.register_schema(topic[1:], "jsonschema", b"{}"))
                w.add_message(chans[topic], log_time=t, data=b"%d" % k, publish_time=t)
            w.finish()
        reader = open_log(path)
        got = [(r.topic, r.log_time, r.data, r.schema_name) for r in reader.iter_raw()]
        sent = [(topic, t, b"%d" % k, topic[1:]) for k, (topic, t) in enumerate(msgs)]
        assert sorted(got) == sorted(sent)  # every message, with its channel and schema
        # log-time order across chunks needs the chunk index and a summary naming every channel
        # (and something saying which channels there are); otherwise chunk by chunk, each sorted
        merged = (opts["use_chunking"] and opts["index_types"] & IndexType.CHUNK
                  and opts["repeat_channels"] and opts["repeat_schemas"]
                  and (opts["use_statistics"] or opts["index_types"] & IndexType.MESSAGE))
        if merged:
            assert [t for _, t, _, _ in got] == sorted(t for _, t, _, _ in got)
        counts = {t.topic: t.count for t in reader.topics()}
        assert counts == {topic: sum(1 for m in msgs if m[0] == topic) for topic in chans}
        for kind in ("first", "last"):
            assert reader.find_raw("/cam", kind) == reader._scan_for("/cam", kind, None)
