"""Faces proposed in one frame (``uvs annotate --kind faces``, ``uvs init``): the four corners of
the largest convex quadrilaterals whose four sides are straight edges of the image.

A face of an object seen in perspective is a convex quadrilateral whose sides are edges: the
object's outline against the background, or the crease where it meets another face (two
different textures meet along a straight line). Textures have edges too, but short and curved
ones; only the outline and creases make long straight lines.

1. Line segments (cv2's LSD) inside the region, at least ``MIN_SEGMENT_PX`` long.
2. Segments on one line (directions within ``MERGE_DEG``, endpoints within ``MERGE_PX`` of it)
   are one line, fitted to all their endpoints; a crease's gradient changes sign along it (one
   face lighter here, the other there), which cuts it into several segments.
3. Every four lines taken in a cyclic order make a quadrilateral: its corners are where
   consecutive lines meet. It must be convex, inside the image, of ``MIN_AREA_FRACTION`` of the
   region at least, with every side covered by its line's segments over ``MIN_SUPPORT`` of its
   length (no side crosses empty image), and at no corner may a line go on past it (over
   ``MAX_THROUGH`` of ``OVERSHOOT`` of the side): a face's sides end at its corners, while a
   checker's grid lines cross or run on to the outline. Across each side the image must change (``side_contrast``): a
   grid line of a face's texture has the same texture on both sides.
4. Score: area × the least side support² × exp(-(δ / (``CENTRE_REACH`` r))²), δ the distance
   from the region's centre to the face (0 when the face holds it), r the region's
   half-diagonal: the object looked at wins over the background's posters.
   The best are taken greedily; one overlapping a face already taken by more than
   ``MAX_OVERLAP`` of its area is a part of it, or a face with a neighbour's part, and is left.
   So is one on the plane of the faces already taken (``off_their_plane``): faces of one plane
   (two prints on one flat board) give vanishing directions all in that plane, from which R̄
   cannot be had, so the replay would refuse every frame; the next face off it is taken instead.

Corners are the lines' intersections (sub-pixel, as good as the lines' fits), in order around
the face, clockwise on screen, the first the one nearest the image's top-left.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import cv2
import numpy as np

MIN_SEGMENT_PX = 5.0
MERGE_DEG = 10.0        # loose: the endpoints' distance decides (a short piece's direction is noisy)
MERGE_PX = 2.0
MAX_LINES = 40          # the lines with most support are combined (40 lines: 91390 fours)
MIN_SUPPORT = 0.7
OVERSHOOT = 0.15        # a side going on past its corner: looked at over this fraction of it
OVERSHOOT_MIN_PX = 6.0
OVERSHOOT_GAP_PX = 2.0  # from this far past the corner (the lines' own blur)
MAX_THROUGH = 0.5       # a line covered past a corner over this fraction goes on through it
STRIP_PX = 4            # the strips either side of a side compared
STRIP_GAP_PX = 2
MIN_SIDE_CONTRAST = 15.0  # grey levels of |Δ mean| + |Δ std| across each side at least
MIN_ANGLE_DEG = 12.0    # consecutive sides this close in direction make no corner
MIN_AREA_FRACTION = 0.01
CENTRE_REACH = 0.25     # a face this fraction of the region's half-diagonal from its centre: weight 1/e
MAX_OVERLAP = 0.2


@dataclass
class Line:
    """A line n·x = c (|n| = 1) with the segments on it as intervals of t = d·x, d ⟂ n."""

    n: np.ndarray
    c: float
    ends: list[np.ndarray]          # the member segments' endpoints (2,2) each
    intervals: list[tuple[float, float]]

    @property
    def d(self) -> np.ndarray:
        return np.array([-self.n[1], self.n[0]])

    def cumulative(self):
        """F(t): the length of the line covered by its segments below t (vectorised), so that
        what is covered between t0 and t1 is |F(t1) - F(t0)|."""
        merged: list[list[float]] = []
        for a, b in sorted(self.intervals):
            if merged and a <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        xs = np.array(merged, float).reshape(-1)
        cum = np.concatenate([[0.0], np.cumsum(np.diff(xs) * (np.arange(len(xs) - 1) % 2 == 0))])
        return lambda t: np.interp(np.nan_to_num(t, nan=0.0), xs, cum)

    def covered(self, t0: float, t1: float) -> float:
        lo, hi = min(t0, t1), max(t0, t1)
        total, reach = 0.0, lo
        for a, b in sorted(self.intervals):
            a, b = max(a, reach), min(b, hi)
            if b > a:
                total += b - a
                reach = b
        return total


@dataclass(frozen=True)
class ProposedFace:
    corners: np.ndarray     # (4,2) px, in order
    support: float          # least fraction of a side covered by edge segments
    score: float


def _fit(ends: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """Total least squares line through the segments' endpoints, each segment weighted by its
    length (its two ends stand for the whole of it)."""
    P = np.vstack(ends)
    w = np.repeat([np.linalg.norm(e[1] - e[0]) for e in ends], 2)
    m = (w[:, None] * P).sum(axis=0) / w.sum()
    C = (w[:, None] * (P - m)).T @ (P - m)
    n = np.linalg.eigh(C)[1][:, 0]
    return n, float(n @ m)


def _segments(gray: np.ndarray, mask: np.ndarray) -> np.ndarray:
    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
    seg = lsd.detect(np.ascontiguousarray(gray, np.uint8))[0]
    if seg is None:
        return np.zeros((0, 2, 2))
    seg = seg.reshape(-1, 2, 2).astype(np.float64)
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    mid = seg.mean(axis=1)
    h, w = mask.shape
    u = np.clip(np.round(mid[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(mid[:, 1]).astype(int), 0, h - 1)
    keep = (length >= MIN_SEGMENT_PX) & (mask[v, u] > 0)
    order = np.argsort(-length[keep], kind="stable")
    return seg[keep][order]


def find_lines(gray: np.ndarray, mask: np.ndarray) -> list[Line]:
    """The image's straight lines inside ``mask``, most covered first (up to MAX_LINES)."""
    cos_tol = np.cos(np.radians(MERGE_DEG))
    segs = _segments(gray, mask)
    lines: list[Line] = []
    N = np.zeros((len(segs), 2))            # the lines' normals and offsets, for one test of all
    C = np.zeros(len(segs))
    for e in segs:
        d = (e[1] - e[0]) / np.linalg.norm(e[1] - e[0])
        k = len(lines)
        if k:
            along = np.abs(N[:k] @ np.array([d[1], -d[0]])) >= cos_tol     # |d · line's d|
            near = (np.abs(e @ N[:k].T - C[:k]) <= MERGE_PX).all(axis=0)
            hit = np.flatnonzero(along & near)
            if len(hit):
                ln = lines[int(hit[0])]
                ln.ends.append(e)
                ln.n, ln.c = _fit(ln.ends)
                N[hit[0]], C[hit[0]] = ln.n, ln.c
                continue
        n = np.array([-d[1], d[0]])
        lines.append(Line(n, float(n @ e[0]), [e], []))
        N[k], C[k] = n, lines[-1].c
    for ln in lines:
        ln.intervals = [tuple(sorted((float(ln.d @ a), float(ln.d @ b)))) for a, b in ln.ends]
    lines.sort(key=lambda ln: -ln.covered(-1e9, 1e9))
    return lines[:MAX_LINES]


