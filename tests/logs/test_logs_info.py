"""`uvs info` data (issue #3 item 4) and MCAP -> bag conversion for fixtures."""

import numpy as np
import pytest
from logs_fixtures import STAMPS, make_image, write_log
from test_logs_writer import replay_like

from uvs_cli.logs.convert import mcap_to_rosbag1, mcap_to_rosbag2
from uvs_cli.logs.info import log_info
from uvs_cli.logs.reader import open_log


@pytest.mark.parametrize("kind", ["mcap-ros2", "mcap-protobuf", "bag1", "bag2-sqlite3"])
@pytest.mark.parametrize("encoding", ["rgb8", "png"])
def test_log_info(tmp_path, kind, encoding):
    img = make_image(encoding)
    log = write_log(kind, tmp_path / ("a.bag" if kind == "bag1" else "a.mcap" if kind.startswith("mcap") else "a"), img)
    info = log_info(log)
    assert info["start_ns"] == STAMPS[0] + 1_000_000 and info["end_ns"] == STAMPS[-1] + 1_000_000
    assert info["duration_s"] == pytest.approx((STAMPS[-1] - STAMPS[0]) * 1e-9)
    topics = {t["topic"]: t for t in info["topics"]}
    cam = topics["/camera/image"]
    assert cam["count"] == 3 and cam["frequency_hz"] == pytest.approx(30.0, rel=1e-6)
    assert (cam["width"], cam["height"]) == (img.width, img.height)
    assert cam["encoding"] == img.encoding
    assert "Image" in cam["type"]
    assert topics["/chatter"]["width"] is None and topics["/chatter"]["count"] == 3


def test_conversion_to_bags_keeps_every_message(tmp_path):
    from rosbags.highlevel import AnyReader

    img = make_image("bgr8")
    src = tmp_path / "out.mcap"
    replay_like(write_log("mcap-ros2", tmp_path / "in.mcap", img), src)
    src_msgs = [(r.topic, r.log_time, r.data) for r in open_log(src).iter_raw()]
    assert mcap_to_rosbag1(src, tmp_path / "b.bag") == 0
    assert mcap_to_rosbag2(src, tmp_path / "b2") == 0
    assert mcap_to_rosbag2(src, tmp_path / "b2m", storage="mcap") == 0
    for bag in ("b2", "b2m"):  # cdr unchanged
        got = [(r.topic, r.log_time, r.data) for r in open_log(tmp_path / bag).iter_raw()]
        assert sorted(got) == sorted(src_msgs)
    with AnyReader([tmp_path / "b.bag"]) as r:  # ROS 1: same content, re-serialized
        by_topic = {}
        for c, t, d in r.messages():
            by_topic.setdefault(c.topic, []).append(r.deserialize(d, c.msgtype))
    assert {k: len(v) for k, v in by_topic.items()} == {"/camera/image": 3, "/chatter": 3, "/uvs/cmd": 3,
                                                         "/uvs/state": 3, "/uvs/annotations": 3}
    assert by_topic["/uvs/state"][1].status == "no_target"
    for frame in open_log(tmp_path / "b.bag").iter_frames("/camera/image"):
        np.testing.assert_array_equal(frame.image, img.expected)


