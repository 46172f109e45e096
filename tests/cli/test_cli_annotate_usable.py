"""`uvs annotate` on the shipped ChArUco log and on a rendered cube, checked against independent
references: OpenCV's ChArUco detector for the rig's chessboard corners, the cube's projected
corners for the rendered one. Each test is one of the things that made annotate unusable:
the README's own command, --frame last, no region of interest, proposals off the target and
not sub-pixel, overlapping labels, silent whole-pixel corners, two-pair family templates,
no way to name points."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from uvs_cli.logs.choose import pick_frame
from uvs_cli.logs.reader import open_log
from uvs_cli.vision.detect import to_gray
from uvs_cli.sim.render_box import Box, face_grid, orbit_poses, project_points, visible_faces, write_box_log

ROOT = Path(__file__).resolve().parents[2]
APPROACH = ROOT / "fixtures" / "logs" / "approach.mcap"
CAMERA = "/camera/image_raw/compressed"
SIZE = (320, 240)
A = np.array([[400.0, 2.0, 160.0], [0.0, 390.0, 120.0], [0.0, 0.0, 1.0]])
BOX = Box()
POSES = orbit_poses(6, sweep_deg=20, rise=0.05, approach=0.1)


def _uvs(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "uvs_cli", *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd)


def _points(path: Path) -> tuple[list[str], np.ndarray]:
    doc = yaml.safe_load(path.read_text())
    return list(doc["points"]), np.array(list(doc["points"].values()), float)


def _near(points: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.min(np.linalg.norm(points[:, None, :] - truth[None, :, :], axis=2), axis=1)


def _charuco_corners(frame: str) -> np.ndarray:
    """The rig's chessboard corners in a frame of approach.mcap, found by OpenCV's detector."""
    g = to_gray(pick_frame(open_log(APPROACH), CAMERA, frame).image)
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100)
    out = []
    for first in (0, 18):
        board = cv2.aruco.CharucoBoard((6, 6), 0.030, 0.022, d, np.arange(first, first + 18))
        cc, _, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(g)
        out.append(cc.reshape(-1, 2))
    return np.vstack(out)


@pytest.fixture(scope="module")
def cube(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("annotate") / "cube.mcap"
    write_box_log(p, POSES, A, SIZE, noise=1.0)
    return p


def _cube_corners(k: int) -> np.ndarray:
    names = [n for f in visible_faces(BOX, *POSES[k]) for n in face_grid(f, BOX.texture(f).cells)]
    return project_points(BOX, names, A, *POSES[k])


def test_the_readme_command_works_on_the_shipped_log(tmp_path):
    """A one-message /sim/desired_image no longer blocks the automatic topic choice."""
    out = tmp_path / "target.yaml"
    r = _uvs("annotate", str(APPROACH), "--frame", "first", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert CAMERA in r.stdout and "/sim/desired_image" in r.stdout  # the choice, explained
    assert out.is_file() and out.with_suffix(".png").is_file()


def test_frame_last_annotates_the_last_frame(cube, tmp_path):
    out = tmp_path / "last.yaml"
    r = _uvs("annotate", str(cube), "--frame", "last", "-o", str(out), "--max-corners", "30")
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(out.read_text())
    # written `last`, as asked; the comment above gives its time: the 6th frame of a 30 Hz log
    assert doc["frame"] == "last" and f"({5 / 30:.3f} s from the log start)" in out.read_text()
    _, xy = _points(out)
    d_last, d_first = _near(xy, _cube_corners(5)), _near(xy, _cube_corners(0))
    assert np.sum(d_last < 0.3) >= 12 and np.sum(d_first < 0.3) < np.sum(d_last < 0.3) / 2


def test_proposals_are_the_rigs_subpixel_corners_spread_over_both_boards(tmp_path):
    """On the shipped log's last frame, 40 proposals: most within 1 px of a chessboard corner
    OpenCV's ChArUco detector finds, and on both boards (the top and the bottom of the image)."""
    out = tmp_path / "t.yaml"
    r = _uvs("annotate", str(APPROACH), "--topic", CAMERA, "--frame", "last", "-o", str(out))
    assert r.returncode == 0, r.stderr
    _, xy = _points(out)
    assert len(xy) == 40
    d = _near(xy, _charuco_corners("last"))
    assert np.sum(d < 1.0) >= 30, np.sort(d)
    top, bottom = np.sum(xy[:, 1] < 240), np.sum(xy[:, 1] >= 240)
    assert min(top, bottom) >= 12, (top, bottom)


