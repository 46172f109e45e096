"""Reading every log kind x every image encoding (issue #3, items 1-3)."""

import pickle
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from logs_fixtures import COMPRESSED_FORMATS, KINDS, RAW_ENCODINGS, STAMPS, foxglove_pb, make_image, write_log
from mcap.writer import CompressionType, Writer

from uvs_cli.errors import LogError
from uvs_cli.logs.reader import decode_image, open_log

EXT = {"bag1": ".bag"}


def _path(tmp_path, kind):
    return tmp_path / f"log{EXT.get(kind, '.mcap' if kind.startswith('mcap') else '')}"


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("encoding", RAW_ENCODINGS + COMPRESSED_FORMATS)
def test_round_trip_pixels(tmp_path, kind, encoding):
    if encoding == "mono16_be" and kind in ("mcap-json", "mcap-protobuf"):
        pytest.skip("foxglove.RawImage has no is_bigendian field")
    img = make_image(encoding)
    log = write_log(kind, _path(tmp_path, kind), img)
    reader = open_log(log)
    assert reader.choose_topic(None) == "/camera/image"
    frames = list(reader.iter_frames())
    assert [f.stamp_ns for f in frames] == STAMPS
    assert [f.log_time_ns for f in frames] == [t + 1_000_000 for t in STAMPS]
    for f in frames:
        assert f.status == "ok", f.reason
        assert f.frame_id == "cam"
        assert f.image.shape == img.expected.shape
        assert np.abs(f.image.astype(int) - img.expected.astype(int)).max() <= img.tol
    want = {"mcap-ros2": "ros2", "mcap-ros1": "ros1", "bag1": "ros1", "bag2-sqlite3": "ros2",
            "bag2-mcap": "ros2"}.get(kind, "json")
    assert reader.family == want


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE])
@pytest.mark.parametrize("chunk_size", [1, 1024 * 1024])  # a chunk per message, and one for all
def test_every_chunk_compression_reads_pixel_equal(tmp_path, compression, chunk_size):
    """The reader decompresses and CRC-checks chunks itself (zlib-ng's CRC): each compression
    mcap writes must come back exactly, one message per chunk or many."""
    img = make_image("rgb8")
    log = write_log("mcap-ros2", tmp_path / "log.mcap", img, n=5, compression=compression, chunk_size=chunk_size)
    reader = open_log(log)
    frames = list(reader.iter_frames("/camera/image"))
    assert len(frames) == 5 and not reader.warnings
    for f in frames:
        assert f.status == "ok", f.reason
        assert np.array_equal(f.image, img.expected)


@pytest.mark.parametrize("kind", KINDS)
def test_topics_counts_and_every_message(tmp_path, kind):
    log = write_log(kind, _path(tmp_path, kind), make_image("mono8"))
    reader = open_log(log)
    topics = {t.topic: t for t in reader.topics()}
    assert set(topics) == {"/camera/image", "/chatter"}
    assert topics["/camera/image"].count == 3 and topics["/chatter"].count == 3
    assert reader.image_topics() == ["/camera/image"]
    raws = list(reader.iter_raw())
    assert len(raws) == 6 and sorted({r.topic for r in raws}) == ["/camera/image", "/chatter"]


@pytest.mark.parametrize("repeat", [True, False])
def test_topics_of_a_summary_without_channel_records(tmp_path, repeat):
    # mcap's Writer(repeat_channels=False, repeat_schemas=False): the summary counts the
    # messages but names no channel; the topics must come from the data then
    path = tmp_path / "log.mcap"
    with open(path, "wb") as f:
        w = Writer(f, repeat_channels=repeat, repeat_schemas=repeat)
        w.start()
        ch = w.register_channel("/t", "json", w.register_schema("T", "jsonschema", b"{}"))
        for t in range(3):
            w.add_message(ch, log_time=t, data=b"{}", publish_time=t)
        w.finish()
    assert [(t.topic, t.count) for t in open_log(path).topics()] == [("/t", 3)]


