"""Replaying a log that already has /uvs/* topics (the README's own example replays a `uvs
simulate` log) says that they were moved to /input/uvs/*: the summary's warnings carry the
writer's note (logs.writer.renaming_note), and a log without them gets no such note."""

from __future__ import annotations

import json
import subprocess

import pytest
import yaml

from uvs_cli.logs.writer import renaming_note
from uvs_testing import ROOT, uvs_cmd


@pytest.mark.slow
def test_a_replay_says_the_input_uvs_topics_moved(tmp_path):
    doc = yaml.safe_load((ROOT / "fixtures/configs/approach.yaml").read_text())
    doc["target"] = str(ROOT / "fixtures/targets/two_face_charuco.yaml")
    doc["simulation"]["duration"] = 0.2
    (tmp_path / "sim.yaml").write_text(yaml.safe_dump(doc))
    subprocess.run(uvs_cmd() + ["simulate", "-c", "sim.yaml", "-o", "sim.mcap", "--compressed"],
                   cwd=tmp_path, check=True, capture_output=True, timeout=600)
    r = subprocess.run(uvs_cmd() + ["replay", "sim.mcap", "-c", str(ROOT / "fixtures/configs/replay_approach.yaml"),
                                    "-o", "out.mcap", "-j", "1", "--json", "--min-valid", "0"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    warnings = json.loads(r.stdout)["warnings"]
    moved = {t: "/input" + t for t in ("/uvs/annotations", "/uvs/cmd", "/uvs/quality", "/uvs/state")}
    assert renaming_note(moved) in warnings, warnings
