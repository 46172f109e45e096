"""A ChArUco target that finds nothing says why, in terms of the target file: a wrong
`dictionary:` (markers of another dictionary are in the image), wrong `first_marker_id` (markers
of the dictionary, but not the boards' ids), or no marker at all; not only "not fully visible"."""

from __future__ import annotations

import subprocess

import numpy as np

from uvs_cli.vision.detect import explain_missing_target
from uvs_cli.vision.target import load_target
from uvs_testing import ROOT, uvs_cmd

LOG = ROOT / "fixtures" / "logs" / "approach.mcap"
CFG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
TARGET = ROOT / "fixtures" / "targets" / "two_face_charuco.yaml"


def _replay_with_target(tmp_path, text: str) -> subprocess.CompletedProcess:
    target = tmp_path / "target.yaml"
    target.write_text(text)
    cfg = tmp_path / "config.yaml"
    cfg.write_text(CFG.read_text().replace("../targets/two_face_charuco.yaml", str(target)))
    return subprocess.run(uvs_cmd() + ["replay", str(LOG), "-c", str(cfg), "-o", str(tmp_path / "o.mcap"), "-j", "1"],
                          capture_output=True, text=True, timeout=120)


def test_a_wrong_dictionary_is_named(tmp_path):
    r = _replay_with_target(tmp_path, TARGET.read_text().replace("DICT_5X5_100", "DICT_4X4_50"))
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
    assert "no marker of the target's dictionary DICT_4X4_50 found" in r.stderr
    assert "DICT_5X5_100" in r.stderr and "is the target's dictionary right?" in r.stderr
    assert "not fully visible" not in r.stderr


def test_marker_ids_of_no_board_are_named(tmp_path):
    text = TARGET.read_text().replace("first_marker_id: 18", "first_marker_id: 60")
    text = text.replace("first_marker_id: 0 ", "first_marker_id: 40 ")
    r = _replay_with_target(tmp_path, text)
    assert r.returncode == 2, r.stderr
    assert "markers of DICT_5X5_100 found (ids 0..35), but none with the ids of the target's boards" in r.stderr
    assert "A: 40..57, B: 60..77" in r.stderr


def test_no_marker_at_all_and_a_partial_view():
    target = load_target(TARGET)
    blank = np.full((480, 640), 128, np.uint8)
    assert explain_missing_target(target, blank).startswith("no ArUco marker found")
    # the real desired image with its right half blanked: markers of the right ids are there,
    # the rig is only partly in view, which is the plain message
    from uvs_cli.logs.reader import frame_of, open_log
    from uvs_cli.vision.detect import to_gray

    raw = open_log(LOG).find_raw("/sim/desired_image", "first")
    gray = to_gray(frame_of(raw, decode=True).image).copy()
    gray[:, gray.shape[1] // 2:] = 128
    assert explain_missing_target(target, gray) == "the target is not fully visible there"
