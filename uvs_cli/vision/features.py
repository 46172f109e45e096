"""Image features of one frame: family lines and vanishing points, board homographies.

Vanishing points are homogeneous unit 3-vectors and are never divided by their third
coordinate (a point at infinity of the image is legal). Their sign is physical: v = λ A d with
λ > 0 for the family's 3-D direction d (oriented as ``BoardSpec.axis_direction``), so the
vanishing points of the current and desired images obey vp_cur = μ R̄ vp_des with μ > 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from itertools import combinations
from typing import Sequence

import numpy as np

from uvs_cli.geometry.arrays import unique
from uvs_cli.geometry.homography import dlt_from_many, normalize_h
from uvs_cli.geometry.lines import common_point
from uvs_cli.geometry.lsq import levenberg_marquardt, levenberg_marquardt_batch
from uvs_cli.vision.detect import BoardCorners
from uvs_cli.vision.target import BoardSpec


def similarity(xy: np.ndarray) -> np.ndarray:
    """Hartley conditioning T (centroid to 0, RMS distance √2) of finite pixels (n,2)."""
    c = xy.mean(axis=0)
    d = np.sqrt(np.mean(np.sum((xy - c) ** 2, axis=1)))
    s = np.sqrt(2.0) / d if d > 0 else 1.0
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def homogeneous(xy: np.ndarray) -> np.ndarray:
    return np.column_stack([xy, np.ones(len(xy))])


@dataclass(frozen=True)
class FamilyFit:
    """One family's lines (homogeneous, pixel frame), its vanishing point and fit residuals."""

    lines: list[np.ndarray]
    vp: np.ndarray            # (3,) unit
    line_rms_px: float        # RMS orthogonal distance of corners to their lines
    vp_rms: float             # RMS of conditioned unit lines against the vanishing point
    line_points: list[np.ndarray] = field(default_factory=list)  # (m,2) per line, along +d (px)


