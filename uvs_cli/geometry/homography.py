"""Homogeneous DLT with conditioning, used for R̄ (11)–(16) and for the pixel homography G.

Rows are homogeneous 3-vectors and may be points at infinity (third coordinate 0), so nothing
here ever divides by a third coordinate except to condition the finite points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import BoolArray, FloatArray

__all__ = ["dlt", "dlt4_batch", "dlt_batch", "normalize_h", "conditioning", "conditioning_many", "inv3", "DltSource", "dlt_source",
           "dlt_from", "dlt_from_many"]

# A row counts as finite when |w| exceeds this fraction of its norm; others are only scaled.
_FINITE_TOL = 1e-9
# Below this |det| of the unit-normalised first three rows the 4-point closed form is unsafe.
_BASIS_TOL = 1e-10


def normalize_h(v: FloatArray) -> FloatArray:
    """Unit-norm rows (homogeneous vectors up to scale); a single vector is normalised too."""
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:
        unit: FloatArray = v / np.sqrt(v @ v)
        return unit
    rows: FloatArray = v / np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
    return rows


def inv3(m: FloatArray) -> FloatArray:
    """Inverse of a 3x3 matrix by the adjugate (small-matrix fast path; no pivoting needed for
    the well-scaled matrices used here)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    r = 1.0 / (a * A + b * B + c * C)
    return np.array([[A * r, (c * h - b * i) * r, (b * f - c * e) * r],
                     [B * r, (a * i - c * g) * r, (c * d - a * f) * r],
                     [C * r, (b * g - a * h) * r, (a * e - b * d) * r]])


def _median(x: list[float]) -> float:
    s = sorted(x)
    k = len(s) // 2
    return s[k] if len(s) % 2 else 0.5 * (s[k - 1] + s[k])


def conditioning(x: FloatArray) -> FloatArray:
    """Hartley-style similarity T for homogeneous rows x (n,3), robust to points at infinity.

    Translation and scale come from the finite rows only, with medians so that a few very far
    (near-infinite) vanishing points do not swamp the others; rows at infinity are unaffected
    by the translation. With no finite row, T = I (the rows are then only unit-normalised).
    """
    w = x[:, 2]
    if (w == 1.0).all() and np.abs(x[:, :2]).max(initial=0.0) < 1e8:
        xy = x[:, :2]                       # pixels as given (finite, w = 1): the same as below
    elif (finite := np.abs(w) > _FINITE_TOL * np.sqrt(np.einsum("ij,ij->i", x, x))).all():
        xy = x[:, :2] / w[:, None]
    elif finite.any():
        xy = x[finite, :2] / w[finite, None]
    else:
        return np.eye(3)
    cx, cy = _median(xy[:, 0].tolist()), _median(xy[:, 1].tolist())
    d = _median(np.hypot(xy[:, 0] - cx, xy[:, 1] - cy).tolist())
    s = 1.4142135623730951 / d if d > 0 else 1.0
    return np.array([[s, 0.0, -s * cx], [0.0, s, -s * cy], [0.0, 0.0, 1.0]])


