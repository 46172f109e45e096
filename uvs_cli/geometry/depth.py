"""Depth ratios α_i = z*/z_i from the pixel homography of the coplanar points and R̄ (SPEC §2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import FloatArray
from .homography import dlt, inv3

__all__ = ["pixel_homography", "depth_ratios", "rank_one_scale", "rank_one_scale_many", "RankOneScale",
           "RankOneRequest", "depth_system", "alpha_of", "rigid_transfer_px"]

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
    """(f, f', f'') of f(λ) = σ₂² + σ₃² of N = M − λI = ‖N‖² − σ₁², exactly (_stationarity_many
    of one matrix)."""
    f, fp, fpp = _stationarity_many(np.asarray(M, float)[None], np.array([float(lam)]))
    return float(f[0]), float(fp[0]), float(fpp[0])


def _stationarity_many(M: FloatArray, lam: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(f, f', f'') of f(λ) = σ₂² + σ₃² of N = M − λI = ‖N‖² − σ₁², exactly, for a stack of
    matrices M (k,3,3) each at its own λ (k,).

    dN/dλ = −I, so dσ₁ = −u₁ᵀv₁ and f' = −2 tr N + 2 σ₁ u₁ᵀv₁, zero at the fixed point
    λ = (tr M − σ₁ u₁ᵀv₁)/3. f'' = 6 + 2 d(σ₁ u₁ᵀv₁)/dλ, from the derivatives of the leading
    singular vectors (with a_ij = u_iᵀ v_j and j over the two smaller singular values):
    d(u₁ᵀv₁)/dλ = −Σ_j [σ₁ (a_j1² + a_1j²) + 2 σ_j a_j1 a_1j] / (σ₁² − σ_j²). f'' is nan where
    σ₁ is not simple."""
    N = M - lam[:, None, None] * np.eye(3)
    U, S, Vt = np.linalg.svd(N)
    a = np.swapaxes(U, 1, 2) @ np.swapaxes(Vt, 1, 2)
    f = S[:, 1] ** 2 + S[:, 2] ** 2
    fp = -2.0 * (N[:, 0, 0] + N[:, 1, 1] + N[:, 2, 2]) + 2.0 * S[:, 0] * a[:, 0, 0]
    da = np.zeros(len(M))
    simple = np.ones(len(M), bool)
    for j in (1, 2):
        gap = S[:, 0] ** 2 - S[:, j] ** 2
        simple &= gap > 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            da = da - (S[:, 0] * (a[:, j, 0] ** 2 + a[:, 0, j] ** 2) + 2.0 * S[:, j] * a[:, j, 0] * a[:, 0, j]) / gap
    fpp = np.where(simple, 6.0 + 2.0 * (-a[:, 0, 0] ** 2 + S[:, 0] * da), np.nan)
    return f, fp, fpp


def rank_one_scale(M: np.ndarray, lam0: float | None = None) -> RankOneScale:
    """λ minimising σ₂² + σ₃² of M − λI (SPEC §2: M = R̄⁻¹G = λ(I + b cᵀ), so the true λ
    leaves M − λI of rank one).

    The stationary point is the fixed point λ = (tr M − σ₁ u₁ᵀv₁)/3; iterating it converges
    only linearly (about halving the error a step), so it is solved by Newton's method on
    f'(λ) = 0 with the exact f'' (_stationarity), started from the median eigenvalue (the
    earlier rule, exact for exact data) and safeguarded: where f'' is not positive, or Newton's
    step does not lower f, the fixed-point step (a descent step: it minimises over λ with the
    rank-one part held) is taken instead. Converged when the step is below XTOL of λ.
    (rank_one_scale_many of one matrix: a frame alone and in a batch get the same bits.)"""
    return rank_one_scale_many(np.asarray(M, dtype=float)[None], None if lam0 is None else [lam0])[0]


