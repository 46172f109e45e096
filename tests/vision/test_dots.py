"""Dots (vision.dots): sub-pixel centroids of rendered dots against their true centres, and the
polarity, size and shape checks."""

import cv2
import numpy as np
import pytest

from uvs_cli.vision.dots import DotTracker, find_dot

SS = 8                       # supersampling of the renderer


def render_dots(centres, axes, angles, size=(320, 240), dark=40, light=210, noise=1.0, seed=0):
    """Grey image of filled ellipses (anti-aliased, drawn on an SS× canvas to 1/256 canvas pixel
    and area-averaged down, as sim.render does): true centres ``centres`` (n,2) image px, semi-
    axes ``axes`` (n,2) px, rotations ``angles`` (deg). An ellipse's centroid is its centre, and
    the affine image of a disc is an ellipse, so the truth is exact."""
    w, h = size
    canvas = np.full((h * SS, w * SS), light, np.uint8)
    for (u, v), (a, b), ang in zip(centres, axes, angles):
        c = (int(round((SS * u + (SS - 1) / 2) * 256)), int(round((SS * v + (SS - 1) / 2) * 256)))
        ax = (int(round(SS * a * 256)), int(round(SS * b * 256)))
        cv2.ellipse(canvas, c, ax, float(ang), 0, 360, dark, -1, cv2.LINE_AA, 8)
    img = cv2.resize(canvas, size, interpolation=cv2.INTER_AREA).astype(np.float64)
    img += np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _grid(seed=0):
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(6) * 45.0 + 45, np.arange(4) * 45.0 + 50)
    centres = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-0.5, 0.5, (24, 2))
    r = rng.uniform(4.0, 9.0, 24)
    axes = np.column_stack([r, r * rng.uniform(0.6, 1.0, 24)])      # discs seen obliquely
    angles = rng.uniform(0, 180, 24)
    return centres, axes, angles


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dot_grid_centroids_within_five_hundredths_of_a_pixel(seed):
    centres, axes, angles = _grid(seed)
    img = render_dots(centres, axes, angles, seed=seed)
    guesses = centres + np.random.default_rng(seed + 10).uniform(-3, 3, centres.shape)   # clicks
    err = []
    for c, g in zip(centres, guesses):
        r = find_dot(img, g, "dark", (10.0, 400.0))
        assert r.dot is not None, r.reason
        err.append(np.linalg.norm(r.dot.xy - c))
    assert max(err) <= 0.05, max(err)


def test_the_rim_matters(monkeypatch):
    """Without the anti-aliased rim (the moments over the thresholded component only) the same
    dots are off by up to ~0.1 px: the bound above is not met by accident."""
    import uvs_cli.vision.dots as dots
    centres, axes, angles = _grid(0)
    img = render_dots(centres, axes, angles, seed=0)
    monkeypatch.setattr(dots, "GROW_PX", 0)
    err = [np.linalg.norm(find_dot(img, c, "dark", (10.0, 400.0)).dot.xy - c) for c in centres]
    assert max(err) > 0.05


def test_bright_dots_and_polarity():
    centres, axes, angles = _grid(3)
    img = 255 - render_dots(centres, axes, angles, seed=3)
    r = find_dot(img, centres[0] + 1.0, "bright", (10.0, 400.0))
    assert r.dot is not None and np.linalg.norm(r.dot.xy - centres[0]) <= 0.05
    assert find_dot(img, centres[0], "dark", (10.0, 400.0)).reason == "polarity"


def test_size_shape_border_and_contrast_are_refused():
    img = render_dots([[60.0, 60.0], [160.0, 60.0]], [[6.0, 6.0], [12.0, 1.5]], [0.0, 30.0])
    assert find_dot(img, (60, 60), "dark", (200.0, 2000.0)).reason == "size"          # too small
    assert find_dot(img, (160, 60), "dark", (10.0, 400.0)).reason == "shape"          # a bar
    assert find_dot(img, (60, 60), "dark", (10.0, 400.0), half=5).reason == "border"  # cut off
    assert find_dot(img, (250, 180), "dark", (10.0, 400.0)).reason == "no_contrast"   # nothing
    assert find_dot(img, (1, 3), "dark").reason == "out_of_image"
    cut = render_dots([[3.0, 60.0]], [[6.0, 6.0]], [0.0])
    assert find_dot(cut, (5, 60), "dark", (10.0, 400.0)).reason == "border"           # cut by the edge


def test_tracker_follows_moving_dots_and_takes_back_an_occluded_one():
    centres, axes, angles = _grid(4)
    tr = DotTracker(centres + 1.5, "dark", (10.0, 400.0))
    for k in range(6):
        shift = np.array([2.0 * k, 1.3 * k])
        img = render_dots(centres + shift, axes, angles, seed=20 + k)
        if k == 3:                                     # dot 5 hidden under a patch for a frame
            u, v = (centres[5] + shift).astype(int)
            img[v - 12:v + 13, u - 12:u + 13] = 210
        xy, why = tr.update(img)
        if k == 3:
            assert why[5] and np.isnan(xy[5]).all()
            ok = [i for i in range(len(centres)) if i != 5]
        else:
            assert not any(why), why
            ok = list(range(len(centres)))
        assert np.abs(xy[ok] - (centres + shift)[ok]).max() <= 0.06


