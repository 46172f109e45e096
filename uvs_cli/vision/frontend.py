"""Track, then verify: ChArUco corners carried frame to frame instead of detected in every frame.

A segment of consecutive frames starts with a full ChArUco detection (``detect_corners``). In
each later frame every known corner is carried by pyramidal Lucas–Kanade from the previous
frame, refined as detection refines its corners (vision.subpix: the detector's cornerSubPix
windows, run to convergence, so a carried corner lands where detection would put it in the
same image), and the result is accepted only when every board passes all of:

- LK converged for every corner, forwards and backwards (forward–backward error < FB_MAX_PX);
- every corner stays inside the image;
- the board's plane-to-image homography, fitted to the carried corners, predicts each of them
  within H_MAX_PX (a corner that slid onto an edge or a neighbour breaks it);
- the board moved less than MOTION_MAX_SQUARES of a chessboard square since the previous frame:
  a ChArUco board is periodic, and a carried grid shifted by a whole square fits a homography
  as well as the true one, so larger motion is never trusted to LK;
- the board has at least MIN_CORNERS corners to check (4 fix a homography exactly).

When any check fails the frame is detected again (in a region around the boards first, the
whole frame if that finds fewer corners than were carried), and the sequential fill-in of
vision.track runs as it would after any detection: corners detection dropped are carried by LK
when they agree with the detected ones. Markers are identified only by detection, so new boards
and corners entering the view appear at the next detection; segments (``FIRST_SEGMENT``
frames, then ``KEYFRAME_EVERY``: starts_segment) bound how long that waits and make each segment independent of the others,
so segments can run in different processes and give the same corners in any order.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uvs_cli.geometry.homography import dlt_from_many
from uvs_cli.vision.detect import BoardCorners, FrameCorners, as_gray, detect_corners
from uvs_cli.vision.features import homogeneous
from uvs_cli.vision.subpix import refine_corners_many
from uvs_cli.vision.target import Target
from uvs_cli.vision.track import Tracker

# A full detection starts each segment: the first FIRST_SEGMENT frames of a log, then every
# KEYFRAME_EVERY frames. Longer segments detect less often and measure more frames at once (a
# segment's frames are measured together), 10 % of a long replay's CPU from 10 to 20 frames;
# the first is short so that the first frame comes out as soon as before
KEYFRAME_EVERY = 20        # full detection at least this often (frames): a new segment
FIRST_SEGMENT = 10         # the first segment's length (frames)
FB_MAX_PX = 0.5            # forward–backward disagreement above this: LK lost the corner
H_MAX_PX = 1.0             # a carried corner further than this from its board's homography: fail
MOTION_MAX_SQUARES = 0.3   # board moved further than this (in squares) since the last frame: fail
MIN_CORNERS = 6            # fewer corners on a board than this cannot be verified
ROI_MARGIN_SQUARES = 2.0   # detection window: the carried corners' box plus this many squares
BORDER_PX = 3              # carried corners closer than this to the image edge: fail
LK_MARGIN_PX = 40          # LK runs on the carried corners' box plus this margin


def starts_segment(k: int) -> bool:
    """Whether frame k (counted from 0) starts a segment: frame 0, FIRST_SEGMENT, and every
    KEYFRAME_EVERY frames after it."""
    return k == 0 or (k >= FIRST_SEGMENT and (k - FIRST_SEGMENT) % KEYFRAME_EVERY == 0)


def segment_starts(n: int) -> list[int]:
    """The first frame of each segment of a log of n frames (starts_segment)."""
    return [k for k in range(n) if starts_segment(k)]


_WIN = (11, 11)            # with 2 pyramid levels LK follows ~20 px a frame: more fails a check
_LEVELS = 2
_LK_CRIT = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)


@dataclass
class Counts:
    """What the frontend did per frame, for the bench and the tests."""

    detected: int = 0        # full detections (segment starts)
    tracked: int = 0         # frames whose corners were carried and verified
    redetected: int = 0      # frames where a check failed, so detected again
    roi: int = 0             # ... of them detected in a region of interest only

    def add(self, other: "Counts") -> None:
        for k in vars(self):
            setattr(self, k, getattr(self, k) + getattr(other, k))


def _square_px(spec, H: np.ndarray, board_xy: np.ndarray) -> float:
    """Smallest image size of one chessboard square next to the board's corners."""
    b = np.column_stack([board_xy, np.ones(len(board_xy))])
    p = b @ H.T
    return _square_px_at(spec, H, b, p[:, :2] / p[:, 2:3])