def test_roi_keeps_every_proposal_inside_it(cube, tmp_path):
    truth = _cube_corners(0)
    x0, y0 = np.floor(truth.min(axis=0)).astype(int) - 3
    x1, y1 = np.ceil(truth.max(axis=0)).astype(int) + 3
    out = tmp_path / "roi.yaml"
    r = _uvs("annotate", str(cube), "--roi", f"{x0},{y0},{x1 - x0},{y1 - y0}", "-o", str(out),
             "--max-corners", "25")
    assert r.returncode == 0, r.stderr
    _, xy = _points(out)
    assert len(xy) == 25
    assert np.all((xy >= [x0, y0]) & (xy <= [x1, y1]))
    assert np.sum(_near(xy, truth) < 0.5) >= 17  # the cube's corners, not its silhouette or floor
    r = _uvs("annotate", str(cube), "--roi", "5000,5000,100,100", "-o", str(tmp_path / "bad.yaml"))
    assert r.returncode == 2 and "--roi" in r.stderr and r.stderr.count("\n") == 1
    assert "wholly outside" in r.stderr


def test_no_whole_pixel_corner_goes_unmarked(tmp_path):
    """A point whose refinement failed says so on its line; every other one is sub-pixel."""
    out = tmp_path / "t.yaml"
    r = _uvs("annotate", str(APPROACH), "--topic", CAMERA, "--frame", "first", "-o", str(out),
             "--max-corners", "80")
    assert r.returncode == 0, r.stderr
    for line in out.read_text().splitlines():
        m = re.match(r"\s+(\w+): \[([-\d.]+), ([-\d.]+)\]", line)
        if m and "refinement failed" not in line:
            u, v = float(m.group(2)), float(m.group(3))
            assert not (u.is_integer() and v.is_integer()), line


def test_clicks_from_a_csv_are_named_refined_and_failures_marked(cube, tmp_path):
    truth = _cube_corners(0)
    rng = np.random.default_rng(4)
    clicks = truth[:6] + rng.uniform(-1.5, 1.5, (6, 2))
    csv = tmp_path / "clicks.csv"
    rows = ["name,u,v"] + [f"corner_{i},{u:.1f},{v:.1f}" for i, (u, v) in enumerate(clicks)]
    rows.append("sky,5,5")     # a flat corner of the image: nothing to refine to
    csv.write_text("\n".join(rows) + "\n")
    out = tmp_path / "named.yaml"
    r = _uvs("annotate", str(cube), "--points", str(csv), "-o", str(out))
    assert r.returncode == 0, r.stderr
    names, xy = _points(out)
    assert names == [f"corner_{i}" for i in range(6)] + ["sky"]
    np.testing.assert_allclose(xy[:6], truth[:6], atol=0.3)
    text = out.read_text()
    assert [ln for ln in text.splitlines() if "refinement failed" in ln and ln.strip().startswith("sky:")]
    assert not [ln for ln in text.splitlines() if "refinement failed" in ln and "corner_" in ln]


def test_two_clicks_on_one_corner_mark_the_second(cube, tmp_path):
    """Two names clicked on one corner: the second's line says so (a replay would refuse the
    pair), the first stays as refined."""
    truth = _cube_corners(0)
    csv = tmp_path / "clicks.csv"
    u, v = truth[0]
    csv.write_text(f"name,u,v\nexact,{u:.1f},{v:.1f}\nagain,{u + 2.0:.1f},{v + 1.5:.1f}\n")
    out = tmp_path / "twice.yaml"
    r = _uvs("annotate", str(cube), "--points", str(csv), "-o", str(out))
    assert r.returncode == 0, r.stderr
    lines = out.read_text().splitlines()
    assert [ln for ln in lines if ln.strip().startswith("again:") and "the same corner as exact" in ln]
    assert not [ln for ln in lines if ln.strip().startswith("exact:") and "#" in ln and ":" in ln.split("#")[1]]


def test_family_template_uses_three_pairs_when_the_points_allow(cube, tmp_path):
    out = tmp_path / "t.yaml"
    assert _uvs("annotate", str(cube), "-o", str(out), "--max-corners", "30").returncode == 0
    fams = [yaml.safe_load(ln.lstrip("#").strip()[2:]) for ln in out.read_text().splitlines()
            if re.match(r"#\s+- \[\[", ln)]
    assert fams and all(len(f) >= 3 for f in fams), fams