def _orient(vp: np.ndarray, segments: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Sign so that moving along +d in 3-D moves the image point towards (v_xy - v3 p):
    a point p and p' further along d satisfy p' - p ∝ +(v_xy - v3 p) (depths positive)."""
    score = sum(float((vp[:2] - vp[2] * p0) @ (p1 - p0)) for p0, p1 in segments)
    return -vp if score < 0 else vp


def fit_family(spec: BoardSpec, corners: BoardCorners, axis: str, weighted: bool = True,
               conditioned: bool = True) -> FamilyFit | None:
    """Lines of equal ``axis`` index (each through >= 2 corners) and their least-squares common
    point (smallest singular vector of the stacked conditioned lines). None when < 2 lines."""
    if len(corners) < 4:
        return None
    T = similarity(corners.xy) if conditioned else np.eye(3)
    xy_c = homogeneous(corners.xy) @ T.T
    idx = spec.line_index(corners.ids, axis)
    along = spec.corner_xy(corners.ids) @ spec.axis_direction(axis)
    rows, lines, segs, sq_res, n_res = [], [], [], 0.0, 0
    line_points: list[np.ndarray] = []
    for k in unique(idx):
        sel = np.flatnonzero(idx == k)
        if len(sel) < 2:
            continue
        pts = xy_c[sel, :2]
        c = pts.mean(axis=0)
        _, sv, vt = np.linalg.svd(pts - c, full_matrices=False)
        n = vt[-1]
        line_c = np.array([n[0], n[1], -n @ c])          # unit normal: rows are comparable
        w = np.sqrt(len(sel)) if weighted else 1.0
        rows.append(w * line_c)
        line_px = line_c @ T                               # l_px = Tᵀ l_c
        lines.append(line_px / np.linalg.norm(line_px))
        sq_res += float(sv[-1] ** 2) / T[0, 0] ** 2
        n_res += len(sel)
        o = np.argsort(along[sel])
        segs.append((corners.xy[sel[o[0]]], corners.xy[sel[o[-1]]]))
        line_points.append(corners.xy[sel[o]])
    if len(rows) < 2:
        return None
    cp = common_point(np.array(rows))       # the null vector for two lines as for more
    vp = normalize_h(np.linalg.solve(T, cp.point))
    vp_rms = cp.residual / np.sqrt(len(rows))
    return FamilyFit(lines, _orient(vp, segs), float(np.sqrt(sq_res / max(n_res, 1))), vp_rms,
                     line_points)


@dataclass(frozen=True)
class _Layout:
    """Which corners make up each line of one family, from the corner ids alone: the same for
    every frame that sees the same corners (every tracked frame of a segment), so kept."""
    cat: np.ndarray        # the lines' corners (indices into the ids), line after line
    counts: np.ndarray     # corners per line (lines of two corners or more)
    order: np.ndarray      # cat's corners sorted along the family's axis within each line
    ends: np.ndarray       # cumulative counts


@lru_cache(maxsize=512)
def _layout(spec: BoardSpec, axis: str, ids_bytes: bytes) -> _Layout:
    ids = np.frombuffer(ids_bytes, dtype=np.int64)
    idx = spec.line_index(ids, axis)
    along = spec.corner_xy(ids) @ spec.axis_direction(axis)
    order = np.argsort(idx, kind="stable")
    bounds = np.flatnonzero(np.diff(idx[order])) + 1
    groups = [g for g in np.split(order, bounds) if len(g) >= 2]
    counts = np.array([len(g) for g in groups], dtype=np.intp)
    cat = np.concatenate(groups) if groups else np.zeros(0, np.intp)
    of_line = np.repeat(np.arange(len(groups)), counts)
    lay = _Layout(cat, counts, cat[np.lexsort((along[cat], of_line))], np.cumsum(counts))
    for a in (lay.cat, lay.counts, lay.order, lay.ends):
        a.flags.writeable = False           # shared by every frame with these corners
    return lay


def fit_families(items: Sequence[tuple[BoardSpec, BoardCorners, str]]) -> list[FamilyFit | None]:
    """fit_family (weighted, conditioned: its defaults) of each (spec, corners, axis), with every line of every item
    fitted in one pass: a line's direction is the principal axis of its points' scatter, its
    residual the scatter's smaller eigenvalue (what the SVD of the centred points gives, to
    rounding; a line's sign is arbitrary either way). A replay segment's frames have some
    two hundred lines, and numpy's cost is per call, not per line."""
    prep, pts_all = [], []
    n_sels = 0
    for spec, corners, axis in items:
        if len(corners) < 4:
            prep.append(None)
            continue
        T = similarity(corners.xy)
        xy_c = homogeneous(corners.xy) @ T.T
        lay = _layout(spec, axis, np.asarray(corners.ids, dtype=np.int64).tobytes())
        prep.append((T, corners, lay, n_sels))
        n_sels += len(lay.counts)
        pts_all.append(xy_c[lay.cat, :2])
    if n_sels:
        counts = np.concatenate([p[2].counts for p in prep if p is not None])
        line = np.repeat(np.arange(n_sels), counts)
        pts = np.concatenate(pts_all)
        c = np.stack([np.bincount(line, pts[:, 0]), np.bincount(line, pts[:, 1])], axis=1) / counts[:, None]
        off = pts - c[line]
        S = np.empty((n_sels, 2, 2))
        S[:, 0, 0] = np.bincount(line, off[:, 0] * off[:, 0])
        S[:, 1, 1] = np.bincount(line, off[:, 1] * off[:, 1])
        S[:, 0, 1] = S[:, 1, 0] = np.bincount(line, off[:, 0] * off[:, 1])
        normal = np.linalg.eigh(S)[1][:, :, 0]               # the smaller eigenvalue's axis
        lines_c = np.column_stack([normal, -np.einsum("ij,ij->i", normal, c)])
        # the residual from the points themselves, not as the eigenvalue (which is only good
        # to rounding of the larger one: 1e-7 px where the points are exactly on their line)
        sq = np.bincount(line, np.einsum("ij,ij->i", off, normal[line]) ** 2, minlength=n_sels)
    # each family's lines at once: sorted along the family's axis, line by line, in one sort
    made = []
    for p in prep:
        if p is None or len(p[2].counts) < 2:
            made.append(None)
            continue
        T, corners, lay, first = p
        n_lines = len(lay.counts)
        js = np.arange(first, first + n_lines)
        rows = np.sqrt(counts[js])[:, None] * lines_c[js]
        line_px = lines_c[js] @ T
        lines = line_px / np.linalg.norm(line_px, axis=1)[:, None]
        o, ends = lay.order, lay.ends
        p0, p1 = corners.xy[o[ends - lay.counts]], corners.xy[o[ends - 1]]
        line_points = np.split(corners.xy[o], ends[:-1])
        rms = float(np.sqrt(np.sum(sq[js]) / T[0, 0] ** 2 / max(int(ends[-1]), 1)))
        made.append((T, rows, list(lines), p0, p1, rms, line_points))
    # the common point of every family's lines, families with as many lines solved together
    points: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    by_n: dict[int, list[int]] = {}
    for i, m in enumerate(made):
        if m is not None:
            by_n.setdefault(len(m[1]), []).append(i)
    for n, idx in by_n.items():
        _, sv, vt = np.linalg.svd(np.array([made[i][1] for i in idx]), full_matrices=True)
        sv = np.concatenate([sv, np.zeros((len(idx), 3 - sv.shape[1]))], axis=1)
        for i, v, s_ in zip(idx, vt[:, 2], sv):
            points[i] = (v / np.linalg.norm(v), s_)
    out: list[FamilyFit | None] = []
    for i, m in enumerate(made):
        if m is None:
            out.append(None)
            continue
        T, rows, lines, p0, p1, rms, line_points = m
        cp_point, cp_sv = points[i]
        vp = normalize_h(np.linalg.solve(T, cp_point))
        score = float(np.sum((vp[:2] - vp[2] * p0) * (p1 - p0)))
        out.append(FamilyFit(lines, -vp if score < 0 else vp, rms,
                             float(cp_sv[2]) / np.sqrt(len(rows)), line_points))
    return out


def board_homography(spec: BoardSpec, corners: BoardCorners) -> tuple[np.ndarray, float] | None:
    """H (3,3) mapping board metres (x, y, 1) to pixels, fitted through all the board's corners,
    scaled so that visible points have a positive third coordinate (H = λ A [r1 r2 t], λ > 0)
    and ‖[h1 h2]‖ = 1; with the RMS reprojection residual in pixels. None below 4 corners."""
    return board_homographies([(spec, corners)])[0]


def refine_homography(b: np.ndarray, xy: np.ndarray, H0: np.ndarray) -> np.ndarray:
    """The H minimising Σ ‖π(H b_i) - xy_i‖² from H0 (Gauss–Newton, analytic Jacobian, gauge
    ‖H‖ = 1 fixed, vision.lsq's convergence test); H0 when the fit fails. Pixels are
    conditioned by their Hartley similarity so the Jacobian is well scaled."""
    if len(b) < 5:          # 4 points: the DLT interpolates them exactly
        return H0
    T = similarity(xy)
    obs = (homogeneous(xy) @ T.T)[:, :2]
    n = len(b)

    def fun(h: np.ndarray, jac: bool):
        q = b @ h.reshape(3, 3).T
        w = 1.0 / q[:, 2]
        uv = q[:, :2] * w[:, None]
        r = (uv - obs).ravel()
        if not jac:
            return r, None
        D = np.zeros((n, 2, 3))
        D[:, 0, 0] = D[:, 1, 1] = w
        D[:, :, 2] = -uv * w[:, None]
        return r, (D[:, :, :, None] * b[:, None, None, :]).reshape(2 * n, 9)

    h0 = (T @ H0).ravel()
    res = levenberg_marquardt(fun, h0, gauge=lambda h: h[None, :], canonical=lambda h: h / np.linalg.norm(h),
                              max_iterations=30)
    if not np.all(np.isfinite(res.x)) or res.cost > float(np.sum(fun(h0 / np.linalg.norm(h0), False)[0] ** 2)):
        return H0
    return np.linalg.solve(T, res.x.reshape(3, 3))


def board_homographies(items: Sequence[tuple[BoardSpec, BoardCorners]]
                       ) -> list[tuple[np.ndarray, float] | None]:
    """board_homography of each (spec, corners), the refinements of all of them at once
    (refine_homographies). Each is the conditioned DLT (exact on exact data) refined to the
    maximum-likelihood H (least squares on the pixel reprojection error). The refinement is our
    own Gauss–Newton with a convergence test, not cv2.findHomography: OpenCV's LM stops short of
    the optimum at a point that depends on its SIMD code path, and choosing between it and the
    DLT by their residuals was a discrete decision that flipped between machines."""
    fitted = [i for i, (_, corners) in enumerate(items) if len(corners) >= 4]
    sources = [items[i][0].dlt_source(items[i][1].ids) for i in fitted]
    xys = [np.asarray(items[i][1].xy, float) for i in fitted]
    # every item's DLT in one stack (dlt_from_many: a segment's boards at once)
    H0s = iter(dlt_from_many(sources, [homogeneous(xy) for xy in xys]))
    prep: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None] = [None] * len(items)
    for i, source, xy in zip(fitted, sources, xys):
        prep[i] = (source.src, xy, next(H0s))
    live = [p for p in prep if p is not None]
    refined = iter(refine_homographies(live))
    out: list[tuple[np.ndarray, float] | None] = []
    for p in prep:
        if p is None:
            out.append(None)
            continue
        b, xy, _ = p
        H = next(refined)
        q = b @ H.T
        err = float(np.sqrt(np.mean(np.sum((q[:, :2] / q[:, 2:3] - xy) ** 2, axis=1))))
        if np.sum(b @ H[2]) < 0:
            H = -H
        out.append((H / np.linalg.norm(H[:, :2]), err))
    return out