def test_dots_of_a_plane_found_through_its_homography():
    """A plate of dots seen through an affine map (whose image of a disc's centre is the
    centroid of its image, so the truth is exact): every dot found where H puts it, to 0.05 px,
    from a H that is itself 1.5 px off; a dot the plate lacks is not made up."""
    from uvs_cli.vision.dots import find_dots_through
    M = np.array([[900.0, 250.0, 70.0], [-120.0, 700.0, 40.0], [0.0, 0.0, 1.0]])   # metres -> px
    gx, gy = np.meshgrid(np.arange(5) * 0.04 + 0.02, np.arange(4) * 0.04 + 0.02)
    xy_m = np.column_stack([gx.ravel(), gy.ravel()])
    r_m = 0.006
    centres = xy_m @ M[:2, :2].T + M[:2, 2]
    # each disc's image: the ellipse M maps it to (semi-axes and angle from M's 2x2 part)
    U, sv, _ = np.linalg.svd(M[:2, :2])
    angle = np.degrees(np.arctan2(U[1, 0], U[0, 0]))
    img = render_dots(centres, np.tile(sv * r_m, (len(centres), 1)), np.full(len(centres), angle), seed=7)
    H_off = M.copy()
    H_off[:2, 2] += [1.5, -1.0]
    found = find_dots_through(img, H_off, np.vstack([xy_m, [[0.22, 0.06]]]), r_m)
    assert all(r.dot is not None for r in found[:-1]), [r.reason for r in found]
    assert max(np.linalg.norm(r.dot.xy - c) for r, c in zip(found, centres)) <= 0.05
    assert found[-1].dot is None and found[-1].reason == "no_contrast"


def test_a_small_dot_on_a_small_dark_patch_is_found_in_the_first_frame():
    # a bright dot on a dark patch hardly wider than it, in a bright surround: the window sized
    # for the largest dot sees mostly the surround, whose level is then taken for the background
    import cv2

    from uvs_cli.vision.dots import DotTracker

    s = 8
    canvas = np.full((120 * s, 120 * s), 220, np.uint8)
    cv2.rectangle(canvas, (39 * s, 39 * s), (82 * s, 82 * s), 20, -1)
    u, v = 60.3, 59.8
    cv2.circle(canvas, (int(round((u * s + (s - 1) / 2) * 16)), int(round((v * s + (s - 1) / 2) * 16))),
               int(3.0 * s * 16), 240, -1, cv2.LINE_AA, shift=4)
    img = cv2.resize(canvas, (120, 120), interpolation=cv2.INTER_AREA)
    out, why = DotTracker(np.array([[60.0, 60.0]]), "bright").update(img)
    assert why == [""] and np.hypot(out[0, 0] - u, out[0, 1] - v) < 0.05


def test_a_large_dot_beside_small_ones_is_found_and_followed():
    """A plate's large centre disc (28 px radius, 2460 px², as ViSP's mire-2 shows one close up)
    among four small ones: the tracker finds all five in the first frame, each within 0.05 px,
    and follows them as they move; the small ones keep their small first windows."""
    centres = np.array([[80.0, 60.0], [240.0, 60.0], [240.0, 180.0], [80.0, 180.0], [160.2, 120.4]])
    axes = np.array([[6.0, 6.0]] * 4 + [[28.0, 28.0]])
    tr = DotTracker(centres + 1.5, "dark")
    for k, shift in enumerate(([0.0, 0.0], [2.0, 1.0], [4.5, 2.0])):
        truth = centres + np.array(shift)
        out, why = tr.update(render_dots(truth, axes, [0.0] * 5, seed=k))
        assert why == [""] * 5, why
        assert np.abs(out - truth).max() < 0.05, np.abs(out - truth).max()
    assert tr.areas[4] > 2000.0 > 200.0 > tr.areas[:4].max()


def test_a_click_inside_a_large_dot_finds_its_centre():
    """`uvs annotate --kind dots --points`: a click 15 px off the centre of a disc of 28 px
    radius, larger than the proposer's dots, moves to its centroid; a click on no dot stays
    where it was, with the reason."""
    from uvs_cli.vision.annotate_kinds import refine_dot_clicks
    img = render_dots([[160.2, 120.4], [60.0, 60.0]], [[28.0, 28.0], [6.0, 6.0]], [0.0, 0.0])
    xy, ok, why = refine_dot_clicks(img, np.array([[172.0, 130.0], [61.0, 59.0], [270.0, 200.0]]), "dark")
    assert list(ok) == [True, True, False] and why[2].startswith("none within")
    assert np.abs(xy[0] - [160.2, 120.4]).max() < 0.05 and np.abs(xy[1] - [60.0, 60.0]).max() < 0.05
