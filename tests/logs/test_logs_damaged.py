"""Damaged input (issue #3, item 6): cut and unfinished MCAPs are read up to the last intact
record and the run goes on; bad chunks are skipped; broken bags and garbage are one-line errors."""


import numpy as np
import pytest
from logs_fixtures import TS2, make_image, ros_image_msg
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from test_logs_writer import replay_like
from uvs_testing import run_spec_check

from uvs_cli.errors import LogError
from uvs_cli.logs.reader import open_log

N = 40


def write_long(path, finish=True, compression=CompressionType.ZSTD, n=N, size=(32, 24), chunk_size=3000,
               seed=None):
    """``n`` frames of a mono8 camera (32x24) in small chunks (several frames per chunk). ``seed``:
    random pixels (poorly compressible), else each frame its predecessor plus one."""
    img = make_image("mono8", w=size[0], h=size[1], pad=0)
    rng = np.random.default_rng(seed) if seed is not None else None
    f = open(path, "wb")
    w = Writer(f, compression=compression, chunk_size=chunk_size)
    w.start("ros2", "tests")
    name, _ = ros_image_msg(TS2, img, 0)
    sid = w.register_schema(name, "ros2msg", TS2.generate_msgdef(name, ros_version=2)[0].encode())
    ch = w.register_channel("/cam", "cdr", sid)
    sent = []
    for k in range(n):
        t = 10**18 + k * 10**7
        if rng is not None:
            img.data = rng.integers(0, 256, size[0] * size[1], dtype=np.uint8).tobytes()
        else:
            img.data = bytes((np.frombuffer(img.data, np.uint8) + 1).astype(np.uint8))  # every frame differs
        data = bytes(TS2.serialize_cdr(ros_image_msg(TS2, img, t)[1], name))
        w.add_message(ch, log_time=t, data=data, publish_time=t)
        sent.append((t, data))
    if finish:
        w.finish()
    f.close()
    return sent


def intact_prefix_bound(path, cut):
    """Messages in chunks that lie wholly before byte ``cut`` (what any reader can recover)."""
    with open(path, "rb") as f:
        r = make_reader(f)
        chunks = [ci for ci in r.get_summary().chunk_indexes if ci.chunk_start_offset + ci.chunk_length <= cut]
        times = [m.log_time for _, _, m in r.iter_messages()]
    return sum(1 for t in times if any(ci.message_start_time <= t <= ci.message_end_time for ci in chunks))


@pytest.mark.parametrize("fraction", [0.30, 0.60, 0.99])
def test_cut_file_recovers_the_messages_before_the_cut(tmp_path, fraction):
    full = tmp_path / "full.mcap"
    sent = write_long(full)
    blob = full.read_bytes()
    cut = int(len(blob) * fraction)
    part = tmp_path / "cut.mcap"
    part.write_bytes(blob[:cut])
    reader = open_log(part)
    got = [(r.log_time, r.data) for r in reader.iter_raw()]
    bound = intact_prefix_bound(full, cut)
    print(f"cut at {fraction:.0%}: {len(got)} of {N} recovered, {bound} in whole chunks before the cut")
    assert got == sent[: len(got)]  # a prefix, byte for byte
    assert len(got) >= bound > 0 if fraction < 0.99 else len(got) == N
    # cut in the summary (after the data section), nothing is lost, and the warning says so
    said = f"every message was read ({len(got)})" if fraction >= 0.99 else f"recovered {len(got)} messages"
    assert any(said in w for w in reader.warnings), reader.warnings
    # the run goes on: a full output from what was recovered
    out = tmp_path / "out.mcap"
    replay_like(part, out)
    res = run_spec_check(out)
    assert "images but" not in res.stdout and "byte for byte" not in res.stdout
    frames = [f for f in open_log(out).iter_frames("/cam")]
    assert len(frames) == len(got) and all(f.status == "ok" for f in frames)


