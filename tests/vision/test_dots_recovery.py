"""Lost dots taken back (vision.dots.DotTracker), and dots seen at a steep slant: rendered dots
(tests/vision/test_dots.py's renderer: exact centres) with a blob beside a lost dot, where a
tracker that takes the nearest blob would take the wrong one."""

import numpy as np
import pytest

from test_dots import render_dots
from uvs_cli.vision.dots import RECOVER_FRAMES, DotTracker, find_dot

GRID = np.array([[x, y] for y in (60.0, 100.0) for x in (60.0, 100.0, 140.0, 180.0)])
AXES = np.full((len(GRID), 2), 5.0)


def _frame(k, hide=(), extra=(), seed=0):
    """Frame k: the grid moved by (1.5k, 0.8k); dots ``hide`` not drawn; ``extra`` blobs (the
    grid's own size) drawn at the given offsets from where dots would be."""
    shift = np.array([1.5 * k, 0.8 * k])
    c = [p + shift for i, p in enumerate(GRID) if i not in hide] + [GRID[i] + shift + off for i, off in extra]
    img = render_dots(np.array(c), np.full((len(c), 2), 5.0), np.zeros(len(c)), seed=seed + k)
    return img, GRID + shift


def test_an_occluded_dot_is_not_taken_back_on_a_blob_beside_it():
    """Dot 1 is hidden for a frame while a blob of its size shows 21 px from it (past the
    tracking window, half-way to its neighbour): the blob is not the dot, and the dot comes
    back the frame after."""
    tr = DotTracker(GRID + 1.0, "dark", (10.0, 400.0))
    for k in range(5):
        img, true = _frame(k, hide=(1,) if k == 2 else (), extra=((1, (0.0, 21.0)),) if k == 2 else ())
        xy, why = tr.update(img)
        if k == 2:
            assert why[1] and np.isnan(xy[1]).all(), xy[1]
        else:
            assert not any(why), (k, why)
            assert np.abs(xy - true).max() <= 0.06


def test_a_dot_lost_for_long_stays_lost():
    """Dot 1 hidden for RECOVER_FRAMES + 1 frames, then back: it is not looked for any more (a
    blob near where it is expected then would be a guess's), the others go on."""
    tr = DotTracker(GRID + 1.0, "dark", (10.0, 400.0))
    hidden = range(1, RECOVER_FRAMES + 2)
    for k in range(RECOVER_FRAMES + 5):
        img, true = _frame(k, hide=(1,) if k in hidden else ())
        xy, why = tr.update(img)
        others = [i for i in range(len(GRID)) if i != 1]
        assert np.abs(xy[others] - true[others]).max() <= 0.06
        assert (bool(why[1]) if k >= 1 else not why[1]), (k, why[1])


def test_a_dot_hidden_for_a_frame_or_two_is_taken_back_where_it_moved():
    """Hidden while the grid moves on: it is looked for where the dots around it moved it."""
    tr = DotTracker(GRID + 1.0, "dark", (10.0, 400.0))
    for k in range(6):
        img, true = _frame(k, hide=(5,) if k in range(1, 1 + RECOVER_FRAMES) else ())
        xy, why = tr.update(img)
        if k > RECOVER_FRAMES:
            assert not why[5] and np.linalg.norm(xy[5] - true[5]) <= 0.06


@pytest.mark.parametrize("ratio", [0.22, 0.3])
def test_a_disc_at_a_steep_slant_is_a_dot(ratio):
    """Ellipses with minor/major 0.22 (a disc at 77° slant) are found at their centres; a bar
    (0.1) is still not a dot."""
    rng = np.random.default_rng(int(ratio * 100))
    for s in range(10):
        c = np.array([60.0, 60.0]) + rng.uniform(-0.5, 0.5, 2)
        a = rng.uniform(4.5, 6.0)
        img = render_dots([c], [[a, a * ratio]], [rng.uniform(-20, 20)], size=(120, 120), seed=s)
        r = find_dot(img, c + rng.uniform(-1, 1, 2), "dark", (3.0, 200.0))
        assert r.dot is not None, r.reason
        assert np.linalg.norm(r.dot.xy - c) <= 0.05
    bar = render_dots([[60.0, 60.0]], [[10.0, 1.0]], [10.0], size=(120, 120))
    assert find_dot(bar, (60, 60), "dark", (3.0, 200.0)).reason == "shape"
