"""Rigid motion of the camera under the SPEC §1 convention (X = R X* + x_f, velocities in F)."""

from __future__ import annotations

import numpy as np

from .arrays import FloatArray

__all__ = ["skew", "exp_so3", "left_jacobian_so3", "nearest_rotation", "integrate_pose", "skew_batch",
           "exp_so3_batch", "left_jacobian_so3_batch", "exp_and_left_jacobian_so3_batch",
           "rotation_jacobian_batch", "rows_times_batch", "nearest_rotation_batch"]


def skew(v: FloatArray) -> FloatArray:
    """v^× with v^× y = v × y (the matrix below (17))."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _so3_coeffs(theta: float) -> tuple[float, float, float]:
    """sin θ/θ, (1-cos θ)/θ², (θ - sin θ)/θ³ with series near 0 (no cancellation)."""
    if theta < 1e-3:
        t2 = theta * theta
        t4 = t2 * t2
        return 1.0 - t2 / 6.0 + t4 / 120.0, 0.5 - t2 / 24.0 + t4 / 720.0, 1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0
    s, c = np.sin(theta), np.cos(theta)
    return s / theta, (1.0 - c) / theta**2, (theta - s) / theta**3


def exp_so3(w: FloatArray) -> FloatArray:
    """exp(w^×) (Rodrigues)."""
    w = np.asarray(w, dtype=float)
    a, b, _ = _so3_coeffs(float(np.linalg.norm(w)))
    W = skew(w)
    return np.eye(3) + a * W + b * (W @ W)


def left_jacobian_so3(w: FloatArray) -> FloatArray:
    """J_l(w), with d exp(w^×) = (J_l(w) dw)^× exp(w^×): I + (1-cos θ)/θ² w^× + (θ - sin θ)/θ³ (w^×)²."""
    w = np.asarray(w, dtype=float)
    _, b, c = _so3_coeffs(float(np.linalg.norm(w)))
    W = skew(w)
    return np.eye(3) + b * W + c * (W @ W)


def nearest_rotation(M: FloatArray) -> FloatArray:
    """The rotation closest to M in the Frobenius norm (its polar factor, det +1)."""
    U, _, Vt = np.linalg.svd(M)
    R: FloatArray = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return R


def nearest_rotation_batch(M: FloatArray) -> FloatArray:
    """nearest_rotation of each of M (k,3,3)."""
    U, _, Vt = np.linalg.svd(M)
    d = np.ones((len(M), 3))
    d[:, 2] = np.linalg.det(U @ Vt)
    R: FloatArray = (U * d[:, None, :]) @ Vt
    return R


def integrate_pose(
    R_cur_des: FloatArray, x_f: FloatArray, v_c: FloatArray, w_c: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray]:
    """Exact pose after dt of constant (v_c, ω_c) expressed in the moving frame F.

    A static point obeys Ẋ = -v_c - ω_c × X, i.e. d/dt [X;1] = ξ [X;1] with
    ξ = [[-ω^×, -v_c],[0,0]] constant, so g = [[R, x_f],[0,1]] evolves as g(t+dt) = exp(ξ dt) g(t):
    R ← exp(-ω^× dt) R and x_f ← exp(-ω^× dt) x_f - V(-ω dt) v_c dt, with the SE(3) left Jacobian V.
    """
    phi = -np.asarray(w_c, dtype=float) * dt
    a, b, c = _so3_coeffs(float(np.linalg.norm(phi)))
    W = skew(phi)
    W2 = W @ W
    E = np.eye(3) + a * W + b * W2
    V = np.eye(3) + b * W + c * W2
    return E @ R_cur_des, E @ np.asarray(x_f, dtype=float) - V @ (np.asarray(v_c, dtype=float) * dt)


# -- batched forms: the same formulas over the leading axis of (k, 3) arrays ----------------------

def skew_batch(v: FloatArray) -> FloatArray:
    """(k,3,3) v_i^× for v (k,3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _so3_coeffs_batch(theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """_so3_coeffs of each θ (the series below 1e-3, the closed forms above)."""
    small = theta < 1e-3
    t = np.where(small, 1.0, theta)             # any non-zero value where the series is used
    t2 = theta * theta
    t4 = t2 * t2
    s, c = np.sin(t), np.cos(t)
    a = np.where(small, 1.0 - t2 / 6.0 + t4 / 120.0, s / t)
    b = np.where(small, 0.5 - t2 / 24.0 + t4 / 720.0, (1.0 - c) / t**2)
    cc = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0, (t - s) / t**3)
    return a, b, cc


def exp_so3_batch(w: FloatArray) -> FloatArray:
    """(k,3,3) exp(w_i^×) for w (k,3): exp_so3 of each."""
    w = np.asarray(w, dtype=float)
    a, b, _ = _so3_coeffs_batch(np.linalg.norm(w, axis=-1))
    W = skew_batch(w)
    return np.eye(3) + a[..., None, None] * W + b[..., None, None] * (W @ W)


def exp_and_left_jacobian_so3_batch(w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(exp_so3_batch(w), left_jacobian_so3_batch(w)) from one evaluation of their shared
    coefficients and skew matrices: the same numbers, for the fits that want both at each step."""
    w = np.asarray(w, dtype=float)
    a, b, c = _so3_coeffs_batch(np.linalg.norm(w, axis=-1))
    W = skew_batch(w)
    W2 = W @ W
    b_ = b[..., None, None]
    return np.eye(3) + a[..., None, None] * W + b_ * W2, np.eye(3) + b_ * W + c[..., None, None] * W2


def left_jacobian_so3_batch(w: FloatArray) -> FloatArray:
    """(k,3,3) J_l(w_i) for w (k,3): left_jacobian_so3 of each."""
    w = np.asarray(w, dtype=float)
    _, b, c = _so3_coeffs_batch(np.linalg.norm(w, axis=-1))
    W = skew_batch(w)
    return np.eye(3) + b[..., None, None] * W + c[..., None, None] * (W @ W)


def rotation_jacobian_batch(D: FloatArray, p: FloatArray, Jl: FloatArray) -> FloatArray:
    """D (−[p]×) J_l for a stack of corners: D (..., n, m, 3) the derivative of m residuals of
    each of n corners by its point X = exp([ω]×) R₀ q + t, p (..., n, 3) the rotated point
    R q, J_l (..., 3, 3) or (3, 3) the left Jacobian of ω (one per leading index, shared by the
    n corners): the derivative by ω, (..., n, m, 3).

    Row by row a (−[p]×) = (p × a)ᵀ, so the products are cross products of (n, m) rows and one
    matrix product per leading index, not n small 3×3 products (numpy's stacked matmul of tiny
    matrices costs per matrix): the same numbers to rounding, several times faster."""
    a, q = D, p[..., None, :]
    c = np.empty(np.broadcast_shapes(a.shape, q.shape))
    c[..., 0] = q[..., 1] * a[..., 2] - q[..., 2] * a[..., 1]
    c[..., 1] = q[..., 2] * a[..., 0] - q[..., 0] * a[..., 2]
    c[..., 2] = q[..., 0] * a[..., 1] - q[..., 1] * a[..., 0]
    return rows_times_batch(c, Jl)


def rows_times_batch(D: FloatArray, M: FloatArray) -> FloatArray:
    """D @ M for D (..., n, m, 3) and M (..., 3, 3) or (3, 3) shared by the n: one matrix
    product per leading index over its n·m rows."""
    out: FloatArray = (D.reshape(*D.shape[:-3], -1, 3) @ M).reshape(D.shape)
    return out