def test_info_of_a_file_of_which_nothing_can_be_read_is_bad_input(tmp_path):
    """Cut inside its first chunk: not an empty table and '- to -' with exit 0, but the one line
    of what is wrong (exit 2); a file cut later is described, with the warning."""
    import subprocess
    from pathlib import Path

    from uvs_testing import uvs_cmd

    blob = (Path(__file__).resolve().parents[2] / "fixtures" / "logs" / "approach.mcap").read_bytes()
    early, late = tmp_path / "early.mcap", tmp_path / "late.mcap"
    early.write_bytes(blob[:1000])
    late.write_bytes(blob[: len(blob) // 2])
    r = subprocess.run(uvs_cmd() + ["info", str(early)], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "recovered 0 messages" in r.stderr, r.stderr
    r = subprocess.run(uvs_cmd() + ["info", str(late)], capture_output=True, text=True)
    assert r.returncode == 0 and "/camera" in r.stdout and "uvs: warning:" in r.stderr, r.stdout + r.stderr


def test_a_streams_rate_is_its_median_interval_with_its_gaps_counted():
    """A 10 Hz camera with a 3.4 s hole is 10 Hz with one gap, not the 6.6 Hz its mean gives; a
    jittered 30 Hz one is 30 Hz, no gap; a topic written at irregular times (a camera estimate's
    refits) has no rate of its own: its mean, flagged irregular."""
    from uvs_cli.logs.info import topic_rate

    ns = 1_000_000_000
    hole = [k * ns // 10 for k in range(34)] + [68 * ns // 10 + k * ns // 10 for k in range(33)]
    r = topic_rate(hole)
    assert r["regular"] and r["gaps"] == 1 and r["frequency_hz"] == pytest.approx(10.0)
    rng = np.random.default_rng(0)
    jitter = np.cumsum(np.full(300, ns / 30) + rng.normal(0, 0.003 * ns, 300)).astype(np.int64)
    r = topic_rate(list(jitter))
    assert r["regular"] and r["gaps"] == 0 and r["frequency_hz"] == pytest.approx(30.0, rel=0.02)
    events = [0, 4 * ns // 10, 11 * ns // 10, 22 * ns // 10, 46 * ns // 10]     # refits of /uvs/camera_info
    r = topic_rate(events)
    assert r["regular"] is False and r["frequency_hz"] == pytest.approx(4 / 4.6)
    assert topic_rate([5])["frequency_hz"] is None and topic_rate([0, ns])["frequency_hz"] == pytest.approx(1.0)


def test_info_table_says_gaps_and_irregular_topics(tmp_path):
    from uvs_cli.commands.info import _rate

    assert _rate({"frequency_hz": 10.0, "regular": True, "gaps": 1}) == "10 (1 gap)"
    assert _rate({"frequency_hz": 30.0, "regular": True, "gaps": 0}) == "30"
    assert _rate({"frequency_hz": 0.869565, "regular": False, "gaps": 0}) == "irregular (0.87 mean)"
    assert _rate({"frequency_hz": None}) == "-"


def test_info_reads_the_size_off_the_first_frame_that_decodes(tmp_path):
    """A compressed topic whose first two frames are damaged JPEGs: the size and format come
    from the third (the first that decodes), and a warning says so; a topic of which no frame
    decodes keeps its format and no size."""
    import cv2

    from uvs_cli.logs.messages import header_dict
    from uvs_cli.logs.writer import OutputWriter

    img = np.zeros((48, 64, 3), np.uint8)
    img[10:30, 20:50] = 200
    good = cv2.imencode(".jpg", img)[1].tobytes()
    bad = good[:40]          # the header alone: no image
    log = tmp_path / "damaged_first.mcap"
    with OutputWriter(log, "ros2", compression="none") as w:
        for k in range(5):
            stamp = 1_000_000_000 + k * 33_333_333
            for topic, data in (("/cam/compressed", bad if k < 2 else good), ("/dead/compressed", bad)):
                w.write_message(topic, "sensor_msgs/msg/CompressedImage",
                                {"header": header_dict(stamp, "camera"), "format": "jpeg", "data": data}, stamp)
    info = log_info(log)
    topics = {t["topic"]: t for t in info["topics"]}
    cam, dead = topics["/cam/compressed"], topics["/dead/compressed"]
    assert (cam["width"], cam["height"], cam["encoding"]) == (64, 48, "jpeg")
    assert (dead["width"], dead["height"], dead["encoding"]) == (None, None, "jpeg")
    said = [w for w in info["warnings"] if "/cam/compressed" in w]
    assert len(said) == 1 and "first 2 frame(s) do not decode" in said[0] and "from frame 2" in said[0], said
    dead_said = [w for w in info["warnings"] if "/dead/compressed" in w]
    assert dead_said == [f"{log}: /dead/compressed: none of its first 5 frame(s) decodes (jpeg data does not "
                         "decode): its size is not known"], dead_said


@pytest.mark.parametrize("fmt", [".jpg", ".png", "raw"])
def test_info_says_when_a_topics_frames_are_of_several_sizes(tmp_path, fmt):
    """Frame 0 of another size than the other four (read off each frame's header, not decoded):
    the size most frames have is shown, and a warning lists every size with its count and its
    first frame."""
    import cv2

    from uvs_cli.logs.messages import header_dict
    from uvs_cli.logs.writer import OutputWriter

    log = tmp_path / "mixed.mcap"
    with OutputWriter(log, "ros2", compression="none") as w:
        for k in range(5):
            img = np.full((60, 80) if k == 0 else (48, 64), 90, np.uint8)
            stamp = 1_000_000_000 + k * 33_333_333
            if fmt == "raw":
                w.write_message("/cam", "sensor_msgs/msg/Image",
                                {"header": header_dict(stamp, "camera"), "height": img.shape[0], "width": img.shape[1],
                                 "encoding": "mono8", "is_bigendian": 0, "step": img.shape[1],
                                 "data": img.reshape(-1)}, stamp)
            else:
                w.write_message("/cam", "sensor_msgs/msg/CompressedImage",
                                {"header": header_dict(stamp, "camera"), "format": fmt[1:],
                                 "data": cv2.imencode(fmt, img)[1].tobytes()}, stamp)
    info = log_info(log)
    cam = {t["topic"]: t for t in info["topics"]}["/cam"]
    assert (cam["width"], cam["height"]) == (64, 48)
    assert info["warnings"] == [f"{log}: /cam: its frames are of 2 sizes: 64×48 px (4 frames, the first frame 1), "
                                "80×60 px (1 frame, the first frame 0); a replay refuses the frames of another size "
                                "than the desired image's (bad_image)"], info["warnings"]
