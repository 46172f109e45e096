"""Dots proposed in one frame (``uvs annotate --kind dots``, ``uvs init``): every blob of a
region that vision.dots would follow, at its grey-level centroid.

1. Candidates: the morphological top-hat of the image with the polarity made bright (a dot is
   a bright peak narrower than the structuring element, ``KERNEL_PX`` across; anything wider,
   a lit face or a poster's white margin, is flattened away) thresholded at half the dots'
   least contrast (and at ``HAT_LEVELS`` above it); each connected component whose area is in
   the expected range is one guess.
2. Each guess goes through vision.dots.find_dot, the very test a dots target's tracker makes
   (contrast over the local background, the polarity, not cut by its window, area, roundness
   and fill), so a proposal is a dot the replay will follow; its centre is find_dot's
   sub-pixel centroid.
   Its expected area is the component's, within ``REFIND`` (the window is sized from it).
3. Two guesses landing on one dot are one proposal (the one nearer its guess kept).

Of one polarity each call (``n_consistent``: how many are alike, area within ``SIZE_SPREAD`` and
contrast within ``CONTRAST_SPREAD`` of their medians). Which polarity, and which dots are kept
when there are more than asked for, is the caller's (vision.annotate_kinds.choose_dots: the
polarity giving more dots once chosen; ``nearest``: the ones nearest a point, e.g. the region's
centre, so the object looked at wins over the background).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uvs_cli.vision.dots import MIN_CONTRAST, find_dot

AREA_RANGE = (12.0, 2000.0)     # px², as vision.dots' default
HAT_LEVELS = (MIN_CONTRAST / 2, 2 * MIN_CONTRAST, 4 * MIN_CONTRAST)   # a dot joined to a bright
#   neighbour by a faint bridge at the lowest level stands alone at a higher one
KERNEL_PX = 61                  # top-hat element: wider than the largest dot (2000 px² -> 50 px)
SIZE_SPREAD = 2.0               # a consistent set: areas within this factor of their median
CONTRAST_SPREAD = 1.5           # and contrasts within this one
REFIND = 1.6                    # a dot's area within this factor of its blob's (the tracker's)
SAME_DOT_PX = 2.0               # two refined centres this close are one dot


@dataclass(frozen=True)
class ProposedDots:
    xy: np.ndarray          # (k,2) sub-pixel centres
    areas: np.ndarray       # (k,) px²
    contrasts: np.ndarray   # (k,) grey levels over the ground around
    polarity: str
    n_consistent: int       # how many are alike (area and contrast near the medians)


def _guesses(gray: np.ndarray, polarity: str, mask: np.ndarray) -> np.ndarray:
    """(k,3): u, v and area (px²) of each blob of the top-hat."""
    lit = gray if polarity == "bright" else 255 - gray
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (KERNEL_PX, KERNEL_PX))
    hat = cv2.morphologyEx(lit, cv2.MORPH_TOPHAT, k)
    out = []
    for level in HAT_LEVELS:
        binary = ((hat > level) & (mask > 0)).astype(np.uint8)
        n, _, stats, cents = cv2.connectedComponentsWithStats(binary, connectivity=8)
        keep = [i for i in range(1, n) if AREA_RANGE[0] / 2 <= stats[i, cv2.CC_STAT_AREA] <= AREA_RANGE[1]]
        out.append(np.column_stack([cents[keep], stats[keep, cv2.CC_STAT_AREA]]).astype(np.float64).reshape(-1, 3))
    return np.vstack(out)


def find_all_dots(gray: np.ndarray, polarity: str, mask: np.ndarray) -> ProposedDots:
    """Every dot of ``polarity`` whose centre falls where ``mask`` is non-zero."""
    g = np.ascontiguousarray(gray, np.uint8)
    xy: list[np.ndarray] = []
    areas: list[float] = []
    contrasts: list[float] = []
    h, w = g.shape
    for guess in _guesses(g, polarity, mask):
        # the window sized from the blob itself, as the tracker sizes it: one sized for the
        # largest dot reaches past a small dot's ground, whose level then is not the background's
        r = find_dot(g, guess[:2], polarity, (guess[2] / REFIND ** 2, guess[2] * REFIND))
        if r.dot is None:
            continue
        c = r.dot.xy
        u, v = int(round(c[0])), int(round(c[1]))
        if not (0 <= u < w and 0 <= v < h and mask[v, u]):
            continue
        if any(np.hypot(*(c - p)) < SAME_DOT_PX for p in xy):
            continue
        xy.append(c)
        areas.append(r.dot.area)
        contrasts.append(r.dot.contrast)
    P = np.array(xy, float).reshape(-1, 2)
    found = ProposedDots(P, np.array(areas, float), np.array(contrasts, float), polarity, 0)
    return ProposedDots(P, found.areas, found.contrasts, polarity, int(np.count_nonzero(_alike(found))))


def _alike(dots: ProposedDots) -> np.ndarray:
    """(k,) bool: area within SIZE_SPREAD and contrast within CONTRAST_SPREAD of the medians.
    Printed dots are alike; the blobs of a texture vary in both."""
    if len(dots.areas) == 0:
        return np.zeros(0, bool)
    a, c = float(np.median(dots.areas)), float(np.median(dots.contrasts))
    return ((dots.areas <= a * SIZE_SPREAD) & (dots.areas >= a / SIZE_SPREAD)
            & (dots.contrasts <= c * CONTRAST_SPREAD) & (dots.contrasts >= c / CONTRAST_SPREAD))


def consistent_only(dots: ProposedDots) -> ProposedDots:
    """The dots alike in area and contrast (``_alike``): a stray blob is something else."""
    ok = _alike(dots)
    return ProposedDots(dots.xy[ok], dots.areas[ok], dots.contrasts[ok], dots.polarity, int(np.count_nonzero(ok)))


def alike_nearest(dots: ProposedDots, centre: np.ndarray, least: int) -> ProposedDots:
    """The dots alike (area within SIZE_SPREAD, contrast within CONTRAST_SPREAD) to the one
    nearest ``centre``, when there are ``least`` of them: an object's faces can hold dots of
    several sizes (a cube's face seen head-on, another foreshortened), and the face looked at is
    the one nearest the centre, not the size most dots have. Else ``consistent_only``."""
    if len(dots.xy) == 0:
        return dots
    k = int(np.argmin(np.linalg.norm(dots.xy - np.asarray(centre, float), axis=1)))
    a, c = float(dots.areas[k]), float(dots.contrasts[k])
    ok = ((dots.areas <= a * SIZE_SPREAD) & (dots.areas >= a / SIZE_SPREAD)
          & (dots.contrasts <= c * CONTRAST_SPREAD) & (dots.contrasts >= c / CONTRAST_SPREAD))
    if int(np.count_nonzero(ok)) < least:
        return consistent_only(dots)
    return ProposedDots(dots.xy[ok], dots.areas[ok], dots.contrasts[ok], dots.polarity, int(np.count_nonzero(ok)))


def nearest(xy: np.ndarray, distance: np.ndarray, n: int) -> np.ndarray:
    """Indices of the ``n`` points of least ``distance`` (e.g. to the region's centre), in
    reading order (rows of about a dot's spacing, then left to right) so the names follow the grid."""
    keep = np.argsort(distance, kind="stable")[: max(int(n), 0)]
    if len(keep) < 2:
        return keep
    P = xy[keep]
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    np.fill_diagonal(d, np.inf)
    gap = float(np.median(d.min(axis=1))) / 2       # half a dot's spacing parts two rows
    by_v = np.argsort(P[:, 1], kind="stable")
    rows = np.zeros(len(P), int)
    rows[by_v] = np.concatenate([[0], np.cumsum(np.diff(P[by_v, 1]) > gap)])
    return keep[np.lexsort((P[:, 0], rows))]


LINK = 1.6      # dots of one target: each within this many spacings of another (a grid's diagonal: 1.41)


def cluster_around(xy: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Indices of the dots linked to the one nearest ``centre``: a chain of dots each within
    LINK of its spacing (its nearest neighbour's distance) of the next. A target's dots are a
    pattern; a stray blob of the background is further off."""
    if len(xy) < 2:
        return np.arange(len(xy))
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    np.fill_diagonal(d, np.inf)
    spacing = d.min(axis=1)
    seed = int(np.argmin(np.linalg.norm(xy - centre, axis=1)))
    member, todo = {seed}, [seed]
    while todo:
        i = todo.pop()
        for j in np.flatnonzero(d[i] <= LINK * min(spacing[i], spacing[seed] * LINK)):
            if int(j) not in member:
                member.add(int(j))
                todo.append(int(j))
    return np.array(sorted(member), int)
