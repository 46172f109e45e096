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


def write_long(path, finish=True, compression=CompressionType.ZSTD):
    """N frames of a 32x24 mono8 camera in small chunks (several frames per chunk)."""
    img = make_image("mono8", w=32, h=24, pad=0)
    f = open(path, "wb")
    w = Writer(f, compression=compression, chunk_size=3000)
    w.start("ros2", "tests")
    name, _ = ros_image_msg(TS2, img, 0)
    sid = w.register_schema(name, "ros2msg", TS2.generate_msgdef(name, ros_version=2)[0].encode())
    ch = w.register_channel("/cam", "cdr", sid)
    sent = []
    for k in range(N):
        t = 10**18 + k * 10**7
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
    assert any(f"recovered {len(got)} messages" in w for w in reader.warnings)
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


def test_ros1_bag_with_damaged_index_is_a_clear_error(tmp_path):
    from logs_fixtures import write_log

    bag = write_log("bag1", tmp_path / "in.bag", make_image("mono8"), n=3)
    blob = bag.read_bytes()
    broken = tmp_path / "broken.bag"
    broken.write_bytes(blob[: len(blob) - 40])  # the index lives at the end of a bag
    with pytest.raises(LogError) as err:
        open_log(broken).iter_raw()
    msg = str(err.value)
    assert "broken.bag" in msg and "index" in msg and "\n" not in msg
    # cut in the middle (a crash mid-recording): rosbags' own words, not the tuple it wraps them in
    half = tmp_path / "half.bag"
    half.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(LogError) as err:
        open_log(half).iter_raw()
    msg = str(err.value)
    assert "half.bag" in msg and "rosbag reindex" in msg and "('" not in msg and "',)" not in msg, msg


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
    assert any("skipped a damaged chunk at log time 6" in w for w in reader.warnings)


def test_ros1_bag_with_a_damaged_chunk_keeps_what_came_before(tmp_path):
    # rosbags raises ReaderError, AssertionError, KeyError or UnicodeDecodeError on a damaged
    # chunk (random byte flips found all four); the messages before it are recovered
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
    assert 0 < len(got) < len(intact) and got == intact[:len(got)]
    assert any("ROS 1 bag is damaged" in w and f"recovered {len(got)} messages" in w for w in reader.warnings)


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
