"""Depth ratios α_i = z*/z_i from the pixel homography of the coplanar points and R̄ (SPEC §2)."""

from __future__ import annotations

import numpy as np

from .arrays import FloatArray
from .homography import dlt, inv3

__all__ = ["pixel_homography", "depth_ratios"]


def _homogeneous(p: FloatArray) -> FloatArray:
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"points must be (n,2) or (n,3), got {p.shape}")
    if p.shape[1] == 2:
        q = np.ones((p.shape[0], 3))
        q[:, :2] = p
        return q
    return p


def pixel_homography(p_des: FloatArray, p_cur: FloatArray) -> FloatArray:
    """G (any scale) with p_cur_i ~ G p_des_i for n >= 4 coplanar points (least squares n > 4)."""
    return dlt(_homogeneous(p_des), _homogeneous(p_cur))


def depth_ratios(G: FloatArray, rbar: FloatArray, p_des: FloatArray) -> FloatArray:
    """α_i = 1 / (e3ᵀ (G/λ) p_i*) for the rows of p_des (n,2|3) (SPEC §2).

    The true G is A H A⁻¹ = R̄ (I + b cᵀ) up to a scale λ, so the eigenvalues of R̄⁻¹ G are
    λ, λ, λ(1 + δ) and their median real part is λ whatever the sign of δ. The caller must
    check α_i > 0 (a non-positive value means the measurement is unusable).
    """
    ev = sorted(np.linalg.eigvals(inv3(rbar) @ G).real.tolist())
    lam = ev[1]
    p = np.asarray(p_des, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"points must be (n,2) or (n,3), got {p.shape}")
    if p.shape[1] == 3:
        p = p[:, :2] / p[:, 2:3]  # desired pixels are finite points; α refers to [u*, v*, 1]
    alpha: FloatArray = lam / (p @ G[2, :2] + G[2, 2])
    return alpha
