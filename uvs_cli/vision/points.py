"""Tracking the named points of a ``kind: points`` target through a log (issue #8).

The points are given once, in one frame, and there each is pulled onto the nearest corner within
``CLICK_MAX_PX`` (``snap_to_corners``); a point with no corner that near, or two about as near,
is refused with a ValueError naming it. From there each point is carried frame to frame by
pyramidal Lucas–Kanade (cv2.calcOpticalFlowPyrLK) and checked:

- forward–backward: tracking the result back to the previous frame must land within
  ``FB_MAX_PX`` of where it started (LK's own failure flag counts as this failure too);
- it must stay inside the image (``BORDER_PX`` from the edge, room for the re-centring window);
- appearance: the patches around it in both frames must correlate (NCC >= ``NCC_MIN``);
- on the plane: a coplanar point must agree with the frame-to-frame homography of the other
  coplanar points (RANSAC, ``PLANE_MAX_PX``) when there are enough of them to say.

A point that passes is re-centred on the nearest corner (cv2.cornerSubPix in a small window) so
its error does not accumulate. A point that fails is lost, with the reason. Every frame a lost
point is predicted from the others — through the homography of its plane (coplanar points) or the
most common motion of all tracked points since it was last seen (the median displacement) — and
tracked again from the last frame it was seen in, starting at the prediction; it is recovered
when it passes the same checks and lands near the prediction.

``Tracker`` (vision.track) runs a ``PointTracker`` for a points target, so the pipeline's
sequential loop needs nothing new; ``prepare_points`` is the pre-pass that starts tracking at a
``frame: <seconds>`` (backwards to the log's first frame) and finds the desired positions.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from typing import Iterable, Iterator

import cv2
import numpy as np

from uvs_cli.vision.detect import BoardCorners, FrameCorners, _as_gray
from uvs_cli.vision.target import PointsTarget

_LK = dict(winSize=(21, 21), maxLevel=3,
           criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
_SUBPIX = ((5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.001))
FB_MAX_PX = 1.0          # forward–backward disagreement above this: LK lost the point
NCC_MIN = 0.7            # patch correlation below this: it is not the same thing any more
PATCH = 11               # side of the correlated patch (pixels)
BORDER_PX = 7            # closer to the edge than this: the point has left the image
SUBPIX_MAX_SHIFT = 2.0   # a re-centring moving further than this found another corner: keep LK
PLANE_MAX_PX = 2.0       # coplanar point further than this from its plane's prediction: outlier
RECOVER_PLANE_PX = 3.0   # a recovered point must land this close to its prediction ...
RECOVER_MOTION_PX = 8.0  # ... or this close when predicted by the common motion

CLICK_MAX_PX = 8.5       # a given point is pulled onto a corner at most this far away ...
CLICK_AMBIGUOUS_PX = 2.0 # ... refused when a second corner is within this much of as near
CORNER_QUALITY = 0.01    # a corner: min-eigenvalue response >= this x the frame's strongest
_PEAK_SUBPIX = ((5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.001))

REASONS = ("forward_backward", "out_of_image", "appearance", "off_plane", "off_structure", "not_seen")
STATES = ("tracked", "redetected", "lost")


@dataclass(frozen=True)
class PointCorners(FrameCorners):
    """Tracked points of one frame as a FrameCorners with one pseudo-board: ids are point
    indices (target order) of the points tracked in this frame; ``lost[i]`` says why point i is
    not ("" when tracked); ``state[i]`` is "tracked" (carried from the previous frame),
    "redetected" (found again this frame, where the others put it) or "lost"."""

    lost: tuple[str, ...] = ()
    state: tuple[str, ...] = ()

    @property
    def points(self) -> BoardCorners:
        return self.boards[0]

    def positions(self, n: int) -> np.ndarray:
        """(n,2) every point's position, NaN where lost."""
        out = np.full((n, 2), np.nan)
        b = self.boards[0]
        out[b.ids] = b.xy
        return out


@dataclass
class _Point:
    xy: np.ndarray | None            # current position; None while lost
    reason: str = ""                 # why lost
    state: str = "tracked"           # STATES
    ref_gray: np.ndarray | None = None   # the last frame it was tracked in ...
    ref_xy: np.ndarray | None = None     # ... its position there
    ref_all: np.ndarray | None = None    # ... and every point's position there (NaN = lost)


@dataclass
class TrackState:
    """Everything a PointTracker carries from one frame to the next (copyable)."""

    prev: np.ndarray | None = None
    points: list[_Point] = field(default_factory=list)

    def clone(self) -> "TrackState":
        return TrackState(self.prev, [copy.copy(p) for p in self.points])