def _meet(a: Line, b: Line) -> np.ndarray | None:
    M = np.array([a.n, b.n])
    if abs(np.linalg.det(M)) < np.sin(np.radians(MIN_ANGLE_DEG)):
        return None
    return np.linalg.solve(M, [a.c, b.c])


def _convex(q: np.ndarray) -> bool:
    e = np.roll(q, -1, axis=0) - q
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    return bool(np.all(cross > 0) or np.all(cross < 0))


def ordered(q: np.ndarray) -> np.ndarray:
    """The corners clockwise on screen (y down), the first the one of least u + v."""
    c = q.mean(axis=0)
    q = q[np.argsort(np.arctan2(q[:, 1] - c[1], q[:, 0] - c[0]))]
    return np.roll(q, -int(np.argmin(q.sum(axis=1))), axis=0)


def _area(q: np.ndarray) -> float:
    return 0.5 * abs(float(np.dot(q[:, 0], np.roll(q[:, 1], -1)) - np.dot(q[:, 1], np.roll(q[:, 0], -1))))


def _side_support(lines: list[Line], X: np.ndarray) -> np.ndarray:
    """S[i, j, k]: the fraction of line i between its meets with lines j and k covered by its
    segments (0 where a meet is missing); B[i, j, k]: the fraction covered just beyond its meet
    with j, away from k (a side that goes on past its corner)."""
    n = len(lines)
    S = np.zeros((n, n, n))
    B = np.ones((n, n, n))
    for i, ln in enumerate(lines):
        F = ln.cumulative()
        t = X[i] @ ln.d                      # (n,) where line i meets each other line, along it
        ta, tb = t[:, None], t[None, :]      # [a, b]: from the meet with a towards the meet with b
        span = np.abs(tb - ta)
        good = np.isfinite(span) & (span >= 1.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            S[i] = np.where(good, np.abs(F(tb) - F(ta)) / span, 0.0)
            out = np.sign(ta - tb)
            reach = np.maximum(OVERSHOOT_MIN_PX, OVERSHOOT * span)
            beyond = np.abs(F(ta + out * (OVERSHOOT_GAP_PX + reach)) - F(ta + out * OVERSHOOT_GAP_PX)) / reach
            B[i] = np.where(good, beyond, 1.0)
    return S, B


def _quads(lines: list[Line], size: tuple[int, int], min_area: float):
    """(corners (4,2), least side support) of every admissible quadrilateral of four lines."""
    W, H = size
    n = len(lines)
    if n < 4:
        return
    X = np.full((n, n, 2), np.nan)
    for i, j in combinations(range(n), 2):
        p = _meet(lines[i], lines[j])
        if p is not None and -1 <= p[0] <= W and -1 <= p[1] <= H:
            X[i, j] = X[j, i] = p
    S, B = _side_support(lines, X)
    four = np.array(list(combinations(range(n), 4)))
    cyc = np.concatenate([four[:, [0, 1, 2, 3]], four[:, [0, 1, 3, 2]], four[:, [0, 2, 1, 3]]])
    a, b, c, d = cyc.T
    sup = np.stack([S[a, d, b], S[b, a, c], S[c, b, d], S[d, c, a]], axis=1).min(axis=1)
    # a face's sides end at its corners (the outline turns, a crease meets another); a line
    # that goes on through a corner is a texture's grid line, or the outline of something else
    through = np.stack([B[a, d, b], B[d, a, c], B[b, a, c], B[a, b, d],
                        B[c, b, d], B[b, c, a], B[d, c, a], B[c, d, b]], axis=1)
    ends = through.max(axis=1) < MAX_THROUGH
    for k in np.flatnonzero((sup >= MIN_SUPPORT) & ends):
        ia, ib, ic, id_ = cyc[k]
        q = np.array([X[id_, ia], X[ia, ib], X[ib, ic], X[ic, id_]])
        if np.isfinite(q).all() and _convex(q) and _area(q) >= min_area:
            yield q, float(sup[k])


def side_contrast(gray: np.ndarray, p0: np.ndarray, p1: np.ndarray, inward: np.ndarray) -> float:
    """How differently the image looks on the two sides of the side p0 -> p1: |Δ mean| + |Δ std|
    of the grey levels of two strips along it, STRIP_PX wide, one inside the face (``inward``:
    the unit normal pointing in) and one outside, the side's ends left out. A face's outline or
    crease has another thing beyond it; a grid line of its texture has the same texture."""
    h, w = gray.shape
    length = float(np.linalg.norm(p1 - p0))
    t = np.linspace(0.15, 0.85, max(int(length * 0.7), 4))
    along = p0[None] + t[:, None] * (p1 - p0)[None]
    stats = []
    for sign in (1.0, -1.0):
        offs = sign * np.arange(STRIP_GAP_PX, STRIP_GAP_PX + STRIP_PX)
        pts = (along[:, None, :] + offs[None, :, None] * inward[None, None, :]).reshape(-1, 2)
        u = np.round(pts[:, 0]).astype(int)
        v = np.round(pts[:, 1]).astype(int)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        if np.count_nonzero(ok) < 4:
            return 0.0
        g = gray[v[ok], u[ok]].astype(np.float64)
        stats.append((g.mean(), g.std()))
    return abs(stats[0][0] - stats[1][0]) + abs(stats[0][1] - stats[1][1])


def _sides_contrast(gray: np.ndarray, q: np.ndarray) -> float:
    """The least side_contrast of the face's four sides."""
    c = q.mean(axis=0)
    worst = np.inf
    for i in range(4):
        p0, p1 = q[i], q[(i + 1) % 4]
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        n = np.array([-d[1], d[0]])
        if n @ (c - p0) < 0:
            n = -n
        worst = min(worst, side_contrast(gray, p0, p1, n))
    return float(worst)


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Area of a ∩ b over the smaller one's area."""
    inter, _ = cv2.intersectConvexConvex(a.astype(np.float32), b.astype(np.float32))
    return float(inter) / max(min(_area(a), _area(b)), 1e-9)


def propose_faces(gray: np.ndarray, mask: np.ndarray, centre: tuple[float, float], max_faces: int = 3
                  ) -> list[ProposedFace]:
    """Up to ``max_faces`` faces inside ``mask`` (uint8), the best first; ``centre`` (px) is
    where the object looked at is (the region's centre)."""
    g = np.ascontiguousarray(gray, np.uint8)
    h, w = g.shape
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return []
    region = float(len(xs))
    reach = max(float(np.hypot(xs.max() - xs.min(), ys.max() - ys.min())) / 2, 1.0)
    lines = find_lines(g, mask)
    scored = []
    for q, support in _quads(lines, (w, h), MIN_AREA_FRACTION * region):
        if _sides_contrast(g, q) < MIN_SIDE_CONTRAST:
            continue
        # 0 for a face holding the centre: the faces of the object looked at all touch it
        off = max(-cv2.pointPolygonTest(q.astype(np.float32).reshape(-1, 1, 2),
                                        (float(centre[0]), float(centre[1])), True), 0.0) / reach
        weight = float(np.exp(-(off / CENTRE_REACH) ** 2))
        scored.append((_area(q) * support ** 2 * weight, q, support))
    scored.sort(key=lambda s: -s[0])
    picked: list[ProposedFace] = []
    for score, q, support in scored:
        if len(picked) == max_faces:
            break
        if all(_overlap(q, f.corners) <= MAX_OVERLAP for f in picked) and \
                (not picked or off_their_plane(q, [f.corners for f in picked])):
            picked.append(ProposedFace(ordered(q), support, score))
    return picked


def side_vanishing_points(q: np.ndarray) -> np.ndarray:
    """(2,3) the vanishing points of a quadrilateral's two pairs of opposite sides (homogeneous:
    the meet of sides 0-1 and 3-2, and of sides 1-2 and 0-3)."""
    h = np.column_stack([np.asarray(q, float), np.ones(4)])
    return np.array([np.cross(np.cross(h[0], h[1]), np.cross(h[3], h[2])),
                     np.cross(np.cross(h[1], h[2]), np.cross(h[0], h[3]))])


def off_their_plane(q: np.ndarray, others: list[np.ndarray]) -> bool:
    """Whether face ``q`` lies off the plane of ``others``: some direction of its sides is off
    the plane of theirs (vision.features.all_in_one_plane, the replay's own test, on the side
    directions' vanishing points)."""
    from uvs_cli.vision.features import all_in_one_plane, similarity

    quads = [np.asarray(q, float)] + [np.asarray(o, float) for o in others]
    vps = np.vstack([side_vanishing_points(x) for x in quads])
    return not all_in_one_plane(vps, similarity(np.vstack(quads)))
