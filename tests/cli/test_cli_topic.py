"""uvs replay --topic: the image topic of a log that has several, instead of the config's
``topic:`` (a second camera, a rectified copy of the same stream)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from typer.testing import CliRunner

from uvs_cli.cli import app
from uvs_cli.logs.readback import channel_metadata, read_derived
from uvs_testing import SHORT_FRAMES, short_log

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
CAMERA = "/camera/image_raw/compressed"
SECOND = "/camera2/image_raw/compressed"
runner = CliRunner()


@pytest.fixture(scope="module")
def two_cameras(tmp_path_factory) -> Path:
    """The short approach log with its camera stream recorded a second time on SECOND."""
    d = tmp_path_factory.mktemp("topic")
    src, dst = short_log(d), d / "two_cameras.mcap"
    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        summary = r.get_summary()
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(r.get_header().profile, "tests")
        sids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in sorted(summary.schemas.items())}
        cids = {cid: w.register_channel(c.topic, c.message_encoding, sids.get(c.schema_id, 0), c.metadata)
                for cid, c in sorted(summary.channels.items())}
        cam = next(c for c in summary.channels.values() if c.topic == CAMERA)
        second = w.register_channel(SECOND, cam.message_encoding, sids[cam.schema_id], cam.metadata)
        for _, ch, m in r.iter_messages(log_time_order=True):
            w.add_message(cids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
            if ch.topic == CAMERA:
                w.add_message(second, m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return dst


def _config(directory: Path, topic: str | None) -> Path:
    doc = yaml.safe_load(CONFIG.read_text())
    doc["target"] = str((CONFIG.parent / doc["target"]).resolve())
    doc.pop("topic")
    if topic is not None:
        doc["topic"] = topic
    path = directory / ("no_topic.yaml" if topic is None else "topic.yaml")
    path.write_text(yaml.safe_dump(doc))
    return path


def _replay(log: Path, config: Path, out: Path, *extra: str):
    return runner.invoke(app, ["replay", str(log), "-c", str(config), "-o", str(out), "-j", "1", "--json", *extra])


def test_a_one_message_image_topic_is_not_a_camera_stream(tmp_path_factory, tmp_path):
    """The approach log holds its camera stream and /sim/desired_image, one image: without
    ``topic:`` the stream is the camera, as the docs say ("the only camera topic")."""
    log = short_log(tmp_path_factory.mktemp("one_stream"))
    out = tmp_path / "out.mcap"
    res = _replay(log, _config(tmp_path, None), out)
    assert res.exit_code == 0, res.stderr
    assert channel_metadata(out, "/uvs/state")["topic"] == CAMERA


def test_several_image_topics_need_one_named_and_the_message_says_how(two_cameras, tmp_path):
    res = _replay(two_cameras, _config(tmp_path, None), tmp_path / "out.mcap")
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "several image topics" in lines[0] and "--topic" in lines[0], res.stderr
    assert CAMERA in lines[0] and SECOND in lines[0]
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize("config_topic", [None, CAMERA])
def test_topic_replays_that_stream_over_the_configs(two_cameras, tmp_path, config_topic):
    out = tmp_path / "out.mcap"
    res = _replay(two_cameras, _config(tmp_path, config_topic), out, "--topic", SECOND)
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["valid"] == SHORT_FRAMES
    assert channel_metadata(out, "/uvs/state")["topic"] == SECOND
    # both streams are still in OUT, as recorded
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.id: c.topic for c in summary.channels.values()}
    per_topic = {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}
    assert per_topic[CAMERA] == per_topic[SECOND] == SHORT_FRAMES
    assert len(read_derived(out)["/uvs/state"]) == SHORT_FRAMES


def test_a_topic_the_log_lacks_is_one_line_listing_the_image_topics(two_cameras, tmp_path):
    res = _replay(two_cameras, _config(tmp_path, None), tmp_path / "out.mcap", "--topic", "/nope")
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "no topic '/nope' (named by --topic)" in lines[0] and SECOND in lines[0], res.stderr


def test_a_config_topic_the_log_lacks_names_the_config_that_gave_it(two_cameras, tmp_path):
    cfg = _config(tmp_path, "/nope")
    res = _replay(two_cameras, cfg, tmp_path / "out.mcap")
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "no topic '/nope' (named by `topic:` in" in lines[0], res.stderr
    assert Path(cfg).name in lines[0] and SECOND in lines[0], res.stderr


def test_batch_topic_replays_that_stream_of_every_log(two_cameras, tmp_path):
    import subprocess

    from uvs_testing import uvs_cmd

    out = tmp_path / "out"
    r = subprocess.run(uvs_cmd() + ["batch", str(two_cameras), "-c", str(_config(tmp_path, None)), "-o", str(out),
                                    "-j", "1", "--topic", SECOND], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert channel_metadata(out / "two_cameras.uvs.mcap", "/uvs/state")["topic"] == SECOND


def test_a_desired_topic_the_log_lacks_is_named_as_such(two_cameras, tmp_path):
    """`desired: /camera2/image_ra` (a typo): the log has no such topic, said with the image
    topics it has; not "has no messages", which reads as a recording fault."""
    cfg = _config(tmp_path, CAMERA)
    doc = yaml.safe_load(Path(cfg).read_text())
    doc["desired"] = SECOND[:-3]
    Path(cfg).write_text(yaml.safe_dump(doc))
    res = _replay(two_cameras, cfg, tmp_path / "out.mcap")
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and f"desired: no topic '{SECOND[:-3]}' (named by `desired:`" in lines[0], res.stderr
    assert SECOND in lines[0] and CAMERA in lines[0] and "has no messages" not in lines[0], res.stderr