def _square_px_at(spec, H: np.ndarray, b: np.ndarray, p: np.ndarray) -> float:
    """_square_px from the corners' homogeneous board rows ``b`` and their pixels ``p`` under H."""
    s = spec.square_length
    out = np.inf
    for d in ((s, 0.0), (0.0, s)):
        q = (b + np.array([d[0], d[1], 0.0])) @ H.T
        q = q[:, :2] / q[:, 2:3]
        out = min(out, float(np.min(np.linalg.norm(q - p, axis=1))))
    return out


class TrackingFrontend:
    """Corners of each frame of one segment; call ``update`` on its frames in time order.

    ``track=False`` detects every frame (the sequential fill-in still runs): the same corners a
    detect-then-track loop gives, for comparison."""

    def __init__(self, target: Target, max_track_frames: int = 10, track: bool = True,
                 roi: bool = True) -> None:
        self.target = target
        self.fill = Tracker(target, max_track_frames=max_track_frames)
        self.track, self.roi = track, roi
        self.counts = Counts()
        self._prev: np.ndarray | None = None
        self._last: FrameCorners | None = None

    def update(self, gray: np.ndarray, detect: bool = False) -> FrameCorners:
        """This frame's corners. ``detect``: detect afresh, nothing carried into the frame
        (the replay asks so of a frame equal to the desired image: the same corners, so e = 0)."""
        gray = as_gray(np.asarray(gray))
        if detect or (self._last is not None and self._last.size != (gray.shape[1], gray.shape[0])):
            self._prev, self._last = None, None
            self.fill.reset()
        if not self.track or self._last is None:
            out = self.fill.update(gray, detect_corners(self.target, gray))
            self.counts.detected += 1
            return self._keep(gray, out)
        carried = self._carry(gray)
        if carried is not None:
            self.counts.tracked += 1
            self.fill.remember(gray, carried)
            return self._keep(gray, carried)
        self.counts.redetected += 1
        out = self.fill.update(gray, self._redetect(gray))
        return self._keep(gray, out)

    # -- internals ---------------------------------------------------------------------------
    def _keep(self, gray: np.ndarray, corners: FrameCorners) -> FrameCorners:
        self._prev = gray
        self._last = corners
        return corners

    def _carry(self, gray: np.ndarray) -> FrameCorners | None:
        """Every corner of the last frame carried to this one, or None if any check fails."""
        last = self._last
        # a board the last frame did not see is not carried into this one, where it may be back
        # (a frame that decoded to half an image, an occlusion): this frame is detected, so
        # one bad frame does not cost the rest of its segment a board
        if any(len(b) < MIN_CORNERS for b in last.boards) or last.n_corners == 0:
            return None
        p0 = np.vstack([b.xy for b in last.boards if len(b)]).astype(np.float32).reshape(-1, 1, 2)
        # LK on the boards' neighbourhood only: its pyramids and image derivatives are most of
        # its cost, and no accepted corner moves further than the margin (see _verified)
        h, w = gray.shape
        lo = np.maximum(np.floor(p0.reshape(-1, 2).min(axis=0)) - LK_MARGIN_PX, 0).astype(int)
        hi = np.minimum(np.ceil(p0.reshape(-1, 2).max(axis=0)) + LK_MARGIN_PX, [w, h]).astype(int)
        a = self._prev[lo[1]:hi[1], lo[0]:hi[0]]
        c = gray[lo[1]:hi[1], lo[0]:hi[0]]
        off = lo.astype(np.float32)
        q0 = p0 - off
        q1, st, _ = cv2.calcOpticalFlowPyrLK(a, c, q0, None, winSize=_WIN,
                                             maxLevel=_LEVELS, criteria=_LK_CRIT)
        qb, stb, _ = cv2.calcOpticalFlowPyrLK(c, a, q1, q0.copy(), winSize=_WIN,
                                              maxLevel=_LEVELS, criteria=_LK_CRIT,
                                              flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        p1, pb = q1 + off, qb + off
        fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
        if not (np.all(st == 1) and np.all(stb == 1) and np.all(fb < FB_MAX_PX)):
            return None
        q = p1.reshape(-1, 2)
        if np.any(q < BORDER_PX) or np.any(q[:, 0] >= w - 1 - BORDER_PX) or np.any(q[:, 1] >= h - 1 - BORDER_PX):
            return None
        q = p1.reshape(-1, 2)
        live = [b for b in range(len(last.boards)) if len(last.boards[b])]
        specs = [self.target.boards[b] for b in live]
        ids = [last.boards[b].ids for b in live]
        ends = np.cumsum([len(i) for i in ids])
        xys = refine_corners_many(gray, specs, ids, [q[e - len(i):e] for e, i in zip(ends, ids)])
        # each board's homography through its refined corners, the boards fitted together
        # (linear: a check, not an estimate)
        Hs = dlt_from_many([s_.dlt_source(i) for s_, i in zip(specs, ids)], [homogeneous(xy) for xy in xys])
        boards = list(last.boards)
        for b, spec, i, xy, H in zip(live, specs, ids, xys, Hs):
            if not self._verified(spec, i, last.boards[b].xy, xy, H):
                return None
            boards[b] = BoardCorners(i, xy, np.ones(len(i), bool))
        return FrameCorners(tuple(boards), last.size, last.n_markers)

    @staticmethod
    def _verified(spec, ids: np.ndarray, xy0: np.ndarray, xy: np.ndarray, H: np.ndarray) -> bool:
        board_xy = spec.corner_xy(ids).astype(np.float64)
        if not np.all(np.isfinite(H)):
            return False
        b = np.column_stack([board_xy, np.ones(len(ids))])
        p = b @ H.T
        with np.errstate(divide="ignore", invalid="ignore"):
            p = p[:, :2] / p[:, 2:3]
            err = np.linalg.norm(p - xy, axis=1)
        if not np.all(err < H_MAX_PX):
            return False
        motion = float(np.max(np.linalg.norm(xy - xy0, axis=1)))
        return motion < MOTION_MAX_SQUARES * _square_px_at(spec, H, b, p)

    def _redetect(self, gray: np.ndarray) -> FrameCorners:
        """Detection in the carried corners' region (with a margin for the outer markers), or
        the whole frame when that region holds fewer corners than the last frame had."""
        last = self._last
        # in the carried corners' region only while every board is among them: a board lost
        # is looked for in the whole frame
        if self.roi and last is not None and last.n_corners and all(len(b) for b in last.boards):
            box = self._roi(last, gray.shape)
            if box is not None:
                x0, y0, x1, y1 = box
                sub = detect_corners(self.target, gray[y0:y1, x0:x1])
                if sub.n_corners >= last.n_corners:
                    self.counts.roi += 1
                    shift = np.array([x0, y0], float)
                    return FrameCorners(tuple(BoardCorners(b.ids, b.xy + shift, b.tracked)
                                              for b in sub.boards),
                                        (gray.shape[1], gray.shape[0]), sub.n_markers)
        return detect_corners(self.target, gray)

    def _roi(self, last: FrameCorners, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
        pts, margin = [], 0.0
        for spec, b in zip(self.target.boards, last.boards):
            if len(b) < 4:
                continue
            H, _ = cv2.findHomography(spec.corner_xy(b.ids).astype(np.float64), b.xy, 0)
            if H is None:
                return None
            margin = max(margin, ROI_MARGIN_SQUARES * _square_px(spec, H, spec.corner_xy(b.ids)))
            pts.append(b.xy)
        if not pts or not np.isfinite(margin):
            return None
        xy = np.vstack(pts)
        h, w = shape
        x0, y0 = np.maximum(np.floor(xy.min(axis=0) - margin), 0).astype(int)
        x1, y1 = np.minimum(np.ceil(xy.max(axis=0) + margin), [w, h]).astype(int)
        if (x1 - x0) * (y1 - y0) > 0.8 * w * h:  # hardly smaller: detect the whole frame
            return None
        return int(x0), int(y0), int(x1), int(y1)


def segment_corners(target: Target, grays, max_track_frames: int = 10, track: bool = True
                    ) -> tuple[list[FrameCorners], Counts]:
    """The corners of one segment's frames (a fresh frontend: detection on the first)."""
    fe = TrackingFrontend(target, max_track_frames, track)
    return [fe.update(g) for g in grays], fe.counts