def rank_one_scale_many(Ms: FloatArray, lam0: "list[float] | None" = None) -> list[RankOneScale]:
    """rank_one_scale of each of a stack of matrices (k,3,3), every one taking the steps it
    takes alone (the same Newton or fixed-point step, test and count), all at once. A matrix
    with a non-finite entry gets λ = nan, not converged."""
    M = np.asarray(Ms, dtype=float).reshape(-1, 3, 3)
    k = len(M)
    out: list[RankOneScale | None] = [None] * k
    # a matrix with a non-finite entry has no λ (nan, not converged) and leaves the rest alone
    finite = np.all(np.isfinite(M), axis=(1, 2))
    live = np.flatnonzero(finite)
    for i in np.flatnonzero(~finite):
        out[i] = RankOneScale(float("nan"), float("nan"), 0, False)
    if lam0 is None:
        lam = np.sort(np.linalg.eigvals(M[live]).real, axis=1)[:, 1]
    else:
        lam = np.array(lam0, dtype=float).reshape(k)[live]
    norm2 = np.sum(M * M, axis=(1, 2))
    norm2 = np.where(norm2 != 0.0, norm2, 1.0)
    f, fp, fpp = _stationarity_many(M[live], lam)
    for it in range(1, MAX_ITERATIONS + 1):
        if not live.size:
            break
        fixed = -fp / 6.0                       # λ ← (tr M − σ₁ u₁ᵀv₁)/3
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(np.isfinite(fpp) & (fpp > 0.0), -fp / fpp, fixed)
        done = np.abs(step) <= XTOL * np.maximum(np.abs(lam), 1e-300)
        if done.any():
            d = np.flatnonzero(done)
            lam_d = lam[d] + step[d]
            f_d = _stationarity_many(M[live[d]], lam_d)[0]
            for j, i in enumerate(live[d]):
                out[i] = RankOneScale(float(lam_d[j]), float(f_d[j] / norm2[i]), it, True)
        keep = ~done
        live, lam, f, fp, fixed, step = live[keep], lam[keep], f[keep], fp[keep], fixed[keep], step[keep]
        if not live.size:
            break
        cf, cfp, cfpp = _stationarity_many(M[live], lam + step)
        # Newton's step is kept when it lowers f or |f'| (at the rounding floor f no longer
        # resolves the step, while |f'| still falls quadratically)
        back = ~((cf <= f) | (np.abs(cfp) < np.abs(fp))) & (step != fixed)
        if back.any():
            b = np.flatnonzero(back)
            step[b] = fixed[b]
            cf[b], cfp[b], cfpp[b] = _stationarity_many(M[live[b]], lam[b] + step[b])
        broke = ~np.isfinite(cf)
        for q in np.flatnonzero(broke):
            out[int(live[q])] = RankOneScale(float(lam[q]), float(f[q] / norm2[live[q]]), MAX_ITERATIONS, False)
        go = ~broke
        live, lam = live[go], lam[go] + step[go]
        f, fp, fpp = cf[go], cfp[go], cfpp[go]
    for j, i in enumerate(live):
        out[i] = RankOneScale(float(lam[j]), float(f[j] / norm2[i]), MAX_ITERATIONS, False)
    return out  # type: ignore[return-value]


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
    M, den = depth_system(G, rbar, p_des)
    return alpha_of(rank_one_scale(M).lam, den)


def depth_system(G: np.ndarray, rbar: np.ndarray, p_des: np.ndarray) -> tuple[FloatArray, FloatArray]:
    """(M, d) of depth_ratios: M = T R̄⁻¹ G T⁻¹ in the conditioned desired pixels, whose
    rank_one_scale is λ, and d_i = e3ᵀ G p_i*; then α_i = λ / d_i (alpha_of). Split so that many
    frames' λ can be solved together (rank_one_scale_many)."""
    p = np.asarray(p_des, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"points must be (n,2) or (n,3), got {p.shape}")
    if p.shape[1] == 3:
        p = p[:, :2] / p[:, 2:3]  # desired pixels are finite points; α refers to [u*, v*, 1]
    T = _conditioning(p)
    M: FloatArray = T @ inv3(rbar) @ G @ inv3(T)
    den: FloatArray = p @ G[2, :2] + G[2, 2]
    return M, den


def alpha_of(lam: float, den: FloatArray) -> FloatArray:
    """α_i = λ / d_i (depth_system)."""
    alpha: FloatArray = lam / den
    return alpha


@dataclass(frozen=True)
class RankOneRequest:
    """rank_one_scale(M) asked for by a computation that batched.drive runs with others."""
    M: FloatArray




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
