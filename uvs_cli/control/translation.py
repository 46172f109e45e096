"""Adaptive translation controller (40) and its discrete update law (41)."""

from __future__ import annotations

import numpy as np

from .regressors import y1, y2, y3

__all__ = ["linear_velocity", "update_phi"]

Phi = tuple[np.ndarray, np.ndarray, np.ndarray]


def linear_velocity(
    e: np.ndarray, alpha: float, u: float, v: float, w: np.ndarray, phi_hat: Phi, kv: np.ndarray
) -> tuple[np.ndarray, Phi]:
    """v_c of (40), computed v_c3 → v_c2 (uses v_c3) → v_c1 (uses v_c2, v_c3); also (Y1, Y2, Y3)."""
    Y3 = y3(u, v, w)
    vc3 = (kv[2] * e[2] + Y3 @ phi_hat[2]) / alpha
    Y2 = y2(u, v, w, alpha, vc3)
    vc2 = (kv[1] * e[1] + Y2 @ phi_hat[1]) / alpha
    Y1 = y1(u, v, w, alpha, vc2, vc3)
    vc1 = (kv[0] * e[0] + Y1 @ phi_hat[0]) / alpha
    return np.array([vc1, vc2, vc3]), (Y1, Y2, Y3)


def update_phi(phi_hat: Phi, Ys: Phi, e: np.ndarray, gammas: Phi, dt: float) -> Phi:
    """(41) discretised: φ̂_i + Γ_i Y_iᵀ e_i Δt with diagonal Γ_i given by its diagonal gammas[i]."""
    return tuple(p + g * y * (e[i] * dt) for i, (p, y, g) in enumerate(zip(phi_hat, Ys, gammas)))
