"""A file to write in a folder that does not exist is refused by every command the way replay
refuses OUT: exit 2, one line naming the file and the folder, before any work, and no folder
is made (a typo in a path would otherwise leave a stray folder and a file nobody finds)."""

from __future__ import annotations

import subprocess

import pytest

from uvs_testing import ROOT, uvs_cmd

LOG = ROOT / "fixtures" / "logs" / "approach.mcap"
REPLAY_CFG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
GOLDEN = ROOT / "fixtures" / "golden" / "approach.golden.mcap"
TARGET = ROOT / "fixtures" / "targets" / "two_face_charuco.yaml"

CASES = {
    "replay": ["replay", str(LOG), "-c", str(REPLAY_CFG), "-o", "nope/out.mcap"],
    "replay --summary-json": ["replay", str(LOG), "-c", str(REPLAY_CFG), "-o", "out.mcap",
                              "--summary-json", "nope/summary.json"],
    "report": ["report", str(GOLDEN), "-o", "nope/report.png"],
    "init": ["init", str(LOG), "-o", "nope/my.yaml"],
    "calibrate-bounds": ["calibrate-bounds", "-c", str(REPLAY_CFG), "-o", "nope/gains.yaml"],
    "annotate": ["annotate", str(LOG), "-o", "nope/target.yaml"],
    "rig print": ["rig", "print", str(TARGET), "-o", "nope/rig.png"],
}


@pytest.mark.parametrize("name", list(CASES))
def test_a_missing_output_folder_is_refused_in_one_line(tmp_path, name):
    r = subprocess.run(uvs_cmd() + CASES[name], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "nope" in lines[0] and "does not exist" in lines[0], r.stderr
    assert not (tmp_path / "nope").exists()
    assert list(tmp_path.iterdir()) == []  # nothing else written either
