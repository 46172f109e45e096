"""Is this R̄ a reconstruction, or noise? The validity rules of SPEC §2, as pure math.

Every estimator of every target kind hands the same evidence to the rules (applied by
geometry.validity_rules): its R̄, the oriented vanishing points of both images, the pixel
points of each family line, the image conditionings, and the measured corner noise. The rules,
in the order they are applied:

1. ``bad_fit`` — the measured corner noise is plausible, and R̄ explains the lines.
   *Corner noise* σ̂ (px) is measured on the frame itself from whatever redundancy it has (each
   plane's homography through more than four points: SSE / (2n − 8), pooled over planes and
   both images). Above ``SIGMA_MAX_PX`` some corner is not where its plane puts it (a swapped or
   mislabelled corner). σ = max(σ̂, floor); with no redundancy σ = ``SIGMA_PRIOR_PX``. The floor
   is ``SIGMA_FLOOR_PX`` for printed board corners and ``SIGMA_PRIOR_PX`` for the points of a
   ``kind: points`` target: a clicked point's error against the true 3-D structure is the same
   in every frame, so a homography between two frames cannot measure it, but lines through
   such points are bent by it.
   *Line residual*: each family line of the current image must point at the predicted
   vanishing point v̂ = R̄ vp*: the perpendicular distances of the line's m points to the line
   through their centroid towards v̂. Under the null hypothesis (only corner noise) each line
   contributes σ² χ²(m − 1) from its own points plus about one more σ² χ²(1) from the error of
   the prediction (a direction estimated from all lines of both images, no worse than one
   line's), so Σ r² / σ² ≲ χ²(ν), ν = Σ m. The bound is RMS ≤ ``MARGIN`` · σ · √(q(ν)/ν)
   with q the χ² quantile at z = ``Z`` (Wilson–Hilferty), RMS = √(Σ r² / ν).
2. ``not_a_rotation`` — X = T R̄ T⁻¹ / cbrt(det) must have eigenvalues 1, e^{±iθ}: the defect
   max_i ||λ_i| − 1| together with |λ_1 − 1| for the real eigenvalue nearest 1. Its tolerance is
   first-order propagation of σ: each family's vanishing point has, in the conditioned frame,
   the covariance of the least-squares common point of its lines (below); a numerical Jacobian
   of the DLT (11)–(16) turns each principal axis of each covariance into a one-sigma change
   δX_k (independent, so E‖δX‖² = Σ‖δX_k‖², reported as ``rbar_noise``), and central
   differences of the eigenvalue moduli along the δX_k give their standard deviation s. The
   tolerance is ``Z`` · ``MARGIN`` · s. The DLT is the least accurate of the estimators, so its
   noise bounds every better one's (conservative: a refusal is certain, an acceptance is not).
   (1, μ, 1/μ) has the characteristic-polynomial invariant of a rotation (c2 = tr), which is
   why a trace-and-determinant test alone is not enough.
3. ``flipped_vanishing_point`` — R̄ maps each oriented vp* to +λ vp: the cosine between
   T vp and T R̄ vp* (T the current image's conditioning; the sign of λ does not depend on T)
   must be positive. A flipped direction gives a cosine near −1, a correct one near +1, so
   the sign has a wide margin on both sides.
4. ``not_a_rotation`` (q̄) — (21)–(22) give a unit q̄ only by clamping q̄0² = (1 + tr)/4 and
   |q̄_v|² = E2/4 to [0, 1]; the amount clamped away must be within ``Z`` · ``MARGIN`` times
   the propagated standard deviation of (tr, E2)/4. (A frame with tr R̄ > 3 otherwise reports
   q̄_v = 0, "at the goal", whatever the true rotation.)

Covariance of a common point (first order). A line fitted through m points with normal n,
direction d and centroid c (conditioned pixels, noise σ_c = s σ per coordinate) meets a
homogeneous v with residual r = l·v = n·(v_xy − v_z c) + v_z (n·c + l_3). The offset at the
centroid has variance σ_c²/m and the normal's angle σ_c²/Σ t_k² (t_k the positions along the
line), independently, so var r = σ_c² (v_z²/m + (d·(v_xy − v_z c))² / Σ t_k²). The least-squares
point moves by δv = −M⁺ Lᵀ δr with M = LᵀL restricted to the plane ⟂ v, so
Cov v = M⁺ Lᵀ diag(var r) L M⁺.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import numpy.typing as npt

from ..status import Status
from .arrays import BoolArray, FloatArray, IntArray

__all__ = ["RULES", "Verdict", "chi2_quantile", "eigen_defect", "eigen_defects", "pooled_sigma",
           "vp_covariance", "vp_covariances", "vp_covariances_flat", "orientation_cosines",
           "line_residuals", "line_residuals_batch", "quaternion_defect", "quaternion_defects",
           "moduli", "qsigned", "det1", "SIGMA_FLOOR_PX", "SIGMA_PRIOR_PX", "SIGMA_MAX_PX",
           "RESIDUAL_FLOOR_PX", "Z", "MARGIN", "P_FALSE", "EIG_TOL_FALLBACK"]

# Corner noise below which no detector is believed (exact synthetic corners measure ~1e-10 px,
# and a zero σ would make every tolerance zero).
SIGMA_FLOOR_PX = 0.05
# σ assumed when a frame has no redundancy to measure it (four coplanar tracked points and
# two-point lines): a tracked corner on a real image is good to a few tenths of a pixel.
SIGMA_PRIOR_PX = 0.5
# Measured corner noise above this means a corner is off its plane, not noise: a sub-pixel
# detector or tracker delivers well below a pixel (the refined estimators refuse their own fits
# beyond the same 1 px).
SIGMA_MAX_PX = 1.0
# The least σ believed for a single corner against its plane's homography: the median of the
# residuals (σ̂) describes most corners, but a real detector's single corners carry errors of a
# quarter pixel σ that a median does not see (blur, a corner handed over to the tracker: the
# blurred frames of the faults fixture reach 1.5 px with σ̂ = 0.05 px).
RESIDUAL_FLOOR_PX = 0.25
Z = 4.75           # one-sided normal quantile of 1e-6: a good frame fails by chance 1 in 10⁶
MARGIN = 1.5       # on top of Z, for what first-order propagation leaves out
EIG_TOL_FALLBACK = 0.05
RULES = ("corner_noise", "corner_outlier", "line_residual", "eigenvalues", "orientation",
         "unit_quaternion")
P_FALSE = 1e-6     # the chance a good frame may fail one rule (the 1e-6 of Z)   # no lines to propagate through (fewer than four fitted families)


@dataclass(frozen=True)
class Verdict:
    status: Status                   # OK | BAD_FIT | NOT_A_ROTATION | FLIPPED_VANISHING_POINT
    reason: str                      # in words, "" when ok
    values: dict[str, float] = field(default_factory=dict)
    failed: tuple[str, ...] = ()     # every rule that failed: corner_noise, line_residual,
                                     # eigenvalues, orientation, unit_quaternion

    @property
    def ok(self) -> bool:
        return self.status == Status.OK


def chi2_quantile(nu: int, z: float = Z) -> float:
    """Upper quantile of χ²(ν) at the normal quantile z (Wilson–Hilferty; within ~1 % for ν ≥ 2)."""
    nu = max(int(nu), 1)
    a = 2.0 / (9.0 * nu)
    return nu * max(1.0 - a + z * np.sqrt(a), 0.0) ** 3


def pooled_sigma(fits: list[tuple[float, int]]) -> tuple[float, int]:
    """(σ̂, dof) from (SSE px², dof) pairs; (nan, 0) without any degree of freedom."""
    sse = sum(s for s, d in fits if d > 0)
    dof = sum(d for _, d in fits if d > 0)
    return (float(np.sqrt(sse / dof)), int(dof)) if dof > 0 else (float("nan"), 0)


def det1(X: FloatArray) -> FloatArray:
    """X / cbrt(det X), for one (3,3) or a stack (K,3,3)."""
    X1: FloatArray = X / np.cbrt(np.linalg.det(X))[..., None, None]
    return X1


def eigen_defect(X: FloatArray) -> tuple[float, float, FloatArray]:
    """(defect, max eigenvalue condition κ, eigenvalues) of X scaled to det 1 (rule 2)."""
    defect, kappa, lam = eigen_defects(np.asarray(X, float)[None])
    return float(defect[0]), float(kappa[0]), lam[0]


def eigen_defects(X: FloatArray) -> tuple[FloatArray, FloatArray, npt.NDArray[np.complex128]]:
    """:func:`eigen_defect` of a stack (K,3,3): defects (K,), κ (K,), eigenvalues (K,3)."""
    lam, V = np.linalg.eig(det1(X))
    mod = np.abs(lam)
    real = np.abs(lam.imag) <= 1e-9 * np.maximum(mod, 1.0)
    one = np.min(np.where(real, np.abs(lam - 1.0), np.inf), axis=1)
    defect: FloatArray = np.maximum(np.max(np.abs(mod - 1.0), axis=1), one)
    kappa: FloatArray = np.full(len(X), np.inf)
    try:
        W = np.linalg.inv(V)
        kappa = np.max(np.linalg.norm(W, axis=2) * np.linalg.norm(V, axis=1), axis=1)
    except np.linalg.LinAlgError:   # some V is singular: each alone, so the others keep their κ
        for i in range(len(X)):
            try:
                Wi = np.linalg.inv(V[i])
            except np.linalg.LinAlgError:
                continue
            kappa[i] = np.max(np.linalg.norm(Wi, axis=1) * np.linalg.norm(V[i], axis=0))
    return defect, kappa, lam


def vp_covariance(lines: list[FloatArray], v: FloatArray, sigma_c: float) -> FloatArray:
    """(3,3) covariance of the unit common point ``v`` of ``lines`` (each (m,2) conditioned
    points, m ≥ 2), corner noise ``sigma_c`` per coordinate (module docstring)."""
    cov: FloatArray = vp_covariances([lines], np.asarray(v, float)[None], np.array([sigma_c]))[0]
    return cov


def vp_covariances(families: list[list[FloatArray]], V: FloatArray, sigma_c: FloatArray) -> FloatArray:
    """:func:`vp_covariance` of k families at once: (k,3,3) for the lines of each family, its
    common point V[f] and its noise sigma_c[f] (every line of every family in one pass: a
    frame has some forty lines, and numpy's cost is per call, not per line)."""
    counts = [len(p) for lines in families for p in lines]
    fam = np.repeat(np.arange(len(families)), [len(lines) for lines in families])   # of each line
    pts = np.concatenate([p for lines in families for p in lines]).astype(float, copy=False)
    return vp_covariances_flat(pts, np.asarray(counts, int), fam, V, sigma_c)


def vp_covariances_flat(pts: FloatArray, counts: IntArray, fam: IntArray, V: FloatArray,
                        sigma_c: FloatArray) -> FloatArray:
    """:func:`vp_covariances` of lines given flat: every line's points one after the other
    (N,2), each line's point count (L,) and family (L,); K families' common points V (K,3) and
    noise (K,). Any number of frames' families at once (the rules of a segment's frames)."""
    V = np.asarray(V, float)
    V = V / np.linalg.norm(V, axis=1)[:, None]
    line = np.repeat(np.arange(len(counts)), counts)
    m = np.asarray(counts, float)
    c = np.stack([np.bincount(line, pts[:, 0]), np.bincount(line, pts[:, 1])], axis=1) / m[:, None]
    off = pts - c[line]                                              # offsets from the centroids
    # each line's direction d: the principal axis of its scatter (what an SVD of P − c gives)
    S = np.empty((len(counts), 2, 2))
    S[:, 0, 0] = np.bincount(line, off[:, 0] * off[:, 0])
    S[:, 1, 1] = np.bincount(line, off[:, 1] * off[:, 1])
    S[:, 0, 1] = S[:, 1, 0] = np.bincount(line, off[:, 0] * off[:, 1])
    d = np.linalg.eigh(S)[1][:, :, 1]
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    t2 = np.bincount(line, np.einsum("ij,ij->i", off, d[line]) ** 2, minlength=len(counts))
    L = np.column_stack([n, -np.einsum("ij,ij->i", n, c)])          # (lines,3)
    v = V[fam]
    w = v[:, :2] - v[:, 2:3] * c
    var = np.asarray(sigma_c, float)[fam] ** 2 * (
        v[:, 2] ** 2 / m + np.einsum("ij,ij->i", d, w) ** 2 / np.maximum(t2, 1e-300))
    # per family: M = Pv Lᵀ L Pv and Lᵀ diag(var) L, summed over its lines
    k = len(V)
    LL = np.zeros((k, 3, 3))
    LvL = np.zeros((k, 3, 3))
    np.add.at(LL, fam, L[:, :, None] * L[:, None, :])
    np.add.at(LvL, fam, var[:, None, None] * L[:, :, None] * L[:, None, :])
    Pv = np.eye(3) - V[:, :, None] * V[:, None, :]
    Mp = np.linalg.pinv(Pv @ LL @ Pv, rcond=1e-12)
    cov: FloatArray = Mp @ LvL @ Mp
    return cov


def moduli(X: FloatArray) -> FloatArray:
    """The quantities whose departure from 1 is the eigen defect: sorted |λ_i| and the real
    eigenvalue nearest 1; for a stack (K,3,3), one row of 4 each."""
    lam = np.linalg.eigvals(det1(X))
    real = np.abs(lam.imag) <= 1e-9 * np.maximum(np.abs(lam), 1.0)
    gap = np.where(real, np.abs(lam.real - 1.0), np.inf)
    k = np.argmin(gap, axis=-1)
    near = np.where(np.any(real, axis=-1), np.take_along_axis(lam.real, k[..., None], -1)[..., 0], 1.0)
    rows: FloatArray = np.concatenate([np.sort(np.abs(lam), axis=-1), near[..., None]], axis=-1)
    return rows


def quaternion_defect(X: FloatArray) -> float:
    """How far (21)–(22) had to clamp to give a unit q̄: q̄0² = (1 + tr)/4 and |q̄_v|² = E2/4
    (E2 the sum of the principal 2×2 minors of R̄ − I, = 3 − tr for any R̄ similar to a
    rotation) are clamped to [0, 1]; the amount clamped away, / 4."""
    return float(quaternion_defects(np.asarray(X, float)[None])[0])


def quaternion_defects(X: FloatArray) -> FloatArray:
    """:func:`quaternion_defect` of a stack (K,3,3)."""
    tr, e2 = np.moveaxis(4.0 * qsigned(X), -1, 0)
    out: FloatArray = np.maximum.reduce([np.zeros(len(X)), tr - 3.0, -1.0 - tr, -e2, e2 - 4.0]) / 4.0
    return out


def qsigned(X: FloatArray) -> FloatArray:
    """The signed quantities of quaternion_defect, smooth in X (for its noise); for a stack
    (K,3,3), one row of 2 each."""
    M = np.asarray(X, float) - np.eye(3)
    m: Callable[[int, int], FloatArray] = lambda i, j: M[..., i, j]          # noqa: E731
    tr = m(0, 0) + m(1, 1) + m(2, 2) + 3.0
    e2 = (m(0, 0) * m(1, 1) - m(0, 1) * m(1, 0) + m(0, 0) * m(2, 2) - m(0, 2) * m(2, 0)
          + m(1, 1) * m(2, 2) - m(1, 2) * m(2, 1))
    rows: FloatArray = np.stack([tr, e2], axis=-1) / 4.0
    return rows


def orientation_cosines(rbar: FloatArray, vp_c: FloatArray, vp_d: FloatArray,
                        T_c: FloatArray) -> FloatArray:
    """cos(T vp_i, T R̄ vp*_i) for each family (rule 3): +1 when R̄ keeps the direction; also for
    stacks (F,3,3), (F,k,3), (F,k,3), (F,3,3) -> (F,k)."""
    rbar, T_c = np.asarray(rbar, float), np.asarray(T_c, float)
    a = np.asarray(vp_c, float) @ np.swapaxes(T_c, -1, -2)
    b = np.asarray(vp_d, float) @ np.swapaxes(T_c @ rbar, -1, -2)
    cos: FloatArray = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return cos


def line_residuals_batch(pts: FloatArray, counts: IntArray, fam: IntArray, rbars: FloatArray,
                         vp_d: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Rule 1's residuals for F frames of one shape and K R̄ each: ``pts`` (F,N,2) every current
    line point, line after line, ``counts`` (L,) each line's points, ``fam`` (L,) its family,
    ``rbars`` (F,K,3,3), ``vp_d`` (F,k,3). Returns the perpendicular distances (F,K,N) of each
    point to the line through its line's centroid towards v̂ = R̄ vp*, and which lines have a
    defined predicted direction (F,K,L); a point of an undefined line reads 0."""
    line = np.repeat(np.arange(len(counts)), counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
    c = np.add.reduceat(pts, starts, axis=1) / np.asarray(counts, float)[None, :, None]   # (F,L,2)
    off = pts - c[:, line]
    v = np.einsum("fkij,fnj->fkni", rbars, vp_d)[:, :, fam]                     # (F,K,L,3)
    w = v[..., :2] - v[..., 2:3] * c[:, None]
    nw = np.sqrt(np.einsum("fkli,fkli->fkl", w, w))
    ok: BoolArray = nw > 0                  # a line whose predicted direction is undefined is left out
    n = np.stack([-w[..., 1], w[..., 0]], axis=-1) / np.where(ok, nw, 1.0)[..., None]
    r: FloatArray = np.einsum("fpi,fkpi->fkp", off, n[:, :, line])
    return r, ok


def line_residuals(rbar: FloatArray, vp_d: FloatArray, lines_c: list[list[FloatArray]]
                   ) -> tuple[FloatArray, int]:
    """Perpendicular distances (px) of every current line point to the line through its line's
    centroid towards v̂ = R̄ vp* (rule 1), and ν = the number of points."""
    counts = np.array([len(P) for fam in lines_c for P in fam], int)
    if not len(counts):
        return np.zeros(0), 0
    fam = np.repeat(np.arange(len(lines_c)), [len(f) for f in lines_c])
    pts = np.concatenate([np.asarray(P, float) for f in lines_c for P in f])[None]
    r, ok = line_residuals_batch(pts, counts, fam, np.asarray(rbar, float)[None, None],
                                 np.asarray(vp_d, float).reshape(1, -1, 3))
    used = ok[0, 0][np.repeat(np.arange(len(counts)), counts)]
    out: FloatArray = r[0, 0][used]
    return out, int(out.size)
