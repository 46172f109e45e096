"""Is this R̄ a reconstruction, or noise? The validity rules of SPEC §2, as pure math.

Every estimator of every target kind hands the same evidence to :func:`check_rbar`: its R̄, the
oriented vanishing points of both images, the pixel points of each family line, the image
conditionings, and the measured corner noise. The rules, in the order they are applied:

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
from typing import Any, Callable, Generator

import numpy as np

from ..status import Status
from .arrays import FloatArray, IntArray
from .batched import Failed, drive
from .rbar import rbar_from_vanishing_points_batch

__all__ = ["RULES", "Verdict", "check_rbar", "chi2_quantile", "eigen_defect", "pooled_sigma",
           "vp_covariance", "vp_covariances", "rbar_noise", "orientation_cosines", "line_residuals",
           "SIGMA_FLOOR_PX", "SIGMA_PRIOR_PX", "SIGMA_MAX_PX", "RESIDUAL_FLOOR_PX", "Z", "MARGIN"]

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


def _det1(X: FloatArray) -> FloatArray:
    """X / cbrt(det X), for one (3,3) or a stack (K,3,3)."""
    X1: FloatArray = X / np.cbrt(np.linalg.det(X))[..., None, None]
    return X1


def eigen_defect(X: FloatArray) -> tuple[float, float, FloatArray]:
    """(defect, max eigenvalue condition κ, eigenvalues) of X scaled to det 1 (rule 2)."""
    Xn = _det1(np.asarray(X, float))
    lam, V = np.linalg.eig(Xn)
    mod = np.abs(lam)
    real = np.abs(lam.imag) <= 1e-9 * np.maximum(mod, 1.0)
    one = np.min(np.abs(lam[real] - 1.0)) if real.any() else np.inf
    defect = float(max(np.max(np.abs(mod - 1.0)), one))
    try:
        W = np.linalg.inv(V)
        kappa = float(np.max(np.linalg.norm(W, axis=1) * np.linalg.norm(V, axis=0)))
    except np.linalg.LinAlgError:
        kappa = np.inf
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
    V = np.asarray(V, float)
    V = V / np.linalg.norm(V, axis=1)[:, None]
    counts = [len(p) for lines in families for p in lines]
    fam = np.repeat(np.arange(len(families)), [len(lines) for lines in families])   # of each line
    pts = np.concatenate([p for lines in families for p in lines]).astype(float, copy=False)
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
    k = len(families)
    LL = np.zeros((k, 3, 3))
    LvL = np.zeros((k, 3, 3))
    np.add.at(LL, fam, L[:, :, None] * L[:, None, :])
    np.add.at(LvL, fam, var[:, None, None] * L[:, :, None] * L[:, None, :])
    Pv = np.eye(3) - V[:, :, None] * V[:, None, :]
    Mp = np.linalg.pinv(Pv @ LL @ Pv, rcond=1e-12)
    return Mp @ LvL @ Mp


def _conditioned_x(vp_c: FloatArray, vp_d: FloatArray, T: FloatArray) -> FloatArray:
    """X = T R̄ T⁻¹ (det 1) of the DLT, for K sets of vanishing points (K,n,3) at once."""
    R = rbar_from_vanishing_points_batch(vp_c, vp_d)
    return _det1(T @ R @ np.linalg.inv(T))


def rbar_perturbations(vp_c: FloatArray, vp_d: FloatArray, cov_c: list[FloatArray],
                       cov_d: list[FloatArray], T_c: FloatArray, T_d: FloatArray, T: FloatArray,
                       h: float = 1e-3) -> list[FloatArray]:
    """One-standard-deviation changes δX of X = T R̄ T⁻¹ (det 1) for the DLT of (11)–(16), one per
    principal axis of each vanishing point's covariance (given in the conditioned frames T_c,
    T_d): a numerical Jacobian by central differences, every perturbed DLT solved in one batch.
    Independent, so E‖δX‖² = Σ ‖δX_k‖²."""
    sets_c, sets_d = _perturbed_sets(vp_c, vp_d, cov_c, cov_d, T_c, T_d, h)
    if not len(sets_c):
        return []
    return _central(_conditioned_x(sets_c, sets_d, T), h)


def _perturbed_sets(vp_c: FloatArray, vp_d: FloatArray, cov_c: list[FloatArray],
                    cov_d: list[FloatArray], T_c: FloatArray, T_d: FloatArray,
                    h: float = 1e-3) -> tuple[FloatArray, FloatArray]:
    """The vanishing point sets of rbar_perturbations' central differences, + and − in turn
    (K,n,3) each: every vanishing point of each image moved along each principal axis of its
    covariance (in the conditioned frame), by h of its one-sigma length, in one pass."""
    vp_c, vp_d = np.asarray(vp_c, float), np.asarray(vp_d, float)
    out_c, out_d = [], []
    for which, (vp, T, covs) in enumerate(((vp_c, T_c, cov_c), (vp_d, T_d, cov_d))):
        n = len(covs)
        if not n:
            continue
        V = vp @ T.T
        C = np.asarray(covs, float)
        ev, E = np.linalg.eigh(0.5 * (C + np.swapaxes(C, 1, 2)))         # (n,3), (n,3,3)
        i, k = np.nonzero(ev > 0)                 # vanishing point i, axis k: in the loop's order
        step = (h * np.sqrt(ev[i, k]) * np.linalg.norm(V[i], axis=1))[:, None] * E[i, :, k]
        W = np.repeat(V[None], 2 * len(i), axis=0)                     # (2m, n, 3): +, − in turn
        rows = np.repeat(i, 2)
        W[np.arange(2 * len(i)), rows] += np.repeat(step, 2, axis=0) * np.tile([1.0, -1.0], len(i))[:, None]
        moved = W @ np.linalg.inv(T).T
        other = np.broadcast_to(vp_d if which == 0 else vp_c, moved.shape)
        out_c.append(moved if which == 0 else other)
        out_d.append(other if which == 0 else moved)
    if not out_c:
        return np.zeros((0,) + vp_c.shape), np.zeros((0,) + vp_d.shape)
    return np.concatenate(out_c), np.concatenate(out_d)


def _central(X: FloatArray, h: float = 1e-3) -> list[FloatArray]:
    """The central differences of rbar_perturbations from its perturbed X (+, − in turn)."""
    return list((X[0::2] - X[1::2]) / (2 * h))


def rbar_noise(vp_c: FloatArray, vp_d: FloatArray, cov_c: list[FloatArray], cov_d: list[FloatArray],
               T_c: FloatArray, T_d: FloatArray, T: FloatArray) -> float:
    """σ_X = √E‖δX‖²_F (see :func:`rbar_perturbations`)."""
    dX = rbar_perturbations(vp_c, vp_d, cov_c, cov_d, T_c, T_d, T)
    return float(np.sqrt(sum(float(np.sum(d * d)) for d in dX)))


def _moduli(X: FloatArray) -> FloatArray:
    """The quantities whose departure from 1 is the eigen defect: sorted |λ_i| and the real
    eigenvalue nearest 1; for a stack (K,3,3), one row of 4 each."""
    lam = np.linalg.eigvals(_det1(X))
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
    M = np.asarray(X, float) - np.eye(3)
    tr = float(np.trace(M)) + 3.0
    e2 = float(M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0] + M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]
               + M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
    return max(0.0, tr - 3.0, -1.0 - tr, -e2, e2 - 4.0) / 4.0


def _qsigned(X: FloatArray) -> FloatArray:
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
    """cos(T vp_i, T R̄ vp*_i) for each family (rule 3): +1 when R̄ keeps the direction."""
    a = (T_c @ np.asarray(vp_c, float).T).T
    b = (T_c @ rbar @ np.asarray(vp_d, float).T).T
    cos: FloatArray = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return cos


class _LinePoints:
    """Every current line point, grouped once per frame: its line's centroid, its offset from
    it, and the line's family. Rule 1 evaluates the residuals for R̄ and for every one-sigma
    change of it (2 × 24 times a frame), so they are computed for all lines at once."""

    def __init__(self, lines_c: list[list[FloatArray]]) -> None:
        centroids: list[FloatArray] = []
        offsets: list[FloatArray] = []
        family: list[int] = []
        line_of: list[IntArray] = []
        for f, lines in enumerate(lines_c):
            for P in lines:
                P = np.asarray(P, float)
                c = P.mean(axis=0)
                line_of.append(np.full(len(P), len(centroids)))
                centroids.append(c)
                offsets.append(P - c)
                family.append(f)
        self.c = np.asarray(centroids, float).reshape(-1, 2)
        self.family = np.asarray(family, int)
        self.offsets = np.concatenate(offsets) if offsets else np.zeros((0, 2))
        self.line_of = np.concatenate(line_of).astype(int) if line_of else np.zeros(0, int)

    def residuals(self, rbar: FloatArray, vp_d: FloatArray) -> tuple[FloatArray, int]:
        r, ok = self.residuals_batch(np.asarray(rbar, float)[None], vp_d)
        r = r[0][ok[0][self.line_of]]
        return r, int(r.size)

    def residuals_batch(self, rbars: FloatArray, vp_d: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Residuals of every point for K R̄ at once: (K, points) and which lines have a
        defined predicted direction (K, lines); a point of an undefined line reads 0."""
        v = np.einsum("kij,nj->kni", rbars, np.asarray(vp_d, float))[:, self.family]   # (K,lines,3)
        w = v[..., :2] - v[..., 2:3] * self.c
        nw = np.sqrt(np.einsum("kli,kli->kl", w, w))
        ok = nw > 0                      # a line whose predicted direction is undefined is left out
        n = np.stack([-w[..., 1], w[..., 0]], axis=-1) / np.where(ok, nw, 1.0)[..., None]
        r = np.einsum("pi,kpi->kp", self.offsets, n[:, self.line_of])
        return r, ok


