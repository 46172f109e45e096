"""Rotation controller (30)."""

from __future__ import annotations

import numpy as np

from ..geometry.arrays import FloatArray
from .gains import RotationGains

__all__ = ["angular_velocity"]


def angular_velocity(qv_bar: FloatArray, gains: RotationGains) -> FloatArray:
    """ω_c = -diag(k1, k2, k3) q̄_v, (30)."""
    omega_c: FloatArray = -np.array([gains.k1, gains.k2, gains.k3]) * np.asarray(qv_bar, dtype=float)
    return omega_c
