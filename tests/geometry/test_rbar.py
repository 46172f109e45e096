"""R̄ = A R A⁻¹ from exact vanishing points (11)–(16), incl. points at infinity and n > 4."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from exact_scene_geometry import random_scene, scale_rows
from uvs_cli.geometry.rbar import rbar_from_vanishing_points


def _check(scene, vp_cur, vp_des, rng):
    rbar = rbar_from_vanishing_points(scale_rows(rng, vp_cur), scale_rows(rng, vp_des))
    true = scene.rbar_true
    np.testing.assert_allclose(rbar, true, rtol=0, atol=1e-8 * max(1.0, np.abs(true).max()))
    assert abs(np.linalg.det(rbar) - 1.0) < 1e-10


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(4, 9))
def test_rbar_exact(seed, n_dirs):
    rng = np.random.default_rng(seed)
    s = random_scene(rng, n_dirs=n_dirs)
    _check(s, s.vp_cur, s.vp_des, rng)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(4, 9))
def test_rbar_with_vanishing_points_at_infinity(seed, n_dirs):
    rng = np.random.default_rng(seed)
    s = random_scene(rng, n_dirs=n_dirs)
    # a direction parallel to the current image plane (its vanishing point is at infinity in
    # the current image) and one parallel to the desired image plane
    th = rng.uniform(0, 2 * np.pi, 2)
    s.dirs[0] = s.R.T @ [np.cos(th[0]), np.sin(th[0]), 0.0]
    s.dirs[1] = [np.cos(th[1]), np.sin(th[1]), 0.0]
    vp_cur, vp_des = s.vp_cur, s.vp_des
    assert abs(vp_cur[0, 2]) < 1e-12
    vp_cur[0, 2] = 0.0  # exactly at infinity
    vp_des[1, 2] = 0.0
    _check(s, vp_cur, vp_des, rng)


def test_rbar_identity_and_minimum_of_four():
    rng = np.random.default_rng(0)
    s = random_scene(rng)
    s.R = np.eye(3)
    np.testing.assert_allclose(rbar_from_vanishing_points(s.vp_cur, s.vp_des), np.eye(3), atol=1e-10)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(4, 8), st.integers(1, 6))
def test_the_batch_gives_each_set_what_the_single_set_dlt_gives(seed, n_dirs, k):
    """The validity rules differentiate the DLT in one batch: every set of it, including
    points at infinity and a set whose four points have three collinear (the single-set
    function's fallback), must get the single-set answer, and the true R̄ on exact data."""
    from uvs_cli.geometry.rbar import rbar_from_vanishing_points_batch

    rng = np.random.default_rng(seed)
    scenes = [random_scene(rng, n_dirs=n_dirs) for _ in range(k)]
    vc = np.array([scale_rows(rng, s.vp_cur) for s in scenes])
    vd = np.array([scale_rows(rng, s.vp_des) for s in scenes])
    vc[0, 0, 2] = 0.0                                      # a point at infinity
    if n_dirs == 4 and k > 1:
        vc[1, 2] = vc[1, 0] + 2.0 * vc[1, 1]               # three collinear: the fallback
    with np.errstate(divide="ignore", invalid="ignore"):     # the collinear set may be singular
        batch = rbar_from_vanishing_points_batch(vc, vd)
        singles = [rbar_from_vanishing_points(c, d) for c, d in zip(vc, vd)]
    for b, single in zip(batch, singles):
        np.testing.assert_allclose(b, single, rtol=0, atol=1e-9 * max(1.0, np.abs(single).max()))
    for j in range(2 if n_dirs == 4 and k > 1 else 1, k):    # sets 0, 1 were moved off their scenes
        true = scenes[j].rbar_true
        np.testing.assert_allclose(batch[j], true, rtol=0, atol=1e-8 * max(1.0, np.abs(true).max()))