def line_residuals(rbar: FloatArray, vp_d: FloatArray, lines_c: list[list[FloatArray]]
                   ) -> tuple[FloatArray, int]:
    """Perpendicular distances (px) of every current line point to the line through its line's
    centroid towards v̂ = R̄ vp* (rule 1), and ν = the number of points."""
    return _LinePoints(lines_c).residuals(rbar, vp_d)


def check_rbar(rbar: FloatArray, vp_c: FloatArray, vp_d: FloatArray,
               lines_c: list[list[FloatArray]], lines_d: list[list[FloatArray]],
               T_c: FloatArray, T_d: FloatArray, corner_residuals: FloatArray = np.zeros(0),
               sigma_dof: int = 0, names: list[str] | None = None,
               sigma_floor: float = SIGMA_FLOOR_PX,
               residual_floor: float = RESIDUAL_FLOOR_PX) -> Verdict:
    """The SPEC §2 rules for one frame (see _check_steps for the arguments)."""
    return check_rbar_many([dict(rbar=rbar, vp_c=vp_c, vp_d=vp_d, lines_c=lines_c, lines_d=lines_d,
                                 T_c=T_c, T_d=T_d, corner_residuals=corner_residuals,
                                 sigma_dof=sigma_dof, names=names, sigma_floor=sigma_floor,
                                 residual_floor=residual_floor)])[0]


