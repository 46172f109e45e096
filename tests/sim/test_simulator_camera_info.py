"""uvs simulate writes what a camera driver records: a CameraInfo with the true K beside every
image, topics named by what they hold, and ROS 2 bags in ROS 2's default (MCAP) storage."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from uvs_cli.config import load_config
from uvs_cli.logs.reader import open_log
from uvs_cli.logs.readback import decode_message
from uvs_cli.sim.simulator import camera_info_topic, image_topic_for, run_simulation, setup_from_config

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "fixtures" / "configs" / "approach.yaml"  # topic: /camera/image_raw/compressed


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIG)


def _short(cfg):
    return dataclasses.replace(setup_from_config(cfg), duration=0.2, noise=0.0)


def _by_topic(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for raw in open_log(path).iter_raw():
        out.setdefault(raw.topic, []).append(raw)
    return out


@pytest.mark.parametrize("fmt, name", [("mcap", "s.mcap"), ("rosbag1", "s.bag"), ("rosbag2", "s_ros2")])
@pytest.mark.parametrize("compressed", [False, True])
def test_camera_info_beside_every_image_with_the_true_k(cfg, tmp_path, fmt, name, compressed):
    out = tmp_path / name
    run_simulation(_short(cfg), cfg, out, fmt=fmt, seed=1, compressed=compressed)
    topics = _by_topic(out)
    image_topic = "/camera/image_raw/compressed" if compressed else "/camera/image_raw"
    assert image_topic in topics
    infos = topics["/camera/camera_info"]
    images = topics[image_topic]
    assert len(infos) == len(images) == 3
    A = np.asarray(cfg.simulation.camera.intrinsics, float)
    for info, image in zip(infos, images):
        assert info.log_time == image.log_time
        m = decode_message(info.schema_name, info.schema_encoding, info.schema_data,
                           info.message_encoding, info.data)
        im = decode_message(image.schema_name, image.schema_encoding, image.schema_data,
                            image.message_encoding, image.data)
        np.testing.assert_array_equal(np.reshape(m["k"], (3, 3)), A)
        assert list(m["d"]) == [0.0] * 5
        assert (m["width"], m["height"]) == tuple(cfg.simulation.camera.size)
        assert m["header"]["frame_id"] == im["header"]["frame_id"]
        assert m["header"]["stamp"] == im["header"]["stamp"]


def test_raw_images_are_never_on_a_compressed_topic(cfg, tmp_path):
    """The config names .../compressed; without --compressed the raw Images go to .../image_raw."""
    out = tmp_path / "raw.mcap"
    summary = run_simulation(_short(cfg), cfg, out, seed=1, compressed=False)
    for t in open_log(out).topics():
        if t.type.endswith("/Image"):
            assert not t.topic.endswith("/compressed"), t.topic
        if t.topic.endswith("/compressed"):
            assert t.type.endswith("CompressedImage"), t
    assert summary.topic == "/camera/image_raw"


def test_topic_names():
    assert image_topic_for("/camera/image_raw/compressed", False) == "/camera/image_raw"
    assert image_topic_for("/camera/image_raw", True) == "/camera/image_raw/compressed"
    assert image_topic_for("/cam/left/image_raw/compressed", True) == "/cam/left/image_raw/compressed"
    assert camera_info_topic("/cam/left/image_raw/compressed") == "/cam/left/camera_info"
    assert camera_info_topic("/cam/left/image_raw") == "/cam/left/camera_info"


def test_rosbag2_uses_mcap_storage(cfg, tmp_path):
    out = tmp_path / "bag2"
    run_simulation(_short(cfg), cfg, out, fmt="rosbag2", seed=1, compressed=True)
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    assert all(p.endswith(".mcap") for p in meta["relative_file_paths"])