def refine_homographies(problems: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """refine_homography of each (b, xy, H0), the fits of five points or more run together
    (geometry.lsq.levenberg_marquardt_batch, with the same gauge: each takes the steps it takes
    alone, to the last bit: fits of as many points are run together)."""
    out: list[np.ndarray | None] = [None] * len(problems)
    fit = [i for i, (b, _, _) in enumerate(problems) if len(b) >= 5]
    for i, (b, _, H0) in enumerate(problems):
        if len(b) < 5:
            out[i] = H0
    # the fits of as many points together, so that none is padded: a padded fit's matrix
    # products sum in another order, and its last bit would depend on the others in its batch
    by_size: dict[int, list[int]] = {}
    for i in fit:
        by_size.setdefault(len(problems[i][0]), []).append(i)
    for same in by_size.values():
        for i, H in zip(same, _refine_same_size([problems[i] for i in same])):
            out[i] = H
    return out  # type: ignore[return-value]


def _refine_same_size(problems: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """refine_homographies of fits of as many points (five or more) each: batched even when
    alone, so that a fit gives the same bits in a batch of any size."""
    k = len(problems)
    B = np.array([b for b, _, _ in problems], dtype=float)            # (k, m, 3)
    Ts = [similarity(xy) for _, xy, _ in problems]
    O = np.array([(homogeneous(xy) @ T.T)[:, :2] for (_, xy, _), T in zip(problems, Ts)])
    H0n = np.array([(T @ H0).ravel() for (_, _, H0), T in zip(problems, Ts)])

    def fun(X: np.ndarray, idx: np.ndarray, jac: bool):
        b = B[idx]
        q = b @ X.reshape(-1, 3, 3).transpose(0, 2, 1)
        w = 1.0 / q[..., 2]
        uv = q[..., :2] * w[..., None]
        r = (uv - O[idx]).reshape(len(idx), -1)
        if not jac:
            return r, None
        D = np.zeros(q.shape[:2] + (2, 3))
        D[..., 0, 0] = D[..., 1, 1] = w
        D[..., :, 2] = -uv * w[..., None]
        return r, (D[..., :, :, None] * b[..., None, None, :]).reshape(len(idx), -1, 9)

    res = levenberg_marquardt_batch(fun, H0n, max_iterations=30, gauge=lambda X: X[:, None, :],
                                    canonical=lambda X: X / np.linalg.norm(X, axis=1)[:, None])
    start = fun(H0n / np.linalg.norm(H0n, axis=1)[:, None], np.arange(k), False)[0]
    out = []
    for j, r in enumerate(res):
        if not np.all(np.isfinite(r.x)) or r.cost > float(np.sum(start[j] ** 2)):
            out.append(problems[j][2])
        else:
            out.append(np.linalg.solve(Ts[j], r.x.reshape(3, 3)))
    return out


def homography_vp(spec: BoardSpec, H: np.ndarray, axis: str) -> np.ndarray:
    """Vanishing point of a family from the board homography: H [d, 0] (sign kept, not unit)."""
    return H[:, :2] @ spec.axis_direction(axis)


def vp_conditioning(vps: np.ndarray, T: np.ndarray, boards: list[int] | None = None) -> float:
    """How far the vanishing points are from degenerate for the DLT (11)–(16), in [0, 1].

    Points are conditioned by the image similarity T (from the corners themselves, so the score
    is invariant to the image's scale and translation) and unit-normalised; |det| of three of
    them is 0 when they are collinear. Score: the best 4-point subset's smallest triple |det|
    (for exactly four points, the smallest of the four triples). Directions of one board share
    its vanishing line, so such triples count as collinear (they are, up to noise). ``boards``
    is accepted for compatibility and not needed.
    """
    v = normalize_h(np.asarray(vps, float) @ T.T)
    if len(v) < 4:
        return 0.0
    det = {tri: abs(float(np.linalg.det(v[list(tri)]))) for tri in combinations(range(len(v)), 3)}
    return max(min(det[tri] for tri in combinations(quad, 3))
               for quad in combinations(range(len(v)), 4))


def all_in_one_plane(vps: np.ndarray, T: np.ndarray, tol: float = 0.02) -> bool:
    """Whether every vanishing direction lies in one plane, up to noise: no triple of the
    conditioned unit vanishing points (as vp_conditioning) has |det| above ``tol`` (the
    conditioning test's own minimum), so no direction lies off the plane of the others."""
    v = normalize_h(np.asarray(vps, float) @ T.T)
    if len(v) < 3:
        return True
    return max(abs(float(np.linalg.det(v[list(tri)]))) for tri in combinations(range(len(v)), 3)) < tol