def check_rbar_many(frames: list[dict[str, Any]]) -> list[Verdict]:
    """check_rbar of each frame (its keyword arguments), with the vectorised steps of all the
    frames run together (vanishing point covariances, perturbed DLTs, the spreads of the
    eigenvalue and quaternion quantities): each frame's verdict is its own, only numpy's
    per-call cost is shared."""
    return drive([_check_steps(**kw) for kw in frames], _answer_all)


# What a frame's _check_steps asks (module-private; the answer's type follows the request):
# ("vp_cov", families, V, sigma_c) -> its (k,3,3) covariances; ("cond_x", sets_c, sets_d, T_d) ->
# the perturbed X (K,3,3); ("spread", f, X, dX) -> the standard deviation of f's row at X.
Request = tuple[Any, ...]
Kind = str | tuple[str, Callable[[FloatArray], FloatArray]]


def _answer_all(reqs: list[Request]) -> list[Any]:
    """The answers to one round's requests: those of a kind together; where that fails, each
    on its own, and the one that fails gets its exception, as check_rbar alone would."""
    kinds: dict[Kind, list[int]] = {}
    for j, req in enumerate(reqs):
        kinds.setdefault(req[0] if req[0] != "spread" else ("spread", req[1]), []).append(j)
    out: list[Any] = [None] * len(reqs)
    for kind, js in kinds.items():
        try:
            for j, a in zip(js, _answer(kind, [reqs[j] for j in js])):
                out[j] = a
        except (np.linalg.LinAlgError, ValueError):      # one frame's trouble
            for j in js:
                try:
                    out[j] = _answer(kind, [reqs[j]])[0]
                except (np.linalg.LinAlgError, ValueError) as exc:
                    out[j] = Failed(exc)
    return out