def conditioning_many(x: FloatArray) -> FloatArray:
    """:func:`conditioning` of each of K row sets (K,n,3) at once: (K,3,3), the same numbers
    (the medians of sorted rows, as _median takes them). Pixel rows (w = 1, finite) are
    conditioned as one array program; any other set as conditioning does it."""
    x = np.asarray(x, dtype=float)
    K, n = x.shape[:2]
    if not n or not (x[..., 2] == 1.0).all() or not np.abs(x[..., :2]).max(initial=0.0) < 1e8:
        return np.array([conditioning(r) for r in x]).reshape(K, 3, 3)
    k = n // 2

    def median(v: FloatArray) -> FloatArray:
        v = np.sort(v, axis=1)
        return v[:, k] if n % 2 else 0.5 * (v[:, k - 1] + v[:, k])
    cx, cy = median(x[..., 0]), median(x[..., 1])
    d = median(np.hypot(x[..., 0] - cx[:, None], x[..., 1] - cy[:, None]))
    with np.errstate(divide="ignore"):
        s = np.where(d > 0, 1.4142135623730951 / d, 1.0)
    T = np.zeros((K, 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = s
    T[:, 0, 2], T[:, 1, 2], T[:, 2, 2] = -s * cx, -s * cy, 1.0
    return T


def _dlt_lstsq(src: FloatArray, dst: FloatArray) -> FloatArray:
    """Unconditioned DLT on unit rows: least-squares h of dst_i × (H src_i) = 0, all three rows.

    Using all three cross-product rows (instead of Hartley's two) keeps the system full rank
    when a dst row has third coordinate 0. The stacked 3n×9 system M never needs forming: with
    unit d_i, MᵀM = Σ_i (I - d_i d_iᵀ) ⊗ s_i s_iᵀ, so h is the eigenvector of that 9×9 matrix
    for its smallest eigenvalue (cost independent of n; the rows are conditioned, so squaring
    the condition number of M costs no useful accuracy). Also for stacks (K,n,3) -> (K,3,3).
    """
    return _dlt_lstsq_s(np.swapaxes(src, -1, -2) @ src, src, dst)


def _dlt_lstsq_s(S: FloatArray, src: FloatArray, dst: FloatArray) -> FloatArray:
    """_dlt_lstsq with S = srcᵀ src given (the source side, when it is used again)."""
    P = (dst[..., :, :, None] * src[..., :, None, :]).reshape(*src.shape[:-2], -1, 9)  # d_a s_b
    N = -(np.swapaxes(P, -1, -2) @ P)
    for k in (0, 3, 6):
        N[..., k:k + 3, k:k + 3] += S
    _, vecs = np.linalg.eigh(N)
    return vecs[..., :, 0].reshape(*src.shape[:-2], 3, 3)


Basis = list[list[float]]


def _basis_inv_and_basis(x: list[list[float]]) -> tuple[Basis, Basis] | None:
    """Projective basis B of 4 homogeneous points (B e_i ~ x_i, B (1,1,1)ᵀ ~ x_4) as python floats.

    Returns (B, B⁻¹) as nested lists, or None when three of the points are (nearly) collinear,
    judged scale-free on the unit-normalised rows.
    """
    (a, d, g), (b, e, h), (c, f, i), (x0, x1, x2) = x  # columns of X = [x1 x2 x3]
    A_, B_, C_ = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A_ + b * B_ + c * C_
    norms = [(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) ** 0.5 for r in x]
    if abs(det) < _BASIS_TOL * norms[0] * norms[1] * norms[2]:
        return None
    inv = [[A_ / det, (c * h - b * i) / det, (b * f - c * e) / det],
           [B_ / det, (a * i - c * g) / det, (c * d - a * f) / det],
           [C_ / det, (b * g - a * h) / det, (a * e - b * d) / det]]
    lam = [inv[r][0] * x0 + inv[r][1] * x1 + inv[r][2] * x2 for r in range(3)]
    if min(abs(lam[r]) * norms[r] for r in range(3)) < _BASIS_TOL * norms[3]:
        return None
    X = [[a, b, c], [d, e, f], [g, h, i]]
    B = [[X[r][k] * lam[k] for k in range(3)] for r in range(3)]
    Binv = [[inv[k][r] / lam[k] for r in range(3)] for k in range(3)]
    return B, Binv


def dlt(src: FloatArray, dst: FloatArray) -> FloatArray:
    """H (3,3) with dst_i ~ H src_i for n >= 4 homogeneous correspondences (least squares n > 4).

    Conditioned: H = T_dst⁻¹ · DLT(T_src src, T_dst dst) · T_src, each conditioned row
    unit-normalised so that points at infinity and finite points weigh alike. For n = 4 in
    general position the DLT has the unique exact solution, so it is computed in closed form
    through the projective bases of the two point sets (same H, no SVD; conditioning cannot
    change an exact interpolant). Returned with unit Frobenius norm (scale and sign arbitrary).
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.ndim != 2 or src.shape[1] != 3 or src.shape != dst.shape or src.shape[0] < 4:
        raise ValueError(f"dlt needs two (n,3) arrays with n >= 4, got {src.shape} and {dst.shape}")
    if src.shape[0] == 4:
        bs, bd = _basis_inv_and_basis(src.tolist()), _basis_inv_and_basis(dst.tolist())
        if bs is not None and bd is not None:
            H4: FloatArray = np.array(bd[0]) @ np.array(bs[1])
            unit4: FloatArray = H4 / np.sqrt(np.einsum("ij,ij->", H4, H4))
            return unit4
    return _dlt_conditioned(dlt_source(src), dst)


@dataclass(frozen=True)
class DltSource:
    """The source side of :func:`dlt` (its rows, their conditioning T, the conditioned unit
    rows and their scatter), for one point set mapped to many: a board's grid corners, the same
    in every frame that sees those corners. ``dlt_from(dlt_source(src), dst)`` is
    ``dlt(src, dst)``, the same numbers."""
    src: FloatArray
    T: FloatArray
    unit: FloatArray
    S: FloatArray


def dlt_source(src: FloatArray) -> DltSource:
    """The DltSource of src (n,3), n >= 4."""
    src = np.asarray(src, dtype=float)
    if src.ndim != 2 or src.shape[1] != 3 or src.shape[0] < 4:
        raise ValueError(f"dlt needs an (n,3) array with n >= 4, got {src.shape}")
    T = conditioning(src)
    unit = normalize_h(src @ T.T)
    return DltSource(src, T, unit, unit.T @ unit)


def dlt_from(source: DltSource, dst: FloatArray) -> FloatArray:
    """dlt(source.src, dst)."""
    dst = np.asarray(dst, dtype=float)
    if dst.shape != source.src.shape:
        raise ValueError(f"dlt needs two (n,3) arrays with n >= 4, got {source.src.shape} and {dst.shape}")
    if len(dst) == 4:
        return dlt(source.src, dst)
    return _dlt_conditioned(source, dst)


def dlt_from_many(sources: "list[DltSource]", dsts: "list[FloatArray]") -> list[FloatArray]:
    """dlt_from of each (source, dst): the least-squares ones with as many points solved as one
    stack (a frame's boards, fitted together), the same numbers to rounding."""
    out: list[FloatArray | None] = [None] * len(sources)
    groups: dict[int, list[int]] = {}
    for i, (src, dst) in enumerate(zip(sources, dsts)):
        dst = np.asarray(dst, dtype=float)
        if dst.shape != src.src.shape or len(dst) == 4:
            out[i] = dlt_from(src, dst)
        else:
            groups.setdefault(len(dst), []).append(i)
    for idx in groups.values():
        if len(idx) == 1:
            out[idx[0]] = _dlt_conditioned(sources[idx[0]], np.asarray(dsts[idx[0]], dtype=float))
            continue
        dst = np.array([dsts[i] for i in idx], dtype=float)
        Td = conditioning_many(dst)
        dn = dst @ np.swapaxes(Td, 1, 2)
        dn = dn / np.sqrt(np.einsum("kni,kni->kn", dn, dn))[:, :, None]
        Hn = _dlt_lstsq_s(np.array([sources[i].S for i in idx]), np.array([sources[i].unit for i in idx]), dn)
        s_, tx, ty = Td[:, 0, 0], Td[:, 0, 2], Td[:, 1, 2]
        Td_inv = np.zeros_like(Td)
        Td_inv[:, 0, 0] = Td_inv[:, 1, 1] = 1.0 / s_
        Td_inv[:, 0, 2], Td_inv[:, 1, 2], Td_inv[:, 2, 2] = -tx / s_, -ty / s_, 1.0
        H = Td_inv @ Hn @ np.array([sources[i].T for i in idx])
        H = H / np.sqrt(np.einsum("kij,kij->k", H, H))[:, None, None]
        for j, i in enumerate(idx):
            out[i] = H[j]
    return out  # type: ignore[return-value]


def _dlt_conditioned(source: DltSource, dst: FloatArray) -> FloatArray:
    """The least-squares branch of dlt (n > 4, or 4 points without a projective basis)."""
    Td = conditioning(dst)
    Hn = _dlt_lstsq_s(source.S, source.unit, normalize_h(dst @ Td.T))
    # T_dst⁻¹ for a similarity [[s,0,tx],[0,s,ty],[0,0,1]] is closed form
    s, tx, ty = Td[0, 0], Td[0, 2], Td[1, 2]
    Td_inv = np.array([[1.0 / s, 0.0, -tx / s], [0.0, 1.0 / s, -ty / s], [0.0, 0.0, 1.0]])
    H: FloatArray = Td_inv @ Hn @ source.T
    unit: FloatArray = H / np.sqrt(np.einsum("ij,ij->", H, H))
    return unit


def _bases_batch(x: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
    """:func:`_basis_inv_and_basis` of K point sets (K,4,3): (B, B⁻¹, usable) with the same
    degeneracy tests (an unusable set has arbitrary B)."""
    x1, x2, x3, x4 = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    inv = np.stack([np.cross(x2, x3), np.cross(x3, x1), np.cross(x1, x2)], axis=1)  # rows
    det = np.einsum("ki,ki->k", x1, inv[:, 0])
    norms = np.sqrt(np.einsum("kni,kni->kn", x, x))
    ok = np.abs(det) >= _BASIS_TOL * norms[:, 0] * norms[:, 1] * norms[:, 2]
    inv = inv / np.where(ok, det, 1.0)[:, None, None]
    lam = np.einsum("kij,kj->ki", inv, x4)
    ok &= np.min(np.abs(lam) * norms[:, :3], axis=1) >= _BASIS_TOL * norms[:, 3]
    lam = np.where(ok[:, None], lam, 1.0)
    B = x[:, :3].transpose(0, 2, 1) * lam[:, None, :]
    return B, inv / lam[:, :, None], ok


def dlt4_batch(src: FloatArray, dst: FloatArray) -> tuple[FloatArray, BoolArray]:
    """The 4-point closed form of :func:`dlt` for K sets (K,4,3) at once: (H (K,3,3) with unit
    Frobenius norm, usable (K,)); a set that is not usable needs :func:`dlt` itself."""
    Bs, Bs_inv, ok_s = _bases_batch(np.asarray(src, float))
    Bd, _, ok_d = _bases_batch(np.asarray(dst, float))
    H = Bd @ Bs_inv
    units: FloatArray = H / np.sqrt(np.einsum("kij,kij->k", H, H))[:, None, None]
    return units, ok_s & ok_d


def dlt_batch(src: FloatArray, dst: FloatArray) -> FloatArray:
    """:func:`dlt` (least squares, n > 4 points) of K sets (K,n,3) at once."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    Ts = conditioning_many(src)
    Td = conditioning_many(dst)
    sn = src @ Ts.transpose(0, 2, 1)
    dn = dst @ Td.transpose(0, 2, 1)
    sn = sn / np.sqrt(np.einsum("kni,kni->kn", sn, sn))[:, :, None]
    dn = dn / np.sqrt(np.einsum("kni,kni->kn", dn, dn))[:, :, None]
    H: FloatArray = np.linalg.inv(Td) @ _dlt_lstsq(sn, dn) @ Ts
    units: FloatArray = H / np.sqrt(np.einsum("kij,kij->k", H, H))[:, None, None]
    return units
