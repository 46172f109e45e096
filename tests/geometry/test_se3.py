"""integrate_pose is the exact flow of Ẋ = -v_c - ω_c × X (SPEC §1); the SO(3) left Jacobian is exp's derivative."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from exact_scene_geometry import random_rotation
from uvs_cli.geometry.se3 import (exp_and_left_jacobian_so3_batch, exp_so3, exp_so3_batch, integrate_pose,
                                  left_jacobian_so3, left_jacobian_so3_batch, rotation_jacobian_batch,
                                  rows_times_batch, skew, skew_batch)


def _flow_point(X, v, w, T):
    """Solution of the linear ODE d/dt [X;1] = [[-w^×, -v],[0,0]] [X;1] by a long Taylor series."""
    xi = np.zeros((4, 4))
    xi[:3, :3] = -skew(w) * T
    xi[:3, 3] = -v * T
    E, term = np.eye(4), np.eye(4)
    for k in range(1, 60):
        term = term @ xi / k
        E = E + term
    return (E @ np.append(X, 1.0))[:3]


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1e-7, 1e-3, 0.1, 1.0]))
def test_integrate_pose_matches_point_ode(seed, wscale):
    rng = np.random.default_rng(seed)
    R, x_f = random_rotation(rng, 3.0), rng.normal(size=3)
    v, w, dt = rng.normal(size=3), rng.normal(size=3) * wscale, 0.7
    R2, x2 = integrate_pose(R, x_f, v, w, dt)
    np.testing.assert_allclose(R2.T @ R2, np.eye(3), atol=1e-13)
    for _ in range(3):
        X_star = rng.normal(size=3)
        X0 = R @ X_star + x_f
        np.testing.assert_allclose(R2 @ X_star + x2, _flow_point(X0, v, w, dt), atol=1e-10)


def test_exp_so3_and_skew():
    w = np.array([0.3, -0.2, 0.9])
    np.testing.assert_allclose(skew(w) @ [1.0, 2.0, 3.0], np.cross(w, [1.0, 2.0, 3.0]), atol=1e-15)
    E = exp_so3(w)
    np.testing.assert_allclose(E @ w, w, atol=1e-15)
    np.testing.assert_allclose(exp_so3(w * 1e-9), np.eye(3) + skew(w * 1e-9), atol=1e-18)
    assert abs(np.trace(E) - (1 + 2 * np.cos(np.linalg.norm(w)))) < 1e-14


def test_the_so3_left_jacobian_is_the_derivative_of_exp():
    rng = np.random.default_rng(0)
    for w in (rng.normal(size=3) * 0.7, np.array([2e-4, -1e-4, 3e-4]), np.array([1e-9, 0, 0]), np.zeros(3)):  # series branch too
        for j in range(3):
            h = 1e-6
            e = np.eye(3)[j] * h
            D = (exp_so3(w + e) - exp_so3(w - e)) / (2 * h) @ exp_so3(w).T
            expected = skew(left_jacobian_so3(w)[:, j])
            assert np.abs(D - expected).max() < 1e-8


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)), min_size=1, max_size=6),
       st.sampled_from([1.0, 1e-4, 1e-9, 0.0]))
def test_the_batched_forms_are_the_single_ones(ws, scale):
    """exp_so3_batch / left_jacobian_so3_batch / skew_batch equal the single forms row by row,
    on both sides of the series' threshold (θ < 1e-3) and at θ = 0."""
    w = scale * np.array(ws, float)
    E, L, S = exp_so3_batch(w), left_jacobian_so3_batch(w), skew_batch(w)
    for i in range(len(w)):
        np.testing.assert_allclose(E[i], exp_so3(w[i]), rtol=0, atol=1e-15)
        np.testing.assert_allclose(L[i], left_jacobian_so3(w[i]), rtol=0, atol=1e-15)
        np.testing.assert_array_equal(S[i], skew(w[i]))
    # the two at once are the same numbers, also for stacks of stacks (k, m, 3)
    E2, L2 = exp_and_left_jacobian_so3_batch(w[None])
    np.testing.assert_array_equal(E2[0], E)
    np.testing.assert_array_equal(L2[0], L)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 3), st.integers(1, 4), st.integers(1, 2), st.booleans(), st.integers(0, 2**31 - 1))
def test_rotation_jacobian_is_the_product_it_stands_for(k, n, m, shared, seed):
    """rotation_jacobian_batch(D, p, J) is D (−[p]×) J corner by corner, with J one per leading
    index or one for all; rows_times_batch(D, M) is D M; from one corner and one residual up."""
    rng = np.random.default_rng(seed)
    D, p = rng.normal(size=(k, n, m, 3)), rng.normal(size=(k, n, 3)) * 10
    J = rng.normal(size=(3, 3)) if shared else rng.normal(size=(k, 3, 3))
    Jk = np.broadcast_to(J, (k, 3, 3))
    want = np.array([[D[i, j] @ (-skew(p[i, j])) @ Jk[i] for j in range(n)] for i in range(k)])
    np.testing.assert_allclose(rotation_jacobian_batch(D, p, J), want, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(rows_times_batch(D, J), np.array([[D[i, j] @ Jk[i] for j in range(n)]
                                                                 for i in range(k)]), rtol=1e-13, atol=1e-12)