def _inside(xy: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    xy = np.asarray(xy, float).reshape(-1, 2)
    return (np.isfinite(xy).all(axis=1) & (xy[:, 0] >= BORDER_PX) & (xy[:, 1] >= BORDER_PX)
            & (xy[:, 0] <= w - 1 - BORDER_PX) & (xy[:, 1] <= h - 1 - BORDER_PX))


def _ncc(g0: np.ndarray, p0: np.ndarray, g1: np.ndarray, p1: np.ndarray) -> float:
    a = cv2.getRectSubPix(g0, (PATCH, PATCH), (float(p0[0]), float(p0[1]))).astype(np.float64)
    b = cv2.getRectSubPix(g1, (PATCH, PATCH), (float(p1[0]), float(p1[1]))).astype(np.float64)
    a, b = a - a.mean(), b - b.mean()
    d = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / d) if d > 0 else 0.0


def _lk(g0: np.ndarray, g1: np.ndarray, p0: np.ndarray, guess: np.ndarray | None = None
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p1 (k,2), ok (k,), fb (k,)): forward LK g0 -> g1 (from ``guess`` when given) and back."""
    q0 = p0.astype(np.float32).reshape(-1, 1, 2)
    if guess is None:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, g1, q0, None, **_LK)
    else:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, g1, q0, guess.astype(np.float32).reshape(-1, 1, 2).copy(),
                                             flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **_LK)
    pb, stb, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, q0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **_LK)
    fb = np.linalg.norm((pb - q0).reshape(-1, 2), axis=1)
    ok = (st.ravel() == 1) & (stb.ravel() == 1) & np.isfinite(fb)
    return p1.reshape(-1, 2).astype(np.float64), ok, fb


def recentre(gray: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Re-centre on the nearest corner (cv2.cornerSubPix); a point whose refinement runs off
    further than SUBPIX_MAX_SHIFT keeps its position (it did not sit on a corner)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(xy) == 0:
        return xy
    ref = cv2.cornerSubPix(gray, xy.astype(np.float32).reshape(-1, 1, 2).copy(), *_SUBPIX)
    ref = ref.reshape(-1, 2).astype(np.float64)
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


def snap_to_corners(gray: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Pull each given point onto the nearest corner within CLICK_MAX_PX: ((k,2) positions,
    per point "" or why it was refused).

    A corner is a local maximum of the min-eigenvalue response (cv2.cornerMinEigenVal) of at
    least CORNER_QUALITY x the frame's strongest, refined by cv2.cornerSubPix in the 11x11
    window of the tracking's re-centring; maxima converging to within 1.5 px are one corner. A point with no corner that near, or with two corners within
    CLICK_AMBIGUOUS_PX of equally near, is refused rather than guessed."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    lam = cv2.cornerMinEigenVal(gray, 5, 3)
    floor = CORNER_QUALITY * float(lam.max())
    out, why = xy.copy(), []
    for k, p in enumerate(xy):
        peaks = _corner_peaks(lam, p, floor)
        if len(peaks) == 0:
            why.append(f"no corner within {CLICK_MAX_PX:g} px; give the point on a corner")
            continue
        ref = cv2.cornerSubPix(gray, peaks.astype(np.float32).reshape(-1, 1, 2).copy(), *_PEAK_SUBPIX)
        ref = ref.reshape(-1, 2).astype(np.float64)
        ref = ref[np.isfinite(ref).all(axis=1) & (np.linalg.norm(ref - p, axis=1) <= CLICK_MAX_PX + 1.0)]
        corners: list[np.ndarray] = []
        for q in ref[np.argsort(np.linalg.norm(ref - p, axis=1))]:
            if all(np.linalg.norm(q - c) > 1.5 for c in corners):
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


class PointTracker:
    """Track a PointsTarget's points; call ``update(gray)`` on every frame in time order.

    The first frame given is the target's frame (its ``xy``), unless the target carries a
    ``start`` state from ``prepare_points`` (then the first frame is the log's first frame).
    """

    def __init__(self, target: PointsTarget, start: TrackState | None = None):
        self.target = target
        self.n = target.n_points
        self.plane = np.array(target.coplanar, int)
        self._start = start if start is not None else getattr(target, "start", None)
        self.state = TrackState()
        self._last_all: np.ndarray | None = None   # every position in the previous frame

    def reset(self) -> None:
        self.state = TrackState()
        self._last_all = None

    # -- per frame -----------------------------------------------------------------------------
    def update(self, gray: np.ndarray) -> PointCorners:
        gray = _as_gray(np.asarray(gray))
        size = (gray.shape[1], gray.shape[0])
        st = self.state
        if st.prev is not None and st.prev.shape != gray.shape:
            self.reset()
            st = self.state
        if st.prev is None:
            self._begin(gray, size)
        else:
            self._carry(gray, size)
            self._plane_check(gray)
            self._recover(gray, size)
        self._remember(gray)
        return self.corners(size)

    def corners(self, size: tuple[int, int]) -> PointCorners:
        pts = self.state.points
        ids = np.array([i for i, p in enumerate(pts) if p.xy is not None], int)
        xy = np.array([pts[i].xy for i in ids], float).reshape(-1, 2)
        return PointCorners((BoardCorners(ids, xy, np.ones(len(ids), bool)),), size, (),
                            tuple("" if p.xy is not None else p.reason for p in pts),
                            tuple(p.state if p.xy is not None else "lost" for p in pts))

    def _begin(self, gray: np.ndarray, size: tuple[int, int]) -> None:
        if self._start is not None and self._start.points:
            self.state = self._start.clone()
            self._start = None
            return
        xy = self.target.points
        inside = _inside(xy, size)
        ref = xy.copy()
        if inside.any():
            idx = np.flatnonzero(inside)
            snapped, why = snap_to_corners(gray, xy[idx])
            for k, i in enumerate(idx):
                if why[k]:
                    u, v = xy[i]
                    raise ValueError(f"point {self.target.names[i]!r} at ({u:.1f}, {v:.1f}): {why[k]}")
            ref[idx] = recentre(gray, snapped)
        self.state.points = [_Point(ref[i].copy()) if inside[i] else _Point(None, "out_of_image", "lost")
                             for i in range(self.n)]

    def _carry(self, gray: np.ndarray, size: tuple[int, int]) -> None:
        pts, prev = self.state.points, self.state.prev
        idx = [i for i, p in enumerate(pts) if p.xy is not None]
        if not idx:
            return
        p0 = np.array([pts[i].xy for i in idx])
        p1, ok, fb = _lk(prev, gray, p0)
        inside = _inside(p1, size)
        good = np.zeros(len(idx), bool)
        for k, i in enumerate(idx):
            if not inside[k]:
                reason = "out_of_image"
            elif not ok[k] or fb[k] > FB_MAX_PX:
                reason = "forward_backward"
            elif _ncc(prev, p0[k], gray, p1[k]) < NCC_MIN:
                reason = "appearance"
            else:
                good[k] = True
                continue
            pts[i].xy, pts[i].reason = None, reason
        if good.any():
            p1[good] = recentre(gray, p1[good])
            for k in np.flatnonzero(good):
                pts[idx[k]].xy, pts[idx[k]].state = p1[k], "tracked"

    def _plane_check(self, gray: np.ndarray) -> None:
        """Frame-to-frame homography of the coplanar points; with five or more (four fix it
        exactly) an outlier among them is lost as ``off_plane``."""
        pts, prev_all = self.state.points, self._prev_all
        sel = [i for i in self.plane if pts[i].xy is not None and np.all(np.isfinite(prev_all[i]))]
        if len(sel) < 5:
            return
        src = prev_all[sel].astype(np.float32)
        dst = np.array([pts[i].xy for i in sel], np.float32)
        H, _ = cv2.findHomography(src, dst, cv2.RANSAC, PLANE_MAX_PX)
        if H is None:
            return
        pred = cv2.perspectiveTransform(src.reshape(-1, 1, 2), H).reshape(-1, 2)
        err = np.linalg.norm(pred - dst, axis=1)
        for i, e in zip(sel, err):
            if not e <= PLANE_MAX_PX:
                pts[i].xy, pts[i].reason = None, "off_plane"

    def _predict(self, i: int, cur_all: np.ndarray) -> tuple[np.ndarray | None, float]:
        """Where lost point i should be now, and how close a recovery must land."""
        p = self.state.points[i]
        then = p.ref_all
        both = np.isfinite(then).all(axis=1) & np.isfinite(cur_all).all(axis=1)
        both[i] = False
        if i in set(self.plane.tolist()):
            sel = [j for j in self.plane if both[j]]
            if len(sel) >= 4:
                H, _ = cv2.findHomography(then[sel], cur_all[sel], 0)
                if H is not None:
                    q = H @ np.array([p.ref_xy[0], p.ref_xy[1], 1.0])
                    if q[2] > 0:
                        return q[:2] / q[2], RECOVER_PLANE_PX
        if both.sum() >= 3:
            return p.ref_xy + np.median(cur_all[both] - then[both], axis=0), RECOVER_MOTION_PX
        return None, 0.0

    def _recover(self, gray: np.ndarray, size: tuple[int, int]) -> None:
        """Track each lost point again from the last frame it was seen in, starting where the
        others predict it; it keeps its reason until it passes every check there."""
        pts = self.state.points
        cur_all = self._all()
        for i, p in enumerate(pts):
            if p.xy is not None or p.ref_gray is None:
                continue
            pred, tol = self._predict(i, cur_all)
            if pred is None:
                continue
            if not _inside(pred, size)[0]:
                p.reason = "out_of_image"
                continue
            p1, ok, fb = _lk(p.ref_gray, gray, p.ref_xy[None], pred[None])
            q = p1[0]
            if not (ok[0] and fb[0] <= FB_MAX_PX and _inside(q, size)[0]):
                continue
            if np.linalg.norm(q - pred) > tol or _ncc(p.ref_gray, p.ref_xy, gray, q) < NCC_MIN:
                continue
            p.xy, p.reason, p.state = recentre(gray, q[None])[0], "", "redetected"

    # -- bookkeeping -----------------------------------------------------------------------------
    def _all(self) -> np.ndarray:
        out = np.full((self.n, 2), np.nan)
        for i, p in enumerate(self.state.points):
            if p.xy is not None:
                out[i] = p.xy
        return out

    @property
    def _prev_all(self) -> np.ndarray:
        return self._last_all if self._last_all is not None else np.full((self.n, 2), np.nan)

    def _remember(self, gray: np.ndarray) -> None:
        cur_all = self._all()
        for p in self.state.points:
            if p.xy is not None:
                p.ref_gray, p.ref_xy, p.ref_all = gray, p.xy.copy(), cur_all
        self.state.prev = gray
        self._last_all = cur_all


# ----------------------------------------------------------------------------------------------
# pre-pass for the pipeline: start at the target's frame, find the desired positions

def timed_grays(pairs: Iterable, to_gray=_as_gray) -> Iterator[tuple[float, np.ndarray]]:
    """(seconds from the log start, grey image) of every decodable frame of the chosen topic.

    ``pairs``: what LogReader.iter_all(topic) yields, (raw message, Frame | None): the log start
    is the first message of any topic (as ``desired: <seconds>`` counts it). Undecodable frames
    are skipped, as the sequential loop skips them."""
    start = None
    for raw, fr in pairs:
        if start is None:
            start = int(raw.log_time)
        if fr is None or getattr(fr, "image", None) is None:
            continue
        yield (int(raw.log_time) - start) * 1e-9, to_gray(fr.image)


def at_or_after(t: float, seconds: float) -> bool:
    """Frame time t (s from log start) is at or after ``seconds``, compared in whole
    nanoseconds as the pipeline's ``desired: <seconds>`` does."""
    return round(t * 1e9) >= round(float(seconds) * 1e9)


def _at(kind: str, seconds: float | None, t: float) -> bool:
    return kind == "first" or (kind == "time" and at_or_after(t, seconds))


def prepare_points(target: PointsTarget, frames: Iterable[tuple[float, np.ndarray]],
                   desired_kind: str = "first", desired_seconds: float | None = None
                   ) -> tuple[PointsTarget, PointCorners]:
    """(target to track with from the log's first frame, tracked points of the desired frame).

    ``frames``: (seconds from log start, grey) for every decodable frame in time order (see
    ``timed_grays``). ``desired_kind``: "first" | "last" | "time" (``desired_seconds``). With
    ``frame: <seconds>`` the points are tracked backwards from that frame to the first one, and
    the returned target carries that state as its ``start``; the desired positions are those a
    forward PointTracker reaches on the same frames, exactly what the replay's tracker will see.
    Raises ValueError when the log has no such frame."""
    it = iter(frames)
    buffered: list[tuple[float, np.ndarray]] = []
    seeded = target
    if target.frame != "first":
        for t, g in it:
            buffered.append((t, g))
            if at_or_after(t, target.frame):
                break
        else:
            raise ValueError(f"no frame at {target.frame} s (the log is shorter)")
        back = PointTracker(replace(target, start=None))
        for _, g in reversed(buffered):
            back.update(g)
        start = back.state.clone()
        # the forward tracker begins on the first frame: LK's previous image must be that one
        start.prev = buffered[0][1]
        seeded = replace(target, start=start)
    fwd = PointTracker(seeded)

    def stream() -> Iterator[tuple[float, np.ndarray]]:
        yield from buffered
        yield from it

    last = None
    for t, g in stream():
        last = fwd.update(g)
        if desired_kind != "last" and _at(desired_kind, desired_seconds, t):
            return seeded, last
    if desired_kind == "last" and last is not None:
        return seeded, last
    what = "frame" if desired_kind != "time" else f"frame at {desired_seconds} s"
    raise ValueError(f"no {what} to take the desired points from (the log is shorter)")
