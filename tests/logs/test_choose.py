"""The camera topic and the frame uvs init / annotate choose when the user has not said."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uvs_cli.errors import LogError
from uvs_cli.logs.choose import guess_image_topic, parse_frame, pick_frame
from uvs_cli.logs.reader import open_log
from uvs_cli.logs.writer import OutputWriter

T0 = 1_700_000_000_000_000_000


def _image(value: int, stamp: int) -> dict:
    sec, ns = divmod(stamp, 1_000_000_000)
    return {"header": {"stamp": {"sec": sec, "nanosec": ns}, "frame_id": "cam"}, "height": 4,
            "width": 4, "encoding": "mono8", "is_bigendian": 0, "step": 4,
            "data": np.full(16, value, np.uint8)}


def _log(path: Path, counts: dict[str, int]) -> Path:
    with OutputWriter(path, "ros2") as w:
        for topic, n in counts.items():
            for k in range(n):
                stamp = T0 + k * 100_000_000
                w.write_message(topic, "sensor_msgs/msg/Image", _image(k, stamp), stamp)
    return path


def test_a_one_message_topic_never_blocks_the_choice(tmp_path):
    log = open_log(_log(tmp_path / "a.mcap", {"/sim/desired_image": 1, "/cam/image_raw": 5}))
    c = guess_image_topic(log)
    assert c.topic == "/cam/image_raw" and "/sim/desired_image" in c.reason


def test_driver_names_win_over_more_messages_then_the_most_messages(tmp_path):
    log = open_log(_log(tmp_path / "b.mcap", {"/debug/overlay": 9, "/left/image_raw": 4,
                                              "/right/image_raw": 6}))
    assert guess_image_topic(log).topic == "/right/image_raw"


def test_equal_streams_are_refused_unless_raw_and_its_compressed(tmp_path):
    log = open_log(_log(tmp_path / "c.mcap", {"/left/image_raw": 4, "/right/image_raw": 4}))
    with pytest.raises(LogError, match="--topic"):
        guess_image_topic(log)
    assert guess_image_topic(log, "/left/image_raw").topic == "/left/image_raw"


def test_frames_first_last_and_seconds(tmp_path):
    log = open_log(_log(tmp_path / "d.mcap", {"/cam/image_raw": 5}))
    assert pick_frame(log, "/cam/image_raw", "first").image[0, 0] == 0
    last = pick_frame(log, "/cam/image_raw", "last")
    assert last.image[0, 0] == 4 and last.seconds == pytest.approx(0.4) and last.index == 4
    assert pick_frame(log, "/cam/image_raw", "0.15").image[0, 0] == 2
    with pytest.raises(LogError, match="no frame at 9.0 s"):
        pick_frame(log, "/cam/image_raw", "9")
    with pytest.raises(LogError, match="--frame"):
        parse_frame("soon")
