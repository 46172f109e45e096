"""One sub-pixel refinement for every ChArUco corner, detected or carried by tracking.

cv2.aruco.CharucoDetector.detectBoard (without a camera matrix) interpolates each chessboard
corner from the homographies of its two nearest markers, then runs cv2.cornerSubPix with a
half-window of int(d - 2) px clipped to [1, 10], d the image distance from the corner to the
nearest corner of those markers (so no marker edge enters the window), and stops once a step is
under ``cornerRefinementMinAccuracy`` (0.1 px; at most ``cornerRefinementMaxIterations``, 30).
Stopped that early, a corner still depends on where its refinement started: 0.01–0.02 px, three
times the frame-to-frame noise of a resting camera. A corner carried by Lucas–Kanade starts
elsewhere, so refined any other way it lands elsewhere, by an offset that is the same in every
frame of that pose; near the goal that offset is the whole difference between the current and
the desired image (the default replay was 4x --no-track's rotation error at rest).

So every corner, in every image, goes through ``refine_corners``: the detector's own windows
and step, started where the board's plane-to-image homography (fitted to all its corners) puts
the corner, twice, the second time from the homography of the first pass's corners. The start
then depends on the board's corners together, refined alike, not on how one corner got there:
a carried corner lands where detection puts it in the same image (0.0004 px RMS at rest, against
0.004 px of noise). Run to convergence instead, the step's own fixed point is start-free too but
worse against the rendered truth for the smallest windows (0.11 px median for 3x3, from 0.06).
A corner further than START_MAX_PX from the homography's prediction (lens distortion, a bent
board) starts from its own position, as the detector's step would.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from uvs_cli.geometry.arrays import unique
from uvs_cli.geometry.homography import dlt_from_many
from uvs_cli.vision.target import BoardSpec, cv_board

WIN_MARGIN_PX = 2           # the detector's window: distance to the nearest marker corner minus 2 px,
WIN_MIN, WIN_MAX = 1, 10    # within [1, 10] (half-sizes; CharucoDetector's getMaximumSubPixWindowSizes)
START_MAX_PX = 1.0          # homography prediction this far from the corner: not a start (rendered: < 0.4)
PASSES = 2                  # the second pass starts from the homography of refined corners


@lru_cache(maxsize=1)
def _detector_params() -> tuple[int, tuple]:
    """(default half-window, cornerSubPix criteria) of the detector: DetectorParameters'
    cornerRefinementWinSize (for a corner without a marker to measure against),
    cornerRefinementMaxIterations and cornerRefinementMinAccuracy, as CharucoDetector uses them."""
    p = cv2.aruco.DetectorParameters()
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(p.cornerRefinementMaxIterations),
            float(p.cornerRefinementMinAccuracy))
    return int(p.cornerRefinementWinSize), crit


@lru_cache(maxsize=64)
def _nearest_marker_corners(spec: BoardSpec) -> np.ndarray:
    """(n_corners, 2, 2) board metres: per chessboard corner, the nearest corner of each of its
    nearest markers, chosen as cv2.aruco.CharucoBoard chooses them (markers whose centre is
    nearest, ties within 1 % of a square; a border corner repeats its single marker)."""
    obj = np.asarray(cv_board(spec).getObjPoints(), float)[:, :, :2]
    centres = obj.mean(axis=1)
    out = np.zeros((spec.n_corners, 2, 2))
    for i, c in enumerate(spec.corner_xy()):
        d2 = np.sum((centres - c) ** 2, axis=1)
        near = np.flatnonzero(np.abs(d2 - d2.min()) < (0.01 * spec.square_length) ** 2)[:2]
        pts = [obj[j][int(np.argmin(np.sum((obj[j] - c) ** 2, axis=1)))] for j in near]
        out[i] = pts if len(pts) == 2 else [pts[0], pts[0]]
    return out


def _project(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], axis=-1) @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return p[..., :2] / p[..., 2:3]


def detector_windows(spec: BoardSpec, ids: np.ndarray, H: np.ndarray | None) -> np.ndarray:
    """(k,) cornerSubPix half-windows the detector would use for these corners of one board.

    The distances are measured through the board's homography ``H`` (marker corners and the
    corner itself both projected), not from one noisy corner: the same windows in two images of
    one pose, whether the corners were detected or carried."""
    ids = np.asarray(ids, int)
    return _windows(spec, ids, spec.corner_xy(ids), H)


def _windows(spec: BoardSpec, ids: np.ndarray, board_xy: np.ndarray, H: np.ndarray | None) -> np.ndarray:
    """detector_windows, with the corners' board coordinates given."""
    default = _detector_params()[0]
    if H is None:
        return np.full(len(ids), default, int)
    pts = np.concatenate([board_xy[:, None, :], _nearest_marker_corners(spec)[ids]], axis=1)
    uv = _project(H, pts)                                           # (k, 3, 2)
    d = np.min(np.linalg.norm(uv[:, 1:] - uv[:, :1], axis=2), axis=1)
    d = np.where(np.isfinite(d), d, default + WIN_MARGIN_PX)
    return np.clip(np.floor(d - WIN_MARGIN_PX), WIN_MIN, WIN_MAX).astype(int)


