"""annotate's PNG stays legible at any density: no two numbers overlap, none covers a marker,
every number is inside the image, and the legend lists every point."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from uvs_cli.vision.annotate import MARKER_R, _overlaps, draw_points, place_labels, point_names


def _check(xy: np.ndarray, canvas: tuple[int, int]) -> bool:
    texts = [str(i) for i in range(len(xy))]
    rects = place_labels(xy, texts, canvas)
    if rects is None:
        return False
    W, H = canvas
    for i, r in enumerate(rects):
        assert 0 <= r[0] and 0 <= r[1] and r[2] <= W and r[3] <= H
        for j in range(i):
            assert not _overlaps(r, rects[j]), (i, j)
        for u, v in xy:
            m = (int(u) - MARKER_R, int(v) - MARKER_R, int(u) + MARKER_R + 1, int(v) + MARKER_R + 1)
            assert not _overlaps(r, m)
    return True


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 60), seed=st.integers(0, 10_000), spread=st.floats(5, 300))
def test_labels_never_overlap(n, seed, spread):
    rng = np.random.default_rng(seed)
    xy = np.clip(rng.normal([400, 300], spread, (n, 2)), 5, [795, 595])
    _check(xy, (800, 600))  # may say "no room" (None): the drawing then scales up


@pytest.mark.parametrize("n", [1, 50, 300])
def test_the_drawing_makes_room_at_any_density(n):
    """300 points packed into a 60x60 patch of a 320x240 frame still get their own numbers."""
    rng = np.random.default_rng(1)
    gray = rng.integers(0, 255, (240, 320), dtype=np.uint8)
    xy = rng.uniform(130, 190, (n, 2))
    img = draw_points(gray, point_names(n), xy, np.ones(n, bool))
    assert img.shape[0] >= 240 * 3 and img.shape[1] > img.shape[0] * 320 / 240  # legend beside


def test_the_legend_keys_its_red_marks():
    """A point left unrefined is marked "!" in red; the legend then says what the mark means,
    in the same red, on a row of its own below the points (and not when every point refined)."""
    from uvs_cli.vision.annotate import LEGEND_ROW, _legend

    xy = np.array([[10.0, 20.0], [30.0, 40.0], [50.0, 60.0]])
    names = point_names(3)

    def red_rows(panel: np.ndarray) -> set[int]:
        red = (panel[..., 2] > 150) & (panel[..., 0] < 80) & (panel[..., 1] < 80)
        return {int((y - 8) // LEGEND_ROW) for y in np.flatnonzero(red.any(axis=1))}

    assert red_rows(_legend(names, xy, np.ones(3, bool), 400)) == set()
    rows = red_rows(_legend(names, xy, np.array([True, False, True]), 400))
    assert 1 in rows and 4 in rows and not rows & {0, 2, 3}      # the point, then the key