def _answer(kind: Kind, reqs: list[Request]) -> list[Any]:
    """The answers to requests of one kind from several frames, computed together."""
    if kind == "vp_cov":
        fams = [f for _, fs, _, _ in reqs for f in fs]
        cov = vp_covariances(fams, np.vstack([V for _, _, V, _ in reqs]), np.concatenate([s for _, _, _, s in reqs]))
        cuts = np.cumsum([len(fs) for _, fs, _, _ in reqs])[:-1]
        return np.split(cov, cuts)
    if kind == "cond_x":
        out: list[Any] = [None] * len(reqs)
        by_n: dict[tuple[int, ...], list[int]] = {}
        for j, (_, sc, _, _) in enumerate(reqs):
            by_n.setdefault(sc.shape[1:], []).append(j)
        for js in by_n.values():
            sc = np.concatenate([reqs[j][1] for j in js])
            sd = np.concatenate([reqs[j][2] for j in js])
            T = np.concatenate([np.broadcast_to(reqs[j][3], (len(reqs[j][1]), 3, 3)) for j in js])
            X = _conditioned_x(sc, sd, T)
            for j, part in zip(js, np.split(X, np.cumsum([len(reqs[j][1]) for j in js])[:-1])):
                out[j] = part
        return out
    # ("spread", f): the first-order standard deviation of f(X) (vector valued) under each frame's
    # independent one-sigma changes dX, by central differences with a step of h sigma; f takes a
    # stack (K,3,3) and returns a row each, so f(X), f(X ± h dX) of every frame are three calls
    assert not isinstance(kind, str)       # the only kinds named by a pair are spreads
    f = kind[1]
    h = 1e-2
    X0 = np.array([X for _, _, X, _ in reqs])
    D = [np.asarray(dX, float).reshape(-1, 3, 3) for _, _, _, dX in reqs]
    n = [len(d) for d in D]
    f0 = np.asarray(f(X0), float).reshape(len(reqs), -1)
    if not sum(n):
        return [np.zeros_like(row) for row in f0]
    Xs = np.repeat(X0, n, axis=0)
    Dall = np.concatenate(D)
    fp, fm = np.asarray(f(Xs + h * Dall), float), np.asarray(f(Xs - h * Dall), float)
    g = ((fp - fm) / (2 * h)).reshape(sum(n), -1)
    cuts = np.cumsum(n)[:-1]
    return [np.sqrt(np.sum(part ** 2, axis=0)) if len(part) else np.zeros_like(f0[j])
            for j, part in enumerate(np.split(g, cuts))]