def test_never_finished_file(tmp_path):
    path = tmp_path / "crashed.mcap"
    sent = write_long(path, finish=False)  # no last chunk, no data end, no summary, no footer
    reader = open_log(path)
    got = [(r.log_time, r.data) for r in reader.iter_raw()]
    assert 0 < len(got) < N and got == sent[: len(got)]
    assert reader.warnings and f"recovered {len(got)} messages" in reader.warnings[0]
    assert reader.choose_topic(None) == "/cam"
    assert sum(f.status == "ok" for f in reader.iter_frames()) == len(got)


def test_chunk_with_bad_crc_is_skipped(tmp_path):
    path = tmp_path / "crc.mcap"
    sent = write_long(path, compression=CompressionType.NONE)
    with open(path, "rb") as f:
        cis = make_reader(f).get_summary().chunk_indexes
    victim = cis[2]
    blob = bytearray(path.read_bytes())
    blob[victim.chunk_start_offset + victim.chunk_length - 10] ^= 0xFF  # inside the last message's data
    path.write_bytes(bytes(blob))
    reader = open_log(path)
    got = [(r.log_time, r.data) for r in reader.iter_raw()]
    lost = [m for m in sent if victim.message_start_time <= m[0] <= victim.message_end_time]
    assert lost and got == [m for m in sent if m not in lost]
    assert any("skipped a damaged chunk" in w and "crc" in w.lower() for w in reader.warnings)


def _bag1(path, compression=None, n=200):
    """A ROS 1 bag of ``n`` frames on /camera/image and /chatter, in small chunks (every few
    messages), compressed by ``compression`` (rosbags' Writer.CompressionFormat name) or not."""
    from logs_fixtures import TS1, ros_string
    from rosbags.rosbag1 import Writer as Bag1Writer

    img = make_image("mono8")
    stamps = [1_700_000_000_000_000_000 + k * 33_333_333 for k in range(n)]
    w = Bag1Writer(path)
    if compression:
        w.set_compression(getattr(Bag1Writer.CompressionFormat, compression))
    w.chunk_threshold = 4096    # rosbags' 1 MiB default would make one chunk of it all
    with w:
        conns = {}
        for t in stamps:
            for tp, (name, msg) in (("/camera/image", ros_image_msg(TS1, img, t)),
                                    ("/chatter", ros_string(TS1, f"hi {t}"))):
                if tp not in conns:
                    conns[tp] = w.add_connection(tp, name, typestore=TS1)
                w.write(conns[tp], t, TS1.serialize_ros1(msg, name))
    return path


def _rosbags_messages(path):
    from rosbags.rosbag1 import Reader

    with Reader(path) as r:
        return [(c.topic, t, bytes(d)) for c, t, d in r.messages()]


@pytest.mark.parametrize("compression", [None, "BZ2", "LZ4"])
def test_a_ros1_bag_cut_short_is_read_record_by_record(tmp_path, compression):
    """A recording stopped mid-way (a crash, a full disk) has no index, which rosbags needs:
    the bag is read record by record, as `rosbag reindex` would, and every message up to the
    cut comes back, byte for byte and in order; an uncompressed chunk cut in its middle gives
    its whole records, a compressed one is lost whole. Both warnings say what happened."""
    bag = _bag1(tmp_path / "in.bag", compression)
    full = _rosbags_messages(bag)
    blob = bag.read_bytes()
    counts = []
    for frac in (0.35, 0.6, 0.8, 0.97):     # the bag header (4 kB, padded) is the first 15 %
        cut = tmp_path / f"cut{frac}.bag"
        cut.write_bytes(blob[: int(len(blob) * frac)])
        reader = open_log(cut)
        got = [(r.topic, r.log_time, r.data) for r in reader.iter_raw()]
        assert got == full[: len(got)]
        counts.append(len(got))
        assert any("read record by record" in w and "rosbag reindex" in w for w in reader.warnings)
        if len(got) < len(full):
            assert reader.cut_short and reader.damaged
            assert any(f"recovered {len(got)} messages" in w for w in reader.warnings)
        else:   # cut in the index (after every message): nothing lost, and the warning says so
            assert not reader.cut_short and not reader.damaged
            assert any(f"every message was read ({len(got)})" in w for w in reader.warnings), reader.warnings
    # the last 3 % is the index: every message is before it
    assert 0 < counts[0] < counts[1] < counts[2] < counts[3] == len(full)
    # cut in the middle of the second chunk: its whole records come back if it is not compressed
    starts = [k for k in range(len(blob)) if blob.startswith(b"op=\x05", k)]
    mid = (starts[1] + starts[2]) // 2
    cut = tmp_path / "mid.bag"
    cut.write_bytes(blob[:mid])
    n = len(list(open_log(cut).iter_raw()))
    whole = len(list(open_log(_cut_at(blob, starts[1], tmp_path / "one.bag")).iter_raw()))
    assert (n > whole) if compression is None else (n == whole)


