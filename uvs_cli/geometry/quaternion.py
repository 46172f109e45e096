"""Unit quaternions of (17)–(19) and the measurable quaternion (21)–(22) of R̄ = A R A⁻¹.

Convention of (17): R(q) = (q0² - q_vᵀq_v) I + 2 q_v q_vᵀ - 2 q0 q_v^×, q0 >= 0.
"""

from __future__ import annotations

import numpy as np

from .arrays import FloatArray
from .homography import inv3

__all__ = [
    "measurable_quaternion",
    "rotation_from_quaternion",
    "quaternion_from_rotation",
    "smallest_right_singular_vector",
]

_POWER_STEPS = 3
_I3 = np.eye(3)


def _adjugate(m: list[list[float]]) -> list[list[float]]:
    (a, b, c), (d, e, f), (g, h, i) = m
    return [[e * i - f * h, c * h - b * i, b * f - c * e],
            [f * g - d * i, a * i - c * g, c * d - a * f],
            [d * h - e * g, b * g - a * h, a * e - b * d]]


def smallest_right_singular_vector(M: FloatArray) -> FloatArray:
    """Unit v minimising |M v| for a 3x3 M (the last right singular vector; sign arbitrary).

    With M = U Σ Vᵀ, adj(M) = ±V adj(Σ) Uᵀ, so the smallest right singular vector of M is the
    dominant left singular vector of adj(M), with singular value σ2σ3 against σ1σ3: power
    iteration on adj(M) adj(M)ᵀ from its largest column converges by (σ1/σ2)² a step and is exact
    at once when M has rank 2 (the case of R̄ - I). This avoids np.linalg.svd's per-call overhead,
    which dominated the per-frame cost; rank <= 1 falls back to the SVD.
    """
    C = _adjugate(M.tolist())
    (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = C
    norms = [c00 * c00 + c10 * c10 + c20 * c20, c01 * c01 + c11 * c11 + c21 * c21,
             c02 * c02 + c12 * c12 + c22 * c22]
    k = max(range(3), key=norms.__getitem__)
    if not norms[k] > 0.0:
        v: FloatArray = np.linalg.svd(M)[2][2]
        return v
    n = norms[k] ** 0.5
    y0, y1, y2 = C[0][k] / n, C[1][k] / n, C[2][k] / n
    for _ in range(_POWER_STEPS):
        # z = adj(M)ᵀ y, then y = adj(M) z
        z0 = c00 * y0 + c10 * y1 + c20 * y2
        z1 = c01 * y0 + c11 * y1 + c21 * y2
        z2 = c02 * y0 + c12 * y1 + c22 * y2
        y0 = c00 * z0 + c01 * z1 + c02 * z2
        y1 = c10 * z0 + c11 * z1 + c12 * z2
        y2 = c20 * z0 + c21 * z1 + c22 * z2
        n = (y0 * y0 + y1 * y1 + y2 * y2) ** 0.5
        y0, y1, y2 = y0 / n, y1 / n, y2 / n
    y = [y0, y1, y2]
    return np.array(y)


def _skew(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation_from_quaternion(q0: float, qv: FloatArray) -> FloatArray:
    """R(q), (17)."""
    qv = np.asarray(qv, dtype=float)
    return (q0 * q0 - qv @ qv) * np.eye(3) + 2.0 * np.outer(qv, qv) - 2.0 * q0 * _skew(qv)


def quaternion_from_rotation(R: FloatArray) -> tuple[float, FloatArray]:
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


def measurable_quaternion(rbar: FloatArray) -> tuple[float, FloatArray]:
    """(q̄0, q̄_v) of R̄, (21)–(22), with the sign rule of SPEC §2 so that q̄_v = γ A q_v, γ > 0 (23).

    q̄0 = ½√(1 + tr R̄) and q̄_v = ½ ū √(3 - tr R̄), tr R̄ clamped to [-1, 3]; for |q̄_v| the
    factor 3 - tr R̄ is evaluated as E2(R̄ - I) (see the comment in the body).
    R̄ is not orthogonal, so no rotation-to-quaternion routine applies: ū is the unit null
    vector of R̄ - I (its smallest right singular vector), and its sign is fixed by
    det[ū, x, (R̄ - R̄⁻¹) x] < 0 with x the basis vector least aligned with ū, because
    R̄ - R̄⁻¹ = -4 q0 A q_v^× A⁻¹ makes det[A q_v, x, (R̄ - R̄⁻¹)x] = -4 q0 det(A)|q_v × A⁻¹x|² < 0.
    """
    rbar = np.asarray(rbar, dtype=float)
    M = rbar - _I3
    # 3 - tr R̄ evaluated as E2(R̄ - I), the sum of the principal 2x2 minors of R̄ - I: for any R̄
    # similar to a rotation the two are equal (the eigenvalues of R̄ - I are 0, e^{±iθ} - 1), but
    # E2 is a product of O(θ) entries, free of the cancellation that limits 3 - tr R̄ to ~1e-8 in
    # |q̄_v| near the goal (it would leave a ~1e-8 rad dither in the closed loop). Clamping E2 to
    # [0, 4] mirrors the SPEC's clamping of tr R̄ to [-1, 3].
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = M.tolist()
    s = m00 * m11 - m01 * m10 + m00 * m22 - m02 * m20 + m11 * m22 - m12 * m21
    s = min(max(s, 0.0), 4.0)
    tr = min(max(m00 + m11 + m22 + 3.0, -1.0), 3.0)
    q0 = 0.5 * np.sqrt(1.0 + tr)  # (21)
    u = smallest_right_singular_vector(M)
    ul = u.tolist()
    a0, a1, a2 = abs(ul[0]), abs(ul[1]), abs(ul[2])
    k = 0 if (a0 <= a1 and a0 <= a2) else (1 if a1 <= a2 else 2)
    # Mx = (R̄ - R̄⁻¹) e_k; det[u, e_k, Mx] = u · (e_k × Mx)
    Mx = (rbar[:, k] - inv3(rbar)[:, k]).tolist()
    j, l = (k + 1) % 3, (k + 2) % 3
    if ul[l] * Mx[j] - ul[j] * Mx[l] > 0:
        u = -u
    return float(q0), (0.5 * np.sqrt(s)) * u
