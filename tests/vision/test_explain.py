"""Reasons in words: a refused frame names the lost point and the family left short, and every
point of a points target has a state (tracked / redetected / lost) for the annotations."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from uvs_cli.config import load_config
from uvs_cli.errors import UvsError
from uvs_cli.logs.image_annotations import image_annotations
from uvs_cli.replay.run import ReplayOptions, replay
from uvs_cli.sim.render_box import project_points, reference_target_dict
from uvs_cli.vision.detect import BoardCorners
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.explain import explain, point_states
from uvs_cli.vision.points import PointCorners
from uvs_cli.vision.target import load_target

from points_scene import A, BOX, poses

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def target(tmp_path_factory):
    p = tmp_path_factory.mktemp("ex") / "box.yaml"
    p.write_text(yaml.safe_dump(reference_target_dict(BOX, A, *poses(2)[0]), sort_keys=False))
    return load_target(p)


def _lose(xy, lost):
    n = len(xy)
    keep = np.array([i not in lost for i in range(n)])
    ids = np.flatnonzero(keep)
    return PointCorners((BoardCorners(ids, np.asarray(xy, float)[keep], np.ones(len(ids), bool)),),
                        (320, 240), (), tuple(lost.get(i, "") for i in range(n)))


def test_a_lost_coplanar_point_is_named_with_its_reason(target):
    names = list(target.names)
    xy = project_points(BOX, names, A, *poses(2)[1])
    o1 = target.o_points[0]
    cur = _lose(xy, {o1: "appearance"})
    vr = measure(target, cur, _lose(xy, {}), "best")
    why = explain(target, cur, vr)
    assert vr.status == "lost_appearance"
    assert f"{names[o1]} (O_1): appearance" in why


def test_a_family_left_with_one_line_is_named_with_the_points_it_lost(target):
    names = list(target.names)
    xy = project_points(BOX, names, A, *poses(2)[1])
    front = [i for i, n in enumerate(names) if n.startswith("front_")]
    right = [i for i, n in enumerate(names) if n.startswith("right_")]
    lost = {i: "out_of_image" for i in right} | {i: "forward_backward" for i in front}
    cur = _lose(xy, lost)
    vr = measure(target, cur, _lose(xy, {}), "best")
    why = explain(target, cur, vr)
    assert not vr.ok
    fam = [k for k, f in enumerate(target.families) if all(names[a].startswith("front_") for a, _ in f)]
    assert fam and f"family {fam[0] + 1} (" in why and "fewer than two lines" in why
    assert "forward_backward" in why and names[front[0]] in why


def test_point_states_and_their_annotations(target):
    names = list(target.names)
    xy = project_points(BOX, names, A, *poses(2)[1])
    cur = _lose(xy, {3: "appearance"})
    states = point_states(target, cur, before={i for i in range(len(names)) if i != 5})
    assert states[3] == (names[3], "lost", "appearance")
    assert states[5] == (names[5], "redetected", "")
    assert states[0] == (names[0], "tracked", "")
    marks = [(xy[i], n, st, why) for i, (n, st, why) in enumerate(states)]
    ann = image_annotations(0, size=(320, 240), status="ok", corners=cur, point_marks=marks)
    labels = [t["text"] for t in ann["texts"]]
    assert names[0] in labels and f"{names[3]} lost (appearance)" in labels
    assert f"{names[5]} redetected" in labels
    assert len(labels) == 1 + len(names)          # the status line and one label per point


def test_a_refused_desired_image_says_which_board_was_not_found(tmp_path):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    doc = yaml.safe_load((ROOT / "fixtures" / "configs" / "replay_approach.yaml").read_text())
    doc["target"] = str(ROOT / "fixtures" / "targets" / "two_face_charuco.yaml")
    doc["desired"] = str(blank)
    cfg_path = tmp_path / "c.yaml"
    cfg_path.write_text(yaml.safe_dump(doc))
    with pytest.raises(UvsError) as ei:
        replay(ReplayOptions(log=ROOT / "fixtures" / "logs" / "approach.mcap",
                             config=load_config(cfg_path), out=tmp_path / "o.mcap", jobs=1))
    msg = str(ei.value)
    assert "desired image" in msg and "no_target" in msg
    assert "board A: 0 corner(s) found" in msg and "not fully visible" not in msg
