"""The shipped fixture logs: size budget, one scene in every format giving the same derived values,
and the faults log's faults doing what they are for."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore

from uvs_cli.config import load_config
from uvs_cli.diff import diff_outputs
from uvs_cli.logs.readback import read_derived
from uvs_cli.replay.run import ReplayOptions, replay
from uvs_cli.vision.detect import detect_corners

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT / "fixtures" / "logs"
CONFIGS = ROOT / "fixtures" / "configs"
APPROACH = {
    "mcap": LOGS / "approach.mcap",
    "rosbag1": LOGS / "approach.bag",
    "rosbag2": LOGS / "approach_ros2",
    "foxglove_json": LOGS / "approach_foxglove.mcap",
    "foxglove_protobuf": LOGS / "approach_foxglove_pb.mcap",
}
CONFIG_OF = {"foxglove_protobuf": "approach_foxglove_pb.yaml"}  # its desired image: /desired_image
FAULTS = LOGS / "faults.mcap"


def _size(p: Path) -> int:
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) if p.is_dir() else p.stat().st_size


def test_fixture_sizes_within_budget():
    logs = [*APPROACH.values(), FAULTS]
    sizes = {p.name: _size(p) for p in logs}
    assert all(s < 8e6 for s in sizes.values()), sizes
    assert sum(_size(p) for p in LOGS.iterdir()) < 30e6, sizes
    assert (APPROACH["rosbag2"] / "metadata.yaml").is_file()


def test_approach_mcap_is_ros2_profile_compressed_10hz():
    with open(APPROACH["mcap"], "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        summary = r.get_summary()
        chans = {c.topic: c for c in summary.channels.values()}
        cam = chans["/camera/image_raw/compressed"]
        assert summary.schemas[cam.schema_id].name == "sensor_msgs/msg/CompressedImage"
        counts = summary.statistics.channel_message_counts
        assert counts[cam.id] == 101
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        stamps = [m.log_time for _, ch, m in r.iter_messages(topics=[cam.topic])]
    assert np.all(np.diff(stamps) == 100_000_000) and stamps[-1] - stamps[0] == 10_000_000_000
    assert not any(t.startswith("/uvs/") for t in chans)  # a recording: replay derives /uvs/*


@pytest.fixture(scope="module")
def replays(tmp_path_factory):
    out = tmp_path_factory.mktemp("formats")
    res = {}
    for name, log in APPROACH.items():
        cfg = load_config(CONFIGS / CONFIG_OF.get(name, "approach.yaml"))
        res[name] = out / f"{name}.uvs.mcap"
        replay(ReplayOptions(log=log, config=cfg, out=res[name], jobs=2))
    return res


@pytest.mark.slow
def test_every_format_gives_the_same_derived_values(replays):
    """json floats are written with repr (float64 round-trips) and protobuf carries the same
    image bytes, so every family meets 1e-9 against the ROS 2 MCAP's replay."""
    ref = replays["mcap"]
    d_ref = read_derived(ref)
    assert len(d_ref["/uvs/state"]) == 101 and all(s["valid"] for s in d_ref["/uvs/state"])
    for name in APPROACH:
        res = diff_outputs(ref, replays[name], rtol=1e-9, atol=1e-12)
        assert res.equal, f"{name}: {res.message}"


# ------------------------------------------------------------------------------ faults


def _camera_images(path: Path) -> list[tuple[int, np.ndarray | None]]:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    out = []
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(topics=["/camera/image_raw/compressed"]):
            m = ts.deserialize_cdr(msg.data, schema.name)
            out.append((msg.log_time, cv2.imdecode(np.frombuffer(bytes(m.data), np.uint8), cv2.IMREAD_GRAYSCALE)))
    return out


def test_faults_log_has_its_faults_and_tracking_carries(tmp_path):
    cfg = load_config(CONFIGS / "faults.yaml")
    target = cfg.load_target()
    frames = _camera_images(FAULTS)
    t0 = frames[0][0]
    t = np.array([(lt - t0) * 1e-9 for lt, _ in frames])
    # the gap: no frame in [4.0, 4.8) s, so 0.9 s between two frames (> max_gap 0.5)
    assert not np.any((t >= 4.0 - 1e-9) & (t < 4.8 - 1e-9)) and np.max(np.diff(t)) > cfg.max_gap
    # the corrupt frame does not decode; the blurred ones decode but ChArUco finds nothing there
    bad = [k for k, (_, im) in enumerate(frames) if im is None]
    assert len(bad) == 1 and abs(t[bad[0]] - 6.0) < 1e-6
    blurred = [k for k in range(len(frames)) if 2.0 - 1e-9 <= t[k] < 2.5 - 1e-9]
    assert len(blurred) == 5
    for k in blurred:
        assert detect_corners(target, frames[k][1]).n_corners == 0
    out = tmp_path / "faults.uvs.mcap"
    summary = replay(ReplayOptions(log=FAULTS, config=cfg, out=out, jobs=2))
    st = read_derived(out)["/uvs/state"]
    assert [st[k]["valid"] for k in blurred] == [True] * 5  # the tracker carried the corners
    assert st[bad[0]]["status"] == "bad_image" and not st[bad[0]]["valid"]
    after_gap = int(np.argmax(np.diff(t))) + 1
    assert st[after_gap]["status"] == "gap"
    assert summary.invalid_by_status == {"bad_image": 1}
