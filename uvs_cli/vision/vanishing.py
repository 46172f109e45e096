"""Vanishing points from point pairs, and the measurement of a ``kind: points`` target (issue #8).

A family is two or more point pairs, each pair on a 3-D line, the lines parallel in 3-D. Its
vanishing point is the least-squares common point of the lines through the pairs: each line is
the cross product of its two (Hartley-conditioned) pixels, scaled to a unit normal so that every
row weighs alike, and the vanishing point is the smallest right singular vector of the stack —
homogeneous, never divided by its third coordinate (a point at infinity is legal). Its sign
follows the pairs' order a -> b as in vision.features. The conditioning check is the ChArUco
path's (features.vp_conditioning against estimators.VP_CONDITIONING_MIN), then R̄ is the DLT of
(11)–(16) and α comes from the pixel homography G of the coplanar points (SPEC §2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uvs_cli.geometry.depth import depth_ratios, pixel_homography
from uvs_cli.geometry.homography import normalize_h
from uvs_cli.geometry.rbar import rbar_from_vanishing_points
from uvs_cli.vision.estimators import ALL_ESTIMATORS, VP_CONDITIONING_MIN, VisionResult
from uvs_cli.vision.features import homogeneous, similarity, vp_conditioning
from uvs_cli.vision.target import PointsTarget

# lines of a family closer than this to one line (σ2/σ1 of the stacked unit lines) share no
# defined common point
LINES_DISTINCT_MIN = 1e-6
POINTS_ESTIMATOR = "paper"   # the only estimator of a points target: family VPs -> DLT (11)-(16)


@dataclass(frozen=True)
class PairFamilyFit:
    lines: list[np.ndarray]   # pixel-frame homogeneous lines (unit normal)
    vp: np.ndarray            # (3,) unit
    vp_rms: float             # RMS of the conditioned unit lines against the vanishing point


def vanishing_point_from_pairs(xy: np.ndarray, pairs: list[tuple[int, int]],
                               T: np.ndarray | None = None) -> PairFamilyFit | None:
    """Least-squares common point of the lines through ``pairs`` of rows of ``xy`` (n,2).

    Pairs with a NaN end are left out; None below two lines or when the lines coincide.
    ``T``: the conditioning similarity (default: from the pairs' own points)."""
    use = [(a, b) for a, b in pairs if np.all(np.isfinite(xy[[a, b]]))]
    if len(use) < 2:
        return None
    if T is None:
        T = similarity(xy[np.unique(np.array(use).ravel())])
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
    _, sv, vt = np.linalg.svd(np.array(rows), full_matrices=False)
    if sv[1] < LINES_DISTINCT_MIN * sv[0]:
        return None
    vp = normalize_h(np.linalg.solve(T, vt[-1]))
    score = sum(float((vp[:2] - vp[2] * p0) @ (p1 - p0)) for p0, p1 in segs)
    vp = -vp if score < 0 else vp
    return PairFamilyFit(lines, vp, float(sv[-1] / np.sqrt(len(rows))) if len(sv) > 2 else 0.0)


def _fail(status, quality, lines=None, points=None, points_des=None, vps=None, tracked=None):
    return VisionResult(status, None, None, points, points_des, vps, lines or [], quality,
                        POINTS_ESTIMATOR, None, tracked)


def _first_lost(cur, indices) -> str | None:
    for i in indices:
        if cur.lost and cur.lost[i]:
            return "lost_" + cur.lost[i]
    return None


def measure_points(target: PointsTarget, cur, des, estimator: str = "best") -> VisionResult:
    """R̄, α and O_1..O_4 of the current frame's tracked points against the desired frame's.

    Statuses: ``lost_<reason>`` (vision.points.REASONS) when a coplanar point O_1..O_4 is lost,
    or when lost points leave fewer than four families with two lines; ``too_few_vanishing_points``
    when fewer than four remain otherwise; ``degenerate_vanishing_points`` (three directions
    coplanar, or lines that do not cross); ``bad_depth``; ``ok``."""
    if estimator not in ALL_ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; choose from {list(ALL_ESTIMATORS)}")
    n = target.n_points
    xy_c, xy_d = cur.positions(n), des.positions(n)
    ok_c = np.isfinite(xy_c).all(axis=1)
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
        return _fail(_first_lost(cur, o4) or "no_target", quality, lines, pts, pts_des, vps, tracked)
    if pts_des is None:
        return _fail("no_target", quality, lines, pts, pts_des, vps, tracked)
    use = [k for k in range(len(target.families)) if fits_c[k] is not None and fits_d[k] is not None]
    quality["n_families"] = float(len(use))
    if len(use) < 4:
        missing = [k for k in range(len(target.families)) if k not in use]
        members = [i for k in missing for pair in target.families[k] for i in pair]
        return _fail(_first_lost(cur, members) or "too_few_vanishing_points", quality, lines, pts,
                     pts_des, vps, tracked)
    vp_c = np.array([fits_c[k].vp for k in use])
    vp_d = np.array([fits_d[k].vp for k in use])
    quality["vp_rms"] = float(max(fits_c[k].vp_rms for k in use))
    cond = min(vp_conditioning(vp_c, T_cur), vp_conditioning(vp_d, T_des))
    quality["vp_conditioning"] = cond
    if cond < VP_CONDITIONING_MIN:
        return _fail("degenerate_vanishing_points", quality, lines, pts, pts_des, vps, tracked)
    rbar = rbar_from_vanishing_points(vp_c, vp_d)
    if not np.all(np.isfinite(rbar)):
        return _fail("degenerate_vanishing_points", quality, lines, pts, pts_des, vps, tracked)
    plane = [i for i in target.coplanar if ok_c[i] and np.isfinite(xy_d[i]).all()]
    G = pixel_homography(xy_d[plane], xy_c[plane])
    p = homogeneous(xy_d[plane]) @ G.T
    quality["g_rms_px"] = float(np.sqrt(np.mean(np.sum((p[:, :2] / p[:, 2:3] - xy_c[plane]) ** 2, axis=1))))
    alpha = depth_ratios(G, rbar, pts_des)
    if not np.all(np.isfinite(alpha)) or np.any(alpha <= 0):
        return VisionResult("bad_depth", rbar, None, pts, pts_des, vps, lines, quality,
                            POINTS_ESTIMATOR, G, tracked)
    return VisionResult("ok", rbar, alpha, pts, pts_des, vps, lines, quality, POINTS_ESTIMATOR, G, tracked)
