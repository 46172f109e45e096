"""kind: faces target files (SPEC §4): loading, the face geometry, one-line errors naming the key."""

import numpy as np
import pytest
import yaml

from uvs_cli.errors import TargetError
from uvs_cli.vision.faces_target import FaceFamily, FacesTarget, load_faces_target


def _doc():
    return {
        "kind": "faces",
        "frame": "first",
        "faces": [
            {"name": "top", "corners": [[210.0, 140.0], [330.5, 152.0], [318.0, 260.5], [201.5, 247.0]],
             "size": [0.084, 0.084]},
            {"name": "right", "corners": [[330.5, 152.0], [400.0, 170.0], [390.0, 300.0], [318.0, 260.5]],
             "size": [0.084, 0.06]},
        ],
        "coplanar_points": {"face": "top"},
        "vanishing_families": [{"face": "top", "axis": "rows"}, {"face": "top", "axis": "cols"},
                               {"face": "right", "axis": "rows"}, {"face": "right", "axis": "diag"}],
    }


def _load(tmp_path, doc):
    p = tmp_path / "faces.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return load_faces_target(p)


def test_faces_target_loads(tmp_path):
    t = _load(tmp_path, _doc())
    assert isinstance(t, FacesTarget) and t.kind == "faces" and t.boards == ()
    assert t.names == ("top", "right") and t.coplanar == 0 and t.frame == "first"
    assert t.families == (FaceFamily(0, "rows"), FaceFamily(0, "cols"), FaceFamily(1, "rows"),
                          FaceFamily(1, "diag"))
    right = t.faces[1]
    assert right.corners_px.shape == (4, 2) and right.size == (0.084, 0.06)
    # the families' metric directions are the corner-to-corner vectors of the face
    m = right.corners_m
    assert np.allclose(right.axis_direction("rows"), m[1] - m[0])
    assert np.allclose(right.axis_direction("cols"), m[2] - m[1])
    assert np.allclose(right.axis_direction("diag"), m[2] - m[0])
    assert np.allclose(right.axis_direction("antidiag"), m[1] - m[3])
    # as a board: a 3x3 lattice over the face, corners included
    assert np.allclose(right.corner_xy([0, 2, 8, 6]), m)
    assert len(t.sha256) == 64


@pytest.mark.parametrize("frame", ["last", 2.5, 0])
def test_frame(tmp_path, frame):
    assert _load(tmp_path, {**_doc(), "frame": frame}).frame == frame


def _edit(path, value):
    def f(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        if value is KeyError:
            del node[path[-1]]
        else:
            node[path[-1]] = value
    return f


@pytest.mark.parametrize("edit, key, words", [
    (_edit(["kind"], "board"), "kind", "must be faces"),
    (_edit(["frame"], "middle"), "frame", "first, last or seconds"),
    (_edit(["frame"], -1), "frame", "first, last or seconds"),
    (_edit(["extra"], 1), "extra", "unknown key"),
    (_edit(["faces"], []), "faces", "non-empty list"),
    (_edit(["faces", 0, "corners"], [[1, 2], [3, 4], [5, 6]]), "faces[0].corners", "four [u, v]"),
    (_edit(["faces", 0, "corners"], [[0, 0], [100, 0], [200, 0.5], [0, 100]]), "faces[0].corners", "collinear"),
    (_edit(["faces", 0, "corners"], [[0, 0], [100, 100], [100, 0], [0, 100]]), "faces[0].corners", "not convex"),
    (_edit(["faces", 1, "size"], [0.1, 0]), "faces[1].size", "metres"),
    (_edit(["faces", 1, "size"], KeyError), "faces[1].size", "missing"),
    (_edit(["faces", 1, "colour"], "red"), "faces[1].colour", "unknown key"),
    # a misspelt key is an unknown key with its likely meaning, not the right one missing
    (lambda d: d["faces"][0].update(sizes=d["faces"][0].pop("size")), "faces[0].sizes", "did you mean size?"),
    (_edit(["coplanar_points"], {"faces": "left"}), "coplanar_points.faces", "did you mean face?"),
    (_edit(["vanishing_families", 2], {"fase": "top", "axis": "rows"}), "vanishing_families[2].fase",
     "did you mean face?"),
    (_edit(["faces", 1, "name"], "top"), "faces[1].name", "duplicate face name"),
    (_edit(["coplanar_points"], {"face": "left"}), "coplanar_points.face", "unknown face left"),
    (_edit(["coplanar_points"], KeyError), "coplanar_points", "missing"),
    (_edit(["vanishing_families", 2, "axis"], "up"), "vanishing_families[2].axis", "must be one of"),
    (_edit(["vanishing_families", 3], {"face": "right", "axis": "rows"}), "vanishing_families[3]", "duplicate"),
    (_edit(["vanishing_families", 3], {"face": "top", "axis": "diag"}), "vanishing_families", "at least 4 families"),
    (_edit(["vanishing_families", 1], {"face": "nope", "axis": "rows"}), "vanishing_families[1].face", "unknown face"),
])
def test_errors_name_the_file_and_key(tmp_path, edit, key, words):
    doc = _doc()
    edit(doc)
    with pytest.raises(TargetError) as err:
        _load(tmp_path, doc)
    msg = str(err.value)
    assert msg.startswith(str(tmp_path / "faces.yaml") + f": {key}: "), msg
    assert words in msg and "\n" not in msg


def test_unreadable_and_not_yaml(tmp_path):
    with pytest.raises(TargetError, match="cannot read"):
        load_faces_target(tmp_path / "missing.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("kind: [faces\n")
    with pytest.raises(TargetError, match="invalid YAML"):
        load_faces_target(p)
