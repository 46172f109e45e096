"""Unit quaternions of (17)–(19) and the measurable quaternion (21)–(22) of R̄ = A R A⁻¹.

Convention of (17): R(q) = (q0² - q_vᵀq_v) I + 2 q_v q_vᵀ - 2 q0 q_v^×, q0 >= 0.
"""

from __future__ import annotations

import numpy as np

__all__ = ["measurable_quaternion", "rotation_from_quaternion", "quaternion_from_rotation"]


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation_from_quaternion(q0: float, qv: np.ndarray) -> np.ndarray:
    """R(q), (17)."""
    qv = np.asarray(qv, dtype=float)
    return (q0 * q0 - qv @ qv) * np.eye(3) + 2.0 * np.outer(qv, qv) - 2.0 * q0 * _skew(qv)


def quaternion_from_rotation(R: np.ndarray) -> tuple[float, np.ndarray]:
    """(q0, q_v) of a true rotation, (18)–(19), q0 >= 0 (Shepperd's method for robustness).

    From (17): R - Rᵀ = -4 q0 q_v^× and R + Rᵀ = 2(q0² - |q_v|²) I + 4 q_v q_vᵀ.
    """
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    d = np.array([1.0 + tr, 1.0 + 2 * R[0, 0] - tr, 1.0 + 2 * R[1, 1] - tr, 1.0 + 2 * R[2, 2] - tr])
    k = int(np.argmax(d))
    # 4 q0 q_v = [R23 - R32, R31 - R13, R12 - R21]
    w = np.array([R[1, 2] - R[2, 1], R[2, 0] - R[0, 2], R[0, 1] - R[1, 0]])
    if k == 0:
        q0 = 0.5 * np.sqrt(d[0])
        qv = w / (4.0 * q0)
    else:
        i = k - 1
        qi = 0.5 * np.sqrt(d[k])
        qv = np.empty(3)
        qv[i] = qi
        j, l = (i + 1) % 3, (i + 2) % 3
        qv[j] = (R[i, j] + R[j, i]) / (4.0 * qi)  # 4 q_i q_j
        qv[l] = (R[i, l] + R[l, i]) / (4.0 * qi)
        q0 = w[i] / (4.0 * qi)
        if q0 < 0:
            q0, qv = -q0, -qv
    n = np.sqrt(q0 * q0 + qv @ qv)
    return float(q0 / n), qv / n


def measurable_quaternion(rbar: np.ndarray) -> tuple[float, np.ndarray]:
    """(q̄0, q̄_v) of R̄, (21)–(22), with the sign rule of SPEC §2 so that q̄_v = γ A q_v, γ > 0 (23).

    R̄ is not orthogonal, so no rotation-to-quaternion routine applies: ū is the unit null
    vector of R̄ - I (smallest right singular vector), and its sign is fixed by
    det[ū, x, (R̄ - R̄⁻¹) x] < 0 with x the basis vector least aligned with ū, because
    R̄ - R̄⁻¹ = -4 q0 A q_v^× A⁻¹ makes det[A q_v, x, (R̄ - R̄⁻¹)x] = -4 q0 det(A)|q_v × A⁻¹x|² < 0.
    """
    rbar = np.asarray(rbar, dtype=float)
    tr = min(max(rbar[0, 0] + rbar[1, 1] + rbar[2, 2], -1.0), 3.0)
    q0 = 0.5 * np.sqrt(1.0 + tr)
    _, _, vt = np.linalg.svd(rbar - np.eye(3))
    u = vt[2]
    x = np.zeros(3)
    x[int(np.argmin(np.abs(u)))] = 1.0
    Mx = (rbar - np.linalg.inv(rbar)) @ x
    # det[u, x, Mx] = u · (x × Mx)
    if u @ np.cross(x, Mx) > 0:
        u = -u
    return float(q0), 0.5 * np.sqrt(3.0 - tr) * u
