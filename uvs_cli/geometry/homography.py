"""Homogeneous DLT with conditioning, used for R̄ (11)–(16) and for the pixel homography G.

Rows are homogeneous 3-vectors and may be points at infinity (third coordinate 0), so nothing
here ever divides by a third coordinate except to condition the finite points.
"""

from __future__ import annotations

import numpy as np

__all__ = ["dlt", "normalize_h", "conditioning"]

# A row counts as finite when |w| exceeds this fraction of its norm; others are only scaled.
_FINITE_TOL = 1e-9


def normalize_h(v: np.ndarray) -> np.ndarray:
    """Unit-norm rows (homogeneous vectors up to scale); a single vector is normalised too."""
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def conditioning(x: np.ndarray) -> np.ndarray:
    """Hartley-style similarity T for homogeneous rows x (n,3), robust to points at infinity.

    Translation and scale come from the finite rows only, with medians so that a few very far
    (near-infinite) vanishing points do not swamp the others; rows at infinity are unaffected
    by the translation. With no finite row, T = I (the rows are then only unit-normalised).
    """
    w = x[:, 2]
    finite = np.abs(w) > _FINITE_TOL * np.sqrt(np.einsum("ij,ij->i", x, x))
    if not finite.any():
        return np.eye(3)
    xy = x[finite, :2] / w[finite, None]
    c = np.median(xy, axis=0)
    d = np.median(np.hypot(xy[:, 0] - c[0], xy[:, 1] - c[1]))
    s = np.sqrt(2.0) / d if d > 0 else 1.0
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def _dlt_core(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Unconditioned DLT on unit rows: dst_i × (H src_i) = 0, all three rows per point.

    Using all three cross-product rows (instead of Hartley's two) keeps the system full rank
    when a dst row has third coordinate 0.
    """
    n = src.shape[0]
    x, y, w = dst[:, 0:1], dst[:, 1:2], dst[:, 2:3]
    z = np.zeros((n, 3))
    M = np.empty((3 * n, 9))
    # rows of [dst]_× ⊗ srcᵀ
    M[0::3] = np.hstack([z, -w * src, y * src])
    M[1::3] = np.hstack([w * src, z, -x * src])
    M[2::3] = np.hstack([-y * src, x * src, z])
    # smallest right singular vector; the 9x9 normal matrix is much cheaper than SVD of M
    # but squares the condition number, so use the SVD of M (rows are conditioned anyway)
    _, _, vt = np.linalg.svd(M, full_matrices=False)
    return vt[-1].reshape(3, 3)


def dlt(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """H (3,3) with dst_i ~ H src_i for n >= 4 homogeneous correspondences (least squares n > 4).

    Conditioned: H = T_dst⁻¹ · DLT(T_src src, T_dst dst) · T_src, each conditioned row
    unit-normalised so that points at infinity and finite points weigh alike. Returned with
    unit Frobenius norm (scale and sign are arbitrary).
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.ndim != 2 or src.shape[1] != 3 or src.shape != dst.shape or src.shape[0] < 4:
        raise ValueError(f"dlt needs two (n,3) arrays with n >= 4, got {src.shape} and {dst.shape}")
    Ts, Td = conditioning(src), conditioning(dst)
    Hn = _dlt_core(normalize_h(src @ Ts.T), normalize_h(dst @ Td.T))
    # T_dst⁻¹ for a similarity [[s,0,tx],[0,s,ty],[0,0,1]] is closed form
    s, tx, ty = Td[0, 0], Td[0, 2], Td[1, 2]
    Td_inv = np.array([[1.0 / s, 0.0, -tx / s], [0.0, 1.0 / s, -ty / s], [0.0, 0.0, 1.0]])
    H = Td_inv @ Hn @ Ts
    return H / np.linalg.norm(H)
