"""Where a named point sits on its corner: a given point pulled onto the nearest corner
(``snap_to_corners``, refused with the reason when there is none near or two about as near),
and a tracked point re-centred on it (``recentre``), each in a window that no neighbouring
point enters (``half_windows``). Used by the point tracker (vision.points) and by
``uvs annotate``.
"""

from __future__ import annotations

import cv2
import numpy as np
from uvs_cli.geometry.arrays import unique

__all__ = ["half_windows", "recentre", "snap_to_corners", "same_corner", "SUBPIX_HALF_MAX", "SUBPIX_MAX_SHIFT",
           "CLICK_MAX_PX", "CLICK_AMBIGUOUS_PX", "CORNER_QUALITY", "SAME_CORNER_PX"]

_SUBPIX_CRIT = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.001)
SUBPIX_HALF_MAX = 5      # cornerSubPix window half-size (11x11), smaller where points crowd
SUBPIX_MAX_SHIFT = 2.0   # a re-centring moving further than this found another corner: keep LK
CLICK_MAX_PX = 8.5       # a given point is pulled onto a corner at most this far away ...
CLICK_AMBIGUOUS_PX = 2.0 # ... refused when a second corner is within this much of as near
CORNER_QUALITY = 0.001   # a corner: min-eigenvalue response >= this x the frame's strongest
SAME_CORNER_PX = 1.5     # refined positions this close are one corner (maxima that converge)


def half_windows(xy: np.ndarray) -> np.ndarray:
    """Per point, the cornerSubPix window half-size: SUBPIX_HALF_MAX, or less where another
    point is nearer than two windows (a neighbouring corner inside the window pulls the
    refinement off), at least 2."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    np.fill_diagonal(d, np.inf)
    d = np.where(np.isfinite(d), d, np.inf).min(axis=1) if len(xy) > 1 else np.full(len(xy), np.inf)
    return np.clip(np.floor((d - 1) / 2), 2, SUBPIX_HALF_MAX).astype(int)


def _subpix(gray: np.ndarray, xy: np.ndarray, half) -> np.ndarray:
    xy = np.asarray(xy, float).reshape(-1, 2)
    half = np.broadcast_to(np.asarray(half, int), (len(xy),))
    out = xy.copy()
    for h in unique(half):
        sel = half == h
        ref = cv2.cornerSubPix(gray, xy[sel].astype(np.float32).reshape(-1, 1, 2).copy(),
                               (int(h), int(h)), (-1, -1), _SUBPIX_CRIT)
        out[sel] = ref.reshape(-1, 2)
    return out


def recentre(gray: np.ndarray, xy: np.ndarray, half=SUBPIX_HALF_MAX) -> np.ndarray:
    """Re-centre on the nearest corner (cv2.cornerSubPix, window half-size ``half`` per point);
    a point whose refinement runs off further than SUBPIX_MAX_SHIFT keeps its position (it did
    not sit on a corner)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(xy) == 0:
        return xy
    ref = _subpix(gray, xy, half)
    moved = np.linalg.norm(ref - xy, axis=1)
    return np.where((moved <= SUBPIX_MAX_SHIFT)[:, None] & np.isfinite(ref), ref, xy)


def _corner_peaks(lam: np.ndarray, xy: np.ndarray, floor: float) -> np.ndarray:
    """(k,2) pixel positions of the local maxima of the corner response ``lam`` within
    CLICK_MAX_PX of ``xy`` and at least ``floor``."""
    h, w = lam.shape
    r = int(np.ceil(CLICK_MAX_PX)) + 1
    x0, y0 = int(round(xy[0])), int(round(xy[1]))
    ya, yb, xa, xb = max(0, y0 - r), min(h, y0 + r + 1), max(0, x0 - r), min(w, x0 + r + 1)
    win = lam[ya:yb, xa:xb]
    ys, xs = np.mgrid[ya:yb, xa:xb]
    peak = (win >= cv2.dilate(win, np.ones((3, 3), np.uint8))) & (win >= floor)
    peak &= np.hypot(xs - xy[0], ys - xy[1]) <= CLICK_MAX_PX
    return np.column_stack([xs[peak], ys[peak]]).astype(np.float64)


def snap_to_corners(gray: np.ndarray, xy: np.ndarray, half=None) -> tuple[np.ndarray, list[str]]:
    """Pull each given point onto the nearest corner within CLICK_MAX_PX: ((k,2) positions,
    per point "" or why it was refused).

    A corner is a local maximum of the min-eigenvalue response (cv2.cornerMinEigenVal) of at
    least CORNER_QUALITY x the frame's strongest, refined by cv2.cornerSubPix in the
    re-centring's window (``half``: per point, default ``half_windows``); maxima converging to
    within 1.5 px are one corner. A point with no corner that near, or with two corners within
    CLICK_AMBIGUOUS_PX of equally near, is refused rather than guessed."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    half = np.broadcast_to(np.asarray(half_windows(xy) if half is None else half, int), (len(xy),))
    lam = cv2.cornerMinEigenVal(gray, 5, 3)
    strongest = float(lam.max())
    out, why = xy.copy(), []
    if not strongest > 0.0:
        # a uniform image (blank, black, a lens cap): every pixel would be a "maximum" of a
        # response that is zero everywhere
        return out, ["the frame shows no corner at all (a blank or uniform image); give the points "
                     "in a frame that shows the object"] * len(xy)
    floor = CORNER_QUALITY * strongest
    for k, p in enumerate(xy):
        peaks = _corner_peaks(lam, p, floor)
        if len(peaks) == 0:
            why.append(f"no corner within {CLICK_MAX_PX:g} px; give the point on a corner")
            continue
        ref = _subpix(gray, peaks, half[k])
        ref = ref[np.isfinite(ref).all(axis=1) & (np.linalg.norm(ref - p, axis=1) <= CLICK_MAX_PX + 1.0)]
        if len(ref):
            # a corner at least a quarter as strong as the strongest near the click counts
            # (weaker maxima are the flanks of an edge or noise)
            lam_ref = np.array([float(cv2.getRectSubPix(lam, (1, 1), (float(x), float(y)))[0, 0]) for x, y in ref])
            ref = ref[lam_ref >= 0.25 * lam_ref.max()]
        corners: list[np.ndarray] = []
        for q in ref[np.argsort(np.linalg.norm(ref - p, axis=1))]:
            if all(np.linalg.norm(q - c) > SAME_CORNER_PX for c in corners):
                corners.append(q)
        if not corners:
            why.append(f"no corner within {CLICK_MAX_PX:g} px; give the point on a corner")
            continue
        d = [float(np.linalg.norm(c - p)) for c in corners]
        if len(d) > 1 and d[1] - d[0] < CLICK_AMBIGUOUS_PX:
            a, b = corners[0], corners[1]
            why.append(f"two corners about as near, at ({a[0]:.1f}, {a[1]:.1f}) and ({b[0]:.1f}, {b[1]:.1f}); "
                       f"give the point closer to the one you mean")
            continue
        out[k] = corners[0]
        why.append("")
    return out, why


def same_corner(xy: np.ndarray) -> list[tuple[int, int]]:
    """Pairs (i, j), i < j, of points that sit on one corner (within SAME_CORNER_PX): two names
    for one point, which the target cannot use (its depth ratios and lines need distinct
    points). NaN rows pair with none."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    i, j = np.nonzero(np.triu(d <= SAME_CORNER_PX, k=1))
    return list(zip(i.tolist(), j.tolist()))