@pytest.mark.parametrize("repeat", [True, False])
def test_overlapping_chunks_without_channels_in_the_summary_lose_nothing(tmp_path, repeat):
    # one chunk per message, written out of order: the merged read needs the summary's channel
    # records; without them, the chunks come in file order (each sorted) but all of them
    path = tmp_path / "ooo.mcap"
    times = [5, 1, 6, 2, 7, 3]
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1, repeat_channels=repeat, repeat_schemas=repeat)
        w.start()
        ch = w.register_channel("/t", "json", w.register_schema("T", "jsonschema", b"{}"))
        for t in times:
            w.add_message(ch, log_time=t, data=b"%d" % t, publish_time=t)
        w.finish()
    got = [(r.topic, r.log_time, r.schema_name) for r in open_log(path).iter_raw()]
    assert got == [("/t", t, "T") for t in (sorted(times) if repeat else times)]


def test_decode_image_runs_in_worker_processes(tmp_path):
    img = make_image("rgb8")
    reader = open_log(write_log("mcap-ros2", tmp_path / "a.mcap", img))
    raws = [f.raw for f in reader.iter_frames(decode=False)]
    assert all(f.image is None and f.status == "ok" for f in reader.iter_frames(decode=False))
    pickle.dumps(raws)
    with ProcessPoolExecutor(2) as pool:
        results = list(pool.map(decode_image, raws))
    for image, status, reason in results:
        assert status == "ok" and reason == ""
        np.testing.assert_array_equal(image, img.expected)


def test_protobuf_field_numbers_come_from_the_schema(tmp_path):
    # a RawImage schema whose field numbers differ from foxglove's: only the descriptor tells
    img = make_image("bgr8")
    numbers = {"timestamp": 9, "frame_id": 1, "width": 3, "height": 2, "encoding": 5, "step": 4, "data": 8}
    name, sdata, msg = foxglove_pb(img, STAMPS[0], numbers)
    path = tmp_path / "pb.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("/img", "protobuf", w.register_schema(name, "protobuf", sdata))
        w.add_message(ch, log_time=5, data=msg, publish_time=5)
        w.finish()
    (frame,) = open_log(path).iter_frames()
    assert frame.status == "ok" and frame.stamp_ns == STAMPS[0]
    np.testing.assert_array_equal(frame.image, img.expected)


def test_bad_frames_get_a_status_and_the_run_goes_on(tmp_path):
    from logs_fixtures import TS2, ros_image_msg

    good = make_image("mono8")
    bad = make_image("mono8")
    bad.data = bad.data[:10]  # shorter than step*height
    depth = make_image("png")
    depth.encoding = "16UC1; compressedDepth png"
    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2")
        sids = {}
        for k, im in enumerate([good, bad, depth, good]):
            name, msg = ros_image_msg(TS2, im, STAMPS[0] + k)
            if name not in sids:
                text = TS2.generate_msgdef(name, ros_version=2)[0].encode()
                sids[name] = w.register_channel(f"/cam{'_c' if 'Compressed' in name else ''}", "cdr",
                                                w.register_schema(name, "ros2msg", text))
            w.add_message(sids[name], log_time=k, data=bytes(TS2.serialize_cdr(msg, name)), publish_time=k)
        ch = sids["sensor_msgs/msg/Image"]
        w.add_message(ch, log_time=9, data=b"\x00\x01garbage", publish_time=9)
        w.finish()
    reader = open_log(path)
    frames = list(reader.iter_frames("/cam"))
    assert [f.status for f in frames] == ["ok", "bad_image", "ok", "bad_image"]
    assert "needed" in frames[1].reason and frames[3].reason
    (cd,) = reader.iter_frames("/cam_c")
    assert cd.status == "bad_image" and "compressedDepth" in cd.reason


