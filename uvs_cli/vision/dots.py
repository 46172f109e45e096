"""Dots: a target point that is a blob (a printed disc, a dot of a calibration plate) instead of a
corner, found to a fraction of a pixel by its grey-level moments, as ViSP's dot trackers do.

``find_dot`` looks in a square window around a guess (the dot as last seen, or as the rest of
the target predicts it):

1. the background level b is the median of the window's outermost ring, the dot's level d the
   window's largest 3x3 mean with the dot's polarity made bright; less contrast than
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
MIN_ROUNDNESS = 0.3     # minor / major axis of the moments' ellipse
MIN_FILL = 0.75         # area over the area of the moments' ellipse (a disc in perspective: ~1)
WINDOW_FACTOR = 2.5     # window half-size over the largest expected radius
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


def _window_half(area_max: float) -> int:
    return int(np.ceil(WINDOW_FACTOR * np.sqrt(area_max / np.pi))) + GROW_PX + 1


def _peak(lit: np.ndarray) -> float:
    """The dot's level: the window's largest 3x3 mean (a single noisy pixel is not a dot)."""
    return float(cv2.blur(lit.astype(np.float32), (3, 3)).max())


def find_dot(gray: np.ndarray, guess, polarity: str = "dark", area: tuple[float, float] = (12.0, 2000.0),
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
    grown &= (labels == k) | (labels == 0)              # not into a neighbouring blob
    ys, xs = np.nonzero(grown)
    wgt = lit[ys, xs] - b
    m00 = float(wgt.sum())
    if not m00 > 0:
        return DotResult(None, "no_contrast")
    cx, cy = float(wgt @ xs) / m00, float(wgt @ ys) / m00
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


@dataclass
class DotTracker:
    """Dots followed frame to frame, each looked for around where it was last found, in a
    window sized from its own area (``WINDOW_FACTOR``; in the first frame, the smallest window
    that finds it), with the same polarity and an area
    within ``AREA_CHANGE`` of the last one. A lost dot keeps its reason and is looked for again
    every frame where it was last seen, moved by the median motion of the dots still found,
    with about its last area; a blob that another dot holds is not taken back."""

    guesses: np.ndarray                       # (n,2) where the dots are in the first frame
    polarity: str = "dark"
    area: tuple[float, float] = (12.0, 2000.0)
    AREA_CHANGE: float = 1.6
    last: np.ndarray = field(init=False)
    areas: np.ndarray = field(init=False)
    reasons: list[str] = field(init=False)

    def __post_init__(self) -> None:
        self.guesses = np.asarray(self.guesses, float).reshape(-1, 2)
        self.last = self.guesses.copy()
        self.areas = np.full(len(self.guesses), np.nan)
        self.reasons = ["" for _ in self.guesses]

    def _first_look(self, gray: np.ndarray, p: np.ndarray) -> DotResult:
        """A dot of unknown area: looked for in the smallest window first, then in larger ones
        (to the whole ``area`` range). A window sized for the largest dot reaches past a small
        dot's ground onto other things, and its ring's median is then not the dot's background."""
        lo, hi = self.area
        r = DotResult(None, "no_contrast")
        for top in (hi / 16, hi / 4, hi):
            if top < lo:
                continue
            r = find_dot(gray, p, self.polarity, (lo, top))
            if r.dot is not None:
                return r
        return r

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
        shift = np.median(out[found] - self.last[found], axis=0) if found else np.zeros(2)
        for i, why in enumerate(self.reasons):
            if not why or i in found:
                continue
            r = find_dot(gray, self.last[i] + shift, self.polarity, self._recovery_area(i))
            if r.dot is not None and not self._taken(r.dot, out, i):
                out[i], self.areas[i], self.reasons[i] = r.dot.xy, r.dot.area, ""
        ok = np.isfinite(out).all(axis=1)
        self.last[ok] = out[ok]
        return out, list(self.reasons)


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
