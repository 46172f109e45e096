"""Target file loading and validation (SPEC §4)."""

import numpy as np
import pytest
import yaml

from uvs_cli.errors import TargetError
from uvs_cli.vision.target import load_target

from conftest import TARGET


def _write(tmp_path, data, name="t.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def _base():
    return yaml.safe_load(TARGET.read_text())


def test_reference_target_loads(target):
    assert [b.name for b in target.boards] == ["A", "B"]
    assert target.boards[1].first_marker_id == 18 and target.boards[0].n_markers == 18
    assert target.coplanar == (0, (6, 8, 18, 16))
    assert [(f.board_index, f.axis) for f in target.families] == [(0, "rows"), (0, "cols"), (1, "rows"), (1, "cols")]
    assert len(target.sha256) == 64
    board = target.cv_board(1)
    assert list(board.getIds().ravel()) == list(range(18, 36))


def test_corner_id_layout_matches_opencv(target):
    """SPEC §4: id k at row k // (sx-1), col k % (sx-1) — same as OpenCV's chessboard corners."""
    spec = target.boards[0]
    ocv = np.asarray(target.cv_board(0).getChessboardCorners())[:, :2]
    np.testing.assert_allclose(spec.corner_xy(), ocv, atol=1e-7)


def test_apriltag_dictionary_and_per_board_dictionary(tmp_path):
    d = _base()
    d["dictionary"] = "DICT_APRILTAG_36h11"
    d["boards"][1]["dictionary"] = "DICT_4X4_50"
    d["boards"][1]["first_marker_id"] = 0       # different dictionary: ids may repeat
    t = load_target(_write(tmp_path, d))
    assert t.boards[0].dictionary == "DICT_APRILTAG_36h11" and t.boards[1].dictionary == "DICT_4X4_50"


@pytest.mark.parametrize("mutate, key", [
    (lambda d: d.update(dictionary="DICT_NOPE"), "dictionary"),
    (lambda d: d["boards"][1].update(first_marker_id=10), "boards[1].first_marker_id"),
    (lambda d: d["boards"][1].update(first_marker_id=90), "boards[1].first_marker_id"),
    (lambda d: d["boards"][0].update(marker_length=0.05), "boards[0].marker_length"),
    (lambda d: d["boards"][0].update(squares=[6]), "boards[0].squares"),
    (lambda d: d["boards"][0].pop("square_length"), "boards[0].square_length"),
    (lambda d: d["coplanar_points"].update(corner_ids=[0, 1, 2, 7]), "coplanar_points.corner_ids"),
    (lambda d: d["coplanar_points"].update(corner_ids=[0, 1, 99, 7]), "coplanar_points.corner_ids"),
    (lambda d: d["coplanar_points"].update(board="C"), "coplanar_points.board"),
    (lambda d: d["vanishing_families"][0].update(axis="up"), "vanishing_families[0].axis"),
    (lambda d: d["vanishing_families"][2].update(board="A", axis="diag"), "vanishing_families"),
    (lambda d: d["vanishing_families"].append({"board": "A", "axis": "rows"}), "vanishing_families[4]"),
])
def test_bad_targets_name_the_key(tmp_path, mutate, key):
    d = _base()
    mutate(d)
    p = _write(tmp_path, d)
    with pytest.raises(TargetError) as exc:
        load_target(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: {key}:") and "\n" not in msg


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(TargetError, match="cannot read"):
        load_target(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("boards: [\n")
    with pytest.raises(TargetError, match="invalid YAML"):
        load_target(bad)


@pytest.mark.parametrize("where", ["top", "board"])
def test_unknown_keys_of_mixed_types_and_odd_spelling_are_named_in_one_line(tmp_path, where):
    # YAML keys need not be strings: two unknown keys 1 and "zz" once crashed sorted() (exit 3)
    raw = yaml.safe_load(TARGET.read_text())
    m = raw if where == "top" else raw["boards"][0]
    m[1] = "x"
    m["zz"] = "y"
    with pytest.raises(TargetError) as exc:
        load_target(_write(tmp_path, raw))
    assert "1: unknown key" in str(exc.value) and "\n" not in str(exc.value)
    m.pop(1), m.pop("zz")
    m["a b\n"] = 1  # a key with blanks is quoted, so the message stays one line
    with pytest.raises(TargetError) as exc:
        load_target(_write(tmp_path, raw, "u.yaml"))
    assert "'a b\\n': unknown key" in str(exc.value) and "\n" not in str(exc.value)


def test_a_misspelt_board_key_is_named_with_the_key_meant(tmp_path):
    """'sqaures' is both unknown and leaves squares missing: the unknown key, with the key it
    most likely means, is the more useful line."""
    raw = yaml.safe_load(TARGET.read_text())
    raw["boards"][0]["sqaures"] = raw["boards"][0].pop("squares")
    with pytest.raises(TargetError) as exc:
        load_target(_write(tmp_path, raw))
    assert "boards[0].sqaures: unknown key" in str(exc.value) and "did you mean squares?" in str(exc.value)
