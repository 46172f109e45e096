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
