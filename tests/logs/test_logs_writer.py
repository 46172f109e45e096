"""The output MCAP (SPEC §7, issue #3 item 5): read back three independent ways, input copied
byte for byte, derived channels in the input's family, atomic write."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from logs_fixtures import STAMPS, make_image, mcap_messages, write_log
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from uvs_cli.errors import LogError
from uvs_cli.logs.messages import ServoState
from uvs_cli.logs.reader import open_log
from uvs_cli.logs.readback import channel_metadata, read_derived
from uvs_cli.logs.writer import OutputWriter, make_annotations

from uvs_testing import run_spec_check

META = {"estimator": "best", "config_sha256": "c" * 64, "target_sha256": "t" * 64}


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def synthetic_state(k, stamp):
    """Frame k: valid with R̄ a true rotation (so q0 = ½√(1+tr R̄) holds), except frame 1."""
    valid = k != 1
    a = 0.1 * (k + 1)
    rbar = rot_z(a)
    return ServoState(
        stamp_ns=stamp, frame_id="cam", valid=valid, status="ok" if valid else "no_target",
        e=np.array([1.0 + k, -2.0, 0.5]) if valid else np.zeros(3),
        q0=np.cos(a / 2) if valid else 0.0, qv=np.array([0, 0, np.sin(a / 2)]) if valid else np.zeros(3),
        rbar=rbar if valid else np.zeros((3, 3)), alpha=np.full(4, 1.0 + 0.01 * k) if valid else np.zeros(4),
        points=np.arange(8.0) + k, vanishing_points=np.tile([1.0, 0, 0], 4),
        phi1=np.linspace(0, 1, 15) * k, phi2=np.linspace(0, 1, 13), phi3=np.arange(5.0))


def replay_like(log: Path, out: Path, compression="zstd"):
    """What `uvs replay` does with this layer: copy everything, derive per frame."""
    reader = open_log(log)
    topic = reader.choose_topic(None)
    states = []
    with OutputWriter(out, reader.family, compression, log=log) as w:
        k = 0
        for raw, frame in reader.iter_all(topic):
            w.copy(raw)
            if frame is None:
                continue
            s = synthetic_state(k, frame.stamp_ns)
            v, om = (np.array([0.1, 0.2, 0.3 + k]), np.array([-0.01, 0.02, k * 0.1])) if s.valid else (np.zeros(3), np.zeros(3))
            w.write_cmd(frame.stamp_ns, frame.log_time_ns, frame.frame_id, v, om)
            w.write_state(frame.stamp_ns, frame.log_time_ns, frame.frame_id, s, META)
            w.write_annotations(frame.stamp_ns, frame.log_time_ns,
                                make_annotations(frame.stamp_ns, s.points.reshape(4, 2),
                                                 [np.array([1.0, 0, -3]), np.array([0, 1.0, -2])], (8, 6)))
            states.append((s, v, om))
            k += 1
    return states


def spec_check(out, log=None):
    return run_spec_check(out, *([log] if log else []))


def digests(path, skip_uvs):
    return sorted((t, lt, pt, hashlib.sha1(d).hexdigest()) for t, lt, pt, d in mcap_messages(path)
                  if not (skip_uvs and t.startswith("/uvs/")))


def channel_table(path):
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return {c.topic: (c.message_encoding, dict(c.metadata), s.schemas[c.schema_id].name if c.schema_id else None,
                      s.schemas[c.schema_id].encoding if c.schema_id else None,
                      s.schemas[c.schema_id].data if c.schema_id else None) for c in s.channels.values()}


@pytest.mark.parametrize("kind", ["mcap-ros2", "mcap-ros1", "mcap-json", "mcap-protobuf"])
def test_output_passes_spec_check_and_holds_the_input_byte_for_byte(tmp_path, kind):
    log = write_log(kind, tmp_path / "in.mcap", make_image("mono8"))
    out = tmp_path / "out.mcap"
    replay_like(log, out)
    res = spec_check(out, log)
    assert res.returncode == 0, res.stdout
    assert digests(log, False) == digests(out, True)  # incl. publish times
    cin, cout = channel_table(log), channel_table(out)
    for topic, row in cin.items():
        assert cout[topic] == row, topic  # encoding, metadata, schema name/encoding/data
    fam = {"mcap-ros2": ("cdr", "ros2msg"), "mcap-ros1": ("ros1", "ros1msg")}.get(kind, ("json", "jsonschema"))
    for topic in ("/uvs/cmd", "/uvs/state"):
        assert cout[topic][0] == fam[0] and cout[topic][3] == fam[1] and cout[topic][4]
    if fam[0] == "json":
        assert cout["/uvs/annotations"][2:4] == ("foxglove.ImageAnnotations", "jsonschema")
    else:  # rosbags can read the file only without jsonschema channels: foxglove_msgs instead
        assert cout["/uvs/annotations"][0] == fam[0] and cout["/uvs/annotations"][3] == fam[1]
        assert "foxglove_msgs" in cout["/uvs/annotations"][2]
    meta = channel_metadata(out, "/uvs/state")
    assert {k: meta[k] for k in META} == META and meta["uvs_version"]
    for t, lt, pt, _ in mcap_messages(out):
        if t.startswith("/uvs/"):
            assert lt == pt


def test_ros2_output_read_by_mcap_ros2_and_rosbags(tmp_path):
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    log = write_log("mcap-ros2", tmp_path / "in.mcap", make_image("rgb8"))
    out = tmp_path / "out.mcap"
    written = replay_like(log, out)
    with open(out, "rb") as f:
        dec = [(c.topic, m) for _, c, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/uvs/state", "/uvs/cmd"])]
    states = [m for t, m in dec if t == "/uvs/state"]
    cmds = [m for t, m in dec if t == "/uvs/cmd"]
    assert len(states) == len(cmds) == len(written) == 3
    for m, c, (s, v, w) in zip(states, cmds, written):
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == s.stamp_ns and m.header.frame_id == "cam"
        assert m.valid == s.valid and m.status == s.status
        np.testing.assert_array_equal(m.rbar, np.asarray(s.rbar).reshape(-1))
        np.testing.assert_array_equal(m.phi1, s.phi1)
        assert m.q0 == s.q0 and len(m.vanishing_points) == 12
        assert [c.twist.linear.x, c.twist.linear.y, c.twist.linear.z] == list(v)
        assert [c.twist.angular.x, c.twist.angular.y, c.twist.angular.z] == list(w)
    with AnyReader([out]) as r:
        conns = [c for c in r.connections if c.topic == "/uvs/state"]
        got = [r.deserialize(d, c.msgtype) for c, _, d in r.messages(connections=conns)]
    assert [g.status for g in got] == [s.status for s, _, _ in written]
    np.testing.assert_array_equal(got[2].alpha, written[2][0].alpha)
    with AnyReader([out]) as r:
        conns = [c for c in r.connections if c.topic == "/uvs/annotations"]
        ann = [r.deserialize(d, c.msgtype) for c, _, d in r.messages(connections=conns)]
    assert len(ann) == 3 and ann[0].points[0].type == 4 and len(ann[0].circles) == 4
    assert ann[0].circles[1].position.x == written[0][0].points[2]


def test_spec_json_annotations_on_request(tmp_path):
    out = tmp_path / "o.mcap"
    with OutputWriter(out, "ros2", json_annotations=True) as w:
        w.write_annotations(5, 5, make_annotations(5, np.zeros((4, 2))))
    table = channel_table(out)
    assert table["/uvs/annotations"][0] == "json" and table["/uvs/annotations"][2] == "foxglove.ImageAnnotations"
    assert read_derived(out)["/uvs/annotations"][0]["circles"][0]["timestamp"] == {"sec": 0, "nsec": 5}


def test_ros1_output_read_by_mcap_ros1(tmp_path):
    from mcap_ros1.decoder import DecoderFactory

    log = write_log("mcap-ros1", tmp_path / "in.mcap", make_image("bgr8"))
    out = tmp_path / "out.mcap"
    written = replay_like(log, out)
    with open(out, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        dec = {t: [] for t in ("/uvs/state", "/uvs/cmd", "/chatter")}
        for _, c, _, m in r.iter_decoded_messages(topics=list(dec)):
            if c.topic in dec:
                dec[c.topic].append(m)
    assert [m.data for m in dec["/chatter"]] == [f"hello {t}" for t in STAMPS]
    for m, c, (s, v, w) in zip(dec["/uvs/state"], dec["/uvs/cmd"], written):
        assert m.header.stamp.to_nsec() == s.stamp_ns
        assert bool(m.valid) == s.valid and m.status == s.status
        assert list(m.phi2) == list(s.phi2) and list(m.points) == list(s.points)
        assert (c.twist.linear.x, c.twist.angular.z) == (v[0], w[2])


def test_json_output_is_plain_json_with_ros2_field_structure(tmp_path):
    log = write_log("mcap-json", tmp_path / "in.mcap", make_image("png"))
    out = tmp_path / "out.mcap"
    written = replay_like(log, out)
    msgs = {}
    with open(out, "rb") as f:
        r = make_reader(f)
        for sch, c, m in r.iter_messages():
            if c.topic.startswith("/uvs/"):
                assert sch is not None and sch.encoding == "jsonschema" and json.loads(sch.data)
                msgs.setdefault(c.topic, []).append(json.loads(m.data))
    s0, (s, v, w) = msgs["/uvs/state"][0], written[0]
    assert s0["header"]["stamp"] == {"sec": s.stamp_ns // 10**9, "nanosec": s.stamp_ns % 10**9}
    assert s0["rbar"] == list(np.asarray(s.rbar).reshape(-1)) and s0["valid"] is True
    c0 = msgs["/uvs/cmd"][0]
    assert c0["twist"]["linear"] == dict(zip("xyz", v)) and c0["twist"]["angular"] == dict(zip("xyz", w))
    ann = msgs["/uvs/annotations"][0]
    assert len(ann["circles"]) == 4 and ann["points"][0]["type"] == 4 and len(ann["points"][0]["points"]) == 4


@pytest.mark.parametrize("family", ["ros2", "ros1", "json"])
def test_readback_mirrors_what_was_written(tmp_path, family):
    out = tmp_path / "o.mcap"
    s = synthetic_state(0, STAMPS[0])
    img = np.arange(48, dtype=np.uint8).reshape(6, 8)
    pose = {"header": {"stamp": {"sec": 3, "nanosec": 4}, "frame_id": "desired"},
            "pose": {"position": {"x": 1.0, "y": 2.0, "z": 3.0}, "orientation": {"w": 1.0}}}
    info = {"header": {"frame_id": "cam"}, "width": 8, "height": 6, "k": [800, 0, 4, 0, 780, 3, 0, 0, 1]}
    with OutputWriter(out, family) as w:
        w.write_state(STAMPS[0], STAMPS[0], "cam", s, META)
        w.write_message("/sim/camera_pose", "geometry_msgs/msg/PoseStamped", pose, 7)
        w.write_message("/sim/camera_info", "sensor_msgs/msg/CameraInfo", info, 7)
        w.write_message("/sim/image", "sensor_msgs/msg/Image",
                        {"header": {"frame_id": "cam"}, "width": 8, "height": 6, "encoding": "mono8", "step": 8,
                         "data": img.tobytes()}, 8)
    d = read_derived(out)
    st = d["/uvs/state"][0]
    assert st["header"] == {"stamp": {"sec": STAMPS[0] // 10**9, "nanosec": STAMPS[0] % 10**9}, "frame_id": "cam"}
    assert st["e"] == list(s.e) and st["status"] == "ok" and st["vanishing_points"] == list(s.vanishing_points)
    p = d["/sim/camera_pose"][0]
    assert p["header"]["stamp"] == {"sec": 3, "nanosec": 4}
    assert p["pose"]["position"] == {"x": 1.0, "y": 2.0, "z": 3.0}
    assert p["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert d["/sim/camera_info"][0]["k"] == [800, 0, 4, 0, 780, 3, 0, 0, 1]
    assert bytes(d["/sim/image"][0]["data"]) == img.tobytes()
    (frame,) = open_log(out).iter_frames("/sim/image")
    np.testing.assert_array_equal(frame.image, img)


def test_lz4_chunks_on_request(tmp_path):
    log = write_log("mcap-ros2", tmp_path / "in.mcap", make_image("mono8"))
    for comp in ("lz4", "zstd"):
        out = tmp_path / f"{comp}.mcap"
        replay_like(log, out, comp)
        with open(out, "rb") as f:
            chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
        assert chunks and {c.compression for c in chunks} == {comp}
        assert spec_check(out, log).returncode == 0


@pytest.mark.parametrize("exc", [KeyboardInterrupt, RuntimeError])
def test_interrupted_writing_leaves_no_file(tmp_path, exc):
    log = write_log("mcap-ros2", tmp_path / "in.mcap", make_image("mono8"))
    out = tmp_path / "out.mcap"
    before = set(tmp_path.iterdir())
    with pytest.raises(exc):
        with OutputWriter(out, "ros2") as w:
            for k, raw in enumerate(open_log(log).iter_raw()):
                w.copy(raw)
                if k == 3:
                    raise exc()
    assert not out.exists()
    assert set(tmp_path.iterdir()) == before  # no temp file left behind


def test_output_goes_to_a_temp_file_in_the_same_folder(tmp_path):
    out = tmp_path / "out.mcap"
    with OutputWriter(out, "json") as w:
        w.write_annotations(1, 1, make_annotations(1, None))
        tmp = [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
        assert len(tmp) == 1 and tmp[0].parent == tmp_path and not out.exists()
    assert out.exists() and not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_output_may_not_be_the_input(tmp_path):
    log = write_log("mcap-ros2", tmp_path / "in.mcap", make_image("mono8"))
    with pytest.raises(LogError, match="may not be the input"):
        OutputWriter(log, "ros2", log=log)
    bag = write_log("bag2-sqlite3", tmp_path / "bag", make_image("mono8"))
    with pytest.raises(LogError, match="inside the input bag directory"):
        OutputWriter(bag / "x.mcap", "ros2", log=bag)


@pytest.mark.parametrize("kind", ["bag1", "bag2-sqlite3", "bag2-mcap"])
def test_bag_input_copied_with_its_definitions(tmp_path, kind):
    from rosbags.highlevel import AnyReader

    log = write_log(kind, tmp_path / ("in.bag" if kind == "bag1" else "in"), make_image("mono8"))
    out = tmp_path / "out.mcap"
    replay_like(log, out)
    res = spec_check(out)
    assert res.returncode == 0, res.stdout
    with AnyReader([log]) as r:
        want = sorted((c.topic, t, hashlib.sha1(bytes(d)).hexdigest()) for c, t, d in r.messages())
    got = sorted((t, lt, hashlib.sha1(d).hexdigest()) for t, lt, _, d in mcap_messages(out) if not t.startswith("/uvs/"))
    assert got == want
    img = make_image("mono8")
    frames = list(open_log(out).iter_frames("/camera/image"))  # the copies decode from their own schema
    assert len(frames) == 3 and all(np.array_equal(f.image, img.expected) for f in frames)
    if kind == "bag1":  # ROS 1 copies are readable by a ROS 1 decoder from the copied definition
        from mcap_ros1.decoder import DecoderFactory

        with open(out, "rb") as f:
            chat = [m.data for _, c, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/chatter"])]
        assert chat == [f"hi {t}" for t in STAMPS]


def test_unknown_fields_are_refused(tmp_path):
    with OutputWriter(tmp_path / "o.mcap", "ros2") as w:
        with pytest.raises(ValueError, match="no field 'positon'"):
            w.write_message("/sim/p", "geometry_msgs/msg/PoseStamped", {"pose": {"positon": {"x": 1.0}}}, 1)


def test_output_is_put_on_disk_as_it_grows_and_is_whole(tmp_path, monkeypatch):
    """sync_some puts the temporary file on disk in steps while it is written (so the fsync
    before the rename has only the tail left), and the file is the same MCAP either way."""
    import os

    import uvs_cli.logs.writer as writer_mod

    synced: list[int] = []
    real = os.fdatasync

    def counting(fd):
        synced.append(os.fstat(fd).st_size)
        return real(fd)

    monkeypatch.setattr(writer_mod.os, "fdatasync", counting)
    log = write_log("mcap-ros2", tmp_path / "in.mcap", make_image("rgb8", w=160, h=120), n=40)
    out = tmp_path / "out.mcap"
    with OutputWriter(out, "ros2", compression="none", log=log, chunk_size=128 * 1024) as ow:
        for raw in open_log(log).iter_raw():
            ow.copy(raw)
            ow.sync_some(every=100 * 1024)
            ow._join_syncer()  # one sync runs at a time: let each finish, whatever the disk's speed
    assert len(synced) >= 2 and synced == sorted(synced) and synced[0] >= 100 * 1024
    assert digests(log, False) == digests(out, True)


def test_a_slow_disk_sync_does_not_hold_up_the_writer(tmp_path, monkeypatch):
    """sync_some hands the fdatasync to a thread of its own: the caller goes on writing while
    the disk works (one sync at a time), and close waits for it before the final fsync. (Forty
    small frames take milliseconds; the margin is for a loaded machine.)"""
    import os
    import time

    import uvs_cli.logs.writer as writer_mod

    real, calls = os.fdatasync, []

    def slow(fd):
        calls.append(time.monotonic())
        time.sleep(1.5)
        return real(fd)

    monkeypatch.setattr(writer_mod.os, "fdatasync", slow)
    log = write_log("mcap-ros2", tmp_path / "in.mcap", make_image("rgb8", w=160, h=120), n=40)
    out = tmp_path / "out.mcap"
    t0 = time.monotonic()
    with OutputWriter(out, "ros2", compression="none", log=log, chunk_size=128 * 1024) as ow:
        for raw in open_log(log).iter_raw():
            ow.copy(raw)
            ow.sync_some(every=100 * 1024)
        written = time.monotonic() - t0
    assert calls and written < 1.2          # forty frames written while the first sync slept
    assert time.monotonic() - t0 >= 1.5      # close waited for it
    assert digests(log, False) == digests(out, True)
