"""Vanishing points from point pairs, and the measurement of a ``kind: points`` target (issue #8).

A family is two or more point pairs, each pair on a 3-D line, the lines parallel in 3-D. Its
vanishing point is the least-squares common point of the lines through the pairs: each line is
the cross product of its two (Hartley-conditioned) pixels, scaled to a unit normal so that every
row weighs alike, and the vanishing point is the smallest right singular vector of the stack —
homogeneous, never divided by its third coordinate (a point at infinity is legal). Its sign
follows the pairs' order a -> b as in vision.features. The conditioning check is the ChArUco
path's (features.vp_conditioning against measurement.VP_CONDITIONING_MIN), then R̄ is the DLT of
(11)–(16) and α comes from the pixel homography G of the coplanar points (SPEC §2).

Estimators of R̄ for a points target (``measure_points``):

- ``paper``: the family vanishing points -> DLT (11)–(16), exactly as the paper.
- ``plane_parallax`` (what ``best`` and every other name runs): every R̄ = A R A⁻¹ is the
  homography of the plane at infinity, and any plane's homography G differs from it by a rank-one
  term through the epipole: R̄ ∝ G + e' wᵀ, e' ∝ A x_f (X = R X* + x_f, SPEC §1). G comes from all
  the coplanar points, e' from the plane parallax of every other point (p_i, G p*_i and e' are
  collinear), so only w (3 numbers) is left to the vanishing points, fitted by least squares
  with R̄ constrained to be similar to a rotation (as estimators.refined; analytic Jacobian and
  Hessian of that term, Newton steps with a convergence test, geometry.lsq). On the cube benchmark
  (bench/results/points.md) this is several times more accurate than the DLT.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from uvs_cli.geometry.arrays import unique
from uvs_cli.geometry.depth import depth_ratios, pixel_homography
from uvs_cli.geometry.homography import normalize_h
from uvs_cli.geometry.lines import common_point
from uvs_cli.geometry.rbar import rbar_from_vanishing_points
from uvs_cli.geometry.lsq import levenberg_marquardt
from uvs_cli.status import Estimator, Status, lost_status
from uvs_cli.vision.measurement import ALL_ESTIMATORS, VP_CONDITIONING_MIN, VisionResult
from uvs_cli.vision.mlfit import similarity_defect_grad, similarity_defect_hessian
from uvs_cli.vision.features import all_in_one_plane, homogeneous, similarity, vp_conditioning
from uvs_cli.vision.target import PointsTarget
from uvs_cli.vision.target_file import PLANAR_DIRECTIONS

# lines of a family closer than this to one line (σ2/σ1 of the stacked unit lines) share no
# defined common point
LINES_DISTINCT_MIN = 1e-6
POINTS_ESTIMATORS = (Estimator.PAPER, Estimator.PLANE_PARALLAX)
PARALLAX_SIMILARITY_WEIGHT = 1e3   # swept 1e1..1e5 on the cube: flat above 1e2


def points_estimator(estimator: str) -> Estimator:
    """The estimator a points target runs for a config/CLI name; ValueError for unknown names."""
    if estimator not in ALL_ESTIMATORS and estimator not in POINTS_ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; choose from "
                         f"{[str(e) for e in (*ALL_ESTIMATORS, Estimator.PLANE_PARALLAX)]}")
    return Estimator.PAPER if estimator in (Estimator.PAPER, Estimator.PAPER_FILTERED) else Estimator.PLANE_PARALLAX


@dataclass(frozen=True)
class PairFamilyFit:
    lines: list[np.ndarray]   # pixel-frame homogeneous lines (unit normal)
    vp: np.ndarray            # (3,) unit
    vp_rms: float             # RMS of the conditioned unit lines against the vanishing point
    line_points: list[np.ndarray] = field(default_factory=list)  # (2,2) per line, a -> b (pixels)


def vanishing_point_from_pairs(xy: np.ndarray, pairs: list[tuple[int, int]],
                               T: np.ndarray | None = None) -> PairFamilyFit | None:
    """Least-squares common point of the lines through ``pairs`` of rows of ``xy`` (n,2).

    Pairs with a NaN end are left out; None below two lines or when the lines coincide.
    ``T``: the conditioning similarity (default: from the pairs' own points)."""
    use = [(a, b) for a, b in pairs if np.all(np.isfinite(xy[[a, b]]))]
    if len(use) < 2:
        return None
    if T is None:
        T = similarity(xy[unique(np.array(use).ravel())])
    rows, lines, segs = [], [], []
    for a, b in use:
        pa, pb = homogeneous(xy[[a, b]]) @ T.T
        l = np.cross(pa, pb)
        nl = np.linalg.norm(l[:2])
        if nl == 0:
            return None
        l = l / nl
        rows.append(l)
        lp = l @ T
        lines.append(lp / np.linalg.norm(lp[:2]))
        segs.append((xy[a], xy[b]))
    cp = common_point(np.array(rows))       # the null vector for two lines as for more
    if cp.distinct < LINES_DISTINCT_MIN:
        return None
    vp = normalize_h(np.linalg.solve(T, cp.point))
    score = sum(float((vp[:2] - vp[2] * p0) @ (p1 - p0)) for p0, p1 in segs)
    vp = -vp if score < 0 else vp
    return PairFamilyFit(lines, vp, cp.residual / np.sqrt(len(rows)),
                         [np.array([p0, p1]) for p0, p1 in segs])


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def plane_parallax_rbar(xy_c: np.ndarray, xy_d: np.ndarray, plane: list[int], off: list[int],
                        vp_c: np.ndarray, vp_d: np.ndarray, T_cur: np.ndarray, T_des: np.ndarray,
                        iterations: int = 50) -> np.ndarray | None:
    """R̄ ∝ G + e' wᵀ (see the module docstring), det 1. ``plane``/``off``: indices of points on
    G's plane / all others, tracked in both images; vp_c, vp_d (k,3) the families' vanishing
    points. None with fewer than two off-plane points (no epipole)."""
    if len(off) < 2 or len(plane) < 4:
        return None
    G = pixel_homography(xy_d[plane], xy_c[plane])
    Tdi = np.linalg.inv(T_des)
    Gc = T_cur @ G @ Tdi
    Gc = Gc / np.linalg.norm(Gc)
    pc = homogeneous(xy_c[off]) @ T_cur.T
    pd = homogeneous(xy_d[off]) @ T_des.T
    # plane parallax: p_i ~ G p*_i + ρ_i e', so e' is orthogonal to every p_i × G p*_i (rows
    # weighted by their parallax; points of the plane give ~0 rows and do no harm)
    _, _, vt = np.linalg.svd(np.cross(pc, pd @ Gc.T))
    e = vt[-1]
    L, b = [], []
    for v_c, v_d in zip(vp_c, vp_d):
        c = T_cur @ v_c
        d = T_des @ v_d
        c, d = c / np.linalg.norm(c), d / np.linalg.norm(d)
        # c × (G d + e (wᵀ d)) = 0, linear in w
        L.append(_skew(c) @ np.outer(e, d))
        b.append(-_skew(c) @ Gc @ d)
    L, b = np.vstack(L), np.concatenate(b)
    w0 = np.linalg.lstsq(L, b, rcond=None)[0]
    Tci = np.linalg.inv(T_cur)
    # X(w) = T_des R̄(w) T_des⁻¹ ∝ K (Gc + e wᵀ) with K = T_des T_cur⁻¹; the similarity defect is
    # scale-free, so ∂X/∂w_k = K e e_kᵀ and ∂s/∂w = (K e)ᵀ ∂s/∂X (analytic; no gauge: w is 3 free
    # numbers)
    K = T_des @ Tci
    Ke = K @ e
    wt = PARALLAX_SIMILARITY_WEIGHT
    state: dict = {}

    def fun(w: np.ndarray, jac: bool):
        X = K @ (Gc + np.outer(e, w))
        sd, grad = similarity_defect_grad(X)
        r = np.concatenate([L @ w - b, [wt * sd]])
        if not jac:
            return r, None
        state["X"], state["r"] = X, r[-1]
        return r, np.vstack([L, wt * (Ke @ grad)])

    def second_order(w: np.ndarray, r: np.ndarray) -> np.ndarray:
        H = similarity_defect_hessian(state["X"]).reshape(3, 3, 3, 3)
        return state["r"] * wt * np.einsum("ikml,i,m->kl", H, Ke, Ke)

    res = levenberg_marquardt(fun, w0, second_order=second_order, max_iterations=iterations)
    if not np.all(np.isfinite(res.x)):
        return None
    R = Tci @ (Gc + np.outer(e, res.x)) @ T_des
    R = R / np.cbrt(np.linalg.det(R))
    return R if np.all(np.isfinite(R)) else None


def _fail(status, quality, lines=None, points=None, points_des=None, vps=None, tracked=None,
          estimator=Estimator.PLANE_PARALLAX):
    return VisionResult(status, None, None, points, points_des, vps, lines or [], quality,
                        estimator, None, tracked)


def _first_lost(cur, indices) -> Status | None:
    lost = getattr(cur, "lost", ())
    for i in indices:
        if lost and lost[i]:
            return lost_status(lost[i])
    return None


def _positions(corners, n: int) -> np.ndarray:
    """(n,2) positions of any FrameCorners of a points target (NaN where missing): tracked
    PointCorners, or the empty pseudo-board that detection returns."""
    out = np.full((n, 2), np.nan)
    if corners is not None and corners.boards:
        b = corners.boards[0]
        out[np.asarray(b.ids, int)] = b.xy
    return out


def measure_points(target: PointsTarget, cur, des, estimator: str = Estimator.BEST) -> VisionResult:
    """R̄, α and O_1..O_4 of the current frame's tracked points against the desired frame's.

    Statuses: ``lost_<reason>`` (vision.points.REASONS) when a coplanar point O_1..O_4 is lost,
    or when lost points leave fewer than four families with two lines; ``too_few_vanishing_points``
    when fewer than four remain otherwise; ``degenerate_vanishing_points`` (three directions
    coplanar, or lines that do not cross); ``bad_depth``; ``ok``."""
    est = points_estimator(estimator)
    n = target.n_points
    xy_c, xy_d = _positions(cur, n), _positions(des, n)
    ok_c = np.isfinite(xy_c).all(axis=1)
    if not np.isfinite(xy_d).all(axis=1).any():
        return _fail(Status.NO_TARGET, {}, estimator=est)
    tracked = xy_c[ok_c]
    quality = {"n_corners": float(ok_c.sum()), "n_corners_des": float(np.isfinite(xy_d).all(axis=1).sum()),
               "n_tracked": float(ok_c.sum())}
    o4 = list(target.o_points)
    pts = xy_c[o4] if ok_c[o4].all() else None
    pts_des = xy_d[o4] if np.isfinite(xy_d[o4]).all() else None
    T_cur = similarity(tracked) if len(tracked) >= 2 else np.eye(3)
    T_des = similarity(xy_d[np.isfinite(xy_d).all(axis=1)])
    fits_c = [vanishing_point_from_pairs(xy_c, list(f), T_cur) for f in target.families]
    fits_d = [vanishing_point_from_pairs(xy_d, list(f), T_des) for f in target.families]
    lines = [l for f in fits_c if f is not None for l in f.lines]
    vps = np.array([f.vp if f is not None else np.zeros(3) for f in fits_c])
    if pts is None:
        return _fail(_first_lost(cur, o4) or Status.NO_TARGET, quality, lines, pts, pts_des, vps, tracked, est)
    if pts_des is None:
        return _fail(Status.NO_TARGET, quality, lines, pts, pts_des, vps, tracked, est)
    use = [k for k in range(len(target.families)) if fits_c[k] is not None and fits_d[k] is not None]
    quality["n_families"] = float(len(use))
    if len(use) < 4:
        missing = [k for k in range(len(target.families)) if k not in use]
        members = [i for k in missing for pair in target.families[k] for i in pair]
        return _fail(_first_lost(cur, members) or "too_few_vanishing_points", quality, lines, pts,
                     pts_des, vps, tracked, est)
    vp_c = np.array([fits_c[k].vp for k in use])
    vp_d = np.array([fits_d[k].vp for k in use])
    quality["vp_rms"] = float(max(fits_c[k].vp_rms for k in use))
    cond = min(vp_conditioning(vp_c, T_cur), vp_conditioning(vp_d, T_des))
    quality["vp_conditioning"] = cond
    if cond < VP_CONDITIONING_MIN:
        res = _fail(Status.DEGENERATE_VANISHING_POINTS, quality, lines, pts, pts_des, vps, tracked, est)
        if all_in_one_plane(vp_c, T_cur) or all_in_one_plane(vp_d, T_des):
            names = ", ".join(_family_name(target, k) for k in use)
            res = replace(res, reason=f"{PLANAR_DIRECTIONS} (families: {names})")
        return res
    both = np.isfinite(xy_d).all(axis=1) & ok_c
    plane = [i for i in target.coplanar if both[i]]
    rbar = None
    if est == Estimator.PLANE_PARALLAX:
        on_plane = set(target.coplanar)
        off = [i for i in range(n) if both[i] and i not in on_plane]
        rbar = plane_parallax_rbar(xy_c, xy_d, plane, off, vp_c, vp_d, T_cur, T_des)
        if rbar is None:
            quality["parallax_fallback"] = 1.0
    if rbar is None:
        rbar = rbar_from_vanishing_points(vp_c, vp_d)
    if not np.all(np.isfinite(rbar)):
        return _fail(Status.DEGENERATE_VANISHING_POINTS, quality, lines, pts, pts_des, vps, tracked, est)
    G = pixel_homography(xy_d[plane], xy_c[plane])
    p = homogeneous(xy_d[plane]) @ G.T
    quality["g_rms_px"] = float(np.sqrt(np.mean(np.sum((p[:, :2] / p[:, 2:3] - xy_c[plane]) ** 2, axis=1))))
    alpha = depth_ratios(G, rbar, pts_des)
    if not np.all(np.isfinite(alpha)) or np.any(alpha <= 0):
        return VisionResult(Status.BAD_DEPTH, rbar, None, pts, pts_des, vps, lines, quality, est, G, tracked)
    # corner noise from G's redundancy (more than four coplanar points): a transfer residual
    # carries the noise of both images, about √2 σ a coordinate, so it is divided by √2
    n_pl = len(plane)
    res_pl = np.linalg.norm(p[:, :2] / p[:, 2:3] - xy_c[plane], axis=1) / np.sqrt(2.0)
    checks = {"vp_c": vp_c, "vp_d": vp_d,
              "lines_c": [fits_c[k].line_points for k in use],
              "lines_d": [fits_d[k].line_points for k in use],
              "T_c": T_cur, "T_d": T_des,
              "corner_residuals": res_pl if n_pl > 4 else np.zeros(0),
              "sigma_dof": max(2 * n_pl - 8, 0),
              "names": [_family_name(target, k) for k in use], "sigma_floor": target.sigma_prior_px}
    return VisionResult(Status.OK, rbar, alpha, pts, pts_des, vps, lines, quality, est, G, tracked,
                        checks=checks)


def _family_name(target: PointsTarget, k: int) -> str:
    """A family in words: its first pair's point names (``family 2 (A-B, …)``)."""
    a, b = target.families[k][0]
    more = ", …" if len(target.families[k]) > 1 else ""
    return f"family {k + 1} ({target.names[a]}-{target.names[b]}{more})"
