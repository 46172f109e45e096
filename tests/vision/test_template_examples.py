"""The example lines of a points template (`uvs annotate`, `uvs init`) name only the file's own
points, and are right where the points show a grid: checked against the ground truth of the
rendered cube (which face each corner lies on, its 3-D position) and against OpenCV's ChArUco
detector on the shipped two-board log."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from uvs_cli.sim.render_box import (Box, face_grid, orbit_poses, parse_name, points_world, project_points,
                                    visible_faces, write_box_log)
from uvs_cli.vision.annotate import target_yaml
from uvs_cli.vision.template_examples import example_cell, example_families

ROOT = Path(__file__).resolve().parents[2]
APPROACH = ROOT / "fixtures" / "logs" / "approach.mcap"
CAMERA = "/camera/image_raw/compressed"
SIZE = (320, 240)
A = np.array([[400.0, 2.0, 160.0], [0.0, 390.0, 120.0], [0.0, 0.0, 1.0]])
BOX = Box()
POSES = orbit_poses(6, sweep_deg=20, rise=0.05, approach=0.1)


def _examples(text: str) -> tuple[list[str], list[list[list[str]]]]:
    """(coplanar_points, vanishing_families) of a template's commented example lines."""
    cop = re.search(r"^# coplanar_points: (\[.*\])", text, flags=re.M)
    fams = [yaml.safe_load(ln.lstrip("#").strip()[2:]) for ln in text.splitlines() if re.match(r"#\s+- \[\[", ln)]
    return (yaml.safe_load(cop.group(1)) if cop else []), fams


def _check_right(names: list[str], cop: list[str], fams: list[list[list[str]]]) -> None:
    """O_1..O_4 on one face of the cube, each family's pairs on distinct parallel 3-D lines."""
    assert len(cop) == 4 and len(set(cop)) == 4 and set(cop) <= set(names), cop
    assert len({parse_name(n)[0] for n in cop}) == 1, cop
    assert len(fams) == 2
    pairs = [tuple(p) for f in fams for p in f]
    assert len(set(pairs)) == len(pairs) and all(set(p) <= set(names) for p in pairs), fams
    for fam in fams:
        assert len(fam) >= 2
        ends = [points_world(BOX, list(p)) for p in fam]
        dirs = [(b - a) / np.linalg.norm(b - a) for a, b in ends]
        assert all(float(d @ dirs[0]) > 0.999 for d in dirs), fam   # parallel, oriented alike
        for a, _ in ends[1:]:   # each on a line of its own
            off = (a - ends[0][0]) - ((a - ends[0][0]) @ dirs[0]) * dirs[0]
            assert np.linalg.norm(off) > 1e-3, fam


def _cube_names_xy(k: int = 0) -> tuple[list[str], np.ndarray]:
    names = [n for f in visible_faces(BOX, *POSES[k]) for n in face_grid(f, BOX.texture(f).cells)]
    return names, project_points(BOX, names, A, *POSES[k])


def test_on_the_cube_corners_the_examples_are_one_face_and_parallel_lines():
    names, xy = _cube_names_xy()
    cell = example_cell(xy, np.ones(len(xy), bool))
    fams = example_families(xy, np.ones(len(xy), bool), cell)
    _check_right(names, [names[i] for i in cell], [[[names[a], names[b]] for a, b in f] for f in fams])
    assert all(len(f) == 3 for f in fams)  # a grid has the third pair: three lines make a vanishing point checkable


@pytest.mark.parametrize("n", [1, 2, 3])
def test_too_few_points_give_placeholders_not_invented_names(n):
    names, xy = _cube_names_xy()
    text = target_yaml(names[:n], xy[:n], np.ones(n, bool), 0.0, "first", "log.mcap", "t.png", "points")
    example = "\n".join(ln for ln in text.splitlines() if "coplanar_points" in ln or "- [" in ln)
    words = set(re.findall(r"[A-Za-z_]\w*", example)) - {"coplanar_points", "NAME"}
    assert "NAME" in example and not words & {"pX0", "pX1", "pA", "pB"}, example
    assert yaml.safe_load(text)["points"].keys() == set(names[:n])  # still a valid YAML document


