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

    q̄0 = ½√(1 + tr R̄) and q̄_v = ½ ū √(3 - tr R̄), with tr R̄ clamped to [-1, 3] (see below for
    how 3 - tr R̄ is evaluated). R̄ is not orthogonal, so no rotation-to-quaternion routine applies: ū is the unit null
    vector of R̄ - I (smallest right singular vector), and its sign is fixed by
    det[ū, x, (R̄ - R̄⁻¹) x] < 0 with x the basis vector least aligned with ū, because
    R̄ - R̄⁻¹ = -4 q0 A q_v^× A⁻¹ makes det[A q_v, x, (R̄ - R̄⁻¹)x] = -4 q0 det(A)|q_v × A⁻¹x|² < 0.
    """
    rbar = np.asarray(rbar, dtype=float)
    M = rbar - np.eye(3)
    # 3 - tr R̄ evaluated as E2(R̄ - I), the sum of the principal 2x2 minors of R̄ - I: for any R̄
    # similar to a rotation the two are equal (the eigenvalues of R̄ - I are 0, e^{±iθ} - 1), but
    # E2 is a product of O(θ) entries, free of the cancellation that limits 3 - tr R̄ to ~1e-8 in
    # |q̄_v| near the goal. Clamping E2 to [0, 4] is the SPEC's clamping of tr R̄ to [-1, 3].
    s = (M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0] + M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]
         + M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
    s = min(max(s, 0.0), 4.0)
    q0 = 0.5 * np.sqrt(4.0 - s)
    _, _, vt = np.linalg.svd(M)
    u = vt[2]
    x = np.zeros(3)
    x[int(np.argmin(np.abs(u)))] = 1.0
    Mx = (rbar - np.linalg.inv(rbar)) @ x
    # det[u, x, Mx] = u · (x × Mx)
    if u @ np.cross(x, Mx) > 0:
        u = -u
    return float(q0), 0.5 * np.sqrt(s) * u
