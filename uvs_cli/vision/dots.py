"""Dots: a target point that is a blob (a printed disc, a dot of a calibration plate) instead of a
corner, found to a fraction of a pixel by its grey-level moments, as ViSP's dot trackers do.

``find_dot`` looks in a square window around a guess (the dot as last seen, or as the rest of
the target predicts it):

1. the background level b is the median of the window's outermost ring, or of a thin ring at
   1.5–1.9 expected radii around the guess when that is further from the dot's level and
   the guess is on a dot of the polarity sought (the window's edge can reach past the dot's ground: a dot near its face's edge, on a
   background as bright as the dot), the dot's level d the window's largest 3x3 mean with the
   dot's polarity made bright; less contrast than
   ``MIN_CONTRAST`` is no dot, and a blob of the other polarity is refused (``polarity``);
2. the dot is the connected component of the window above (b + d) / 2 nearest the guess; one
   that touches the window's edge is not all inside it (``border``), one whose area is out of
   the expected range is another thing (``size``), one much less round or less full than an
   ellipse is not a dot seen in perspective (``shape``);
3. its centre is the centroid of the grey levels above the background, v - b, over the
   component grown by ``GROW_PX`` (so the anti-aliased rim counts at its partial weight and no
   threshold decides which pixels are in). Unclipped, so pixel noise adds nothing on average.

The centroid of a disc seen in perspective is not quite the image of its centre (the near half
looks larger); for a dot of radius r on a plane at slant θ the offset is of order
r² tan θ / (depth in pixels), a few hundredths of a pixel for the dots this is for, and is
left to the caller's model. ``DotTracker`` follows a set of dots frame to frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

MIN_CONTRAST = 20.0     # grey levels between the dot's level and the background's
GROW_PX = 2             # the component grown by this much for the moments (the rim)
MIN_ROUNDNESS = 0.2     # minor / major axis of the moments' ellipse (a disc at 78° slant: 0.2)
MIN_FILL = 0.75         # area over the area of the moments' ellipse (a disc in perspective: ~1)
WINDOW_FACTOR = 2.5     # window half-size over the largest expected radius
INNER_RING = (1.5, 1.9)  # the ring of the dot's ground, in expected radii (vision.dots._inner_ground)
AREA_AGREEMENT = 1.5    # grey-level area over the component's pixel count, at most this far from 1
REASONS = ("out_of_image", "no_contrast", "polarity", "border", "size", "shape")


@dataclass(frozen=True)
class Dot:
    """A dot found: centre (2,) px, its area (px²), moments' ellipse axes (major, minor, px)."""

    xy: np.ndarray
    area: float
    axes: tuple[float, float]
    contrast: float


@dataclass(frozen=True)
class DotResult:
    dot: Dot | None
    reason: str = ""        # why not found (REASONS), "" when found


# px²: a dot from a disc of 2 px radius to one of 50 px (the large centre disc of a plate seen
# close: ViSP's mire-2's is 2200 px² in 384x288). A dot of unknown size is looked for in windows
# growing by 4x up to the largest (first_look), so small dots keep small windows.
DOT_AREA_PX2 = (12.0, 8000.0)


def _window_half(area_max: float) -> int:
    return int(np.ceil(WINDOW_FACTOR * np.sqrt(area_max / np.pi))) + GROW_PX + 1


def _peak(lit: np.ndarray) -> float:
    """The dot's level: the window's largest 3x3 mean (a single noisy pixel is not a dot)."""
    return float(cv2.blur(lit.astype(np.float32), (3, 3)).max())


def _inner_ground(lit: np.ndarray, c: tuple[float, float], area: tuple[float, float]) -> float:
    """The median level of a thin ring at INNER_RING radii of the expected dot around ``c``: the
    dot's own ground even where the window's edge reaches past it (a dot near the edge of its
    face, the window's outer ring half on a background as bright as the dot)."""
    r = np.sqrt(np.sqrt(area[0] * area[1]) / np.pi)
    ys, xs = np.mgrid[0:lit.shape[0], 0:lit.shape[1]]
    d = np.hypot(xs - c[0], ys - c[1])
    sel = (d >= INNER_RING[0] * r) & (d <= INNER_RING[1] * r + 1.0)
    return float(np.median(lit[sel])) if sel.any() else np.inf


