"""Two-line families (a box's face diagonals) get the true vanishing point on both code paths:
vanishing.vanishing_point_from_pairs (points targets) and features.fit_family (ChArUco)."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from uvs_cli.vision.detect import BoardCorners
from uvs_cli.vision.features import fit_family
from uvs_cli.vision.target import BoardSpec
from uvs_cli.vision.vanishing import vanishing_point_from_pairs

SPEC = BoardSpec("A", (4, 4), 0.03, 0.022, 0, "DICT_5X5_100")   # 3 corners a row


def _dehom(v):
    return v[:2] / v[2]


def test_two_pairs_crossing_at_50_50_give_50_50_1():
    xy = np.array([[0.0, 0.0], [40.0, 40.0], [0.0, 100.0], [40.0, 60.0]])
    fit = vanishing_point_from_pairs(xy, [(0, 1), (2, 3)])
    assert np.allclose(_dehom(fit.vp), [50.0, 50.0], atol=1e-9)
    assert fit.vp[2] > 0            # pairs run towards (50, 50): the point is ahead, +A d


def test_fit_family_with_two_rows_gives_their_crossing():
    # rows 0 and 1 of the board, two corners each, on lines that meet at (50, 50)
    ids = np.array([0, 1, 3, 4])
    xy = np.array([[0.0, 0.0], [40.0, 40.0], [0.0, 100.0], [40.0, 60.0]])
    fit = fit_family(SPEC, BoardCorners(ids, xy, np.zeros(4, bool)), "rows")
    assert fit is not None
    assert np.allclose(_dehom(fit.vp), [50.0, 50.0], atol=1e-9)
    assert fit.vp[2] > 0


def _pairs_through(p, k, rng, at_infinity):
    """k segments (p0, p1) on lines through p, each running towards p (finite p) or along +p."""
    xy, pairs = [], []
    for j in range(k):
        if at_infinity:
            d = p[:2] / np.linalg.norm(p[:2])
            p0 = rng.uniform(-300, 300, 2)
        else:
            ang = rng.uniform(0, np.pi) + j * np.pi / (k + 1)
            p0 = p[:2] + rng.uniform(150, 400) * np.array([np.cos(ang), np.sin(ang)])
            d = (p[:2] - p0) / np.linalg.norm(p[:2] - p0)
        p1 = p0 + rng.uniform(20, 120) * d
        xy += [p0, p1]
        pairs.append((2 * j, 2 * j + 1))
    return np.array(xy), pairs


@settings(max_examples=150, deadline=None)
@given(k=st.integers(2, 8), x=st.floats(-500, 500), y=st.floats(-500, 500),
       at_infinity=st.booleans(), seed=st.integers(0, 2 ** 31 - 1))
def test_pairs_through_a_known_point_find_it_with_its_sign(k, x, y, at_infinity, seed):
    rng = np.random.default_rng(seed)
    if at_infinity:
        ang = rng.uniform(0, 2 * np.pi)
        p = np.array([np.cos(ang), np.sin(ang), 0.0])
    else:
        p = np.array([x, y, 1.0])
    xy, pairs = _pairs_through(p, k, rng, at_infinity)
    fit = vanishing_point_from_pairs(xy, pairs)
    assert fit is not None
    truth = p / np.linalg.norm(p)
    # oriented: the segments run towards p, so vp = +λ p (λ > 0)
    assert fit.vp @ truth == pytest.approx(1.0, abs=1e-7)


@settings(max_examples=100, deadline=None)
@given(n_rows=st.integers(2, 5), n_cols=st.integers(2, 5), seed=st.integers(0, 2 ** 31 - 1),
       at_infinity=st.booleans())
def test_fit_family_rows_of_a_projected_board_meet_at_the_image_of_plus_x(n_rows, n_cols, seed,
                                                                          at_infinity):
    rng = np.random.default_rng(seed)
    spec = BoardSpec("B", (n_cols + 1, n_rows + 1), 0.03, 0.022, 0, "DICT_5X5_100")
    ids = np.arange(n_rows * n_cols)
    b = np.column_stack([spec.corner_xy(ids), np.ones(len(ids))])
    H = np.diag([2000.0, 2000.0, 1.0]) + rng.uniform(-300, 300, (3, 3)) * np.array(
        [[1, 1, 1], [1, 1, 1], [0, 0, 0]])
    H[2] = [0.0, 0.0, 1.0] if at_infinity else [rng.uniform(-8, 8), rng.uniform(-8, 8), 1.0]
    p = b @ H.T
    if np.any(p[:, 2] <= 0.05):
        return                      # the board would be behind the camera
    xy = p[:, :2] / p[:, 2:3]
    fit = fit_family(spec, BoardCorners(ids, xy, np.zeros(len(ids), bool)), "rows")
    truth = H[:, 0] / np.linalg.norm(H[:, 0])    # H (1, 0, 0): the image of +x
    assert fit.vp @ truth == pytest.approx(1.0, abs=1e-7)