def _cut_at(blob: bytes, op_at: int, path):
    """``blob`` cut where the record holding the header field at ``op_at`` begins."""
    # the record begins 4 bytes (its header length) and 4 (the op field's length) before "op=":
    # rosbags writes op as a record's first header field
    path.write_bytes(blob[: op_at - 8])
    return path


def test_a_ros1_bag_that_was_never_closed_gives_every_message(tmp_path):
    """`rosbag record` killed between chunks: the chunks are whole, the index never written and
    the header's index position 0 (a .bag.active): every message."""
    import struct

    bag = _bag1(tmp_path / "in.bag")
    full = _rosbags_messages(bag)
    blob = bytearray(bag.read_bytes())
    at = blob.find(b"index_pos=") + len(b"index_pos=")
    index_pos = struct.unpack("<Q", blob[at:at + 8])[0]
    blob[at:at + 8] = bytes(8)
    active = tmp_path / "run.bag"
    active.write_bytes(bytes(blob[:index_pos]))
    reader = open_log(active)
    assert [(r.topic, r.log_time, r.data) for r in reader.iter_raw()] == full
    assert any("read record by record" in w for w in reader.warnings)
    # a recording never closed may have gone on: its last frame is no sure goal (uvs init says so)
    assert reader.cut_short
    info = {t.topic: t.count for t in reader.topics()}
    assert info == {"/camera/image": 200, "/chatter": 200}


def _chunk_infos(path):
    from rosbags.rosbag1 import Reader

    with Reader(path) as r:
        return list(r.chunk_infos)


