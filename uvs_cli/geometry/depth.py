"""Depth ratios α_i = z*/z_i from the pixel homography of the coplanar points and R̄ (SPEC §2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import FloatArray
from .homography import dlt, inv3

__all__ = ["pixel_homography", "depth_ratios", "rank_one_scale", "RankOneScale", "rigid_transfer_px"]

MAX_ITERATIONS = 50       # Newton from the eigenvalue start takes 2–6 on bench scenes
XTOL = 1e-13              # relative step of λ below which it is converged (rounding is ~1e-16)


def _homogeneous(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"points must be (n,2) or (n,3), got {p.shape}")
    if p.shape[1] == 2:
        q = np.ones((p.shape[0], 3))
        q[:, :2] = p
        return q
    return p


def pixel_homography(p_des: np.ndarray, p_cur: np.ndarray) -> np.ndarray:
    """G (any scale) with p_cur_i ~ G p_des_i for n >= 4 coplanar points (least squares n > 4)."""
    return dlt(_homogeneous(p_des), _homogeneous(p_cur))


@dataclass(frozen=True)
class RankOneScale:
    lam: float            # λ: M − λI closest to rank one
    residual: float       # σ₂² + σ₃² of M − λI, relative to ‖M‖² (0 for exact data)
    iterations: int
    converged: bool


def _stationarity(M: np.ndarray, lam: float) -> tuple[float, float, float]:
    """(f, f', f'') of f(λ) = σ₂² + σ₃² of N = M − λI = ‖N‖² − σ₁², exactly.

    dN/dλ = −I, so dσ₁ = −u₁ᵀv₁ and f' = −2 tr N + 2 σ₁ u₁ᵀv₁, zero at the fixed point
    λ = (tr M − σ₁ u₁ᵀv₁)/3. f'' = 6 + 2 d(σ₁ u₁ᵀv₁)/dλ, from the derivatives of the leading
    singular vectors (with a_ij = u_iᵀ v_j and j over the two smaller singular values):
    d(u₁ᵀv₁)/dλ = −Σ_j [σ₁ (a_j1² + a_1j²) + 2 σ_j a_j1 a_1j] / (σ₁² − σ_j²)."""
    N = M - lam * np.eye(3)
    U, S, Vt = np.linalg.svd(N)
    a = U.T @ Vt.T
    f = float(S[1] ** 2 + S[2] ** 2)
    fp = float(-2.0 * np.trace(N) + 2.0 * S[0] * a[0, 0])
    da = 0.0
    for j in (1, 2):
        gap = S[0] ** 2 - S[j] ** 2
        if gap <= 0.0:
            return f, fp, float("nan")
        da -= (S[0] * (a[j, 0] ** 2 + a[0, j] ** 2) + 2.0 * S[j] * a[j, 0] * a[0, j]) / gap
    fpp = float(6.0 + 2.0 * (-a[0, 0] ** 2 + S[0] * da))
    return f, fp, fpp


def rank_one_scale(M: np.ndarray, lam0: float | None = None) -> RankOneScale:
    """λ minimising σ₂² + σ₃² of M − λI (SPEC §2: M = R̄⁻¹G = λ(I + b cᵀ), so the true λ
    leaves M − λI of rank one).

    The stationary point is the fixed point λ = (tr M − σ₁ u₁ᵀv₁)/3; iterating it converges
    only linearly (about halving the error a step), so it is solved by Newton's method on
    f'(λ) = 0 with the exact f'' (_stationarity), started from the median eigenvalue (the
    earlier rule, exact for exact data) and safeguarded: where f'' is not positive, or Newton's
    step does not lower f, the fixed-point step (a descent step: it minimises over λ with the
    rank-one part held) is taken instead. Converged when the step is below XTOL of λ."""
    M = np.asarray(M, dtype=float)
    lam = float(sorted(np.linalg.eigvals(M).real.tolist())[1]) if lam0 is None else float(lam0)
    norm2 = float(np.sum(M * M)) or 1.0
    f, fp, fpp = _stationarity(M, lam)
    for it in range(1, MAX_ITERATIONS + 1):
        fixed = -fp / 6.0                       # λ ← (tr M − σ₁ u₁ᵀv₁)/3
        step = -fp / fpp if np.isfinite(fpp) and fpp > 0.0 else fixed
        if abs(step) <= XTOL * max(abs(lam), 1e-300):
            lam += step
            f = _stationarity(M, lam)[0]
            return RankOneScale(lam, f / norm2, it, True)
        cand = _stationarity(M, lam + step)
        # Newton's step is kept when it lowers f or |f'| (at the rounding floor f no longer
        # resolves the step, while |f'| still falls quadratically)
        if not (cand[0] <= f or abs(cand[1]) < abs(fp)) and step != fixed:
            step = fixed
            cand = _stationarity(M, lam + step)
        if not np.isfinite(cand[0]):
            break
        lam += step
        f, fp, fpp = cand
    return RankOneScale(lam, f / norm2, MAX_ITERATIONS, False)


def _conditioning(p: np.ndarray) -> np.ndarray:
    """T (a similarity) moving the finite points p (n,2) to mean 0 and mean distance √2."""
    c = p.mean(axis=0)
    s = float(np.mean(np.linalg.norm(p - c, axis=1)))
    s = np.sqrt(2.0) / s if s > 0 else 1.0
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def depth_ratios(G: np.ndarray, rbar: np.ndarray, p_des: np.ndarray) -> np.ndarray:
    """α_i = 1 / (e3ᵀ (G/λ) p_i*) for the rows of p_des (n,2|3) (SPEC §2).

    The true G is A H A⁻¹ = R̄ (I + b cᵀ) up to a scale λ, so M = R̄⁻¹ G = λ (I + b cᵀ) and
    M − λI has rank one: λ is the value that leaves it closest to rank one (rank_one_scale).
    The median of M's eigenvalues (λ, λ, λ(1 + cᵀb)) is λ too for exact data, but when the
    camera hardly moves along the plane's normal (cᵀb ≈ 0) the three nearly coincide, M is
    close to a defective matrix and its eigenvalues move by the square root of G's noise.

    λ is the same in any coordinates (T M T⁻¹ − λI = T (M − λI) T⁻¹), but the least-squares
    sense of "closest" is not: it is taken in the coordinates of the conditioned desired
    pixels (T), where the entries of M are of one order and its noise is about isotropic
    (in raw pixels the translation column's entries are hundreds of times the others). The
    caller must check α_i > 0 (a non-positive value means the measurement is unusable).
    """
    p = np.asarray(p_des, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"points must be (n,2) or (n,3), got {p.shape}")
    if p.shape[1] == 3:
        p = p[:, :2] / p[:, 2:3]  # desired pixels are finite points; α refers to [u*, v*, 1]
    T = _conditioning(p)
    M = T @ inv3(rbar) @ G @ inv3(T)
    lam = rank_one_scale(M).lam
    alpha: FloatArray = lam / (p @ G[2, :2] + G[2, 2])
    return alpha


def rigid_transfer_px(G: np.ndarray, rbar: np.ndarray, p_des: np.ndarray, p_cur: np.ndarray) -> np.ndarray:
    """(n,) pixel distance from each p_cur_i to p_des_i carried by the homography nearest G that
    a rigid motion with rotation R̄ allows: λ R̄ (I + b cᵀ) (SPEC §2), with λ from
    rank_one_scale and b cᵀ the leading singular part of R̄⁻¹G/λ − I, both in the conditioned
    desired pixels (as depth_ratios takes them).

    G alone is any homography (8 degrees of freedom); the rigid form given R̄ has 6 (λ, b, c up
    to their product's scale), so a plane whose G implies another rotation than the R̄ the
    other planes give (a face's track that turned on the face, or onto something else) is off
    here by pixels, while an exact G is carried exactly (0). A track sliding along its plane
    without turning is still a rigid motion of that plane, and is not seen. The rank-one part
    is the algebraic nearest, not the pixel-optimal one: this bounds the best rigid transfer
    from above, which is the safe side for a check that refuses."""
    pd = np.asarray(p_des, dtype=float)[:, :2]
    pc = np.asarray(p_cur, dtype=float)[:, :2]
    T = _conditioning(pd)
    Ti = inv3(T)
    M = T @ inv3(rbar) @ G @ Ti
    lam = rank_one_scale(M).lam
    U, S, Vt = np.linalg.svd(M / lam - np.eye(3))
    model = np.asarray(rbar, float) @ Ti @ (np.eye(3) + S[0] * np.outer(U[:, 0], Vt[0])) @ T
    q = np.column_stack([pd, np.ones(len(pd))]) @ model.T
    with np.errstate(divide="ignore", invalid="ignore"):
        err: FloatArray = np.linalg.norm(q[:, :2] / q[:, 2:3] - pc, axis=1)
    return err
