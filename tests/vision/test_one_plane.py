"""vision.one_plane tells dots on one plane (they move by one homography) from dots on two
faces (they move apart by their parallax), on rendered frames with known 3-D dots."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uvs_cli.sim.render import finish_render
from uvs_cli.sim.render_dots import render_dot_grid
from uvs_cli.vision.one_plane import MIN_MOTION_PX, ONE_PLANE_RMS_PX, plane_check

A = np.array([[500.0, 0.0, 192.0], [0.0, 500.0, 144.0], [0.0, 0.0, 1.0]])
S = 8   # supersampling


def _dots_3d(folded: bool) -> np.ndarray:
    """A 3×4 grid of dots at 1 m, and a second 3×3 grid beside it: on the same plane, or on a
    face folded 60° away from the camera (a box's side)."""
    front = [(-0.12 + 0.03 * i, -0.03 + 0.03 * j, 1.0) for j in range(3) for i in range(4)]
    side = []
    for j in range(3):
        for i in range(1, 4):
            d = 0.03 * i
            side.append((0.0 + d * (np.cos(np.pi / 3) if folded else 1.0), -0.03 + 0.03 * j,
                         1.0 + (d * np.sin(np.pi / 3) if folded else 0.0)))
    return np.array(front + side)


def _frame(X: np.ndarray, cam_x: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Bright dots (3 mm radius) on a dark ground, the camera moved by ``cam_x`` m along x."""
    q = (X - [cam_x, 0.0, 0.0]) @ A.T
    uv = q[:, :2] / q[:, 2:3]
    canvas = np.full((288 * S, 384 * S), 20, np.uint8)
    for (u, v), z in zip(uv, X[:, 2]):
        r = 500.0 * 0.004 / z
        c = (int(round((u * S + (S - 1) / 2) * 16)), int(round((v * S + (S - 1) / 2) * 16)))
        cv2.circle(canvas, c, int(round(r * S * 16)), 235, -1, cv2.LINE_AA, shift=4)
    img = finish_render(canvas, S, 1.5, np.random.default_rng(seed), "test")
    return cv2.GaussianBlur(img, (0, 0), 0.7), uv


@pytest.mark.parametrize("folded", [False, True])
def test_dots_on_one_plane_move_by_one_homography_and_two_faces_do_not(folded):
    X = _dots_3d(folded)
    frames = [_frame(X, 0.005 * k, k) for k in range(21)]     # 10 cm sideways, 2.5 px a frame
    grays, uv0 = [f[0] for f in frames], frames[0][1]
    check = plane_check(grays, uv0, "bright")
    assert check.frames >= 10                     # the dots were followed and moved enough
    if folded:
        # the side face's dots move apart from the front's by pixels of parallax
        assert not check.one_plane and check.rms_px > 2 * ONE_PLANE_RMS_PX
        assert check.words(len(uv0)) == ""
    else:
        assert check.one_plane and check.rms_px < ONE_PLANE_RMS_PX / 2
        assert "one plane" in check.words(len(uv0)) and "second face" in check.words(len(uv0))


def test_no_motion_no_verdict():
    """Dots that never move MIN_MOTION_PX tell nothing: no warning."""
    grays, truth = [], None
    for k in range(8):
        img, t = render_dot_grid(origin=(150.3 + 0.5 * k, 110.6), polarity="bright", seed=k)
        grays.append(img)
        truth = t if truth is None else truth
    assert 0.5 * 7 < MIN_MOTION_PX
    check = plane_check(grays, truth, "bright")
    assert check.frames == 0 and not check.one_plane and check.words(len(truth)) == ""


def test_too_few_dots_or_frames():
    img, truth = render_dot_grid(polarity="bright")
    assert not plane_check([img], truth, "bright").one_plane
    assert not plane_check([img, img], truth[:5], "bright").one_plane


def test_dots_lost_in_every_later_frame_are_said_to_tell_nothing():
    """Frames of unrelated poses (a calibration set: the plate jumps between them): the dots are
    followed into none, so whether they lie on one plane is not known, and the words say so and
    that a replay would lose them; a moved but followed grid is no such finding."""
    first, truth = render_dot_grid(origin=(150.3, 110.6), polarity="bright", seed=1)
    jumped = [render_dot_grid(origin=(150.3 + 90 * k, 110.6 + 40 * k), polarity="bright", seed=1 + k)[0]
              for k in (1, 2)]
    check = plane_check([first, *jumped], truth, "bright")
    assert check.lost and check.looked == 2 and check.followed == 0 and not check.one_plane
    words = check.words(len(truth))
    assert "could not be followed into any of the 2 later frames" in words and "not known" in words
    moved = [render_dot_grid(origin=(150.3 + 0.5 * k, 110.6), polarity="bright", seed=k)[0] for k in range(1, 4)]
    still = plane_check([first, *moved], truth, "bright")
    assert not still.lost and still.followed == 3 and still.words(len(truth)) == ""
