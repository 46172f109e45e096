"""Adaptive translation controller (40) and its discrete update law (41)."""

from __future__ import annotations

import numpy as np

from ..geometry.arrays import FloatArray
from .regressors import y1, y2, y3

__all__ = ["linear_velocity", "update_phi"]

Phi = tuple[FloatArray, FloatArray, FloatArray]


def linear_velocity(
    e: FloatArray, alpha: float, u: float, v: float, w: FloatArray, phi_hat: Phi, kv: FloatArray
) -> tuple[FloatArray, Phi]:
    """v_c of (40), computed v_c3 → v_c2 (uses v_c3) → v_c1 (uses v_c2, v_c3); also (Y1, Y2, Y3)."""
    # python floats: numpy scalar arithmetic dominated this per-frame path
    e0, e1, e2 = np.asarray(e, dtype=float).tolist()
    k1, k2, k3 = np.asarray(kv, dtype=float).tolist()
    wl = np.asarray(w, dtype=float).tolist()
    u, v, alpha = float(u), float(v), float(alpha)
    Y3 = y3(u, v, wl)
    vc3 = (k3 * e2 + float(Y3 @ phi_hat[2])) / alpha
    Y2 = y2(u, v, wl, alpha, vc3)
    vc2 = (k2 * e1 + float(Y2 @ phi_hat[1])) / alpha
    Y1 = y1(u, v, wl, alpha, vc2, vc3)
    vc1 = (k1 * e0 + float(Y1 @ phi_hat[0])) / alpha
    return np.array([vc1, vc2, vc3]), (Y1, Y2, Y3)


def update_phi(phi_hat: Phi, Ys: Phi, e: FloatArray, gammas: Phi, dt: float) -> Phi:
    """(41) discretised: φ̂_i + Γ_i Y_iᵀ e_i Δt with diagonal Γ_i given by its diagonal gammas[i]."""
    e0, e1, e2 = np.asarray(e, dtype=float).tolist()
    return (
        phi_hat[0] + gammas[0] * Ys[0] * (e0 * dt),
        phi_hat[1] + gammas[1] * Ys[1] * (e1 * dt),
        phi_hat[2] + gammas[2] * Ys[2] * (e2 * dt),
    )