def test_topic_choice_errors_list_the_topics(tmp_path):
    from logs_fixtures import TS2, ros_image_msg

    path = tmp_path / "two.mcap"
    img = make_image("mono8")
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2")
        name, msg = ros_image_msg(TS2, img, 1)
        sid = w.register_schema(name, "ros2msg", TS2.generate_msgdef(name, ros_version=2)[0].encode())
        for tp in ("/left", "/right"):
            w.add_message(w.register_channel(tp, "cdr", sid), log_time=1,
                          data=bytes(TS2.serialize_cdr(msg, name)), publish_time=1)
        w.finish()
    reader = open_log(path)
    with pytest.raises(LogError, match=r"several image topics.*/left, /right"):
        reader.choose_topic(None)
    assert reader.choose_topic("/right") == "/right"
    with pytest.raises(LogError, match=r"no topic '/nope'; image topics: /left, /right"):
        reader.choose_topic("/nope")
    none = tmp_path / "none.mcap"
    with open(none, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("Chatter", "jsonschema", b"{}")
        w.add_message(w.register_channel("/chatter", "json", sid), log_time=1, data=b"{}", publish_time=1)
        w.finish()
    with pytest.raises(LogError, match=r"no image topic; topics: /chatter \(Chatter\)"):
        open_log(none).choose_topic(None)
    with pytest.raises(LogError, match="is not an image topic"):
        open_log(none).choose_topic("/chatter")


def test_schema_from_the_file_wins_over_the_stock_definition(tmp_path):
    # a std_msgs/Header with one more field (another distribution): only the file's schema
    # text says where the image fields start
    from rosbags.typesys import Stores, get_typestore

    from uvs_cli.logs.schemas import parse_schema_text

    stock = get_typestore(Stores.ROS2_HUMBLE)
    text = stock.generate_msgdef("sensor_msgs/msg/Image", ros_version=2)[0]
    text = text.replace("MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n",
                        "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\nuint32 more\n")
    ts = get_typestore(Stores.EMPTY)
    ts.register(parse_schema_text("sensor_msgs/msg/Image", text))
    img = make_image("mono8")
    hdr = ts.types["std_msgs/msg/Header"](stamp=ts.types["builtin_interfaces/msg/Time"](sec=7, nanosec=9),
                                          frame_id="cam", more=123456)
    msg = ts.types["sensor_msgs/msg/Image"](header=hdr, height=img.height, width=img.width, encoding="mono8",
                                            is_bigendian=0, step=img.step, data=np.frombuffer(img.data, np.uint8))
    path = tmp_path / "custom.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2")
        ch = w.register_channel("/cam", "cdr", w.register_schema("sensor_msgs/msg/Image", "ros2msg", text.encode()))
        w.add_message(ch, log_time=1, data=bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/Image")), publish_time=1)
        w.finish()
    (frame,) = open_log(path).iter_frames()
    assert frame.status == "ok" and frame.stamp_ns == 7_000_000_009
    np.testing.assert_array_equal(frame.image, img.expected)



@pytest.mark.parametrize("chunk_size, cut", [(1, False), (1 << 20, False), (1, True)])
def test_messages_come_in_log_time_order(tmp_path, chunk_size, cut):
    # written out of order: [5, 1, 6, 2, 7, 3] — one chunk per message (overlapping chunks,
    # merged by the chunk index), or all in one chunk (sorted); a cut file has no index, so
    # chunks come in file order, each sorted
    path = tmp_path / "ooo.mcap"
    times = [5, 1, 6, 2, 7, 3]
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        w.start()
        ch = w.register_channel("/t", "json", w.register_schema("T", "jsonschema", b"{}"))
        for t in times:
            w.add_message(ch, log_time=t, data=str(t).encode(), publish_time=t)
        w.finish()
    if cut:
        blob = path.read_bytes()
        with open(path, "rb") as f:
            from mcap.reader import make_reader

            end = max(ci.chunk_start_offset + ci.chunk_length for ci in make_reader(f).get_summary().chunk_indexes)
        path.write_bytes(blob[: end + 1])
    got = [r.log_time for r in open_log(path).iter_raw()]
    assert got == (times if cut else sorted(times))
    assert [int(r.data) for r in open_log(path).iter_raw()] == got
