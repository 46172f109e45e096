"""Every vanishing direction in one plane (one face, one board, a flat plate of points): R̄ is
not determined by them, and the refusal says so in one line naming the families."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from uvs_cli.errors import TargetError
from uvs_cli.sim.render_box import Box, face_grid, faces_target_dict, point_name, project_points, turn_poses
from uvs_cli.status import Status
from uvs_cli.vision.detect import BoardCorners
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.points import PointCorners
from uvs_cli.vision.target import load_target
from uvs_cli.vision.target_kind import kind_of

PLANAR = ("all vanishing directions lie in one plane: R̄ needs a direction off it, such as a "
          "second face, or a calibrated camera")
A = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
BOX = Box()


def _write(tmp_path, doc, name="t.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def test_a_single_face_target_is_refused_with_the_planar_message(tmp_path):
    R, t = turn_poses(1, 30.0, 30.0, box=BOX)[0]
    doc = faces_target_dict(BOX, A, R, t, faces=("top",))
    doc["vanishing_families"] = [{"face": "top", "axis": a} for a in ("rows", "cols", "diag", "antidiag")]
    with pytest.raises(TargetError) as ei:
        load_target(_write(tmp_path, doc))
    msg = str(ei.value)
    assert PLANAR in msg and "top rows, top cols, top diag, top antidiag" in msg
    assert "\n" not in msg and msg.startswith(str(tmp_path / "t.yaml"))


def test_a_single_board_rig_is_refused_with_the_planar_message(tmp_path):
    doc = {"dictionary": "DICT_5X5_100",
           "boards": [{"name": "A", "squares": [6, 6], "square_length": 0.03, "marker_length": 0.022,
                       "first_marker_id": 0}],
           "coplanar_points": {"board": "A", "corner_ids": [6, 8, 18, 16]},
           "vanishing_families": [{"board": "A", "axis": a} for a in ("rows", "cols", "diag", "antidiag")]}
    with pytest.raises(TargetError, match="A rows, A cols, A diag, A antidiag") as ei:
        load_target(_write(tmp_path, doc))
    assert PLANAR in str(ei.value)


def _plate_target(tmp_path):
    """A kind: points target whose points all lie on the cube's top face (a flat plate)."""
    R, t = turn_poses(1, 30.0, 30.0, box=BOX)[0]
    n = BOX.texture("top").cells
    names = face_grid("top", n)
    uv = project_points(BOX, names, A, R, t)
    P = point_name
    fams = [[[P("top", 1, j), P("top", n - 1, j)] for j in (1, 2, 3)],
            [[P("top", i, 1), P("top", i, n - 1)] for i in (1, 2, 3)],
            [[P("top", 1, 1), P("top", n - 1, n - 1)], [P("top", 1, 2), P("top", n - 2, n - 1)]],
            [[P("top", 1, n - 1), P("top", n - 1, 1)], [P("top", 1, n - 2), P("top", n - 2, 1)]]]
    o4 = [P("top", 1, 1), P("top", n - 1, 1), P("top", n - 1, n - 1), P("top", 1, n - 1)]
    doc = {"kind": "points", "points": {k: [float(u), float(v)] for k, (u, v) in zip(names, uv)},
           "coplanar_points": o4, "vanishing_families": fams}
    return load_target(_write(tmp_path, doc)), uv


def test_a_points_target_on_one_plane_is_refused_with_the_planar_message(tmp_path):
    target, uv = _plate_target(tmp_path)
    ids = np.arange(len(uv))
    corners = PointCorners((BoardCorners(ids, uv, np.ones(len(ids), bool)),), (640, 480))
    vr = measure(target, corners, corners)
    assert vr.status == Status.DEGENERATE_VANISHING_POINTS
    words = kind_of(target).explain(corners, vr)
    assert words.startswith(PLANAR)
    assert "family 1 (top_1_1-top_" in words and "family 4 (" in words


@pytest.mark.parametrize("kind", ["points", "dots"])
@pytest.mark.parametrize("n_families", [2, 4])
def test_a_target_whose_families_join_only_coplanar_points_is_refused_when_loaded(tmp_path, kind, n_families):
    # a flat plate of five dots, every one declared on the plate's plane: whatever the images,
    # every direction lies in that plane; the refusal says so rather than asking for more families
    uv = {"tl": [85.0, 179.0], "tr": [215.0, 167.0], "br": [242.0, 248.0], "bl": [93.0, 266.0],
          "c": [160.0, 213.0], "m": [150.0, 173.0]}
    fams = [[["tl", "tr"], ["bl", "br"]], [["tl", "bl"], ["tr", "br"]],
            [["tl", "c"], ["m", "br"]], [["tr", "c"], ["m", "bl"]]][:n_families]
    doc = {"kind": kind, "points": uv, "coplanar_points": ["tl", "tr", "br", "bl", "c", "m"],
           "vanishing_families": fams}
    if kind == "dots":
        doc["polarity"] = "bright"
    with pytest.raises(TargetError) as ei:
        load_target(_write(tmp_path, doc))
    msg = str(ei.value)
    assert PLANAR in msg and "tl-tr, tl-bl" in msg and "coplanar_points" in msg
    assert "\n" not in msg and msg.startswith(str(tmp_path / "t.yaml"))
    # one point off the plane (not in coplanar_points) and four families: loaded
    doc["coplanar_points"] = ["tl", "tr", "br", "bl", "c"]
    doc["vanishing_families"] = [[["tl", "tr"], ["bl", "br"]], [["tl", "bl"], ["tr", "br"]],
                                 [["tl", "c"], ["m", "br"]], [["tr", "c"], ["m", "bl"]]]
    assert load_target(_write(tmp_path, doc)).n_points == 6
