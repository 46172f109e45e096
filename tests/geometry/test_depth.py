"""α_i = z*/z_i from the pixel homography and R̄ (SPEC §2), with 4 and with more plane points."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from exact_scene_geometry import random_scene
from uvs_cli.geometry.depth import depth_ratios, pixel_homography
from uvs_cli.geometry.rbar import rbar_from_vanishing_points


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(4, 30), st.booleans())
def test_alpha_exact(seed, n_points, homogeneous_input):
    rng = np.random.default_rng(seed)
    s = random_scene(rng, n_points=n_points, n_dirs=5)
    alpha_true = s.X_des[:, 2] / s.X_cur[:, 2]
    p_des, p_cur = s.p_des, s.p_cur
    if homogeneous_input:
        p_des = np.column_stack([p_des, np.ones(n_points)])
        p_cur = np.column_stack([p_cur, np.ones(n_points)]) * rng.uniform(0.5, 2, (n_points, 1))
    G = pixel_homography(p_des, p_cur) * rng.choice([-3.0, 0.2])  # any scale, any sign
    rbar = rbar_from_vanishing_points(s.vp_cur, s.vp_des)
    alpha = depth_ratios(G, rbar, p_des[:4])
    # exact data, but a random scene can put the four points nearly on a line, which costs
    # digits in G: seed 23994136 (n = 4) lands at 1.05e-8; a wrong formula is off by far more
    np.testing.assert_allclose(alpha, alpha_true[:4], rtol=1e-6)


def test_alpha_is_one_at_the_goal_and_scales_with_depth():
    rng = np.random.default_rng(5)
    s = random_scene(rng)
    s.R, s.x_f = np.eye(3), np.zeros(3)
    G = pixel_homography(s.p_des, s.p_cur)
    np.testing.assert_allclose(depth_ratios(G, np.eye(3), s.p_des), 1.0, rtol=1e-12)
    # pure retreat along the optical axis by dz: α_i = z_i*/(z_i* + dz)
    s.x_f = np.array([0.0, 0.0, 0.5])
    G = pixel_homography(s.p_des, s.p_cur)
    np.testing.assert_allclose(depth_ratios(G, np.eye(3), s.p_des),
                               s.X_des[:, 2] / (s.X_des[:, 2] + 0.5), rtol=1e-10)