def _level_at(lit: np.ndarray, c: tuple[float, float]) -> float:
    """The 3x3 mean level at ``c`` (window px)."""
    i, j = int(round(c[1])), int(round(c[0]))
    return float(lit[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2].mean())


def find_dot(gray: np.ndarray, guess, polarity: str = "dark", area: tuple[float, float] = DOT_AREA_PX2,
             half: int | None = None) -> DotResult:
    """The dot nearest ``guess`` (px) in the window of half-size ``half`` (default from the
    largest expected ``area``, px²) around it; ``polarity``: "dark" (on a lighter ground) or
    "bright"."""
    if polarity not in ("dark", "bright"):
        raise ValueError(f"polarity must be dark or bright, got {polarity!r}")
    g = np.asarray(gray)
    h, w = g.shape
    half = _window_half(area[1]) if half is None else int(half)
    u, v = float(guess[0]), float(guess[1])
    if not (np.isfinite(u) and np.isfinite(v) and 2 <= u <= w - 3 and 2 <= v <= h - 3):
        return DotResult(None, "out_of_image")
    # the window, clipped to the image: a dot cut by the image's edge touches the window's
    x0, y0 = max(0, int(round(u)) - half), max(0, int(round(v)) - half)
    x1, y1 = min(w, int(round(u)) + half + 1), min(h, int(round(v)) + half + 1)
    patch = g[y0:y1, x0:x1].astype(np.float64)
    lit = 255.0 - patch if polarity == "dark" else patch
    ring = np.concatenate([lit[0], lit[-1], lit[1:-1, 0], lit[1:-1, -1]])
    b = float(np.median(ring))
    c_win = (u - x0, v - y0)
    b_in = _inner_ground(lit, c_win, area)
    if _level_at(lit, c_win) - b_in >= MIN_CONTRAST:     # a dot of this polarity at the guess
        b = min(b, b_in)
    d = _peak(lit)
    if d - b < MIN_CONTRAST:
        if _peak(255.0 - lit) - float(np.median(255.0 - ring)) >= MIN_CONTRAST:
            return DotResult(None, "polarity")
        return DotResult(None, "no_contrast")
    mask = (lit > 0.5 * (b + d)).astype(np.uint8)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        return DotResult(None, "no_contrast")
    c = np.array([u - x0, v - y0])
    k = 1 + int(np.argmin(np.linalg.norm(cents[1:] - c, axis=1)))
    sx, sy, sw, sh, n_px = stats[k]
    if sx == 0 or sy == 0 or sx + sw >= lit.shape[1] or sy + sh >= lit.shape[0]:
        return DotResult(None, "border")
    if not area[0] <= n_px <= area[1]:
        return DotResult(None, "size")
    comp = (labels == k).astype(np.uint8)
    grown = cv2.dilate(comp, np.ones((2 * GROW_PX + 1, 2 * GROW_PX + 1), np.uint8)) > 0
    # not into a neighbouring blob, nor onto its anti-aliased rim (a bright edge next to the dot)
    others = cv2.dilate(((labels != k) & (labels != 0)).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    grown &= (labels == k) | ((labels == 0) & ~others)
    ys, xs = np.nonzero(grown)
    wgt = lit[ys, xs] - b
    m00 = float(wgt.sum())
    if not m00 > 0:
        return DotResult(None, "no_contrast")
    cx, cy = float(wgt @ xs) / m00, float(wgt @ ys) / m00
    if not 1.0 / AREA_AGREEMENT <= m00 / (d - b) / n_px <= AREA_AGREEMENT:
        # the grey-level area disagrees with the component's: b is not the dot's ground, and
        # the centroid's weights are wrong
        return DotResult(None, "size")
    # shape from the binary component's second moments (noise-free enough, and the area test
    # compares like with like)
    yy, xx = np.nonzero(comp)
    cov = np.cov(np.vstack([xx, yy]).astype(np.float64), bias=True) + np.eye(2) / 12.0
    ev = np.sort(np.linalg.eigvalsh(cov))[::-1]
    major, minor = 2.0 * np.sqrt(max(ev[0], 1e-12)), 2.0 * np.sqrt(max(ev[1], 1e-12))
    if minor / major < MIN_ROUNDNESS or n_px < MIN_FILL * np.pi * major * minor:
        return DotResult(None, "shape")
    return DotResult(Dot(np.array([cx + x0, cy + y0]), float(m00 / (d - b)), (float(major), float(minor)),
                         float(d - b)))


def first_look(gray: np.ndarray, p, polarity: str = "dark", area: tuple[float, float] = DOT_AREA_PX2) -> DotResult:
    """A dot of unknown area at ``p``: looked for in the smallest window first (areas up to 125
    px²), then in windows 4x larger, to the whole ``area`` range. A window sized for the largest
    dot reaches past a small dot's ground onto other things, and its ring's median is then not
    the dot's background."""
    lo, hi = area
    tops = [t for t in (125.0, 500.0, 2000.0, 8000.0, 32000.0) if lo <= t < hi] + [hi]
    r = DotResult(None, "no_contrast")
    for top in tops:
        r = find_dot(gray, p, polarity, (lo, top))
        if r.dot is not None:
            return r
    return r


@dataclass
class DotTracker:
    """Dots followed frame to frame, each looked for around where it was last found, in a
    window sized from its own area (``WINDOW_FACTOR``; in the first frame, the smallest window
    that finds it), with the same polarity and an area
    within ``AREA_CHANGE`` of the last one. A lost dot keeps its reason and is looked for again
    every frame where it is expected (where it was last seen, moved frame after frame as the
    dots found nearest it move), with about its last area, for RECOVER_FRAMES frames; a blob
    that another dot holds, or not well nearer its expected position than any other dot, is not
    taken back. A dot lost for longer stays lost: where it is expected is then a guess, and a
    blob near the guess (a dot not in the target, a bright spot of the background) would be
    taken for it."""

    guesses: np.ndarray                       # (n,2) where the dots are in the first frame
    polarity: str = "dark"
    area: tuple[float, float] = DOT_AREA_PX2
    AREA_CHANGE: float = 1.6
    last: np.ndarray = field(init=False)
    areas: np.ndarray = field(init=False)
    reasons: list[str] = field(init=False)
    lost_for: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.guesses = np.asarray(self.guesses, float).reshape(-1, 2)
        self.last = self.guesses.copy()
        self.areas = np.full(len(self.guesses), np.nan)
        self.reasons = ["" for _ in self.guesses]
        self.lost_for = np.zeros(len(self.guesses), int)     # frames since each dot was lost

    def _first_look(self, gray: np.ndarray, p: np.ndarray) -> DotResult:
        return first_look(gray, p, self.polarity, self.area)

    def _recovery_area(self, i: int) -> tuple[float, float]:
        """The area range a lost dot is looked for again with: about the area it was last seen
        with (a window sized from it), or the whole range when it was never seen. A window sized
        for the largest dot reaches other dots and the background's blobs."""
        a = self.areas[i]
        if not np.isfinite(a):
            return self.area
        k = self.AREA_CHANGE ** 2
        return max(self.area[0], a / k), min(self.area[1], a * k)

    @staticmethod
    def _taken(dot: Dot, out: np.ndarray, i: int) -> bool:
        """Whether the blob found for dot i is one that another dot holds in this frame: two
        dots of a target are never one blob, so the lost one is not back (it would be taken
        for its neighbour)."""
        others = np.delete(out, i, axis=0)
        others = others[np.isfinite(others).all(axis=1)]
        return bool(len(others)) and float(np.min(np.linalg.norm(others - dot.xy, axis=1))) < dot.axes[1]

    def update(self, gray: np.ndarray) -> tuple[np.ndarray, list[str]]:
        """((n,2) centres, NaN where not found; per dot "" or why not)."""
        out = np.full_like(self.last, np.nan)
        found = []
        for i, (p, a) in enumerate(zip(self.last, self.areas)):
            if self.reasons[i]:
                continue
            r = (find_dot(gray, p, self.polarity, (a / self.AREA_CHANGE, a * self.AREA_CHANGE))
                 if np.isfinite(a) else self._first_look(gray, p))
            if r.dot is None:
                self.reasons[i] = r.reason
                continue
            out[i], self.areas[i] = r.dot.xy, r.dot.area
            found.append(i)
        for i, why in enumerate(self.reasons):
            self.lost_for[i] = 0 if not why else self.lost_for[i] + 1
        lost = [i for i, why in enumerate(self.reasons) if why and self.lost_for[i] <= RECOVER_FRAMES + 1]
        # a lost dot's expected position moves with the dots found near it, frame after frame
        for i in lost:
            self.last[i] = _carried(self.last[i], self.last[found], out[found])
        for i in lost:
            r = (find_dot(gray, self.last[i], self.polarity, self._recovery_area(i)) if np.isfinite(self.areas[i])
                 else first_look(gray, self.last[i], self.polarity, self.area))   # never seen: small windows first
            if r.dot is not None and not self._taken(r.dot, out, i) and self._unambiguous(r.dot, out, i):
                out[i], self.areas[i], self.reasons[i] = r.dot.xy, r.dot.area, ""
        ok = np.isfinite(out).all(axis=1)
        self.last[ok] = out[ok]
        return out, list(self.reasons)

    def _unambiguous(self, dot: Dot, out: np.ndarray, i: int) -> bool:
        """Whether the blob found for lost dot i is nearer its expected position than
        RECOVER_SPACING of the way to any other dot (found in this frame, or expected where it
        is lost): a dot all look alike is taken back only where it cannot be its neighbour, nor
        another blob beside it (its expected position is a guess, the dot itself may be refused)."""
        others = np.where(np.isfinite(out), out, self.last)
        others = np.delete(others, i, axis=0)
        others = others[np.isfinite(others).all(axis=1)]
        if not len(others):
            return True
        spacing = float(np.min(np.linalg.norm(others - self.last[i], axis=1)))
        return float(np.linalg.norm(dot.xy - self.last[i])) < RECOVER_SPACING * spacing


RECOVER_FRAMES = 2       # frames after its loss a dot is looked for again (then it is a guess)
RECOVER_SPACING = 0.25   # a lost dot is taken back this fraction of the way to its nearest neighbour
NEAR_DOTS = 6        # a lost dot moves by the affine motion of this many dots found nearest it


def _carried(p: np.ndarray, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Point ``p`` moved as the dots nearest it moved from ``before`` to ``after`` (k,2): the
    least-squares affine map of the NEAR_DOTS nearest (their mean shift when fewer than three,
    or when they are nearly collinear); ``p`` itself when no dot was found."""
    if not np.all(np.isfinite(p)) or not len(before):
        return p
    near = np.argsort(np.linalg.norm(before - p, axis=1))[:NEAR_DOTS]
    b, a = before[near], after[near]
    if len(near) >= 3:
        X = np.column_stack([b - b.mean(axis=0), np.ones(len(b))])
        sv = np.linalg.svd(X[:, :2], compute_uv=False)
        if sv[-1] > 0.1 * sv[0]:
            M, *_ = np.linalg.lstsq(X, a, rcond=None)
            return np.append(p - b.mean(axis=0), 1.0) @ M
    return p + np.mean(a - b, axis=0)


AREA_TOLERANCE = 2.0     # a dot's expected area (through H) may be off by this factor either way


def find_dots_through(gray: np.ndarray, H: np.ndarray, xy_m: np.ndarray, radius_m: float,
                      polarity: str = "dark") -> list[DotResult]:
    """Dots printed at ``xy_m`` (k,2, metres in a plane, radius ``radius_m``) on a plane seen
    through H (metres -> pixels, e.g. a tracked face's): each looked for where H puts its
    centre, with the area H gives a disc there (|det| of H's Jacobian × π r²) within
    AREA_TOLERANCE, in a window sized from it."""
    H = np.asarray(H, float)
    out = []
    for x, y in np.asarray(xy_m, float).reshape(-1, 2):
        q = H @ np.array([x, y, 1.0])
        if not q[2] > 0:
            out.append(DotResult(None, "out_of_image"))
            continue
        p = q[:2] / q[2]
        J = (H[:2, :2] - np.outer(p, H[2, :2])) / q[2]
        area = abs(float(np.linalg.det(J))) * np.pi * radius_m ** 2
        out.append(find_dot(gray, p, polarity, (area / AREA_TOLERANCE, area * AREA_TOLERANCE)))
    return out
