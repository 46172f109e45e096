"""Zhang's closed forms on plane-to-image homographies H ~ A [r1 r2 t]: the camera matrix A
from three or more of them, and each plane's pose under a known A. Fits start from these
(vision.pinhole, vision.selfcal, the faces' structure); nothing here is a least-squares fit of
the corners themselves.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .arrays import FloatArray
from .se3 import nearest_rotation, nearest_rotation_batch

__all__ = ["zhang_intrinsics", "plane_pose", "plane_pose_batch"]


def zhang_intrinsics(Hs: Sequence[FloatArray], T: FloatArray) -> FloatArray | None:
    """A (A[2,2] = 1) from three or more plane-to-image homographies H ~ A [r1 r2 t] (Zhang's
    closed form: h1ᵀ B h2 = 0 and h1ᵀ B h1 = h2ᵀ B h2 for B = A⁻ᵀ A⁻¹), on the pixels
    conditioned by T (a similarity, so T A stays upper triangular).
    None when the homographies do not determine a positive definite B (too few, or the planes
    too close to parallel for the noise)."""
    if len(Hs) < 3:
        return None
    rows = []
    for H in Hs:
        G = T @ H
        G = G / np.linalg.norm(G[:, :2])

        def v(i: int, j: int) -> FloatArray:
            a, b = G[:, i], G[:, j]
            return np.array([a[0] * b[0], a[0] * b[1] + a[1] * b[0], a[1] * b[1],
                             a[2] * b[0] + a[0] * b[2], a[2] * b[1] + a[1] * b[2], a[2] * b[2]])
        rows += [v(0, 1), v(0, 0) - v(1, 1)]
    _, sv, vt = np.linalg.svd(np.array(rows))
    if sv[-2] <= 0:
        return None
    b = vt[-1]
    B = np.array([[b[0], b[1], b[3]], [b[1], b[2], b[4]], [b[3], b[4], b[5]]])
    if B[0, 0] < 0:
        B = -B
    try:
        L = np.linalg.cholesky(B)            # B = L Lᵀ, so A⁻¹ ∝ Lᵀ (upper triangular)
    except np.linalg.LinAlgError:
        return None
    A_T = np.linalg.inv(L.T)
    A = np.linalg.solve(T, A_T)
    out: FloatArray = A / A[2, 2]
    if out[0, 0] <= 0 or out[1, 1] <= 0:
        return None
    return out


def plane_pose(A: FloatArray, H: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(R_b, t_b) of a plane seen through H ~ A [r1 r2 t], in front of the camera."""
    M = np.linalg.solve(A, H)
    lam = 2.0 / (np.linalg.norm(M[:, 0]) + np.linalg.norm(M[:, 1]))
    if M[2, 2] * lam < 0:
        lam = -lam
    r1, r2 = lam * M[:, 0], lam * M[:, 1]
    # r1 × r2 written out: np.cross costs more than the rest of this function for one pair
    r3 = np.array([r1[1] * r2[2] - r1[2] * r2[1], r1[2] * r2[0] - r1[0] * r2[2], r1[0] * r2[1] - r1[1] * r2[0]])
    R = nearest_rotation(np.column_stack([r1, r2, r3]))
    return R, lam * M[:, 2]


def plane_pose_batch(A: FloatArray, H: FloatArray) -> tuple[FloatArray, FloatArray]:
    """plane_pose of each of the homographies H (k,3,3) under one A: (R (k,3,3), t (k,3)), the
    same formulas on the stack (a segment's boards at once)."""
    M = np.linalg.solve(A, H)
    lam = 2.0 / (np.sqrt(np.einsum("ki,ki->k", M[:, :, 0], M[:, :, 0]))
                 + np.sqrt(np.einsum("ki,ki->k", M[:, :, 1], M[:, :, 1])))
    lam = np.where(M[:, 2, 2] * lam < 0, -lam, lam)
    r1, r2 = lam[:, None] * M[:, :, 0], lam[:, None] * M[:, :, 1]
    R = nearest_rotation_batch(np.stack([r1, r2, np.cross(r1, r2)], axis=2))
    return R, lam[:, None] * M[:, :, 2]