@pytest.fixture(scope="module")
def cube(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("examples") / "cube.mcap"
    write_box_log(p, POSES, A, SIZE, noise=1.0)
    return p


def _annotate(*args: str) -> str:
    out = Path(args[args.index("-o") + 1])
    r = subprocess.run([sys.executable, "-m", "uvs_cli", "annotate", *args], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return out.read_text()


def test_annotate_proposals_on_the_cube_give_right_examples(cube, tmp_path):
    text = _annotate(str(cube), "-o", str(tmp_path / "t.yaml"), "--max-corners", "30")
    proposed = yaml.safe_load(text)["points"]
    names, truth = _cube_names_xy()
    # each proposal named by the true corner it lies on (the examples may use only these)
    named = {}
    for p, uv in proposed.items():
        d = np.linalg.norm(truth - np.asarray(uv), axis=1)
        if d.min() < 0.5:
            named[p] = names[int(d.argmin())]
    cop, fams = _examples(text)
    assert set(cop) <= set(named) and all(set(pair) <= set(named) for f in fams for pair in f), (cop, fams, named)
    _check_right(list(named.values()), [named[p] for p in cop], [[[named[a], named[b]] for a, b in f] for f in fams])


def test_annotate_on_the_two_board_log_keeps_o1_to_o4_on_one_board(tmp_path):
    from uvs_cli.logs.choose import pick_frame
    from uvs_cli.logs.reader import open_log

    text = _annotate(str(APPROACH), "--topic", CAMERA, "--frame", "last", "-o", str(tmp_path / "t.yaml"))
    points = yaml.safe_load(text)["points"]
    cop, fams = _examples(text)
    image = pick_frame(open_log(APPROACH), CAMERA, "last").image
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100)
    board_of = {}
    for first in (0, 18):   # the rig's two boards, as the target file gives them
        board = cv2.aruco.CharucoBoard((6, 6), 0.030, 0.022, d, np.arange(first, first + 18))
        cc, _, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
        for name, uv in points.items():
            if np.min(np.linalg.norm(cc.reshape(-1, 2) - np.asarray(uv), axis=1)) < 1.0:
                board_of[name] = first
    assert len(cop) == 4 and set(cop) <= set(board_of), (cop, board_of)
    assert len({board_of[n] for n in cop}) == 1, cop
    for fam in fams:  # each family's pairs on one board too (one plane: their lines can be parallel)
        assert len({board_of.get(n) for pair in fam for n in pair}) == 1, fam


@pytest.mark.parametrize("tilt", [0.0, 0.3, 0.6])
def test_a_ring_of_dots_gets_an_example_whose_families_are_parallel(tilt):
    """The twelve dots round the border of a 4 × 4 grid (a dot cube's face: its inner dots
    missing), seen with some perspective: no four neighbours form a cell, so the example must be
    a larger parallelogram of the ring, and each family's pairs must be parallel in the plane
    (the 3-D truth here), not a row paired with a diagonal."""
    g = [(i, j) for i in range(4) for j in range(4) if i in (0, 3) or j in (0, 3)]
    plane = np.array(g, float) * 15.0
    H = np.array([[1.0, 0.05, 190.0], [0.02, 1.0, 80.0], [tilt * 1e-3, 0.4e-3, 1.0]])
    q = np.column_stack([plane, np.ones(len(plane))]) @ H.T
    xy = q[:, :2] / q[:, 2:]
    usable = np.ones(len(xy), bool)
    cell = example_cell(xy, usable)
    assert cell is not None
    fams = example_families(xy, usable, cell)
    for fam in fams:
        dirs = [plane[b] - plane[a] for a, b in fam]
        for d in dirs[1:]:          # parallel and alike oriented on the plane
            cos = float(d @ dirs[0]) / (np.linalg.norm(d) * np.linalg.norm(dirs[0]))
            assert cos > 0.999, (fam, dirs)
    # the cell itself is a parallelogram on the plane (four of the ring, one plane)
    p = plane[cell]
    assert np.allclose(p[1] - p[0], p[2] - p[3])
