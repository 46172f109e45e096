"""The stacked closed forms (a segment's boards at once) are the single ones, matrix by matrix,
and recover the truth on exact homographies; nearest_rotation_batch likewise."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from exact_scene_geometry import random_rotation
from uvs_cli.geometry.se3 import nearest_rotation, nearest_rotation_batch
from uvs_cli.geometry.zhang import plane_pose, plane_pose_batch

A = np.array([[812.0, 1.5, 331.0], [0.0, 797.0, 242.0], [0.0, 0.0, 1.0]])


def _homography(R: np.ndarray, t: np.ndarray, scale: float) -> np.ndarray:
    return scale * A @ np.column_stack([R[:, 0], R[:, 1], t])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6), st.sampled_from([-3.0, -1e-3, 1e-3, 1.0, 250.0]))
def test_plane_pose_batch_is_plane_pose_and_the_truth(seed, k, scale):
    """From one homography up, any scale and sign of H: each pose of the stack equals
    plane_pose's to rounding and is the plane's true pose (in front of the camera)."""
    rng = np.random.default_rng(seed)
    poses = [(random_rotation(rng, 1.2), np.array([*rng.normal(0, 0.2, 2), rng.uniform(0.5, 3.0)]))
             for _ in range(k)]
    H = np.array([_homography(R, t, scale * rng.uniform(0.5, 2.0)) for R, t in poses])
    R_b, t_b = plane_pose_batch(A, H)
    for i, (R, t) in enumerate(poses):
        R1, t1 = plane_pose(A, H[i])
        np.testing.assert_allclose(R_b[i], R1, rtol=0, atol=1e-13)
        np.testing.assert_allclose(t_b[i], t1, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(R_b[i], R, atol=1e-10)
        np.testing.assert_allclose(t_b[i], t, rtol=1e-10, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 5), st.sampled_from([0.0, 1e-6, 0.3]))
def test_nearest_rotation_batch_is_nearest_rotation(seed, k, noise):
    """Rotations stay themselves, perturbed ones go to the same polar factor as one by one,
    reflections included (det −1 input still gives det +1)."""
    rng = np.random.default_rng(seed)
    M = np.array([random_rotation(rng, 3.0) + noise * rng.normal(size=(3, 3)) for _ in range(k)])
    M[0] *= -1.0 if seed % 2 else 1.0
    R = nearest_rotation_batch(M)
    for i in range(k):
        np.testing.assert_allclose(R[i], nearest_rotation(M[i]), rtol=0, atol=1e-14)
        np.testing.assert_allclose(R[i] @ R[i].T, np.eye(3), atol=1e-13)
        assert np.linalg.det(R[i]) > 0
