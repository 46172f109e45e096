"""Tracking the named points of a ``kind: points`` target through a log.

The points are given once, in one frame, and there each is pulled onto the nearest corner within
``CLICK_MAX_PX`` (``snap_to_corners``); a point with no corner that near, or two about as near,
is refused with a ValueError naming it. From there each point is carried frame to frame by
pyramidal Lucas–Kanade (cv2.calcOpticalFlowPyrLK) and checked:

- forward–backward: tracking the result back to the previous frame must land within
  ``FB_MAX_PX`` of where it started (LK's own failure flag counts as this failure too);
- it must stay inside the image (``BORDER_PX`` from the edge, room for the re-centring window);
- appearance: the patches around it in both frames must correlate (NCC >= ``NCC_MIN``);
- on the structure: every point must stay within ``STRUCT_MAX_PX`` of where the rigid structure
  of the others puts it (``Structure``: plane + parallax against the frame the points were given
  in): a coplanar point through the homography of the coplanar points (RANSAC, five or more),
  any other through that homography plus its parallax along the epipole, its parallax
  constant ρ learnt while it was tracked. Drift against the given frame therefore cannot build
  up past that bound, and a point that slid onto an occluding edge or the background is caught
  however alike the patches look.

A point that passes is re-centred on the nearest corner (cv2.cornerSubPix in a small window) and
then re-anchored: its look in the frame it was given in, warped to the current view (through G
for a coplanar point, through the local affine map of its nearest tracked points otherwise), is
found again near it by LK (``reanchor``). Tracking against the given frame instead of the
previous one is what keeps real texture from drifting: on the castel tower's front face (30 real
frames), the homography RMS of 13 tracked points stays at 0.13–0.7 px, against up to 2.3 px
(max 5.2 px) tracking frame to frame only. A point that fails is lost, with the reason. Every frame a lost
point is predicted from the others — through the homography of its plane (coplanar points) or the
most common motion of all tracked points since it was last seen (the median displacement) — and
tracked again from the last frame it was seen in, starting at the prediction; it is recovered
when it passes the same checks and lands near the prediction.

The parts live beside this module: the corners (``snap_to_corners``, ``recentre``) in
vision.points_corners, the structure in vision.points_structure and the re-anchoring in
vision.points_anchor; the tracker that strings them together is here.

``Tracker`` (vision.track) runs a ``PointTracker`` for a points target, so the pipeline's
sequential loop needs nothing new; ``vision.points_prepass.prepare_points`` is the pre-pass that
finds the desired positions (from the frame the points are given in) and the state the replay's
tracker starts from.
"""

from __future__ import annotations

import copy
import zlib
from dataclasses import dataclass, field

import cv2
import numpy as np

from uvs_cli.status import LostReason, PointState
from uvs_cli.vision.detect import BoardCorners, FrameCorners, as_gray
from uvs_cli.vision.points_anchor import FB_MAX_PX, local_warps, patch_ncc, reanchor
from uvs_cli.vision.points_corners import SUBPIX_MAX_SHIFT, half_windows, recentre, same_corner, snap_to_corners
from uvs_cli.vision.points_structure import (STRUCT_MAX_PX, Structure, StructureFit, fit_structure,
                                             learn_structure, new_structure)
from uvs_cli.vision.target import PointsTarget

