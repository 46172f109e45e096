"""Homogeneous DLT: exact recovery incl. points at infinity, n = 4 and n > 4, arbitrary row scales."""

import itertools

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from exact_scene_geometry import scale_rows
from uvs_cli.geometry.homography import conditioning, conditioning_many, dlt, dlt_from, dlt_from_many, dlt_source, normalize_h


def _min_triple_det(P):
    """Scale-free degeneracy of a point set: the smallest |det| of three conditioned unit rows."""
    U = P @ conditioning(P).T
    U = U / np.linalg.norm(U, axis=1, keepdims=True)
    return min(abs(np.linalg.det(U[list(c)])) for c in itertools.combinations(range(len(U)), 3))


def _same_up_to_scale(H, H_true, tol):
    H = H / np.linalg.norm(H)
    H_true = H_true / np.linalg.norm(H_true)
    return min(np.linalg.norm(H - H_true), np.linalg.norm(H + H_true)) < tol


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(st.integers(0, 2**32 - 1), st.integers(4, 12), st.integers(0, 3))
def test_dlt_exact(seed, n, n_inf):
    rng = np.random.default_rng(seed)
    H_true = np.diag([800.0, 780.0, 1.0]) @ (np.eye(3) + 0.3 * rng.normal(size=(3, 3)))
    H_true[:2, 2] += rng.uniform(-400, 400, 2)
    src = np.column_stack([rng.uniform(-300, 300, (n, 2)), np.ones(n)])
    n_inf = min(n_inf, n - 4 + 2)
    src[:n_inf, 2] = 0.0  # points at infinity in the source
    dst = src @ H_true.T
    if n > 4:
        dst[-1, :] = np.array([dst[-1, 0], dst[-1, 1], 0.0])  # placeholder, recomputed below
        # a source point chosen so that its image is at infinity
        y = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0])
        src[-1] = np.linalg.solve(H_true, y)
        dst[-1] = y
    # Exactness to 1e-9 is claimed for non-degenerate configurations only, by the same scale-free
    # criterion vision uses to call vanishing points degenerate (there 0.02): seed 10753 had four
    # images within 1e-6 of one line and came out 1.6e-9 off.
    assume(min(_min_triple_det(src[:4]), _min_triple_det(dst[:4])) > 0.01)
    H = dlt(scale_rows(rng, src), scale_rows(rng, dst))
    assert _same_up_to_scale(H, H_true, 1e-9)


def test_dlt_least_squares_beats_minimal_under_noise():
    rng = np.random.default_rng(1)
    H_true = np.array([[1.1, 0.1, 20.0], [-0.05, 0.9, -10.0], [1e-4, -2e-4, 1.0]])
    errs = {4: [], 40: []}
    for _ in range(30):
        for n in errs:
            src = np.column_stack([rng.uniform(0, 640, (n, 2)), np.ones(n)])
            dst = src @ H_true.T
            dst = dst[:, :2] / dst[:, 2:3] + rng.normal(0, 0.5, (n, 2))
            H = dlt(src, np.column_stack([dst, np.ones(n)]))
            H = H / H[2, 2]
            errs[n].append(np.linalg.norm(H - H_true))
    assert np.median(errs[40]) < 0.5 * np.median(errs[4])


def test_conditioning_ignores_points_at_infinity_and_far_points():
    x = np.array([[0, 0, 1], [2, 0, 1], [0, 2, 1], [2, 2, 1], [1e9, 1e9, 1], [1, 0, 0]], float)
    T = conditioning(x)
    np.testing.assert_allclose(T @ [1, 1, 1], [0, 0, 1], atol=1e-12)  # median centre
    np.testing.assert_array_equal(conditioning(np.array([[1, 0, 0], [0, 1, 0.0]])), np.eye(3))
    np.testing.assert_allclose(np.linalg.norm(normalize_h(x), axis=1), 1.0)


def test_four_points_with_three_collinear_fall_back_to_least_squares():
    rng = np.random.default_rng(4)
    H_true = np.eye(3) + 0.2 * rng.normal(size=(3, 3))
    src = np.array([[0, 0, 1], [1, 1, 1], [2, 2, 1], [0, 3, 1.0]])  # first three collinear
    dst = src @ H_true.T
    H = dlt(src, dst)
    # not unique, but whatever comes back satisfies dst_i × H src_i = 0 and is not zero
    res = np.cross(normalize_h(dst), normalize_h(src @ H.T))
    assert np.abs(res).max() < 1e-9 and abs(np.linalg.norm(H) - 1) < 1e-12


@settings(max_examples=60, deadline=None)
@given(st.integers(4, 9), st.integers(0, 2**31 - 1), st.booleans())
def test_dlt_from_a_prepared_source_is_dlt(n, seed, at_infinity):
    """dlt_from(dlt_source(src), dst) is dlt(src, dst) to the last bit, from four points (the
    closed form) up, with a destination row at infinity too."""
    rng = np.random.default_rng(seed)
    src = np.column_stack([rng.normal(size=(n, 2)), np.ones(n)])
    H = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    dst = src @ H.T + 1e-3 * rng.normal(size=(n, 3))
    if at_infinity:
        dst[0, 2] = 0.0
    np.testing.assert_array_equal(dlt_from(dlt_source(src), dst), dlt(src, dst))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(4, 8), min_size=1, max_size=4), st.integers(0, 2**31 - 1))
def test_dlt_from_many_is_dlt_from_of_each(ns, seed):
    """dlt_from_many fits each pair as dlt_from does (to rounding), pairs of as many points
    stacked, from one pair of four points up."""
    rng = np.random.default_rng(seed)
    sources, dsts = [], []
    for n in ns:
        src = np.column_stack([rng.normal(size=(n, 2)), np.ones(n)])
        H = rng.normal(size=(3, 3)) + 3 * np.eye(3)
        dst = src @ H.T + 1e-3 * rng.normal(size=(n, 3))
        sources.append(dlt_source(src))
        dsts.append(dst / dst[:, 2:3])
    for got, s, d in zip(dlt_from_many(sources, dsts), sources, dsts):
        np.testing.assert_allclose(got, dlt_from(s, d), rtol=0, atol=1e-13)


@given(st.integers(3, 12), st.integers(0, 2**31 - 1))
def test_conditioning_of_pixels_is_that_of_the_same_points_scaled(n, seed):
    """Rows with w = 1 (pixels, the common case) get exactly the T of the same points written
    with w = 2, which go the general way (finite rows divided by w)."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.normal(size=(n, 2)) * 300, np.ones(n)])
    np.testing.assert_array_equal(conditioning(x), conditioning(2.0 * x))


@given(st.integers(1, 3), st.integers(1, 12), st.integers(0, 2**31 - 1), st.booleans())
def test_conditioning_many_is_conditioning_of_each_to_the_last_bit(k, n, seed, general):
    """The stacked conditioning gives each set its own T bit for bit: pixel rows (the array
    program), from one row up, all-equal rows (no spread), and rows that are not pixels
    (w = 2: conditioning's own way)."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-50, 900, (k, n, 2)), np.ones((k, n, 1))], axis=2)
    if n and seed % 3 == 0:
        x[0, :, :2] = x[0, 0, :2]
    if general:
        x = 2.0 * x
    got = conditioning_many(x)
    assert got.shape == (k, 3, 3)
    for T, rows in zip(got, x):
        assert T.tobytes() == conditioning(rows).tobytes()
