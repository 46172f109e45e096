"""`uvs simulate` with a config whose topic names the other kind of image (the README's own
example: approach.yaml names the compressed topic, and the images are raw) says in one line
what it wrote where, why that is not the config's topic, and what to do; with the kind the
config names it says nothing."""

from __future__ import annotations

import subprocess

import yaml

from uvs_cli.logs.reader import open_log
from uvs_testing import ROOT, uvs_cmd


def _short_config(tmp_path):
    doc = yaml.safe_load((ROOT / "fixtures/configs/approach.yaml").read_text())
    doc["target"] = str(ROOT / "fixtures/targets/two_face_charuco.yaml")
    doc["simulation"]["duration"] = 0.2
    p = tmp_path / "approach.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p, doc["topic"]


def _simulate(tmp_path, *extra):
    cfg, topic = _short_config(tmp_path)
    r = subprocess.run(uvs_cmd() + ["simulate", "-c", str(cfg), "-o", "my.bag", "--format", "rosbag1", *extra],
                       cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return r, topic


def test_raw_images_for_a_config_naming_the_compressed_topic_are_explained(tmp_path):
    r, config_topic = _simulate(tmp_path)
    assert config_topic.endswith("/compressed")
    with open_log(tmp_path / "my.bag") as reader:
        images = [t.topic for t in reader.topics() if t.is_image and not t.topic.startswith("/sim/")]
    assert len(images) == 1 and images[0] != config_topic
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    note = lines[0]
    # what was written where, and why it is not where the config says
    assert f"these are raw images, so they are on {images[0]}" in note, note
    assert config_topic in note and "--compressed" in note
    # what to do: either remedy, named for this log
    assert f"`topic: {images[0]}`" in note and "`uvs init my.bag`" in note


def test_compressed_images_on_the_config_topic_need_no_note(tmp_path):
    r, config_topic = _simulate(tmp_path, "--compressed")
    assert r.stderr.strip() == ""