def _check_steps(rbar: FloatArray, vp_c: FloatArray, vp_d: FloatArray,
                 lines_c: list[list[FloatArray]], lines_d: list[list[FloatArray]],
                 T_c: FloatArray, T_d: FloatArray, corner_residuals: FloatArray = np.zeros(0),
                 sigma_dof: int = 0, names: list[str] | None = None,
                 sigma_floor: float = SIGMA_FLOOR_PX,
                 residual_floor: float = RESIDUAL_FLOOR_PX) -> Generator[Request, Any, Verdict]:
    """The SPEC §2 rules for one frame (module docstring). ``vp_c``/``vp_d`` (k,3): oriented
    vanishing points (pixels) of the k families; ``lines_c``/``lines_d``: per family, the (m,2)
    pixel points of each of its lines; ``T_c``/``T_d``: the images' conditionings (X is
    conditioned by T_d, as the estimators do); ``corner_residuals``: each corner's distance (px,
    in units of one image's noise) to its plane's fitted homography, ``sigma_dof`` their degrees
    of freedom; ``names``: the families' names for the reasons; ``sigma_floor``: the least σ
    believed for the lines (``SIGMA_FLOOR_PX`` for printed corners, ``SIGMA_PRIOR_PX`` for
    clicked points, whose error against the true 3-D structure no homography between two frames
    can see); ``residual_floor``: the least σ believed for the homography residuals."""
    rbar = np.asarray(rbar, float)
    vp_c, vp_d = np.asarray(vp_c, float).reshape(-1, 3), np.asarray(vp_d, float).reshape(-1, 3)
    rho = np.asarray(corner_residuals, float).reshape(-1)
    values: dict[str, float] = {}
    measured = sigma_dof > 0 and rho.size >= 3
    # robust: the median of 2-D residual norms is σ √(2 ln 2), and one bad corner cannot move it
    sigma_hat = (float(np.median(rho)) / np.sqrt(2 * np.log(2)) * np.sqrt(2 * rho.size / sigma_dof)
                 if measured else float("nan"))
    sigma = max(sigma_hat, sigma_floor) if measured else max(SIGMA_PRIOR_PX, sigma_floor)
    values["corner_sigma_px"] = sigma_hat
    values["corner_sigma_dof"] = float(sigma_dof)
    values["sigma_used_px"] = float(sigma)
    # every rule is evaluated (their numbers all go to /uvs/quality); the first that fails, in
    # the order of the module docstring, gives the status and the reason
    failed: list[tuple[str, Status, str]] = []  # (rule, status, reason)
    if measured and sigma_hat > SIGMA_MAX_PX:
        failed.append(("corner_noise", Status.BAD_FIT,
                       f"corners fit their planes to {sigma_hat:.2f} px, above the "
                       f"{SIGMA_MAX_PX:g} px of corner noise a detector or tracker delivers"))
    if measured:
        s_res = max(sigma_hat, residual_floor)
        bound = MARGIN * s_res * float(np.sqrt(-2.0 * np.log(P_FALSE / rho.size)))
        values["corner_residual_max_px"], values["corner_residual_bound_px"] = float(rho.max()), bound
        if rho.max() > bound:
            failed.append(("corner_outlier", Status.BAD_FIT,
                           f"a corner is {rho.max():.2f} px off its plane's homography, above the "
                           f"{bound:.2f} px that corner noise of {s_res:.2f} px explains "
                           f"(a drifted or mislabelled corner)"))

    X = _det1(T_d @ rbar @ np.linalg.inv(T_d))
    defect, kappa, _ = eigen_defect(X)
    dX: list[FloatArray] | None = None
    usable = (len(vp_c) >= 4 and len(lines_c) == len(vp_c) == len(lines_d)
              and all(len(l) >= 2 for l in lines_c) and all(len(l) >= 2 for l in lines_d))
    if usable:
        try:
            # the conditioned line points (the first two rows of T applied to (x, y, 1))
            fams = [[np.asarray(P, float) @ T[:2, :2].T + T[:2, 2] for P in lines]
                    for T, fam in ((T_c, lines_c), (T_d, lines_d)) for lines in fam]
            V = np.vstack([vp_c @ T_c.T, vp_d @ T_d.T])
            s_c = np.repeat([sigma * T_c[0, 0], sigma * T_d[0, 0]], [len(lines_c), len(lines_d)])
            cov = yield ("vp_cov", fams, V, s_c)
            cov_c, cov_d = list(cov[:len(lines_c)]), list(cov[len(lines_c):])
            sets_c, sets_d = _perturbed_sets(vp_c, vp_d, cov_c, cov_d, T_c, T_d)
            dX = _central((yield ("cond_x", sets_c, sets_d, T_d))) if len(sets_c) else []
        except (np.linalg.LinAlgError, ValueError):
            dX = None

    line_points = _LinePoints(lines_c)
    r0, ok0 = line_points.residuals_batch(rbar[None], vp_d)
    ok_lines = ok0[0]
    r = r0[0][ok_lines[line_points.line_of]]
    nu = int(r.size)
    if nu:
        # each residual's variance: the point's own noise σ² plus the prediction's, carried from
        # the one-sigma changes of X (the estimate's uncertainty: large when R̄ is ill-determined)
        # a single line point is held to the per-corner floor as in corner_outlier (blur and
        # tracking displace some corners beyond what the median residual σ̂ says)
        sigma_l = max(sigma, residual_floor)
        var = np.full(nu, sigma_l ** 2)
        if dX is not None and len(dX):
            Tdi, h = np.linalg.inv(T_d), 1e-3
            D = np.asarray(dX, float)
            rp, okp = line_points.residuals_batch(Tdi @ (X + h * D) @ T_d, vp_d)
            rm, okm = line_points.residuals_batch(Tdi @ (X - h * D) @ T_d, vp_d)
            # a change that leaves some line's direction undefined is left out, as a whole
            full = np.all(okp == ok_lines, axis=1) & np.all(okm == ok_lines, axis=1)
            used = ok_lines[line_points.line_of]
            var += np.sum(((rp[full][:, used] - rm[full][:, used]) / (2 * h)) ** 2, axis=0)
        z2 = r ** 2 / var
        rms = float(np.sqrt(np.mean(r ** 2)))
        scale = MARGIN * float(np.sqrt(chi2_quantile(nu) / nu))
        values["line_residual_px"] = rms
        values["line_residual_bound_px"] = scale * float(np.sqrt(np.mean(var)))
        z_max = MARGIN * float(np.sqrt(-2.0 * np.log(P_FALSE / nu)))
        values["line_residual_max_z"], values["line_residual_z_bound"] = float(np.sqrt(z2.max())), z_max
        if not float(np.mean(z2)) <= scale ** 2:
            failed.append(("line_residual", Status.BAD_FIT,
                           f"family lines miss R̄'s vanishing points by {rms:.2f} px RMS, more "
                           f"than corner noise of {sigma_l:.2f} px and R̄'s own uncertainty explain"))
        elif not np.sqrt(z2.max()) <= z_max:
            k = int(np.argmax(z2))
            failed.append(("line_residual", Status.BAD_FIT,
                           f"a line point is {abs(r[k]):.2f} px off the line towards R̄'s vanishing "
                           f"point ({np.sqrt(z2[k]):.1f} σ, {z_max:.1f} allowed)"))

    if dX is not None:
        sigma_x = float(np.sqrt(sum(float(np.sum(d * d)) for d in dX)))
        eig_tol = Z * MARGIN * float(np.max((yield ("spread", _moduli, X, dX))))
        q_tol = Z * MARGIN * float(np.max((yield ("spread", _qsigned, X, dX))))
    else:
        sigma_x, eig_tol, q_tol = float("nan"), EIG_TOL_FALLBACK, EIG_TOL_FALLBACK
    values["eigen_defect"], values["eigen_tolerance"] = defect, float(eig_tol)
    values["eigen_condition"], values["rbar_noise"] = kappa, sigma_x
    if not defect <= max(eig_tol, 1e-9):
        failed.append(("eigenvalues", Status.NOT_A_ROTATION,
                       f"R̄ is not similar to a rotation: its eigenvalue moduli are off by "
                       f"{defect:.3g} (noise allows {eig_tol:.3g})"))

    cos = orientation_cosines(rbar, vp_c, vp_d, T_c)
    values["orientation_min_cos"] = float(np.min(cos)) if cos.size else float("nan")
    if cos.size and not np.all(cos > 0):
        k = int(np.argmin(cos))
        name = names[k] if names and k < len(names) else f"family {k + 1}"
        failed.append(("orientation", Status.FLIPPED_VANISHING_POINT,
                       f"R̄ sends the vanishing point of {name} to its opposite (cos {cos[k]:.2f})"))

    qdef = quaternion_defect(X)
    values["quaternion_norm_defect"] = float(qdef)
    values["quaternion_tolerance"] = float(q_tol)
    if not qdef <= max(q_tol, 1e-9):
        failed.append(("unit_quaternion", Status.NOT_A_ROTATION,
                       f"q̄ is a unit quaternion only after clamping {qdef:.3g} away "
                       f"(noise allows {q_tol:.3g})"))
    if not failed:
        return Verdict(Status.OK, "", values)
    rules = tuple(f[0] for f in failed)
    return Verdict(failed[0][1], failed[0][2], values, rules)
