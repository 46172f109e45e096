"""The common point of k >= 2 image lines (a family's vanishing point, SPEC §2).

Each row of ``rows`` is a homogeneous line l (lᵀp = 0). Their common point is the null vector of
the k×3 stack: the right singular vector of the smallest singular value. With exactly two lines
that is their cross product. ``np.linalg.svd(rows, full_matrices=False)`` gives only min(k, 3)
right singular vectors, so for k = 2 its last one spans the row space, not the null space — the
full 3×3 basis is needed, and then row 2 of Vᵀ is the null vector for every k >= 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import FloatArray

__all__ = ["CommonPoint", "common_point"]


@dataclass(frozen=True)
class CommonPoint:
    point: FloatArray     # (3,) unit homogeneous; sign arbitrary (callers orient it)
    sv: FloatArray        # (3,) singular values of the stack, descending (0 padded for k = 2)

    @property
    def distinct(self) -> float:
        """σ2/σ1: 0 when every line is the same line (no common point is defined)."""
        return float(self.sv[1] / self.sv[0]) if self.sv[0] > 0 else 0.0

    @property
    def residual(self) -> float:
        """σ3 / √k-like misfit: 0 for two lines or lines through one point."""
        return float(self.sv[2])


def common_point(rows: FloatArray) -> CommonPoint:
    """Least-squares common point of the lines ``rows`` (k,3), k >= 2 (ValueError below)."""
    L = np.asarray(rows, float)
    if L.ndim != 2 or L.shape[1] != 3 or L.shape[0] < 2:
        raise ValueError(f"common_point needs k >= 2 lines as a (k,3) array, got shape {L.shape}")
    _, sv, vt = np.linalg.svd(L, full_matrices=True)
    sv = np.concatenate([sv, np.zeros(3 - len(sv))])
    return CommonPoint(vt[2] / np.linalg.norm(vt[2]), sv)