_LK = dict(winSize=(21, 21), maxLevel=3,
           criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
NCC_MIN = 0.7            # patch correlation below this: it is not the same thing any more
BORDER_PX = 7            # closer to the edge than this: the point has left the image
RECOVER_PLANE_PX = 3.0   # a recovered point must land this close to its prediction ...
RECOVER_MOTION_PX = 8.0  # ... or this close when predicted by the common motion
REDETECT_SNAP_PX = 1.5   # a corner this close to the structure's prediction ...
REDETECT_NCC_MIN = 0.8   # ... that correlates this well with the point as given: found again

REASONS = tuple(LostReason)
STATES = tuple(PointState)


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
    state: PointState = PointState.TRACKED
    ref_gray: np.ndarray | None = None   # the last frame it was tracked in ...
    ref_xy: np.ndarray | None = None     # ... its position there
    ref_all: np.ndarray | None = None    # ... and every point's position there (NaN = lost)
    anchor_gray: np.ndarray | None = None  # the frame it was given in, and its position there
    anchor_xy: np.ndarray | None = None


@dataclass
class TrackState:
    """Everything a PointTracker carries from one frame to the next (copyable)."""

    prev: np.ndarray | None = None
    points: list[_Point] = field(default_factory=list)
    structure: "Structure | None" = None

    def clone(self) -> "TrackState":
        return TrackState(self.prev, [copy.copy(p) for p in self.points],
                          self.structure.clone() if self.structure is not None else None)


ImageKey = tuple[tuple[int, ...], int]


def image_key(gray: np.ndarray) -> ImageKey:
    """A grey image's shape and CRC-32: how a frame the pre-pass tracked is known again."""
    g = np.ascontiguousarray(gray)
    return (tuple(g.shape), zlib.crc32(g.data.cast("B")))


@dataclass
class Seed:
    """Where a PointTracker starts when the points were tracked from the desired frame by the
    pre-pass (vision.points_prepass): the state on the desired frame (``given``, whose image has
    the key ``given_key``), and the points of the frames before it, tracked back from it
    (``before``, by image key). A frame with one of these keys gets those points; the frames
    after the desired one are tracked forwards from ``given``."""

    given: TrackState
    given_key: ImageKey
    before: dict[ImageKey, PointCorners] = field(default_factory=dict)


def _inside(xy: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    xy = np.asarray(xy, float).reshape(-1, 2)
    return (np.isfinite(xy).all(axis=1) & (xy[:, 0] >= BORDER_PX) & (xy[:, 1] >= BORDER_PX)
            & (xy[:, 0] <= w - 1 - BORDER_PX) & (xy[:, 1] <= h - 1 - BORDER_PX))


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


class PointTracker:
    """Track a PointsTarget's points; call ``update(gray)`` on every frame in time order.

    The first frame given is the target's frame (its ``xy``), unless the target carries a
    ``start`` Seed from ``prepare_points`` (then the frames are the log's, from its first), or
    ``begin_at`` started it on a frame with known positions.
    """

    def __init__(self, target: PointsTarget, start: Seed | None = None):
        self.target = target
        self.n = target.n_points
        self.plane = np.array(target.coplanar, int)
        self._seed_at: Seed | None = start if start is not None else getattr(target, "start", None)
        self.state = TrackState()
        self._last_all: np.ndarray | None = None   # every position in the previous frame

    def reset(self) -> None:
        self.state = TrackState()
        self._last_all = None

    # -- per frame -----------------------------------------------------------------------------
    def update(self, gray: np.ndarray) -> PointCorners:
        gray = as_gray(np.asarray(gray))
        size = (gray.shape[1], gray.shape[0])
        st = self.state
        if st.prev is not None and st.prev.shape != gray.shape:
            self.reset()
            st = self.state
        if self._seed_at is not None:
            key = image_key(gray)
            if key == self._seed_at.given_key:
                # the desired frame: its points exactly (the error vanishes there), and the
                # frames after it are tracked on from them
                self.state = self._seed_at.given.clone()
                self._last_all = self._all()
                return self.corners(size)
            known = self._seed_at.before.get(key)
            if known is not None:
                return self._known(gray, known)
            if not st.points:
                # before the desired frame, a frame the pre-pass did not see: nothing known
                return PointCorners((BoardCorners.empty(),), size, (), (LostReason.NOT_SEEN,) * self.n,
                                    (PointState.LOST,) * self.n)
        if st.prev is None:
            self._begin(gray, size)
        else:
            self._carry(gray, size)
            self._reanchor(gray, size, None)
            fit = self._structure_check()
            self._reanchor(gray, size, fit)
            self._recover(gray, size, fit)
            if self.state.structure is not None:
                learn_structure(self.state.structure, fit, self._all(), self.plane)
        self._remember(gray)
        return self.corners(size)

    def corners(self, size: tuple[int, int]) -> PointCorners:
        pts = self.state.points
        ids = np.array([i for i, p in enumerate(pts) if p.xy is not None], int)
        xy = np.array([pts[i].xy for i in ids], float).reshape(-1, 2)
        return PointCorners((BoardCorners(ids, xy, np.ones(len(ids), bool)),), size, (),
                            tuple("" if p.xy is not None else p.reason for p in pts),
                            tuple(p.state if p.xy is not None else PointState.LOST for p in pts))

    def _known(self, gray: np.ndarray, known: PointCorners) -> PointCorners:
        """A frame the pre-pass tracked: its points; a tracker already under way (a frame after
        the desired one that repeats an earlier image) goes on from them."""
        if self.state.points:
            xy = known.positions(self.n)
            for p, q, why, st in zip(self.state.points, xy, known.lost, known.state):
                if np.all(np.isfinite(q)):
                    p.xy, p.reason, p.state = q.copy(), "", PointState(st)
                else:
                    p.xy, p.reason = None, why
            self._remember(gray)
        return known

    def _begin(self, gray: np.ndarray, size: tuple[int, int]) -> None:
        xy = self.target.points
        inside = _inside(xy, size)
        ref = xy.copy()
        if inside.any():
            idx = np.flatnonzero(inside)
            half = half_windows(xy)[idx]
            snapped, why = snap_to_corners(gray, xy[idx], half)
            for k, i in enumerate(idx):
                if why[k]:
                    u, v = xy[i]
                    raise ValueError(f"point {self.target.names[i]!r} at ({u:.1f}, {v:.1f}): {why[k]}")
            ref[idx] = recentre(gray, snapped, half)
            for a, b in same_corner(ref[idx]):
                na, nb = self.target.names[idx[a]], self.target.names[idx[b]]
                u, v = ref[idx[a]]
                raise ValueError(f"points {na!r} and {nb!r} land on the same corner, at ({u:.1f}, {v:.1f}): "
                                 f"give each point on a corner of its own")
        self._seed(gray, ref, inside, size)

    def begin_at(self, gray: np.ndarray, xy: np.ndarray) -> PointCorners:
        """Start on ``gray`` with the points at ``xy`` ((n,2), NaN where not there) as they
        are, not pulled onto corners (they were found by tracking): this frame becomes the one
        the points are given in."""
        gray = as_gray(np.asarray(gray))
        size = (gray.shape[1], gray.shape[0])
        xy = np.asarray(xy, float).reshape(self.n, 2)
        self.reset()
        self._seed_at = None
        self._seed(gray, xy, _inside(xy, size), size)
        self._remember(gray)
        return self.corners(size)

    def _seed(self, gray: np.ndarray, ref: np.ndarray, inside: np.ndarray, size: tuple[int, int]) -> None:
        """The points at ``ref`` in the frame they are given in (``inside``: in the image)."""
        self.state.points = [_Point(ref[i].copy()) if inside[i]
                             else _Point(None, LostReason.OUT_OF_IMAGE, PointState.LOST)
                             for i in range(self.n)]
        self.state.structure = new_structure(np.where(inside[:, None], ref, np.nan), size)
        for p in self.state.points:
            if p.xy is not None:
                p.anchor_gray, p.anchor_xy = gray, p.xy.copy()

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
                reason = LostReason.OUT_OF_IMAGE
            elif not ok[k] or fb[k] > FB_MAX_PX:
                reason = LostReason.FORWARD_BACKWARD
            elif patch_ncc(prev, p0[k], gray, p1[k]) < NCC_MIN:
                reason = LostReason.APPEARANCE
            else:
                good[k] = True
                continue
            pts[i].xy, pts[i].reason = None, reason
        if good.any():
            near = self._all()
            near[idx] = np.where(good[:, None], p1, np.nan)
            p1[good] = recentre(gray, p1[good], half_windows(near)[np.array(idx)[good]])
            for k in np.flatnonzero(good):
                pts[idx[k]].xy, pts[idx[k]].state = p1[k], PointState.TRACKED

    def _warps(self, fit: StructureFit | None, cur: np.ndarray) -> list:
        """Per point, the given frame -> current map of its neighbourhood: G for a coplanar
        point, the local affine map of its nearest tracked points otherwise."""
        S = self.state.structure
        on_plane = set(self.plane.tolist())
        G = None
        if fit is not None and fit.Gn is not None:
            T = np.array([[1 / S.scale, 0, -S.centre[0] / S.scale], [0, 1 / S.scale, -S.centre[1] / S.scale],
                          [0, 0, 1]])
            G = np.linalg.inv(T) @ fit.Gn @ T
        local = local_warps(S.base, cur)
        return [G if (i in on_plane and G is not None) else local[i] for i in range(self.n)]

    def _reanchor(self, gray: np.ndarray, size: tuple[int, int], fit: StructureFit | None) -> None:
        """Drift correction: every tracked point is looked for again with its look in the frame
        it was given in, warped to the current view (``reanchor``), and moved there when that
        is found within SUBPIX_MAX_SHIFT; with ``fit``, a lost point the structure predicts is
        looked for at the prediction, and found again within STRUCT_MAX_PX of it."""
        S = self.state.structure
        pts = self.state.points
        if S is None:
            return
        cur = self._all()
        on_plane = set(self.plane.tolist())
        todo, guess = [], []
        for i, p in enumerate(pts):
            if p.anchor_gray is None:
                continue
            if fit is None and p.xy is not None:
                todo.append(i), guess.append(p.xy)
            elif fit is not None and p.xy is None and p.reason != LostReason.OUT_OF_IMAGE and i in on_plane \
                    and np.all(np.isfinite(fit.pred[i])) and _inside(fit.pred[i], size)[0]:
                # only through G: the neighbours left to a lost off-plane point may all be on
                # another face, whose local map would warp its look wrongly
                todo.append(i), guess.append(fit.pred[i])
        if not todo:
            return
        now = fit if fit is not None else self._fit_now()
        warps = self._warps(now, cur)
        anchor = pts[todo[0]].anchor_gray
        xy, ok = reanchor(anchor, gray, np.array([pts[i].anchor_xy for i in todo]), [warps[i] for i in todo],
                          np.array(guess))
        for k, i in enumerate(todo):
            if not ok[k] or not _inside(xy[k], size)[0]:
                continue
            p = pts[i]
            q = xy[k]
            if p.xy is not None:
                if np.linalg.norm(q - p.xy) <= SUBPIX_MAX_SHIFT:
                    p.xy = q
            elif np.linalg.norm(q - guess[k]) <= STRUCT_MAX_PX:
                p.xy, p.reason, p.state = q, "", PointState.REDETECTED

    def _fit_now(self) -> StructureFit | None:
        S = self.state.structure
        return fit_structure(S, self._all(), self.plane) if S is not None else None

    def _structure_check(self) -> StructureFit | None:
        """A tracked point the rigid structure puts more than STRUCT_MAX_PX elsewhere is lost:
        ``off_plane`` for a coplanar point (RANSAC on G needs five), ``off_structure`` for
        another. Returns the structure refitted without them (for the recovery)."""
        S = self.state.structure
        if S is None:
            return None
        pts = self.state.points
        fit = fit_structure(S, self._all(), self.plane)
        on_plane = set(self.plane.tolist())
        dropped = False
        for i, p in enumerate(pts):
            if p.xy is None or not np.all(np.isfinite(fit.pred[i])):
                continue
            if not np.linalg.norm(p.xy - fit.pred[i]) <= STRUCT_MAX_PX:
                p.xy, p.reason, dropped = None, LostReason.OFF_PLANE if i in on_plane else LostReason.OFF_STRUCTURE, True
        return fit_structure(S, self._all(), self.plane) if dropped else fit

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

    def _recover(self, gray: np.ndarray, size: tuple[int, int], fit: StructureFit | None) -> None:
        """Track each lost point again from the last frame it was seen in, starting where the
        structure (or, lacking it, the others) predicts it; it keeps its reason until it passes
        every check there."""
        pts = self.state.points
        cur_all = self._all()
        for i, p in enumerate(pts):
            if p.xy is not None or p.ref_gray is None:
                continue
            crowd = cur_all.copy()
            if fit is not None and np.all(np.isfinite(fit.pred[i])):
                pred, tol = fit.pred[i], STRUCT_MAX_PX
            else:
                pred, tol = self._predict(i, cur_all)
            if pred is None:
                continue
            if not _inside(pred, size)[0]:
                p.reason = LostReason.OUT_OF_IMAGE
                continue
            # from the last frame it was seen in, then (its look there may have been spoilt by
            # a grazing view or a part occlusion) from the frame it was given in
            for g0, x0 in ((p.ref_gray, p.ref_xy), (p.anchor_gray, p.anchor_xy)):
                if g0 is None:
                    continue
                p1, ok, fb = _lk(g0, gray, x0[None], pred[None])
                q = p1[0]
                if not (ok[0] and fb[0] <= FB_MAX_PX and _inside(q, size)[0]):
                    continue
                if np.linalg.norm(q - pred) > tol or patch_ncc(g0, x0, gray, q) < NCC_MIN:
                    continue
                crowd[i] = q
                p.xy, p.reason, p.state = recentre(gray, q[None], half_windows(crowd)[i])[0], "", PointState.REDETECTED
                break
            else:
                # the structure's prediction (sub-pixel on a rigid object) on a corner that
                # looks like the one given: found again even where LK cannot bridge the view
                crowd[i] = pred
                q = recentre(gray, pred[None], half_windows(crowd)[i])[0]
                if (p.anchor_gray is not None and fit is not None and tol == STRUCT_MAX_PX
                        and 0 < np.linalg.norm(q - pred) <= REDETECT_SNAP_PX
                        and patch_ncc(p.anchor_gray, p.anchor_xy, gray, q) >= REDETECT_NCC_MIN):
                    p.xy, p.reason, p.state = q, "", PointState.REDETECTED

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
