"""The rigid structure of a points target's points, plane + parallax against one base frame
(``Structure``): where the others put each point (``fit_structure``), which catches a point that
slid off its object however alike its patches look, and each point's parallax constant learnt
while it is tracked (``learn_structure``). Used by the point tracker (vision.points).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Structure", "StructureFit", "new_structure", "fit_structure", "learn_structure",
           "STRUCT_MAX_PX", "BOOT_PARALLAX_PX", "BOOT_MIN_POINTS", "FREEZE_PARALLAX_PX"]


STRUCT_MAX_PX = 2.0      # a tracked point further than this from where the structure puts it: off
BOOT_PARALLAX_PX = 4.0   # median parallax of the off-plane points that starts the structure (ρ's
BOOT_MIN_POINTS = 3      # gauge; at least this many of them), and a point's ρ predicts it once
                         # it has been seen in a frame with that much parallax
FREEZE_PARALLAX_PX = 15.0  # ... and ρ is learnt no further once seen with this much: a track
                           # that drifts slowly would otherwise teach its ρ the drift


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass
class Structure:
    """Plane + parallax of every point against a base frame: p_i ~ G p°_i + ρ_i e (homogeneous,
    pixels scaled by ``scale`` about the image centre), G the homography of the coplanar points
    from the base frame to the current one, e the epipole scaled by the camera's translation,
    ρ_i a constant of point i (its height over the plane over its depth, in a gauge fixed by the
    first frame with parallax). The points of one rigid object keep their ρ: a point that
    leaves its prediction has left the object (occluded, slid onto the background)."""

    base: np.ndarray            # (n,2) positions in the base frame, NaN unknown
    centre: np.ndarray          # (2,) and scale of the pixel conditioning
    scale: float
    rho_num: np.ndarray         # Σ w μ and Σ w per point: ρ = num / den, least squares over the
    rho_den: np.ndarray         # frames (w = the squared sensitivity of the pixel to ρ)
    seen: np.ndarray            # largest median parallax (px) of the frames it was learnt in

    def clone(self) -> "Structure":
        return Structure(self.base.copy(), self.centre, self.scale, self.rho_num.copy(),
                         self.rho_den.copy(), self.seen.copy())

    @property
    def rho(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            ok = (self.seen >= BOOT_PARALLAX_PX) & (self.rho_den > 0)
            return np.where(ok, self.rho_num / np.where(ok, self.rho_den, 1.0), np.nan)

    def _h(self, xy: np.ndarray) -> np.ndarray:
        return np.column_stack([(np.asarray(xy, float).reshape(-1, 2) - self.centre) / self.scale,
                                np.ones(len(np.asarray(xy).reshape(-1, 2)))])

    def _px(self, q: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return q[:, :2] / q[:, 2:3] * self.scale + self.centre


@dataclass
class StructureFit:
    pred: np.ndarray            # (n,2) where the structure puts every point, NaN where it cannot
    Gn: np.ndarray | None       # base -> current homography (conditioned coordinates)
    e: np.ndarray | None        # scaled epipole (conditioned), None before the gauge is set


def new_structure(base: np.ndarray, size: tuple[int, int]) -> Structure:
    n = len(base)
    return Structure(np.asarray(base, float).copy(), np.array([size[0] / 2, size[1] / 2], float),
                     max(size) / 2.0, np.zeros(n), np.zeros(n), np.zeros(n))


def _homography(src: np.ndarray, dst: np.ndarray, robust: bool) -> tuple[np.ndarray | None, np.ndarray]:
    """(H, inlier mask): RANSAC with STRUCT_MAX_PX, then least squares on the inliers."""
    inl = np.ones(len(src), bool)
    if robust and len(src) >= 5:
        H, m = cv2.findHomography(src, dst, cv2.RANSAC, STRUCT_MAX_PX)
        if H is None:
            return None, ~inl
        inl = m.ravel().astype(bool)
        if inl.sum() < 4:
            return None, ~inl
    H, _ = cv2.findHomography(src[inl], dst[inl], 0)
    return H, inl


def fit_structure(S: Structure, cur: np.ndarray, plane: np.ndarray) -> StructureFit:
    """Where the structure puts every point given the current positions ``cur`` (n,2; NaN where
    not tracked): G robustly from the coplanar points, e robustly (pairs, RANSAC) from the
    off-plane points whose ρ is known. Points on neither get NaN."""
    n = len(cur)
    pred = np.full((n, 2), np.nan)
    known = np.isfinite(S.base).all(axis=1)
    here = known & np.isfinite(cur).all(axis=1)
    on_plane = np.zeros(n, bool)
    on_plane[plane] = True
    sel = np.flatnonzero(here & on_plane)
    if len(sel) < 4:
        return StructureFit(pred, None, None)
    bn, cn = S._h(S.base), S._h(np.where(np.isfinite(cur), cur, 0.0))
    H, _ = _homography(S.base[sel].astype(np.float64), cur[sel].astype(np.float64), True)
    if H is None:
        return StructureFit(pred, None, None)
    T = np.array([[1 / S.scale, 0, -S.centre[0] / S.scale], [0, 1 / S.scale, -S.centre[1] / S.scale], [0, 0, 1]])
    Gn = T @ H @ np.linalg.inv(T)
    h = bn @ Gn.T                                    # G p°_i of every point
    pred[known & on_plane] = S._px(h[known & on_plane])
    rho = S.rho
    off = np.flatnonzero(here & ~on_plane & np.isfinite(rho))
    if len(off) < 2:
        return StructureFit(pred, Gn, None)
    # each point: rho_i [c_i]x e = -[c_i]x G p°_i; normal equations per point, summed per pair
    K = np.array([_skew(cn[i]) for i in off])                       # (k,3,3)
    a_ = np.einsum("kij,kj->ki", K, h[off])
    BtB = rho[off, None, None] ** 2 * np.einsum("kji,kjl->kil", K, K)
    BtA = rho[off, None] * np.einsum("kji,kj->ki", K, a_)

    def predict(e: np.ndarray, idx) -> np.ndarray:
        return S._px(h[idx] + rho[idx, None] * e[None])

    pa, pb = np.triu_indices(len(off), 1)
    if len(pa) > 150:
        keep = np.random.default_rng(0).choice(len(pa), 150, replace=False)
        pa, pb = pa[keep], pb[keep]
    M = BtB[pa] + BtB[pb]
    ok = np.abs(np.linalg.det(M)) > 1e-18
    if not ok.any():
        return StructureFit(pred, Gn, None)
    E = np.linalg.solve(M[ok], -(BtA[pa] + BtA[pb])[ok][..., None])[..., 0]      # (P,3)
    q = h[off][None] + rho[off][None, :, None] * E[:, None, :]                    # (P,k,3)
    with np.errstate(invalid="ignore", divide="ignore"):
        px = q[..., :2] / q[..., 2:3] * S.scale + S.centre
    err = np.linalg.norm(px - cur[off][None], axis=2)
    inl = err < STRUCT_MAX_PX
    score = inl.sum(axis=1) - np.where(inl, err, 0).sum(axis=1) / (STRUCT_MAX_PX * len(off) + 1)
    best_in = inl[int(np.argmax(score))]
    if best_in.sum() < 2:
        return StructureFit(pred, Gn, None)
    sel = np.flatnonzero(best_in)
    Msum, rsum = BtB[sel].sum(axis=0), BtA[sel].sum(axis=0)
    e = np.linalg.lstsq(Msum, -rsum, rcond=None)[0]
    idx = np.flatnonzero(known & ~on_plane & np.isfinite(rho))
    pred[idx] = predict(e, idx)
    # a point that helped fit e is predicted by the e of the others (leave one out): a point
    # with a large ρ would otherwise pull e, and so its own prediction, after itself
    if len(sel) >= 3:
        Ms = Msum[None] - BtB[sel]
        well = np.linalg.cond(Ms) < 1e12
        if well.any():
            Es = np.linalg.solve(Ms[well], -(rsum[None] - BtA[sel])[well][..., None])[..., 0]
            ks = off[sel[well]]
            pred[ks] = S._px(h[ks] + rho[ks, None] * Es)
    return StructureFit(pred, Gn, e)


def learn_structure(S: Structure, fit: StructureFit, cur: np.ndarray, plane: np.ndarray) -> None:
    """Add this frame's evidence on ρ of the off-plane points at ``cur`` (those that passed every
    check). Before the gauge is set, the first frame where BOOT_MIN_POINTS of them show
    BOOT_PARALLAX_PX sets it: e there is the unit epipole direction of their parallax lines."""
    if fit.Gn is None:
        return
    n = len(cur)
    on_plane = np.zeros(n, bool)
    on_plane[plane] = True
    idx = np.flatnonzero(np.isfinite(S.base).all(axis=1) & np.isfinite(cur).all(axis=1) & ~on_plane)
    if len(idx) == 0:
        return
    h = S._h(S.base[idx]) @ fit.Gn.T
    c = S._h(cur[idx])
    par = np.linalg.norm(S._px(h) - cur[idx], axis=1)
    strength = float(np.median(par))
    e = fit.e
    if e is None:
        if np.any(S.seen > 0):
            return        # the gauge is set, but too few known points agree this frame
        if len(idx) < BOOT_MIN_POINTS or strength < BOOT_PARALLAX_PX:
            return
        lines = np.cross(c, h)
        lines = lines / np.maximum(np.linalg.norm(lines, axis=1, keepdims=True), 1e-12)
        e = np.linalg.svd(lines * par[:, None])[2][-1]
    for k, i in enumerate(idx):
        if S.seen[i] >= FREEZE_PARALLAX_PX:
            continue
        a = _skew(c[k]) @ h[k]
        b = _skew(c[k]) @ e
        bb = float(b @ b)
        if bb <= 0:
            continue
        S.rho_num[i] += -float(a @ b)        # w μ with w = |b|², μ = -(a·b)/|b|²
        S.rho_den[i] += bb
        S.seen[i] = max(S.seen[i], strength)
