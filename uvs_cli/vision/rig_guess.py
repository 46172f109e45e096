"""Recognise a ChArUco rig in a few frames, for ``uvs init``: which cv2.aruco dictionary, which
boards (squares, marker/square ratio, first marker id), and a target over them.

- Dictionary: every predefined family (4x4, 5x5, 6x6, 7x7, the original ArUco, AprilTag, ...)
  is tried with its largest dictionary; the one reading the most markers wins, and the smallest
  dictionary of that family holding every id seen is named (the smaller ones are prefixes).
- Boards, from the lowest id up: a candidate layout (squares_x, squares_y, first id) must place
  every marker of its id range where a single plane puts it (a homography from the board's marker
  centres to the image, within ``LAYOUT_TOL_PX``, in every frame showing four of them), and every
  one of its black squares that falls inside the image must be dark. The largest such layout
  wins: a board one row or column bigger would put black squares on the white margin.
- Marker length: the median side of the markers mapped back onto the board, in squares, their
  corners refined as cv2.aruco's CORNER_REFINE_APRILTAG refines them (edges fitted to the
  gradients). The corners of the plain detection lie inside the black square by a fraction of a
  pixel, 4 % of a 25 px marker: 0.701-0.708 of the square on rendered rigs of 0.731-0.733,
  against 0.729-0.734 refined.

Lengths in metres cannot be read from images: the target says the square length is nominal.
The controller only needs the board's proportions.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

LAYOUT_TOL_PX = 3.0          # marker centres off the plane's homography by more: not this layout
DARK_FRACTION = 0.95         # of a candidate's black squares inside the image that must be dark
MAX_SQUARES = 16
NOMINAL_SQUARE_M = 0.030     # written as square_length, to be measured on the print
_FAMILIES = ("DICT_4X4", "DICT_5X5", "DICT_6X6", "DICT_7X7")
_SINGLE = ("DICT_ARUCO_ORIGINAL", "DICT_APRILTAG_16h5", "DICT_APRILTAG_25h9", "DICT_APRILTAG_36h10",
           "DICT_APRILTAG_36h11", "DICT_ARUCO_MIP_36h12")


@dataclass(frozen=True)
class Markers:
    ids: np.ndarray          # (k,)
    corners: np.ndarray      # (k,4,2)

    @property
    def centres(self) -> np.ndarray:
        return self.corners.mean(axis=1)


@dataclass(frozen=True)
class BoardGuess:
    squares: tuple[int, int]
    first_marker_id: int
    n_markers: int
    marker_ratio: float      # marker_length / square_length
    frames_checked: int      # frames that showed four markers or more of it


@dataclass(frozen=True)
class RigGuess:
    dictionary: str
    boards: tuple[BoardGuess, ...]
    markers_read: int
    reason: str


def dictionary_names() -> list[tuple[str, list[str]]]:
    """(the family's largest dictionary, all its dictionaries smallest first) for this OpenCV."""
    out = []
    for fam in _FAMILIES:
        names = [f"{fam}_{n}" for n in (50, 100, 250, 1000) if hasattr(cv2.aruco, f"{fam}_{n}")]
        if names:
            out.append((names[-1], names))
    out += [(n, [n]) for n in _SINGLE if hasattr(cv2.aruco, n)]
    return out


@lru_cache(maxsize=32)
def _dictionary(name: str):
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


@lru_cache(maxsize=32)
def _detector(name: str, refine: bool = False) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.perspectiveRemovePixelPerCell = 8  # as vision.detect reads them
    if refine:
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
    return cv2.aruco.ArucoDetector(_dictionary(name), params)


def refined_corners(gray: np.ndarray, m: Markers, dictionary: str) -> Markers:
    """``m`` with each marker's corners as the AprilTag refinement puts them (module docstring),
    the same ids in the same order: a marker it does not read keeps its corners."""
    if len(m.ids) == 0:
        return m
    r = read_markers(gray, dictionary, refine=True)
    fine = {int(i): c for i, c in zip(r.ids, r.corners)}
    return Markers(m.ids, np.array([fine.get(int(i), c) for i, c in zip(m.ids, m.corners)]))


def dictionary_size(name: str) -> int:
    return int(_dictionary(name).bytesList.shape[0])


def read_markers(gray: np.ndarray, dictionary: str, refine: bool = False) -> Markers:
    """The markers of ``dictionary`` read in ``gray`` (``refine``: their corners refined, see
    refined_corners), each id read once only."""
    corners, ids, _ = _detector(dictionary, refine).detectMarkers(gray)
    if ids is None or len(ids) == 0:
        return Markers(np.zeros(0, int), np.zeros((0, 4, 2)))
    ids = ids.ravel().astype(int)
    c = np.array([np.asarray(x, float).reshape(4, 2) for x in corners])
    keep = np.unique(ids, return_counts=True)
    single = set(keep[0][keep[1] == 1])        # an id read twice in one frame is not trusted
    sel = np.array([i in single for i in ids], bool)
    return Markers(ids[sel], c[sel])


@lru_cache(maxsize=4096)
def _layout(squares: tuple[int, int], first: int, dictionary: str) -> tuple[np.ndarray, np.ndarray]:
    """(marker centres (n,2), black-square centres (m,2)) in square units, OpenCV's layout."""
    sx, sy = squares
    n = sx * sy // 2
    board = cv2.aruco.CharucoBoard(squares, 1.0, 0.5, _dictionary(dictionary),
                                   np.arange(first, first + n, dtype=np.int32))
    obj = np.array([np.asarray(p, float).reshape(4, 3)[:, :2] for p in board.getObjPoints()])
    centres = obj.mean(axis=1)
    marker_cells = {(int(np.floor(x)), int(np.floor(y))) for x, y in centres}
    black = np.array([(i + 0.5, j + 0.5) for j in range(sy) for i in range(sx)
                      if (i, j) not in marker_cells], float)
    return centres, black


def _fits(frames: list[tuple[np.ndarray, Markers]], squares: tuple[int, int], first: int,
          dictionary: str) -> tuple[int, list[np.ndarray]] | None:
    """(frames checked, homographies) when the layout explains every frame, else None."""
    n = squares[0] * squares[1] // 2
    centres, black = _layout(squares, first, dictionary)
    checked, hs = 0, []
    for gray, m in frames:
        sel = (m.ids >= first) & (m.ids < first + n)
        if np.count_nonzero(sel) < 4:
            continue
        src = centres[m.ids[sel] - first]
        dst = m.centres[sel]
        if np.linalg.matrix_rank(np.c_[src, np.ones(len(src))], tol=1e-6) < 3:
            continue  # all on one line: says nothing about the layout
        H, _ = cv2.findHomography(src, dst, 0)
        if H is None:
            return None
        proj = cv2.perspectiveTransform(src.reshape(-1, 1, 2), H).reshape(-1, 2)
        if np.max(np.linalg.norm(proj - dst, axis=1)) > LAYOUT_TOL_PX:
            return None
        if not _black_squares_dark(gray, H, black, m.centres[sel]):
            return None
        checked += 1
        hs.append(H)
    return (checked, hs) if checked else None


def _black_squares_dark(gray: np.ndarray, H: np.ndarray, black: np.ndarray, seen: np.ndarray) -> bool:
    h, w = gray.shape[:2]
    p = cv2.perspectiveTransform(black.reshape(-1, 1, 2), H).reshape(-1, 2)
    inside = (p[:, 0] >= 2) & (p[:, 0] < w - 2) & (p[:, 1] >= 2) & (p[:, 1] < h - 2)
    if not inside.any():
        return True
    blurred = cv2.blur(gray, (3, 3))
    values = blurred[p[inside, 1].astype(int), p[inside, 0].astype(int)].astype(float)
    # dark against the markers' own white borders: the midpoint of the image's grey range there
    x0, y0 = np.maximum(seen.min(axis=0).astype(int) - 5, 0)
    x1, y1 = seen.max(axis=0).astype(int) + 5
    patch = blurred[y0:y1 + 1, x0:x1 + 1]
    lo, hi = np.percentile(patch, 5), np.percentile(patch, 95)
    return bool(np.mean(values < (lo + hi) / 2) >= DARK_FRACTION)


def _marker_ratio(frames: list[tuple[np.ndarray, Markers]], squares, first: int, dictionary: str,
                  hs: list[np.ndarray]) -> float:
    n = squares[0] * squares[1] // 2
    sides = []
    it = iter(hs)
    for _, m in frames:
        sel = (m.ids >= first) & (m.ids < first + n)
        if np.count_nonzero(sel) < 4 or np.linalg.matrix_rank(
                np.c_[_layout(squares, first, dictionary)[0][m.ids[sel] - first], np.ones(int(sel.sum()))],
                tol=1e-6) < 3:
            continue
        H = next(it)
        back = cv2.perspectiveTransform(m.corners[sel].reshape(-1, 1, 2), np.linalg.inv(H)).reshape(-1, 4, 2)
        sides.extend(np.linalg.norm(back - np.roll(back, 1, axis=1), axis=2).ravel())
    return float(np.median(sides)) if sides else 0.7


def guess_boards(frames: list[tuple[np.ndarray, Markers]], dictionary: str) -> list[BoardGuess]:
    """Boards from the lowest marker id up (see the module docstring)."""
    fine = [(g, refined_corners(g, m, dictionary)) for g, m in frames]
    remaining = sorted({int(i) for _, m in frames for i in m.ids})
    size = dictionary_size(dictionary)
    boards: list[BoardGuess] = []
    while remaining:
        lo = remaining[0]
        firsts = sorted({boards[-1].first_marker_id + boards[-1].n_markers if boards else 0, lo})
        best: tuple | None = None
        for first in firsts:
            if first > lo:
                continue
            for sx in range(3, MAX_SQUARES + 1):
                for sy in range(3, MAX_SQUARES + 1):
                    n = sx * sy // 2
                    if first + n <= lo or first + n > size:
                        continue
                    fit = _fits(frames, (sx, sy), first, dictionary)
                    if fit is None:
                        continue
                    members = sum(1 for i in remaining if first <= i < first + n)
                    key = (members, n, fit[0])
                    if best is None or key > best[0]:
                        best = (key, (sx, sy), first, fit)
        if best is None:
            remaining = remaining[1:]  # a stray marker no board explains
            continue
        (_, n, checked), squares, first, fit = best
        ratio = _marker_ratio(fine, squares, first, dictionary, fit[1])
        boards.append(BoardGuess(squares, first, n, round(ratio, 3), checked))
        remaining = [i for i in remaining if i >= first + n]
    return boards


def guess_rig(grays: list[np.ndarray]) -> RigGuess | None:
    """The dictionary and boards of a ChArUco rig seen in ``grays``; None when no dictionary
    reads four markers in any frame."""
    best = None
    for largest, names in dictionary_names():
        read = [read_markers(g, largest) for g in grays]
        count = sum(len(m.ids) for m in read)
        if max((len(m.ids) for m in read), default=0) >= 4 and (best is None or count > best[0]):
            best = (count, largest, names, read)
    if best is None:
        return None
    count, largest, names, read = best
    top = max(int(i) for m in read for i in m.ids)
    frames = list(zip(grays, read))
    boards = guess_boards(frames, largest)
    need = max([top + 1] + [b.first_marker_id + b.n_markers for b in boards])
    name = next(n for n in names if dictionary_size(n) >= need)
    reason = (f"{count} markers read in {len(grays)} frames, the most of every cv2.aruco "
              f"dictionary family; {name} is the smallest of its family holding ids 0..{need - 1}")
    return RigGuess(name, tuple(boards), count, reason)
