"""kind: points target files (issue #8): loading and validation naming the offending key."""

import pytest
import yaml

from uvs_cli.errors import TargetError
from uvs_cli.vision.target import PointsTarget, Target, load_target

from conftest import TARGET


def _doc():
    return {
        "kind": "points",
        "frame": "first",
        "points": {"c1": [100.0, 100.0], "c2": [200.0, 102.0], "c3": [205.0, 190.0],
                   "c4": [98.0, 195.0], "c5": [120.0, 260.0], "c6": [215.0, 262.0],
                   "c7": [220.0, 300.0]},
        "coplanar_points": ["c1", "c2", "c3", "c4"],
        "vanishing_families": [[["c1", "c2"], ["c4", "c3"]], [["c1", "c4"], ["c2", "c3"]],
                               [["c1", "c5"], ["c2", "c6"], ["c3", "c7"]], [["c1", "c6"], ["c4", "c7"]]],
    }


def _load(tmp_path, doc):
    p = tmp_path / "t.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return load_target(p)


def test_points_target_loads_with_indices_in_file_order(tmp_path):
    t = _load(tmp_path, _doc())
    assert isinstance(t, PointsTarget) and t.kind == "points"
    assert t.names == ("c1", "c2", "c3", "c4", "c5", "c6", "c7")
    assert t.points.shape == (7, 2) and t.points[1].tolist() == [200.0, 102.0]
    assert t.o_points == (0, 1, 2, 3) and t.frame == "first"
    assert t.families[2] == ((0, 4), (1, 5), (2, 6))
    assert len(t.sha256) == 64


def test_charuco_is_the_default_kind_and_may_be_named(tmp_path):
    base = yaml.safe_load(TARGET.read_text())
    t0 = load_target(TARGET)
    assert isinstance(t0, Target) and t0.kind == "charuco"
    t1 = _load(tmp_path, {**base, "kind": "charuco"})
    assert t1.boards == t0.boards and t1.coplanar == t0.coplanar and t1.families == t0.families


def test_frame_seconds(tmp_path):
    assert _load(tmp_path, {**_doc(), "frame": 2.5}).frame == 2.5


@pytest.mark.parametrize("edit, key, words", [
    (lambda d: d.update(kind="aruco"), "kind", "charuco, points, dots or faces"),
    (lambda d: d.update(coplanar_points=["c1", "c2", "c3", "zz"]), "coplanar_points", "unknown point 'zz'"),
    (lambda d: d["vanishing_families"].__setitem__(1, [["c1", "c4"]]), "vanishing_families[1]", "two or more point pairs"),
    (lambda d: d["vanishing_families"][0].__setitem__(1, ["c4", "nope"]), "vanishing_families[0][1]", "unknown point 'nope'"),
    (lambda d: d["vanishing_families"][0].__setitem__(1, ["c4"]), "vanishing_families[0][1]", "pair of point names"),
    (lambda d: d["points"].update(c4=[150.0, 101.0]), "coplanar_points", "collinear"),
    (lambda d: d["vanishing_families"].pop(), "vanishing_families", "at least 4 families"),
    (lambda d: d["points"].update(c2=[1.0]), "points.c2", "[u, v]"),
    (lambda d: d.update(frame=-1), "frame", "first, last or seconds"),
    (lambda d: d.update(boards=[]), "boards", "unknown key"),
    (lambda d: d.update(coplanar_points=["c1", "c2", "c3"]), "coplanar_points", "at least 4"),
    (lambda d: d["vanishing_families"][0].append(["c2", "c1"]), "vanishing_families[0]", "same pair twice"),
    # a template's keys left empty, or left commented out: not filled in, and what they need
    (lambda d: d.update(coplanar_points=None), "coplanar_points",
     "not filled in (the template leaves it to you: at least 4 point names)"),
    (lambda d: d.pop("coplanar_points"), "coplanar_points", "not filled in"),
    (lambda d: d.update(vanishing_families=None), "vanishing_families",
     "not filled in (the template leaves it to you: four or more families"),
    (lambda d: d.update(vanishing_families=[]), "vanishing_families", "missing or not a list"),
])
def test_validation_names_file_and_key(tmp_path, edit, key, words):
    d = _doc()
    edit(d)
    with pytest.raises(TargetError) as exc:
        _load(tmp_path, d)
    msg = str(exc.value)
    assert msg.startswith(f"{tmp_path / 't.yaml'}: {key}: "), msg
    assert words in msg and "\n" not in msg


def test_a_misspelt_key_is_named_with_the_key_it_likely_means(tmp_path):
    """A typo in a target's key: the one line names it, the key it is closest to, and the keys
    allowed (points, dots, faces and ChArUco targets alike)."""
    import yaml

    from uvs_cli.errors import TargetError
    from uvs_cli.vision.target import load_target

    docs = {
        "dots": {"kind": "dots", "polarity": "bright", "points": {"a": [1, 2]}, "vanishing_familes": []},
        "faces": {"kind": "faces", "faces": [], "coplanar_point": {"face": "f"}},
        "charuco": {"dictionary": "DICT_5X5_100", "board": []},
    }
    for kind, (bad, meant) in {"dots": ("vanishing_familes", "vanishing_families"),
                               "faces": ("coplanar_point", "coplanar_points"),
                               "charuco": ("board", "boards")}.items():
        p = tmp_path / f"{kind}.yaml"
        p.write_text(yaml.safe_dump(docs[kind]))
        with pytest.raises(TargetError) as ex:
            load_target(p)
        msg = str(ex.value)
        assert f"{bad}: unknown key" in msg and f"did you mean {meant}?" in msg and "allowed: " in msg, msg
