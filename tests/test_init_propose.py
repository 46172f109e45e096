"""`uvs init` on logs with no ChArUco rig proposes the dots of the object that stays near
the image centre over the log, not of the background that sweeps past, and says so."""

from __future__ import annotations

import numpy as np
import yaml

from uvs_cli.init_config import init_config
from uvs_cli.sim.render_dots import render_dot_grid
from tests.cli.test_cli_annotate_kinds import _write_log

N = 20
STRAYS = [(192.0, 144.0), (222.0, 144.0), (192.0, 174.0), (222.0, 174.0), (252.0, 144.0),
          (252.0, 174.0), (192.0, 204.0), (222.0, 204.0), (252.0, 204.0)]


def _moving_plate(path, origin, background_shift):
    """A log of N frames of the plate of dots at ``origin(k)`` among STRAYS and a background
    moved by ``background_shift(k)``; with the plate's dots in the first frame."""
    frames, first_truth = [], None
    for k in range(N):
        img, truth = render_dot_grid(origin=origin(k), polarity="bright", seed=1, stray_dots=STRAYS,
                                     background_shift=background_shift(k))
        frames.append(img)
        first_truth = truth if first_truth is None else first_truth
    _write_log(path, frames)
    return path, first_truth


def test_init_proposes_the_plate_that_comes_to_the_centre_not_the_dots_of_the_background(tmp_path):
    # frame 0: the plate is up left, nine background dots (as many as make a dots target) sit at
    # the image centre; over the log the plate comes to the centre and the background leaves
    log, first_truth = _moving_plate(tmp_path / "plate.mcap",
                                     lambda k: (40.3 + 110 * k / (N - 1), 30.6 + 80 * k / (N - 1)),
                                     lambda k: (-9.0 * k, 5.0 * k))
    res = init_config(log, tmp_path / "uvs.yaml")
    target = yaml.safe_load(res.target.read_text())
    assert target["kind"] == "dots" and target["polarity"] == "bright"
    xy = np.array(list(target["points"].values()), float)
    assert len(xy) == len(first_truth)
    assert np.all(np.linalg.norm(xy[:, None] - first_truth[None], axis=2).min(axis=1) < 0.05)
    why = dict(res.guesses)
    text = next(w for g, w in res.guesses if g.startswith("target:"))
    assert "not the background" in text and "dots" in text, why
    assert "coplanar_points" in res.missing
    # a flat plate: its dots move by one homography, which init says (they cannot make R̄)
    assert "look like one plane" in text and "second face" in res.missing
    # ... and where to get them: dots added by hand, or a frame where a second face shows
    assert f"uvs annotate {log} --kind dots --frame last" in res.missing, res.missing
    assert "# Note: over" in res.target.read_text() and "look like one plane" in res.target.read_text()


def test_init_proposes_the_faces_of_a_box_with_no_dots(tmp_path):
    from uvs_cli.sim.render_box import face_corners_px, render_box, turn_poses
    from uvs_cli.sim.render_dots import shaded_box

    box = shaded_box()
    A = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
    poses = turn_poses(6, start_deg=40, end_deg=50, box=box)
    frames = [render_box(box, A, R, t, (640, 480), 1.0, np.random.default_rng(k)) for k, (R, t) in enumerate(poses)]
    log = tmp_path / "box.mcap"
    _write_log(log, frames)
    res = init_config(log, tmp_path / "uvs.yaml")
    target = yaml.safe_load(res.target.read_text().replace("size: [W, H]", "size: [0.2, 0.2]"))
    assert target["kind"] == "faces" and len(target["faces"]) >= 2
    truths = [face_corners_px(box, f, A, *poses[0]) for f in ("top", "front", "right")]
    for face in target["faces"]:
        q = np.array(face["corners"], float)
        assert min(np.abs(np.roll(T[::s], k, axis=0) - q).max()
                   for T in truths for k in range(4) for s in (1, -1)) < 2.0
    assert "size" in res.missing
    assert any("faces" in w and "not the background" in w for _, w in res.guesses)


def _plate_with_strays(tmp_path):
    """A log of 6 frames: a plate of dots moving a little, the background's dots (STRAYS) at
    the image centre."""
    frames = [render_dot_grid(origin=(40.3 + 5 * k, 30.6 + 4 * k), polarity="bright", seed=1,
                              stray_dots=STRAYS, background_shift=(-2.0 * k, 1.0 * k))[0] for k in range(6)]
    log = tmp_path / "plate.mcap"
    _write_log(log, frames)
    return log


def test_init_keeps_to_the_roi(tmp_path):
    # the region holds the background's dots at the image centre: init proposes those, as told
    log = _plate_with_strays(tmp_path)
    res = init_config(log, tmp_path / "uvs.yaml", roi="180,130,90,90")
    target = yaml.safe_load(res.target.read_text())
    xy = np.array(list(target["points"].values()), float)
    assert target["kind"] == "dots" and len(xy) == len(STRAYS)
    # these dots lie over the clutter's edges, not on a plain ground: a tenth of a pixel off
    assert np.all(np.linalg.norm(xy[:, None] - np.array(STRAYS)[None], axis=2).min(axis=1) < 0.2)


def test_with_a_roi_init_says_it_looked_around_the_boxs_centre(tmp_path):
    log = _plate_with_strays(tmp_path)
    with_roi = init_config(log, tmp_path / "roi.yaml", roi="180,130,90,90")
    without = init_config(log, tmp_path / "whole.yaml")
    said = [next(w for g, w in r.guesses if g.startswith("target:")) for r in (with_roi, without)]
    assert "the centre of the box given" in said[0] and "image centre" not in said[0], said[0]
    assert "the image centre" in said[1] and "box given" not in said[1], said[1]


def test_a_points_template_says_how_many_of_its_points_did_not_refine():
    from uvs_cli.init_config import _unrefined

    assert _unrefined(0, 40) == ""
    words = _unrefined(32, 40)
    assert "32 of the 40 (marked !)" in words and "the 8 unmarked ones" in words


def test_before_a_still_camera_init_proposes_what_moved(tmp_path):
    """A fixed camera and a plate moved in front of it (ViSP's mire-2): the background, its nine
    dots at the image centre among it, never moves, so it stays nearest the centre; the object is
    what moved, and init proposes the plate's dots and says why."""
    log, first_truth = _moving_plate(tmp_path / "still.mcap", lambda k: (40.3 + 6 * k, 30.6 + 3 * k),
                                     lambda k: (0.0, 0.0))
    res = init_config(log, tmp_path / "uvs.yaml")
    target = yaml.safe_load(res.target.read_text())
    assert target["kind"] == "dots"
    xy = np.array(list(target["points"].values()), float)
    assert len(xy) == len(first_truth)
    assert np.all(np.linalg.norm(xy[:, None] - first_truth[None], axis=2).min(axis=1) < 0.05)
    text = next(w for g, w in res.guesses if g.startswith("target:"))
    assert "the camera stood still" in text and "the object is what moved" in text, text
