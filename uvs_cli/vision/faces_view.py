"""A face seen through its homography H (metres -> pixels): its corners, how obliquely it is
seen, its vanishing points, and whether it is seen well enough to track or to take
(vision.faces). Functions of H and the face's spec only: no image, no tracking state."""

from __future__ import annotations

import cv2
import numpy as np

from uvs_cli.geometry.homography import dlt
from uvs_cli.vision.detect import BoardCorners
from uvs_cli.vision.faces_structure import lattice
from uvs_cli.vision.faces_target import FaceSpec

INSIDE_MIN = 0.5            # fraction of a face (and of its template's samples) in the image ...
INSIDE_PICKUP = 0.7         # ... and the fraction needed to take it
MIN_AREA_PX = 900.0         # a face smaller than this (px²) is too small to track ...
PICKUP_AREA_FACTOR = 1.5    # ... and needs this much more to be taken
DROP_FORESHORTENING = 0.25  # about 75.5° from frontal: dropped as oblique ...
PICKUP_FORESHORTENING = 0.35  # ... about 69.5°: taken (picked up, found again)


def normalized(H: np.ndarray, spec: FaceSpec) -> np.ndarray:
    """H scaled so that the face's centre has a positive third coordinate and ‖[h1 h2]‖ = 1
    (the convention of features.board_homographies, which the estimators read)."""
    c = spec.corners_m.mean(axis=0)
    H = np.asarray(H, float)
    if H[2] @ np.array([c[0], c[1], 1.0]) < 0:
        H = -H
    return H / np.linalg.norm(H[:, :2])


def corners_of(H: np.ndarray, spec: FaceSpec) -> np.ndarray:
    q = np.column_stack([spec.corners_m, np.ones(4)]) @ np.asarray(H, float).T
    return q[:, :2] / q[:, 2:3]


def given_homography(spec: FaceSpec) -> np.ndarray:
    """The face's homography in the frame it was given in: exact through its four corners."""
    return normalized(dlt(np.column_stack([spec.corners_m, np.ones(4)]),
                          np.column_stack([spec.corners_px, np.ones(4)])), spec)


def foreshortening(H: np.ndarray, spec: FaceSpec) -> float:
    """σ_min / σ_max of the metre-to-pixel Jacobian of H at the face's centre (1 frontal, 0
    edge-on; cos of the viewing angle when pixels are square)."""
    c = spec.corners_m.mean(axis=0)
    q = np.asarray(H, float) @ np.array([c[0], c[1], 1.0])
    if not q[2] > 0:
        return 0.0
    J = (H[:2, :2] - np.outer(q[:2] / q[2], H[2, :2])) / q[2]
    s = np.linalg.svd(J, compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0 else 0.0


def face_vanishing_point(spec: FaceSpec, H: np.ndarray, axis: str) -> np.ndarray:
    """Vanishing point of in-plane direction ``axis`` of a face: H (d, 0) (SPEC §4; sign kept,
    not unit: v = λ A R d with λ > 0 for H normalised as ``normalized``)."""
    return np.asarray(H, float)[:, :2] @ spec.axis_direction(axis)


def face_board_corners(spec: FaceSpec, H: np.ndarray) -> BoardCorners:
    """The face as a board for the board estimators: its GRID x GRID lattice through H."""
    return lattice(spec, H)


def visibility(H: np.ndarray, spec: FaceSpec, size: tuple[int, int], threshold: float) -> str:
    """"" when the face is seen well enough through H, else the reason. ``threshold``: the
    foreshortening needed, DROP_ or PICKUP_FORESHORTENING; with the pick-up one the face must
    also be more inside the image and larger than it must stay (hysteresis on every test)."""
    pickup = threshold >= PICKUP_FORESHORTENING
    c = corners_of(H, spec)
    if not np.all(np.isfinite(c)):
        return "out_of_image"
    if foreshortening(H, spec) < threshold:
        return "oblique"
    area = abs(cv2.contourArea(c.astype(np.float32)))
    if area < MIN_AREA_PX * (PICKUP_AREA_FACTOR if pickup else 1.0):
        return "too_small"
    w, h = size
    clipped, _ = cv2.intersectConvexConvex(c.astype(np.float32),
                                           np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32))
    if clipped < (INSIDE_PICKUP if pickup else INSIDE_MIN) * area:
        return "out_of_image"
    return ""


def quad_area(c: np.ndarray) -> float:
    """px² of a quadrilateral (4,2)."""
    return abs(float(cv2.contourArea(np.asarray(c, np.float32))))


def centre_offset(H: np.ndarray, G: np.ndarray, spec: FaceSpec) -> float:
    """px between where H and G put the face's centre."""
    c = spec.corners_m.mean(axis=0)
    a, b = H @ np.array([c[0], c[1], 1.0]), G @ np.array([c[0], c[1], 1.0])
    return float(np.linalg.norm(a[:2] / a[2] - b[:2] / b[2]))


def near_corners(H: np.ndarray, G: np.ndarray, spec: FaceSpec, most_px: float) -> bool:
    """Whether H and G put every corner of the face within ``most_px`` of each other."""
    return bool(np.max(np.linalg.norm(corners_of(H, spec) - corners_of(G, spec), axis=1)) <= most_px)
