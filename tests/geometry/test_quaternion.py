"""(17)–(23): quaternion of a true rotation and the measurable quaternion of R̄ with its sign rule."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from exact_scene_geometry import random_A, random_rotation, random_scene
from uvs_cli.geometry.quaternion import (
    measurable_quaternion,
    quaternion_from_rotation,
    rotation_from_quaternion,
)
from uvs_cli.geometry.rbar import rbar_from_vanishing_points
from uvs_cli.geometry.se3 import exp_so3, skew

seeds = st.integers(0, 2**32 - 1)


@settings(max_examples=200, deadline=None)
@given(seeds)
def test_quaternion_round_trip(seed):
    rng = np.random.default_rng(seed)
    R = random_rotation(rng, np.pi)
    q0, qv = quaternion_from_rotation(R)
    assert q0 >= 0 and abs(q0 * q0 + qv @ qv - 1) < 1e-12
    np.testing.assert_allclose(rotation_from_quaternion(q0, qv), R, atol=1e-12)
    # (18): q0 = ½√(1 + tr R)
    assert abs(q0 - 0.5 * np.sqrt(max(0.0, 1 + np.trace(R)))) < 1e-7


def test_quaternion_convention_of_17():
    # R(q) of (17) with q = (cos θ/2, sin θ/2 k) is exp(-θ k^×): the minus sign of (17)
    th, k = 0.7, np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(rotation_from_quaternion(np.cos(th / 2), np.sin(th / 2) * k),
                               exp_so3(-th * k), atol=1e-14)


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_kinematics_20_under_spec_convention(seed):
    # Ṙ = -ω^× R  =>  q̇0 = -½ q_vᵀω, q̇_v = ½ (q0 I + q_v^×) ω   (20)
    rng = np.random.default_rng(seed)
    R = random_rotation(rng, 2.5)
    w = rng.normal(size=3)
    h = 1e-6
    q0a, qva = quaternion_from_rotation(exp_so3(-w * h) @ R)
    q0b, qvb = quaternion_from_rotation(exp_so3(w * h) @ R)
    q0, qv = quaternion_from_rotation(R)
    np.testing.assert_allclose((q0a - q0b) / (2 * h), -0.5 * qv @ w, atol=1e-6)
    np.testing.assert_allclose((qva - qvb) / (2 * h), 0.5 * (q0 * np.eye(3) + skew(qv)) @ w, atol=1e-6)


def _assert_measurable(rbar, A, R):
    q0, qv = quaternion_from_rotation(R)
    q0b, qvb = measurable_quaternion(rbar)
    assert abs(q0b - q0) < 1e-8
    Aqv = A @ qv
    gamma = np.linalg.norm(qv) / np.linalg.norm(Aqv)
    # q̄_v = γ A q_v with γ > 0 (23)
    np.testing.assert_allclose(qvb, gamma * Aqv, atol=1e-8)
    assert qvb @ Aqv > 0


@settings(max_examples=300, deadline=None)
@given(seeds)
def test_measurable_quaternion_exact_rbar(seed):
    rng = np.random.default_rng(seed)
    A, R = random_A(rng), random_rotation(rng, 0.95 * np.pi)
    _assert_measurable(A @ R @ np.linalg.inv(A), A, R)


@settings(max_examples=200, deadline=None)
@given(seeds, st.integers(4, 8))
def test_measurable_quaternion_from_vanishing_points(seed, n_dirs):
    rng = np.random.default_rng(seed)
    s = random_scene(rng, n_dirs=n_dirs)
    s.dirs[0] = s.R.T @ [1.0, 0.0, 0.0]
    vp_cur = s.vp_cur
    vp_cur[0, 2] = 0.0  # at infinity in the current image
    _assert_measurable(rbar_from_vanishing_points(vp_cur, s.vp_des), s.A, s.R)


def test_small_rotations_keep_the_sign():
    rng = np.random.default_rng(3)
    for ang in [1e-2, 1e-4, 1e-6]:
        A, R = random_A(rng), random_rotation(rng, 1.0)
        q0, qv = quaternion_from_rotation(R)
        R = exp_so3(ang * qv / np.linalg.norm(qv))
        q0b, qvb = measurable_quaternion(A @ R @ np.linalg.inv(A))
        assert qvb @ (A @ quaternion_from_rotation(R)[1]) > 0


def test_identity():
    q0, qv = measurable_quaternion(np.eye(3))
    assert q0 == 1.0 and np.all(qv == 0)


@settings(max_examples=100, deadline=None)
@given(seeds)
def test_magnitude_is_spec_formula_on_exact_rbar(seed):
    # |q̄_v| = ½√(3 - tr R̄) and q̄0 = ½√(1 + tr R̄) of (21)–(22), for any R̄ similar to a rotation
    rng = np.random.default_rng(seed)
    A, R = random_A(rng), random_rotation(rng, np.pi)
    rbar = A @ R @ np.linalg.inv(A)
    q0b, qvb = measurable_quaternion(rbar)
    tr = np.trace(rbar)
    assert abs(q0b - 0.5 * np.sqrt(max(0.0, 1 + tr))) < 1e-7
    assert abs(np.linalg.norm(qvb) - 0.5 * np.sqrt(max(0.0, 3 - tr))) < 1e-7


def test_clamping_of_noisy_rbar():
    # a slightly scaled identity has tr R̄ > 3: clamped to q̄ = (1, 0)
    q0, qv = measurable_quaternion(np.eye(3) * (1 + 1e-9))
    assert q0 == 1.0 and np.linalg.norm(qv) < 1e-8
    # a half-turn keeps q̄0 = 0 and |q̄_v| = 1
    q0, qv = measurable_quaternion(np.diag([1.0, -1.0, -1.0]))
    assert q0 == 0.0 and abs(np.linalg.norm(qv) - 1) < 1e-15


@settings(max_examples=300, deadline=None)
@given(seeds, st.sampled_from([0.0, 1e-9, 1e-4, 1e-2, 0.1]))
def test_smallest_right_singular_vector_matches_svd(seed, noise):
    from uvs_cli.geometry.quaternion import smallest_right_singular_vector

    rng = np.random.default_rng(seed)
    A, R = random_A(rng), random_rotation(rng, np.pi)
    M = A @ R @ np.linalg.inv(A) - np.eye(3)
    M = M + noise * np.abs(M).max() * rng.normal(size=(3, 3))
    U, S, Vt = np.linalg.svd(M)
    v = smallest_right_singular_vector(M)
    ratio = S[2] / S[1]
    # exact for rank 2; otherwise the power iteration error shrinks like ratio^(2*steps + 1)
    tol = 1e-9 + 10 * ratio**7
    assert np.linalg.norm(np.cross(v, Vt[2])) < tol and abs(np.linalg.norm(v) - 1) < 1e-14
