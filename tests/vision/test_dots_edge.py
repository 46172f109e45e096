"""A bright dot near the corner of its dark face, the face on a bright background (a corner dot
of a white-dotted black cube on a poster): the dot's ground is the face, though most of the
search window's edge lies on the background (vision.dots.find_dot's background level)."""

import cv2
import numpy as np
import pytest

import uvs_cli.vision.dots as dots
from uvs_cli.vision.dots import DotTracker, find_dot

SS = 8


def render(centre, radius, gap, size=(120, 90), ground=35, dot=215, background=225, noise=1.0, seed=0):
    """A dark face (below and left of a corner ``gap`` px beyond the disc's rim, up and right)
    on a bright background, with one bright disc of ``radius`` at ``centre``; anti-aliased by
    SS× supersampling (the disc's centroid is its centre)."""
    w, h = size
    canvas = np.full((h * SS, w * SS), background, np.uint8)
    top, right = centre[1] - radius - gap, centre[0] + radius + gap
    canvas[int(round(top * SS)):, :int(round(right * SS))] = ground
    c = (int(round((SS * centre[0] + (SS - 1) / 2) * 256)), int(round((SS * centre[1] + (SS - 1) / 2) * 256)))
    cv2.circle(canvas, c, int(round(SS * radius * 256)), dot, -1, cv2.LINE_AA, 8)
    img = cv2.resize(canvas, size, interpolation=cv2.INTER_AREA).astype(np.float64)
    img += np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("gap", [3.0, 4.0, 6.0])      # px between the dot's rim and the face's edges
@pytest.mark.parametrize("seed", [0, 1])
def test_a_dot_near_its_faces_edge_is_found_at_its_centre(gap, seed):
    r = 3.8
    centre = np.array([60.3, 40.6])
    img = render(centre, r, gap, seed=seed)
    a = np.pi * r * r
    got = find_dot(img, centre + (0.8, -0.6), "bright", (a / 1.6, a * 1.6))   # as the tracker looks
    assert got.dot is not None, got.reason
    assert np.linalg.norm(got.dot.xy - centre) <= 0.05
    assert abs(got.dot.area / a - 1.0) < 0.15


@pytest.mark.parametrize("gap", [0.5, 1.0, 1.5, 2.0, 2.5])
def test_a_dot_nearer_its_faces_edge_is_at_its_centre_or_not_found(gap):
    """Closer still, the rings reach the background: then the dot is refused, never placed
    elsewhere (the grey-level area would disagree with the component's)."""
    r = 3.8
    centre = np.array([60.3, 40.6])
    a = np.pi * r * r
    got = find_dot(render(centre, r, gap), centre + (0.8, -0.6), "bright", (a / 1.6, a * 1.6))
    assert got.dot is None or np.linalg.norm(got.dot.xy - centre) <= 0.05, (got.reason, got.dot)


def test_the_window_edge_alone_is_not_the_dots_ground(monkeypatch):
    """With the window's outer ring as the only background level, the same dot is lost (its
    contrast to a background as bright as itself is nil): the test above is not met by chance."""
    monkeypatch.setattr(dots, "_inner_ground", lambda *a: np.inf)
    r = 3.8
    centre = np.array([60.3, 40.6])
    img = render(centre, r, 3.5)
    a = np.pi * r * r
    assert find_dot(img, centre, "bright", (a / 1.6, a * 1.6)).dot is None


def test_tracker_keeps_a_dot_moving_towards_its_faces_edge():
    r = 3.8
    tr = DotTracker(np.array([[60.0, 52.0]]), "bright")
    for k in range(10):
        centre = np.array([60.0 + 0.3 * k, 52.0 - 1.2 * k])
        xy, why = tr.update(render(centre, r, 12.0 - 1.0 * k, seed=k))      # the gap closes to 3 px
        assert not why[0], (k, why)
        assert np.linalg.norm(xy[0] - centre) <= 0.06
