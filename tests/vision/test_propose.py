"""The dots and faces proposers of `uvs annotate --kind dots|faces` against rendered scenes whose
answers are known: a plate of dots (sim.render_dots) and the shaded cube (sim.render_box)."""

from __future__ import annotations

import numpy as np
import pytest

from uvs_cli.sim.render_box import face_corners_px, render_box, turn_poses
from uvs_cli.sim.render_dots import render_dot_grid, shaded_box
from uvs_cli.vision.annotate import Roi
from uvs_cli.vision.annotate_kinds import choose_dots, choose_faces, roi_centre

A = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
STRAYS = [(30.2, 40.7), (350.5, 260.1), (60.4, 250.8)]


@pytest.mark.parametrize("polarity", ["bright", "dark"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_dot_of_the_plate_is_proposed_within_005_px_and_no_stray(polarity, seed):
    img, truth = render_dot_grid(polarity=polarity, seed=seed, stray_dots=STRAYS)
    whole = Roi(0, 0, img.shape[1], img.shape[0])
    xy, found = choose_dots(img, whole, roi_centre(whole), None, len(truth))
    assert found == polarity
    err = np.linalg.norm(xy[:, None] - truth[None], axis=2)
    assert len(xy) == len(truth)
    assert np.all(err.min(axis=1) < 0.05), err.min(axis=1)
    assert sorted(err.argmin(axis=1)) == list(range(len(truth)))   # each true dot once
    # reading order: rows top to bottom, left to right, as the true centres are listed
    assert list(err.argmin(axis=1)) == list(range(len(truth)))


def test_dots_are_proposed_only_inside_the_roi():
    img, truth = render_dot_grid(polarity="bright", seed=3, stray_dots=STRAYS)
    roi = Roi(140, 100, 60, 70)      # the plate's two left columns and three rows... partly
    inside = ((truth[:, 0] >= roi.x) & (truth[:, 0] < roi.x + roi.w)
              & (truth[:, 1] >= roi.y) & (truth[:, 1] < roi.y + roi.h))
    xy, _ = choose_dots(img, roi, roi_centre(roi), "bright", 40)
    assert len(xy) == int(inside.sum()) > 0
    assert np.all(np.linalg.norm(xy[:, None] - truth[inside][None], axis=2).min(axis=1) < 0.05)


def test_the_plate_wins_over_stray_dots_when_fewer_are_asked_for():
    img, truth = render_dot_grid(polarity="dark", seed=4, stray_dots=STRAYS)
    whole = Roi(0, 0, img.shape[1], img.shape[0])
    xy, _ = choose_dots(img, whole, truth.mean(axis=0), "dark", 6)
    assert len(xy) == 6 and np.all(np.linalg.norm(xy[:, None] - truth[None], axis=2).min(axis=1) < 0.05)


@pytest.mark.parametrize("view", [1, 2, 3])
def test_the_cube_faces_are_proposed_within_a_pixel_of_their_true_corners(view):
    box = shaded_box()
    R, t = turn_poses(5, box=box)[view]
    img = render_box(box, A, R, t, (640, 480), 1.0, np.random.default_rng(view))
    whole = Roi(0, 0, 640, 480)
    quads = choose_faces(img, whole, roi_centre(whole), 3)
    truths = {f: face_corners_px(box, f, A, R, t) for f in ("top", "front", "right")}
    matched = set()
    for q in quads:
        # the same four corners, whatever the face's first corner and direction
        errs = {f: min(np.abs(np.roll(T[::s], k, axis=0) - q).max() for k in range(4) for s in (1, -1))
                for f, T in truths.items()}
        best = min(errs, key=errs.get)
        assert errs[best] < 2.0, (best, errs, q)
        matched.add(best)
    assert len(matched) == len(quads) >= 2


def test_a_poster_at_the_side_loses_to_the_object_at_the_centre():
    import cv2

    box = shaded_box()
    R, t = turn_poses(5, box=box)[2]
    img = render_box(box, A, R, t, (640, 480), 1.0, np.random.default_rng(0))
    cv2.rectangle(img, (20, 20), (230, 170), 230, -1)        # a large light poster, top left
    cv2.rectangle(img, (40, 40), (200, 140), 40, -1)
    whole = Roi(0, 0, 640, 480)
    quads = choose_faces(img, whole, roi_centre(whole), 2)
    assert len(quads) == 2
    for q in quads:
        assert q[:, 0].min() > 200 and q[:, 1].min() > 100, q


def _two_prints_on_one_board(seed: int = 3) -> tuple[np.ndarray, list[np.ndarray]]:
    """Two textured rectangles printed on one flat board that fills the image, seen at a slant:
    the image and the two prints' true corners."""
    import cv2

    rng = np.random.default_rng(seed)
    plane = np.full((600, 800), 150, np.uint8)
    rects = ((80, 120, 340, 460), (450, 100, 720, 420))
    for x0, y0, x1, y1 in rects:
        tex = cv2.resize(rng.uniform(20, 90, (12, 12)).astype(np.float32), (x1 - x0, y1 - y0),
                         interpolation=cv2.INTER_CUBIC)
        plane[y0:y1, x0:x1] = np.clip(tex, 0, 255).astype(np.uint8)
    H = cv2.getPerspectiveTransform(np.float32([[0, 0], [800, 0], [800, 600], [0, 600]]),
                                    np.float32([[-60, -50], [700, 10], [680, 470], [-80, 540]]))
    img = cv2.warpPerspective(plane, H, (640, 480), flags=cv2.INTER_LINEAR)
    truth = []
    for x0, y0, x1, y1 in rects:
        c = np.array([[x0 - 0.5, y0 - 0.5, 1], [x1 - 0.5, y0 - 0.5, 1], [x1 - 0.5, y1 - 0.5, 1], [x0 - 0.5, y1 - 0.5, 1]]) @ H.T
        truth.append(c[:, :2] / c[:, 2:])
    return img, truth


def test_two_prints_on_one_flat_board_are_not_proposed_as_two_faces():
    """Faces of one plane give vanishing directions all in that plane, from which no R̄ follows:
    of two prints on one board, one is proposed (the replay would have refused every frame of
    the pair), and it is one of the prints."""
    img, truth = _two_prints_on_one_board()
    whole = Roi(0, 0, img.shape[1], img.shape[0])
    faces = choose_faces(img, whole, roi_centre(whole), 3)
    assert len(faces) == 1
    assert min(np.abs(faces[0] - t).max() for t in truth) < 2.0


def test_faces_on_two_planes_are_still_proposed_together():
    """The same test passes two faces of the shaded cube (on two planes), in every view of the turn."""
    from uvs_cli.vision.propose_faces import off_their_plane
    from uvs_cli.sim.render_box import Box, noise_textures

    box = Box(textures=noise_textures())
    for R, t in turn_poses(7, 15.0, 75.0, box=box):
        top, front, right = (face_corners_px(box, f, A, R, t) for f in ("top", "front", "right"))
        assert off_their_plane(front, [top]) and off_their_plane(right, [top, front])
        assert not off_their_plane(top + np.array([40.0, 0.0]), [top])     # a copy on its plane


def test_the_dots_nearest_the_centre_win_over_the_size_most_dots_have():
    """A cube seen obliquely: the face looked at (12 large dots, at the centre) beside a
    foreshortened face with more, smaller dots (20, off-centre). The face at the centre is
    proposed, not the size of the majority."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_dots import render_dots

    big = [(130.0 + 30 * i, 80.0 + 30 * j) for j in range(3) for i in range(4)]
    small = [(40.0 + 14 * i, 185.0 + 11 * j) for j in range(4) for i in range(5)]
    centres = np.array(big + small)
    axes = np.array([[7.0, 7.0]] * len(big) + [[3.0, 1.6]] * len(small))
    img = render_dots(centres, axes, np.zeros(len(centres)), size=(320, 240), dark=230, light=25)
    whole = Roi(0, 0, 320, 240)
    xy, _ = choose_dots(img, whole, np.array([175.0, 110.0]), "bright", 40)
    err = np.linalg.norm(xy[:, None] - np.array(big)[None], axis=2).min(axis=1)
    assert len(xy) == len(big) and np.all(err < 0.1), (len(xy), err)


def test_a_region_keeps_every_dot_in_it_even_one_a_background_blob_is_nearer_to():
    """Four dots far apart on a plate, two blobs of the same size just beside one of them (ViSP
    mire-2's plate at the edge of a poster). Inside a drawn --roi every one of them is proposed
    (the user removes what is not the target); over the whole frame the dots linked to the one
    nearest the centre are, which here leaves the far ones out, as before."""
    img, truth = render_dot_grid(rows=2, cols=2, origin=(110.0, 80.0), step=(130.0, 120.0), radius=6.0,
                                 polarity="bright", seed=5, clutter=False,
                                 stray_dots=[(283.0, 62.0), (288.0, 118.0)])
    blobs = np.array([[283.0, 62.0], [288.0, 118.0]])
    roi = Roi(60, 40, 260, 200)
    xy, _ = choose_dots(img, roi, np.array([215.0, 110.0]), "bright", 40, linked=False)
    want = np.vstack([truth, blobs])
    err = np.linalg.norm(xy[:, None] - want[None], axis=2)
    assert len(xy) == 6 and sorted(err.argmin(axis=1)) == list(range(6)) and np.all(err.min(axis=1) < 0.1)
    linked, _ = choose_dots(img, roi, np.array([215.0, 110.0]), "bright", 40)
    assert len(linked) < 6        # the chain rule alone would have lost dots of the plate


def test_annotate_with_a_roi_proposes_the_plate_dots_a_chain_would_lose(tmp_path):
    """The same scene through `uvs annotate --kind dots --roi` (a log of one frame)."""
    import yaml

    from uvs_cli.vision.annotate_kinds import annotate_dots

    img, truth = render_dot_grid(rows=2, cols=2, origin=(110.0, 80.0), step=(130.0, 120.0), radius=6.0,
                                 polarity="bright", seed=5, clutter=False,
                                 stray_dots=[(283.0, 62.0), (288.0, 118.0)])
    annotate_dots(img, tmp_path / "t.yaml", frame_seconds=0.0, frame_label="first", roi="60,40,260,200",
                  polarity="bright", centre=np.array([215.0, 110.0]))
    pts = np.array(list(yaml.safe_load((tmp_path / "t.yaml").read_text())["points"].values()), float)
    assert np.all(np.linalg.norm(truth[:, None] - pts[None], axis=2).min(axis=1) < 0.1)


def test_the_polarity_is_the_one_that_gives_the_target_more_dots():
    """A plate of four bright dots amid pairs of small dark blobs scattered over the background
    (ViSP mire-2's plate before a poster): the dark blobs are more numerous and of one size, but
    linked they give two dots, the plate four. Without --polarity the bright plate is chosen."""
    import cv2

    from uvs_cli.vision.annotate_kinds import region_mask
    from uvs_cli.vision.propose_dots import find_all_dots

    img, truth = render_dot_grid(size=(640, 480), rows=2, cols=2, origin=(250.0, 180.0), step=(120.0, 110.0),
                                 radius=6.0, polarity="bright", seed=6, clutter=False)
    img = img.copy()
    for u, v in [(40, 40), (600, 40), (40, 440), (600, 440)]:
        for du in (0, 16):
            cv2.circle(img, (u + du, v), 6, 20, -1, cv2.LINE_AA)
    whole = Roi(0, 0, 640, 480)
    mask = region_mask((640, 480), whole)
    assert find_all_dots(img, "dark", mask).n_consistent > find_all_dots(img, "bright", mask).n_consistent
    xy, found = choose_dots(img, whole, roi_centre(whole), None, 40)
    assert found == "bright" and len(xy) == 4
    assert np.all(np.linalg.norm(xy[:, None] - truth[None], axis=2).min(axis=1) < 0.1)


def test_a_roi_past_the_image_edge_is_clipped_to_it_and_one_outside_is_refused():
    from uvs_cli.errors import UvsError
    from uvs_cli.vision.annotate import parse_roi

    assert parse_roi("600,400,100,200", (640, 480)) == Roi(600, 400, 40, 80)
    assert parse_roi("-20,-5,50,30", (640, 480)) == Roi(0, 0, 30, 25)
    assert parse_roi("0,0,640,480", (640, 480)) == Roi(0, 0, 640, 480)
    for bad in ("700,10,50,50", "10,10,0,50", "-60,10,50,50"):
        with pytest.raises(UvsError, match="is not a region inside the 640x480 image"):
            parse_roi(bad, (640, 480))


def test_a_tag_boards_white_cells_are_no_dots():
    """Twelve AprilTags (ViSP's rbt board): their isolated white cells are bright blobs of one
    size, proposed as dots unless the markers seen in the frame are left out (uvs init does)."""
    import cv2

    from uvs_cli.vision.annotate import parse_roi
    from uvs_cli.vision.annotate_kinds import choose_dots
    from uvs_cli.vision.rig_guess import read_markers

    tags = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    img = np.full((480, 640), 255, np.uint8)
    for k in range(12):
        y, x = 40 + (k // 4) * 140, 50 + (k % 4) * 140
        img[y:y + 100, x:x + 100] = cv2.aruco.generateImageMarker(tags, k, 100)
    img = cv2.GaussianBlur(img, (3, 3), 0.8)
    roi, centre = parse_roi(None, (640, 480)), np.array([319.5, 239.5])
    cells, _ = choose_dots(img, roi, centre, "bright", 40)
    markers = list(read_markers(img, "DICT_APRILTAG_36h11").corners)
    assert len(markers) == 12 and len(cells) >= 3
    inside = [any(cv2.pointPolygonTest(q.astype(np.float32), (float(u), float(v)), False) >= 0 for q in markers)
              for u, v in cells]
    assert all(inside)                        # every "dot" was a cell of a marker
    for polarity in ("bright", "dark", None):
        assert len(choose_dots(img, roi, centre, polarity, 40, markers=markers)[0]) == 0


def test_a_points_template_leaves_the_markers_cells_out(tmp_path):
    """The same tag board with a plate of corners beside it: a points template proposes the
    tags' cell corners unless the markers seen are left out (uvs init does), then none."""
    import cv2

    from uvs_cli.vision.annotate import annotate
    from uvs_cli.vision.rig_guess import read_markers

    tags = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    img = np.full((480, 640), 255, np.uint8)
    for k in range(8):
        y, x = 40 + (k // 4) * 140, 50 + (k % 4) * 140
        img[y:y + 100, x:x + 100] = cv2.aruco.generateImageMarker(tags, k, 100)
    for i in range(4):                                   # a checker strip below: plain corners
        img[340:400, 60 + 120 * i:120 + 120 * i] = 0
    img = cv2.GaussianBlur(img, (3, 3), 0.8)
    markers = list(read_markers(img, "DICT_APRILTAG_36h11").corners)
    assert len(markers) == 8

    def inside(xy):
        return [any(cv2.pointPolygonTest(q.astype(np.float32), (float(u), float(v)), False) >= 0
                    for q in markers) for u, v in xy]

    def proposed(name, **kw):
        import yaml

        res = annotate(img, tmp_path / f"{name}.yaml", frame_seconds=0.0, frame_label="first", **kw)
        return np.array(list(yaml.safe_load(res.yaml.read_text())["points"].values()), float)

    assert any(inside(proposed("plain")))
    kept = proposed("kept", markers=markers)
    assert len(kept) > 0 and not any(inside(kept))