@pytest.mark.parametrize("compression", [None, "BZ2", "LZ4"])
def test_a_ros1_bag_damaged_inside_a_chunk_is_read_past_it(tmp_path, compression):
    """Bytes flipped inside one chunk of an indexed bag (rosbags stops there, and its reader is
    left closed): the messages before come from rosbags, the rest record by record past the
    damage; only that chunk's messages (for an uncompressed one, those after the flip) are
    lost, and every pass of the reader (the desired image, the frames) gets the same."""
    bag = _bag1(tmp_path / "in.bag", compression)
    full = _rosbags_messages(bag)
    infos = _chunk_infos(bag)
    assert len(infos) >= 4
    victim = infos[len(infos) // 2]
    blob = bytearray(bag.read_bytes())
    # into the chunk's data: its record header is "op compression size" and two lengths (~40 B)
    at = victim.pos + 80
    blob[at:at + 4] = bytes(b ^ 0xFF for b in blob[at:at + 4])
    damaged = tmp_path / "damaged.bag"
    damaged.write_bytes(bytes(blob))
    in_victim = [m for m in full if victim.start_time <= m[1] <= victim.end_time]
    reader = open_log(damaged)
    first = [(r.topic, r.log_time, r.data) for r in reader.iter_raw()]
    again = [(r.topic, r.log_time, r.data) for r in reader.iter_raw()]
    assert first == again
    assert [m for m in full if m not in in_victim] == [m for m in first if m not in in_victim]
    assert set(first) <= set(full) and len(first) < len(full)
    assert any("past the damage" in w for w in reader.warnings), reader.warnings
    assert not reader.cut_short


def test_a_damaged_record_header_in_a_plain_chunk_costs_that_record_alone(tmp_path):
    """A flipped field length inside one message record's header (its record lengths intact) in
    an uncompressed chunk: that one message is lost, not the rest of its chunk, and a warning
    counts the record passed over."""
    import struct

    bag = _bag1(tmp_path / "in.bag")
    full = _rosbags_messages(bag)
    victim = _chunk_infos(bag)[len(_chunk_infos(bag)) // 2]
    blob = bytearray(bag.read_bytes())
    chunk_end = victim.pos + 4096 * 2
    ops = [i for i in range(victim.pos, chunk_end) if blob[i:i + 4] == b"op=\x02"]
    at = ops[2] - 4                      # the third message's "op" field: its length, 4 bytes
    struct.pack_into("<I", blob, at, struct.unpack_from("<I", blob, at)[0] + 7)
    damaged = tmp_path / "damaged.bag"
    damaged.write_bytes(bytes(blob))
    reader = open_log(damaged)
    got = [(r.topic, r.log_time, r.data) for r in reader.iter_raw()]
    assert len(got) == len(full) - 1 and set(got) <= set(full)
    assert [m for m in full if m in set(got)] == got            # in order
    assert any("1 record(s) with a damaged header inside a chunk were passed over" in w
               for w in reader.warnings), reader.warnings
    assert not any("chunk(s) damaged inside were passed over" in w for w in reader.warnings)


def test_a_ros1_bag_cut_where_a_chunk_ends_is_cut_short(tmp_path):
    """Cut exactly after a whole chunk (no record cut): the bag header points at an index past
    the file's end, so the log is said to be cut short (its last frame is then no goal)."""
    bag = _bag1(tmp_path / "in.bag")
    infos = _chunk_infos(bag)
    blob = bag.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(blob[: infos[2].pos])       # chunks 0 and 1 whole, with their index data
    reader = open_log(cut)
    got = list(reader.iter_raw())
    assert got and reader.cut_short


@pytest.mark.parametrize("content, words", [
    (None, "no such file"),
    (b"", "empty file (0 bytes), not a log"),
    (b"\x00garbage" * 100, "not a log"),
    (b"\x89MCAP0\r\n" + b"\xff" * 50, "MCAP header does not read"),
    (b"#ROSBAG V2.0\n" + b"\x01" * 50, "ROS 1 bag"),
])
def test_garbage_and_missing_files_are_one_line_errors(tmp_path, content, words):
    path = tmp_path / "x.mcap"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(LogError) as err:
        open_log(path)
    msg = str(err.value)
    assert words in msg and str(path) in msg and "\n" not in msg


def test_directory_without_bag_metadata(tmp_path):
    with pytest.raises(LogError, match="not a ROS 2 bag"):
        open_log(tmp_path)


def test_a_ros2_bag_without_its_metadata_says_what_to_do(tmp_path):
    """rosbag2 writes metadata.yaml when the recording stops: a killed recorder leaves a folder
    of its storage files only. The line says so: the MCAP file reads alone (and does), an sqlite3
    one needs `ros2 bag reindex`."""
    import shutil
    from pathlib import Path

    src = Path(__file__).resolve().parents[2] / "fixtures" / "logs"
    mcap_dir, db3_dir = tmp_path / "rec_mcap", tmp_path / "rec_db3"
    mcap_dir.mkdir()
    db3_dir.mkdir()
    shutil.copy(src / "approach.mcap", mcap_dir / "rec_0.mcap")
    shutil.copy(src / "approach_ros2" / "approach_ros2.db3", db3_dir / "rec_0.db3")
    with pytest.raises(LogError) as err:
        open_log(mcap_dir)
    msg = str(err.value)
    assert "give its MCAP file as LOG" in msg and str(mcap_dir / "rec_0.mcap") in msg and "\n" not in msg
    assert sum(1 for _ in open_log(mcap_dir / "rec_0.mcap").iter_raw()) > 0
    with pytest.raises(LogError, match=r"ros2 bag reindex"):
        open_log(db3_dir)


def test_bad_crc_chunk_skipped_also_when_merging_overlapping_chunks(tmp_path):
    path = tmp_path / "ooo.mcap"
    times = [5, 1, 6, 2, 7, 3]
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1, compression=CompressionType.NONE)
        w.start()
        ch = w.register_channel("/t", "json", w.register_schema("T", "jsonschema", b"{}"))
        for t in times:
            w.add_message(ch, log_time=t, data=b"payload %d" % t, publish_time=t)
        w.finish()
    with open(path, "rb") as f:
        victim = next(ci for ci in make_reader(f).get_summary().chunk_indexes if ci.message_start_time == 6)
    blob = bytearray(path.read_bytes())
    blob[victim.chunk_start_offset + victim.chunk_length - 2] ^= 0xFF
    path.write_bytes(bytes(blob))
    reader = open_log(path)
    assert [r.log_time for r in reader.iter_raw()] == [1, 2, 3, 5, 7]
    assert any("skipped a damaged chunk of the messages from 1970-01-01T00:00:00.000000006Z" in w
               for w in reader.warnings)


def test_ros1_bag_with_a_damaged_chunk_keeps_what_came_before_and_after(tmp_path):
    # rosbags raises ReaderError, AssertionError, KeyError or UnicodeDecodeError on a damaged
    # chunk (random byte flips found all four); the messages before it are recovered, and those
    # of the chunks after it, read record by record past the damage
    from pathlib import Path

    from rosbags.rosbag1 import Reader

    src = Path(__file__).resolve().parents[2] / "fixtures" / "logs" / "approach.bag"
    with Reader(src) as r:
        chunk = sorted(r.chunk_infos, key=lambda c: c.pos)[1]
    blob = bytearray(src.read_bytes())
    blob[chunk.pos + 200: chunk.pos + 264] = b"\xff" * 64  # the chunk's first record headers
    path = tmp_path / "damaged.bag"
    path.write_bytes(bytes(blob))
    intact = [(r.topic, r.log_time, r.data) for r in open_log(src).iter_raw()]
    reader = open_log(path)
    got = [(r.topic, r.log_time, r.data) for r in reader.iter_raw()]
    inside = [m for m in intact if chunk.start_time <= m[1] <= chunk.end_time]
    # every message outside the damaged chunk, in order; of it, what still reads (bytes flipped
    # inside a message's data read too: a ROS 1 bag has no checksum)
    assert inside and [m for m in got if m not in inside and m[1] not in {i[1] for i in inside}] == \
        [m for m in intact if m not in inside]
    assert len(got) < len(intact)
    assert any("ROS 1 bag is damaged" in w and "past the damage" in w for w in reader.warnings)
    assert any("1 chunk(s) damaged inside were passed over" in w for w in reader.warnings)


def test_a_folder_of_images_is_named_with_where_to_make_a_log_of_it(tmp_path):
    """A folder of PNGs given as LOG: the one line says what it holds and where the docs show how
    to make a log of it (not only that it is no ROS 2 bag)."""
    import cv2
    import numpy as np

    from uvs_cli.errors import LogError
    from uvs_cli.logs.reader import open_log

    for k in range(3):
        cv2.imwrite(str(tmp_path / f"frame_{k:03d}.png"), np.zeros((8, 8), np.uint8))
    with pytest.raises(LogError) as ex:
        open_log(tmp_path)
    msg = str(ex.value)
    assert "not a ROS 2 bag" in msg and "3 image file(s)" in msg and "docs/your-own-log.md" in msg, msg
