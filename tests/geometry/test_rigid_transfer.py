"""geometry.depth.rigid_transfer_px: the homography of a plane under a rigid motion with
rotation R̄ carries its points exactly (any scale of G, any plane, any camera); a plane whose
homography implies another rotation is off by pixels."""

from __future__ import annotations

import cv2
import numpy as np
from hypothesis import given, settings, strategies as st

from uvs_cli.geometry.depth import rigid_transfer_px


def _scene(seed: int):
    rng = np.random.default_rng(seed)
    A = np.array([[rng.uniform(400, 1200), rng.uniform(-5, 5), rng.uniform(200, 500)],
                  [0.0, rng.uniform(400, 1200), rng.uniform(150, 400)], [0.0, 0.0, 1.0]])
    R = cv2.Rodrigues(rng.normal(size=3) * 0.3)[0]
    t = rng.normal(size=3) * 0.2
    n = rng.normal(size=3) + np.array([0.0, 0.0, 2.0])
    n /= np.linalg.norm(n)
    d = rng.uniform(0.5, 3.0)
    # four points of the plane n·X = d in front of the desired camera
    X = rng.normal(size=(4, 3)) * 0.2 + np.array([0.0, 0.0, d / n[2]])
    X += ((d - X @ n) / (n @ n))[:, None] * n
    return A, R, t, n, d, X


def _project(A, X):
    p = X @ A.T
    return p[:, :2] / p[:, 2:3]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.floats(1e-3, 1e3))
def test_a_rigid_plane_is_carried_exactly(seed, scale):
    A, R, t, n, d, X = _scene(seed)
    Xc = X @ R.T + t
    if np.any(X[:, 2] < 0.1) or np.any(Xc[:, 2] < 0.1):
        return
    G = A @ (R + np.outer(t, n) / d) @ np.linalg.inv(A)
    err = rigid_transfer_px(scale * G, A @ R @ np.linalg.inv(A), _project(A, X), _project(A, Xc))
    assert np.all(err < 1e-6 * max(1.0, np.abs(_project(A, Xc)).max() / 100)), err


def test_a_plane_twisted_apart_is_off_by_pixels():
    """The plane's points twisted 2° within their plane (about its normal through their
    centroid) before the motion: what a face whose track turned on the face gives. No
    translation or plane of the rigid form absorbs a twist, so the transfer is off by most of
    the pixels the twist moved the points (a tilt about an in-plane axis, by contrast, is
    partly a change of the plane's normal, which the form allows)."""
    for seed in range(20):
        A, R, t, n, d, X = _scene(seed)
        c = X.mean(axis=0)
        W = cv2.Rodrigues(np.radians(2.0) * n)[0]
        Xt = (X - c) @ W.T + c                      # still on the plane n·X = d
        Xc, Xc_true = Xt @ R.T + t, X @ R.T + t
        if np.any(X[:, 2] < 0.1) or np.any(Xc[:, 2] < 0.1) or np.any(Xc_true[:, 2] < 0.1):
            continue
        pd, pc = _project(A, X), _project(A, Xc)
        G = cv2.findHomography(pd, pc)[0]
        moved = np.linalg.norm(_project(A, Xc_true) - pc, axis=1).max()
        err = rigid_transfer_px(G, A @ R @ np.linalg.inv(A), pd, pc)
        assert moved > 1.0 and err.max() > 0.3 * moved, (seed, err, moved)
