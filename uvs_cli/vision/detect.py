"""Stateless ChArUco corner detection (runs in worker processes: inputs and outputs pickle).

Markers are detected once per dictionary; each board then interpolates and sub-pixel refines its
chessboard corners from its own markers (cv2.aruco.CharucoDetector.detectBoard), so every corner
comes with its id and correspondence is never guessed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from uvs_cli.geometry.arrays import unique
from uvs_cli.vision.subpix import refine_corners
from uvs_cli.vision.target import BoardSpec, Target, cv_board


@dataclass(frozen=True)
class BoardCorners:
    """One board's corners in one image: ids (k,), sub-pixel xy (k,2), tracked (k,) flags."""

    ids: np.ndarray
    xy: np.ndarray
    tracked: np.ndarray

    @staticmethod
    def empty() -> "BoardCorners":
        return BoardCorners(np.zeros(0, int), np.zeros((0, 2)), np.zeros(0, bool))

    def __len__(self) -> int:
        return len(self.ids)

    def lookup(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mask over ``ids`` of those present, their xy in the order of ``ids``)."""
        pos = {int(k): j for j, k in enumerate(self.ids)}
        mask = np.array([int(k) in pos for k in ids], bool)
        xy = np.array([self.xy[pos[int(k)]] for k in np.asarray(ids)[mask]]).reshape(-1, 2)
        return mask, xy


@dataclass(frozen=True)
class FrameCorners:
    """Corners of every board of the target (target order) in one image."""

    boards: tuple[BoardCorners, ...]
    size: tuple[int, int] = (0, 0)                 # (w, h) of the image
    n_markers: tuple[int, ...] = field(default=())  # markers found per board

    @property
    def n_corners(self) -> int:
        return sum(len(b) for b in self.boards)


@lru_cache(maxsize=16)
def _marker_detector(dictionary: str) -> cv2.aruco.ArucoDetector:
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    params = cv2.aruco.DetectorParameters()
    # 8 samples per bit cell (default 4) reads small, oblique markers far more reliably
    params.perspectiveRemovePixelPerCell = 8
    return cv2.aruco.ArucoDetector(d, params)


@lru_cache(maxsize=64)
def _charuco_detector(spec: BoardSpec) -> cv2.aruco.CharucoDetector:
    return cv2.aruco.CharucoDetector(cv_board(spec))


def as_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = cv2.cvtColor(image, code)
    if image.dtype != np.uint8:
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        else:
            image = cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return image


def detect_corners(target: Target, gray: np.ndarray) -> FrameCorners:
    """Every board's chessboard corners with ids and sub-pixel positions; ``tracked`` all False.

    A ``kind: points`` target has nothing to detect (its points are tracked from a given frame,
    vision.points): one empty pseudo-board, so workers stay cheap."""
    gray = as_gray(np.asarray(gray))
    if not target.detected:
        return FrameCorners((BoardCorners.empty(),), (int(gray.shape[1]), int(gray.shape[0])), ())
    markers: dict[str, tuple] = {}
    for spec in target.boards:
        if spec.dictionary not in markers:
            mc, mi, _ = _marker_detector(spec.dictionary).detectMarkers(gray)
            markers[spec.dictionary] = (mc, np.zeros(0, int) if mi is None else mi.ravel())
    boards, counts = [], []
    for spec in target.boards:
        mc, mi = markers[spec.dictionary]
        sel = np.flatnonzero((mi >= spec.first_marker_id) & (mi < spec.first_marker_id + spec.n_markers))
        counts.append(len(sel))
        if len(sel) == 0:
            boards.append(BoardCorners.empty())
            continue
        cc, ci, _, _ = _charuco_detector(spec).detectBoard(
            gray, markerCorners=tuple(mc[j] for j in sel),
            markerIds=mi[sel].reshape(-1, 1).astype(np.int32))
        if ci is None or len(ci) == 0:
            boards.append(BoardCorners.empty())
            continue
        ids = ci.ravel().astype(int)
        order = np.argsort(ids)
        # the detector's sub-pixel step run to convergence, as for tracked corners (vision.subpix)
        xy = refine_corners(gray, spec, ids[order], cc.reshape(-1, 2).astype(np.float64)[order])
        boards.append(BoardCorners(ids[order], xy, np.zeros(len(ids), bool)))
    return FrameCorners(tuple(boards), (int(gray.shape[1]), int(gray.shape[0])), tuple(counts))


NOT_FULLY_VISIBLE = "the target is not fully visible there"
NO_MARKER_AT_ALL = "no ArUco marker found"


def _predefined_dictionaries() -> list[str]:
    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and isinstance(getattr(cv2.aruco, n), int))


def explain_missing_target(target: Target, gray: np.ndarray) -> str:
    """Why a ChArUco target gave too few corners in ``gray``, in words a user can act on: no
    marker of the target's dictionary but markers of another (a wrong ``dictionary:``), markers
    of the dictionary whose ids belong to no board (wrong ``first_marker_id``), or the rig only
    partly in view. Tries every predefined dictionary, so only for a failure (one image)."""
    gray = as_gray(np.asarray(gray))
    fallback = NOT_FULLY_VISIBLE
    if not target.detected:
        return fallback
    wanted = sorted({spec.dictionary for spec in target.boards})
    found: dict[str, np.ndarray] = {}
    for name in wanted:
        _, mi, _ = _marker_detector(name).detectMarkers(gray)
        found[name] = np.zeros(0, int) if mi is None else mi.ravel()
    if not any(len(v) for v in found.values()):
        others = []
        for name in _predefined_dictionaries():
            if name in wanted:
                continue
            _, mi, _ = _marker_detector(name).detectMarkers(gray)
            if mi is not None and len(mi):
                others.append((len(mi), name))
        own = " or ".join(wanted)
        if others:
            # nested dictionaries (DICT_5X5_50 ⊂ _100 ⊂ _250 ⊂ _1000) find the same markers: name them all
            n = max(k for k, _ in others)
            best = " / ".join(sorted((name for k, name in others if k == n), key=_natural))
            return (f"no marker of the target's dictionary {own} found, but {n} marker(s) of {best}: "
                    f"is the target's dictionary right?")
        return f"{NO_MARKER_AT_ALL} (of the target's dictionary {own}, or of any other)"
    on_boards = 0
    for spec in target.boards:
        ids = found[spec.dictionary]
        on_boards += int(np.sum((ids >= spec.first_marker_id) & (ids < spec.first_marker_id + spec.n_markers)))
    if on_boards == 0:
        ids = unique(np.concatenate([v for v in found.values() if len(v)]))
        ranges = ", ".join(f"{s.name}: {s.first_marker_id}..{s.first_marker_id + s.n_markers - 1}"
                           for s in target.boards)
        return (f"markers of {' / '.join(wanted)} found (ids {_id_span(ids)}), but none with the ids of the "
                f"target's boards ({ranges}): is first_marker_id right?")
    return fallback


def _natural(name: str) -> tuple:
    """DICT_5X5_50 before DICT_5X5_100: the numbers compared as numbers."""
    import re

    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name))


def _id_span(ids: np.ndarray) -> str:
    ids = [int(i) for i in ids]
    return ", ".join(map(str, ids)) if len(ids) <= 6 else f"{ids[0]}..{ids[-1]}"


def to_gray(image: np.ndarray) -> np.ndarray:
    """8-bit grey of a decoded image (decode_image gives grey, BGR or BGRA, 8 or 16 bit)."""
    img = image
    if img.dtype != np.uint8:  # integer: full range to 0..255; float: 0..1 to 0..255
        scale = 255.0 / np.iinfo(img.dtype).max if img.dtype.kind in "ui" else 255.0
        img = cv2.convertScaleAbs(img, alpha=scale)
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    if img.ndim == 3:
        return np.ascontiguousarray(img[:, :, 0])
    return img
