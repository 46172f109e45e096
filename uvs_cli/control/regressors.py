"""Regressors Y1, Y2, Y3 of (39) and the true parameters φ1, φ2, φ3, in the exact SPEC §3 order.

The order is part of the output format (the φ̂ traces): do not reorder.
w = ω_c, (u, v) the pixel of the chosen feature, α its depth ratio, z = z* its desired depth.
"""

from __future__ import annotations

import numpy as np

from ..geometry.arrays import FloatArray

__all__ = ["y1", "y2", "y3", "true_phi", "N1", "N2", "N3"]

N1, N2, N3 = 15, 13, 5


def y3(u: float, v: float, w: FloatArray) -> FloatArray:
    """Y3 (5,): u·w2, v·w1, v·w2, w1, w2."""
    w1, w2 = w[0], w[1]
    return np.array([u * w2, v * w1, v * w2, w1, w2])


def y2(u: float, v: float, w: FloatArray, alpha: float, vc3: float) -> FloatArray:
    """Y2 (13,): u·v·w2, u·w2, u·w3, v²·w1, v²·w2, α·v·v_c3, v·w1, v·w2, v·w3, α·v_c3, w1, w2, w3."""
    w1, w2, w3 = w[0], w[1], w[2]
    av3 = alpha * vc3
    return np.array([u * v * w2, u * w2, u * w3, v * v * w1, v * v * w2, v * av3,
                     v * w1, v * w2, v * w3, av3, w1, w2, w3])


def y1(u: float, v: float, w: FloatArray, alpha: float, vc2: float, vc3: float) -> FloatArray:
    """Y1 (15,): u²·w2, u·v·w1, u·v·w2, α·u·v_c3, u·w1, u·w2, u·w3, v·w1, v·w2, v·w3,
    α·v_c2, α·v_c3, w1, w2, w3."""
    w1, w2, w3 = w[0], w[1], w[2]
    return np.array([u * u * w2, u * v * w1, u * v * w2, alpha * u * vc3, u * w1, u * w2, u * w3,
                     v * w1, v * w2, v * w3, alpha * vc2, alpha * vc3, w1, w2, w3])


def true_phi(A: FloatArray, z_star: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(φ1, φ2, φ3) of (39) for intrinsics A (5) and desired depth z* (SPEC §3 formulas)."""
    a11, a12, a13, a22, a23 = A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2]
    z = z_star
    phi3 = np.array([z / a11, -z / a22, -a12 * z / (a11 * a22), a23 * z / a22,
                     z * (a12 * a23 - a13 * a22) / (a11 * a22)])
    phi2 = np.array([
        -z / (a11 * a22), a23 * z / (a11 * a22), -z / a11, z / a22**2, a12 * z / (a11 * a22**2), 1 / a22,
        -2 * a23 * z / a22**2, z * (a13 * a22 - 2 * a12 * a23) / (a11 * a22**2), a12 * z / (a11 * a22),
        -a23 / a22, z * (1 + a23**2 / a22**2), a23 * z * (a12 * a23 - a13 * a22) / (a11 * a22**2),
        z * (a13 * a22 - a12 * a23) / (a11 * a22),
    ])
    phi1 = np.array([
        -z / a11**2, z / (a11 * a22), a12 * z / (a11**2 * a22), 1 / a11, -a23 * z / (a11 * a22),
        z * (2 * a13 * a22 - a12 * a23) / (a11**2 * a22), -a12 * z / a11**2, -a13 * z / (a11 * a22),
        -a12 * a13 * z / (a11**2 * a22), z * (a11**2 + a12**2) / (a11**2 * a22), -a12 / a11, -a13 / a11,
        z * (a12 * a22 + a13 * a23) / (a11 * a22),
        z * (a12 * a13 * a23 - a11**2 * a22 - a13**2 * a22) / (a11**2 * a22),
        z * (a12 * a13 * a22 - a11**2 * a23 - a12**2 * a23) / (a11**2 * a22),
    ])
    return phi1, phi2, phi3
