"""R̄ = A R A⁻¹ from vanishing points, (11)–(16)."""

from __future__ import annotations

import numpy as np

from .homography import dlt

__all__ = ["rbar_from_vanishing_points"]


def rbar_from_vanishing_points(vp_cur: np.ndarray, vp_des: np.ndarray) -> np.ndarray:
    """R̄ (3,3) from n >= 4 vanishing-point pairs vp_cur_i ~ R̄ vp_des_i, (11)–(16).

    The DLT (11)–(12) gives R̄ up to scale; (13) normalises by R̄33, then (16) divides by
    cbrt(det) so that det R̄ = 1 (np.cbrt keeps the sign, so a negative scale is undone too).
    The R̄33 step is skipped when R̄33 is numerically zero; (16) alone fixes the scale.
    """
    H = dlt(vp_des, vp_cur)
    if abs(H[2, 2]) > 1e-12:
        H = H / H[2, 2]
    (a, b, c), (d, e, f), (g, h, i) = H.tolist()
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return H / np.cbrt(det)
