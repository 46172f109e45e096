"""Sequential corner tracking: pyramidal Lucas–Kanade fills in corners that detection dropped.

Per frame, detection (stateless, possibly from a worker) re-anchors every corner it finds. A
corner known from the previous frame but not detected now is carried by
cv2.calcOpticalFlowPyrLK (with a forward–backward check), sub-pixel refined as detection refines
its corners (vision.subpix), and kept only if it agrees with the board's plane-to-image
homography fitted to the frame's other corners. Carried corners are flagged ``tracked`` and forgotten after ``max_track_frames`` frames without a
detection.
"""

from __future__ import annotations

import cv2
import numpy as np

from uvs_cli.vision.detect import BoardCorners, FrameCorners, as_gray
from uvs_cli.vision.subpix import refine_corners
from uvs_cli.vision.target import Target

_LK = dict(winSize=(21, 21), maxLevel=3,
           criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
_FB_MAX_PX = 0.5          # forward–backward disagreement above this: LK lost the corner
_H_MAX_PX = 1.5           # distance from the homography prediction above this: outlier


class Tracker:
    """Hold one per image sequence; call ``update`` on every frame in time order."""

    def __init__(self, target: Target, max_track_frames: int = 10):
        self.target = target
        # a kind: points target is tracked from its given frame, not detected (vision.points)
        self._points = _point_tracker(target) if target.named_points else None
        self.max_track_frames = int(max_track_frames)
        self._prev: np.ndarray | None = None
        # per board: id -> (xy (2,), frames since last detection)
        self._state: list[dict[int, tuple[np.ndarray, int]]] = [dict() for _ in target.boards]

    def reset(self) -> None:
        if self._points is not None:
            self._points.reset()
        self._prev = None
        self._state = [dict() for _ in self.target.boards]

    def update(self, gray: np.ndarray, detected: FrameCorners) -> FrameCorners:
        if self._points is not None:
            return self._points.update(gray)
        gray = as_gray(np.asarray(gray))
        if self._prev is not None and self._prev.shape != gray.shape:
            self.reset()
        carried = self._carry(gray, detected)
        boards = []
        for bi, det in enumerate(detected.boards):
            boards.append(self._merge(bi, det, carried[bi], gray))
        self._prev = gray
        return FrameCorners(tuple(boards), detected.size or (gray.shape[1], gray.shape[0]),
                            detected.n_markers)

    def remember(self, gray: np.ndarray, corners: FrameCorners) -> None:
        """Take ``corners`` as this frame's, carried from the previous frame and verified by
        someone else (vision.frontend: re-centred on their saddles as detection centres them,
        and checked against their boards' homographies): found again, as if detected, so the
        next ``update`` fills in from here for up to max_track_frames frames."""
        self._prev = as_gray(np.asarray(gray))
        self._state = [{int(k): (xy, 0) for k, xy in zip(b.ids, b.xy)} for b in corners.boards]

    def _carry(self, gray: np.ndarray, detected: FrameCorners) -> list[dict[int, tuple[np.ndarray, int]]]:
        """LK-propagate the remembered corners that detection did not find this frame."""
        out: list[dict[int, tuple[np.ndarray, int]]] = [dict() for _ in self.target.boards]
        if self._prev is None:
            return out
        todo = []
        for bi, state in enumerate(self._state):
            found = set(int(k) for k in detected.boards[bi].ids)
            for k, (xy, age) in state.items():
                if k not in found and age < self.max_track_frames:
                    todo.append((bi, k, xy, age))
        if not todo:
            return out
        p0 = np.array([t[2] for t in todo], np.float32).reshape(-1, 1, 2)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(self._prev, gray, p0, None, **_LK)
        pb, stb, _ = cv2.calcOpticalFlowPyrLK(gray, self._prev, p1, None, **_LK)
        fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
        good = (st.ravel() == 1) & (stb.ravel() == 1) & (fb < _FB_MAX_PX)
        h, w = gray.shape
        p1 = p1.reshape(-1, 2).astype(np.float64)
        inside = (p1[:, 0] >= 3) & (p1[:, 1] >= 3) & (p1[:, 0] < w - 4) & (p1[:, 1] < h - 4)
        good &= inside
        # LK drifts by fractions of a pixel per frame; the saddle point re-anchors it, found as
        # detection finds it (vision.subpix), among the board's corners detected in this frame
        for bi in sorted({t[0] for t, ok in zip(todo, good) if ok}):
            sel = np.array([j for j, (t, ok) in enumerate(zip(todo, good)) if ok and t[0] == bi])
            det = detected.boards[bi]
            ids = np.concatenate([det.ids, [todo[j][1] for j in sel]]).astype(int)
            xy = refine_corners(gray, self.target.boards[bi], ids, np.vstack([det.xy.reshape(-1, 2), p1[sel]]))
            p1[sel] = xy[len(det):]
        for (bi, k, _, age), ok, xy in zip(todo, good, p1):
            if ok:
                out[bi][k] = (xy.astype(np.float64), age + 1)
        return out

    def _merge(self, bi: int, det: BoardCorners, carried: dict[int, tuple[np.ndarray, int]],
               gray: np.ndarray) -> BoardCorners:
        spec = self.target.boards[bi]
        ids = [int(k) for k in det.ids] + list(carried)
        xy = np.vstack([det.xy.reshape(-1, 2)] + [v[0][None] for v in carried.values()]) \
            if ids else np.zeros((0, 2))
        tracked = np.array([False] * len(det) + [True] * len(carried), bool)
        ages = [0] * len(det) + [v[1] for v in carried.values()]
        if tracked.any():
            keep = self._homography_check(spec, np.array(ids), xy, tracked)
            ids = [k for k, m in zip(ids, keep) if m]
            xy, tracked = xy[keep], tracked[keep]
            ages = [a for a, m in zip(ages, keep) if m]
        self._state[bi] = {k: (p, a) for k, p, a in zip(ids, xy, ages)}
        if not ids:
            return BoardCorners.empty()
        order = np.argsort(ids)
        return BoardCorners(np.asarray(ids, int)[order], xy[order], tracked[order])

    @staticmethod
    def _homography_check(spec, ids: np.ndarray, xy: np.ndarray, tracked: np.ndarray) -> np.ndarray:
        """Keep detected corners; keep a tracked one only if the homography fitted to the
        detected corners (or, lacking 4 of them, a RANSAC fit to all) predicts it closely."""
        b = spec.corner_xy(ids).astype(np.float64)
        keep = np.ones(len(ids), bool)
        if np.sum(~tracked) >= 6:
            H, _ = cv2.findHomography(b[~tracked], xy[~tracked], 0)
        elif len(ids) >= 6:
            H, _ = cv2.findHomography(b, xy, cv2.RANSAC, _H_MAX_PX)
        else:
            H = None
        if H is None:
            return ~tracked      # nothing to check the carried corners against
        p = np.column_stack([b, np.ones(len(b))]) @ H.T
        with np.errstate(divide="ignore", invalid="ignore"):
            err = np.linalg.norm(p[:, :2] / p[:, 2:3] - xy, axis=1)
        keep[tracked] = err[tracked] < _H_MAX_PX
        return keep


def _point_tracker(target: Target) -> object:
    """A named-points target's PointTracker (vision.points, imported for such a target only)."""
    from uvs_cli.vision.points import PointTracker

    return PointTracker(target)
