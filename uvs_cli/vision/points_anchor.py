"""Re-anchoring a tracked point: its look in the frame it was given in, warped to the current
view (through its plane's homography, or the local affine map of its nearest tracked points,
``local_warps``), found again near it by Lucas–Kanade (``reanchor``); and the patch correlation
both this and the point tracker (vision.points) check appearance with (``patch_ncc``).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["reanchor", "local_warps", "patch_ncc", "PATCH", "FB_MAX_PX", "ANCHOR_HALF"]

FB_MAX_PX = 1.0          # forward–backward disagreement above this: LK lost the point
PATCH = 11               # side of the correlated patch (pixels)
ANCHOR_HALF = 15          # half-size of the warped template / current crop (31x31)
ANCHOR_NCC_MIN = 0.8      # the warped template must correlate this well where it lands
ANCHOR_LOCAL_POINTS = 6   # nearest tracked points that give an off-plane point's local affine map
ANCHOR_LOCAL_RMS_PX = 0.5 # ... if they fit one to this RMS
_LK_ANCHOR = dict(winSize=(15, 15), maxLevel=1,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))


def patch_ncc(g0: np.ndarray, p0: np.ndarray, g1: np.ndarray, p1: np.ndarray) -> float:
    """Normalised cross-correlation of the PATCH² patches of g0 at p0 and of g1 at p1 (0 for a
    flat patch)."""
    a = cv2.getRectSubPix(g0, (PATCH, PATCH), (float(p0[0]), float(p0[1]))).astype(np.float64)
    b = cv2.getRectSubPix(g1, (PATCH, PATCH), (float(p1[0]), float(p1[1]))).astype(np.float64)
    a, b = a - a.mean(), b - b.mean()
    d = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / d) if d > 0 else 0.0


def _warp_patch(img: np.ndarray, W: np.ndarray, centre: np.ndarray, half: int) -> np.ndarray | None:
    """(2h+1)² patch of the view W maps ``img`` to (W: img pixels -> view pixels), centred on
    view pixel ``centre``; None when W is singular."""
    T = np.array([[1.0, 0, half - centre[0]], [0, 1.0, half - centre[1]], [0, 0, 1.0]])
    M = T @ W
    if not np.all(np.isfinite(M)) or abs(np.linalg.det(M)) < 1e-12:
        return None
    side = 2 * half + 1
    return cv2.warpPerspective(img, M, (side, side), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def reanchor(anchor: np.ndarray, gray: np.ndarray, anchor_xy: np.ndarray, warps: list,
             guess: np.ndarray, half: int = ANCHOR_HALF) -> tuple[np.ndarray, np.ndarray]:
    """Find each point's given-frame look, warped by its homography ``warps[k]`` (given frame ->
    current), in the current image near ``guess[k]``: ((k,2) positions, (k,) ok). All points in
    one LK call over a mosaic of patch pairs; ok needs the forward–backward check, a landing
    within ``half`` / 2 of the guess and NCC >= ANCHOR_NCC_MIN there."""
    k = len(guess)
    out, ok = np.full((k, 2), np.nan), np.zeros(k, bool)
    side = 2 * half + 1
    tiles_t, tiles_c, where = [], [], []
    for j in range(k):
        W = warps[j]
        if W is None or not np.all(np.isfinite(guess[j])):
            continue
        q = W @ np.array([anchor_xy[j][0], anchor_xy[j][1], 1.0])
        if not q[2] > 0:
            continue
        q = q[:2] / q[2]                       # where the warp puts the given point
        t = _warp_patch(anchor, W, q, half)
        if t is None:
            continue
        c = cv2.getRectSubPix(gray, (side, side), (float(guess[j][0]), float(guess[j][1])))
        tiles_t.append(t)
        tiles_c.append(c)
        where.append(j)
    if not where:
        return out, ok
    pad = side + 8                              # tiles apart, so no window sees two
    mt = np.zeros((pad, pad * len(where)), np.uint8)
    mc = np.zeros_like(mt)
    for m, (t, c) in enumerate(zip(tiles_t, tiles_c)):
        mt[4:4 + side, m * pad + 4:m * pad + 4 + side] = t
        mc[4:4 + side, m * pad + 4:m * pad + 4 + side] = c
    p0 = np.array([[m * pad + 4 + half, 4 + half] for m in range(len(where))], np.float32).reshape(-1, 1, 2)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(mt, mc, p0, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **_LK_ANCHOR)
    pb, sb, _ = cv2.calcOpticalFlowPyrLK(mc, mt, p1, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **_LK_ANCHOR)
    d = (p1 - p0).reshape(-1, 2).astype(np.float64)
    fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
    for m, j in enumerate(where):
        if not (st[m, 0] == 1 and sb[m, 0] == 1 and fb[m] <= FB_MAX_PX and np.linalg.norm(d[m]) <= half / 2):
            continue
        centre = np.array([m * pad + 4 + half, 4 + half], float)
        if patch_ncc(mt, centre, mc, centre + d[m]) < ANCHOR_NCC_MIN:
            continue
        out[j], ok[j] = guess[j] + d[m], True
    return out, ok


def local_warps(base: np.ndarray, cur: np.ndarray) -> list:
    """Per point, the given frame -> current affine map (as a 3x3) of the ANCHOR_LOCAL_POINTS
    points nearest it in the given frame (tracked in both, itself left out): the local look of
    an off-plane point. None where fewer than four such points exist, or where they fit no
    affine map to ANCHOR_LOCAL_RMS_PX (two faces, a silhouette)."""
    n = len(base)
    out: list = [None] * n
    ok = np.isfinite(base).all(axis=1) & np.isfinite(cur).all(axis=1)
    idx = np.flatnonzero(ok)
    if len(idx) < 5:
        return out
    d = np.linalg.norm(base[:, None] - base[idx][None], axis=2)
    d[idx, np.arange(len(idx))] = np.inf
    want = np.flatnonzero(np.isfinite(base).all(axis=1))
    m = min(ANCHOR_LOCAL_POINTS, len(idx) - 1)
    near = idx[np.argsort(d[want], axis=1)[:, :m]]                 # (w,m)
    X = np.concatenate([base[near], np.ones(near.shape + (1,))], axis=2)   # (w,m,3)
    Y = cur[near]                                                   # (w,m,2)
    XtX = np.einsum("wmi,wmj->wij", X, X)
    good = np.abs(np.linalg.det(XtX)) > 1e-9
    if not good.any():
        return out
    P = np.linalg.solve(XtX[good], np.einsum("wmi,wmj->wij", X[good], Y[good]))   # (g,3,2)
    rms = np.sqrt(np.mean(np.sum((np.einsum("gmi,gij->gmj", X[good], P) - Y[good]) ** 2, axis=2), axis=1))
    for k, i in enumerate(want[good]):
        if rms[k] <= ANCHOR_LOCAL_RMS_PX:
            out[i] = np.vstack([P[k].T, [0.0, 0.0, 1.0]])
    return out