def detector_step(gray: np.ndarray, xy: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """cv2.cornerSubPix from ``xy`` with each corner's half-window and the detector's criteria."""
    return _step(gray, xy, _by_window(windows))


def _by_window(windows: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """(half-window, the corners' indices with it) of each half-window in ``windows``, smallest
    first: one cornerSubPix call each."""
    windows = np.asarray(windows, int)
    return [(int(w), np.flatnonzero(windows == w)) for w in unique(windows)]


def _step(gray: np.ndarray, xy: np.ndarray, groups: list[tuple[int, np.ndarray]]) -> np.ndarray:
    """detector_step with the corners grouped by half-window (_by_window)."""
    crit = _detector_params()[1]
    out = np.asarray(xy, np.float64).reshape(-1, 2).copy()
    for w, m in groups:
        p = out[m].astype(np.float32).reshape(-1, 1, 2)
        out[m] = cv2.cornerSubPix(gray, p, (w, w), (-1, -1), crit).reshape(-1, 2)
    return out


def _start(board_xy: np.ndarray, xy: np.ndarray, H: np.ndarray | None) -> np.ndarray:
    """Where the board's homography puts each corner (``board_xy``: their board coordinates);
    its own position where that is further than START_MAX_PX (or there is no homography)."""
    if H is None:
        return xy
    pred = _project(H, board_xy)
    near = np.linalg.norm(pred - xy, axis=1) <= START_MAX_PX
    return np.where(near[:, None], pred, xy)


def _homographies(specs: list[BoardSpec], ids: list[np.ndarray], xy: list[np.ndarray]) -> list[np.ndarray | None]:
    """Each board's least-squares plane-to-image homography through its corners (None below 4),
    the boards with as many corners fitted together: the conditioned DLT in numpy, whose last
    bits, unlike cv2.findHomography's, do not change with OpenCV's SIMD dispatch (enough to move
    a corner by a float32 step of cornerSubPix)."""
    live = [i for i in range(len(specs)) if len(ids[i]) >= 4]
    Hs = dlt_from_many([specs[i].dlt_source(ids[i]) for i in live],
                       [np.hstack([xy[i], np.ones((len(ids[i]), 1))]) for i in live])
    out: list[np.ndarray | None] = [None] * len(specs)
    for i, H in zip(live, Hs):
        out[i] = H if np.all(np.isfinite(H)) else None
    return out


def refine_corners_many(gray: np.ndarray, specs: list[BoardSpec], ids: list[np.ndarray],
                        xy: list[np.ndarray]) -> list[np.ndarray]:
    """refine_corners of several boards of one image: each board's corners refined as
    refine_corners refines them, the boards' homographies fitted together and their corners
    stepped by one cornerSubPix call per window size (each corner's step is its own)."""
    ids = [np.asarray(i, int) for i in ids]
    xy = [np.asarray(p, np.float64).reshape(-1, 2) for p in xy]
    live = [b for b in range(len(specs)) if len(ids[b])]
    out = [np.zeros((0, 2)) for _ in specs]
    if not live:
        return out
    sp, ii, pts = [specs[b] for b in live], [ids[b] for b in live], [xy[b] for b in live]
    board = [s.corner_xy(i) for s, i in zip(sp, ii)]
    Hs = _homographies(sp, ii, pts)
    # the windows, and so the corners' grouping by window, are the same in both passes
    groups = _by_window(np.concatenate([_windows(s, i, b, H) for s, i, b, H in zip(sp, ii, board, Hs)]))
    ends = np.cumsum([len(i) for i in ii])[:-1]
    for k in range(PASSES):
        if k:
            Hs = _homographies(sp, ii, pts)
        starts = np.vstack([_start(b, p, H) for b, p, H in zip(board, pts, Hs)])
        pts = np.split(_step(gray, starts, groups), ends)
    for b, p in zip(live, pts):
        out[b] = p
    return out


def refine_corners(gray: np.ndarray, spec: BoardSpec, ids: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(k,2) float64: these corners of one board (ids, image positions) refined as every corner
    is (module docstring)."""
    return refine_corners_many(gray, [spec], [ids], [xy])[0]
