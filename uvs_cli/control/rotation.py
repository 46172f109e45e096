"""Rotation controller (30)."""

from __future__ import annotations

import numpy as np

from .gains import RotationGains

__all__ = ["angular_velocity"]


def angular_velocity(qv_bar: np.ndarray, gains: RotationGains) -> np.ndarray:
    """ω_c = -diag(k1, k2, k3) q̄_v, (30)."""
    return -np.array([gains.k1, gains.k2, gains.k3]) * np.asarray(qv_bar, dtype=float)
