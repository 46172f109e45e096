"""Given points ('clicks') a few pixels off their corner, in the frame they are given in: pulled
onto the corner, or refused with a message naming the point (rendered cube, real renderer)."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from uvs_cli.sim.render_box import Box, orbit_poses, project_points, reference_target_dict, render_box
from uvs_cli.vision.points import PointTracker
from uvs_cli.vision.points_corners import CLICK_MAX_PX
from uvs_cli.vision.points_prepass import prepare_points
from uvs_cli.vision.target import load_target

SIZE = (640, 480)
A = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
BOX = Box()


def _scene():
    R, t = orbit_poses(1, sweep_deg=0)[0]
    img = render_box(BOX, A, R, t, SIZE, 1.0, np.random.default_rng(3), supersample=3)
    return R, t, img


def _target(tmp: Path, R, t, offset: np.ndarray | None = None, extra: dict | None = None):
    d = reference_target_dict(BOX, A, R, t)
    names = list(d["points"])
    truth = project_points(BOX, names, A, R, t)
    xy = truth + (0 if offset is None else offset)
    d["points"] = {n: [float(u), float(v)] for n, (u, v) in zip(names, xy)}
    d["points"].update(extra or {})
    p = tmp / "clicks.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return load_target(p), truth


def _spacing(truth: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(truth[:, None] - truth[None], axis=2)
    np.fill_diagonal(d, np.inf)
    return d.min(axis=1)


@pytest.mark.parametrize("mag", [3.0, 5.0, 8.0])
def test_clicks_up_to_8px_off_converge_onto_the_corner(tmp_path, mag):
    R, t, img = _scene()
    truth = project_points(BOX, list(reference_target_dict(BOX, A, R, t)["points"]), A, R, t)
    ang = np.random.default_rng(int(mag)).uniform(0, 2 * np.pi, len(truth))
    off = mag * np.column_stack([np.cos(ang), np.sin(ang)])
    # a click is only unambiguous when its corner is the nearest by a margin: keep the points
    # whose neighbours are further than twice the click error (+3 px), put the rest on the corner
    far = _spacing(truth) > 2 * mag + 3
    assert far.sum() >= 12
    off[~far] = 0
    target, truth = _target(tmp_path, R, t, off)
    c = PointTracker(target).update(img)
    err = np.linalg.norm(c.positions(target.n_points) - truth, axis=1)
    print(f"clicks {mag} px off: error after snapping max {err.max():.3f} px")
    assert np.all(err < 0.3), np.round(err, 2)
    assert c.state == ("tracked",) * target.n_points


def test_a_click_on_no_corner_is_refused_naming_the_point(tmp_path):
    R, t, img = _scene()
    # the background in the image's top-left corner is flat
    target, _ = _target(tmp_path, R, t, extra={"stray": [40.0, 40.0]})
    with pytest.raises(ValueError, match=r"point 'stray' at \(40\.0, 40\.0\): no corner within"):
        PointTracker(target).update(img)
    # the pipeline's pre-pass raises the same line (the replay turns it into exit 2)
    with pytest.raises(ValueError, match="'stray'"):
        prepare_points(target, [(0.0, img)])


def test_points_given_on_a_blank_frame_are_refused_as_such(tmp_path):
    """A frame that shows nothing (all black, or one grey level: a lens cap, a camera not yet
    exposing): the points are refused because the frame has no corner at all, not because two
    corners of a response that is zero everywhere are "about as near"."""
    R, t, _ = _scene()
    target, _ = _target(tmp_path, R, t)
    for level in (0, 128):
        blank = np.full((SIZE[1], SIZE[0]), level, np.uint8)
        with pytest.raises(ValueError, match=r"point '[^']+' at \([0-9.]+, [0-9.]+\): the frame shows no corner "
                                             r"at all \(a blank or uniform image\)"):
            PointTracker(target).update(blank)


def test_a_click_between_two_corners_is_refused(tmp_path):
    """At 320x240 the top face's corners are ~11 px apart: a click half-way is not guessed."""
    import points_scene as ps

    R, t = ps.poses(1)[0]
    img = render_box(ps.BOX, ps.A, R, t, ps.SIZE, ps.NOISE, np.random.default_rng(0), supersample=3)
    d = reference_target_dict(ps.BOX, ps.A, R, t)
    truth = project_points(ps.BOX, list(d["points"]), ps.A, R, t)
    i = int(np.argmin(_spacing(truth)))
    j = int(np.argsort(np.linalg.norm(truth - truth[i], axis=1))[1])
    mid = (truth[i] + truth[j]) / 2
    assert np.linalg.norm(truth[i] - truth[j]) / 2 < CLICK_MAX_PX
    d["points"]["between"] = [float(mid[0]), float(mid[1])]
    p = tmp_path / "between.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    with pytest.raises(ValueError, match="'between'.*two corners about as near"):
        PointTracker(load_target(p)).update(img)


def test_two_points_on_one_corner_are_refused_naming_both(tmp_path):
    """Two names clicked on one corner (2.5 px apart: each alone snaps onto it) are refused with
    both names, not measured as two points that then give nonsense depths."""
    R, t, img = _scene()
    names = list(reference_target_dict(BOX, A, R, t)["points"])
    truth = project_points(BOX, names, A, R, t)
    k = int(np.argmax(_spacing(truth)))          # the corner furthest from any other
    first, (u, v) = names[k], truth[k]
    target, _ = _target(tmp_path, R, t, extra={"again": [float(u) + 2.0, float(v) + 1.5]})
    with pytest.raises(ValueError, match=rf"points '{first}' and 'again' land on the same corner"):
        PointTracker(target).update(img)
    with pytest.raises(ValueError, match="'again'"):
        prepare_points(target, [(0.0, img)])
