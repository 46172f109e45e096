"""R̄ = A R A⁻¹ from vanishing points, (11)–(16)."""

from __future__ import annotations

import numpy as np

from .arrays import FloatArray
from .homography import dlt, dlt4_batch, dlt_batch

__all__ = ["rbar_from_vanishing_points", "rbar_from_vanishing_points_batch"]


def rbar_from_vanishing_points(vp_cur: FloatArray, vp_des: FloatArray) -> FloatArray:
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
    rbar: FloatArray = H / np.cbrt(det)
    return rbar


def rbar_from_vanishing_points_batch(vp_cur: FloatArray, vp_des: FloatArray) -> FloatArray:
    """:func:`rbar_from_vanishing_points` of K sets at once: (K,n,3), (K,n,3) -> (K,3,3).

    The same arithmetic, vectorised over K (the validity rules differentiate the DLT along some
    forty directions a frame, and a Python loop of 4×4 solves costs more than the solves). A
    set the vectorised path cannot take (three nearly collinear points of four) is solved by
    the single-set function, so every set gets exactly what that function gives it.
    """
    vc = np.asarray(vp_cur, float)
    vd = np.asarray(vp_des, float)
    if vc.ndim != 3 or vc.shape != vd.shape or vc.shape[2] != 3 or vc.shape[1] < 4:
        raise ValueError(f"need two (K,n,3) arrays with n >= 4, got {vc.shape} and {vd.shape}")
    if vc.shape[1] == 4:
        H, ok = dlt4_batch(vd, vc)
    else:
        H, ok = dlt_batch(vd, vc), np.ones(len(vc), bool)
    for k in np.flatnonzero(~ok):
        H[k] = dlt(vd[k], vc[k])
    h33 = H[:, 2, 2]
    H = np.where((np.abs(h33) > 1e-12)[:, None, None], H / np.where(h33 == 0, 1.0, h33)[:, None, None], H)
    (a, b, c), (d, e, f), (g, h, i) = H.transpose(1, 2, 0)      # as the single-set formula
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    rbars: FloatArray = H / np.cbrt(det)[:, None, None]
    return rbars
