"""Real images: the points tracker on ViSP's castel sequence (30 real 640x480 frames of a model
castle; GPL-2 data read from where it lies, never copied; skipped when it is absent).

Corners of the tower's front face (a plane: the CAD model's tower_front) and left face are
given in frame 0 and tracked; the front face is declared coplanar. Truth used: each face is a
plane, so the tracked corners of the left face (not declared coplanar) must keep fitting one
homography from frame 0; the front face's must too, to well within the tracker's own 2 px
check."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from uvs_cli.vision.points import PointTracker
from uvs_cli.vision.points_corners import snap_to_corners
from uvs_cli.vision.target import PointsTarget

CASTEL = Path("/work/data/visp-images/mbt-depth/castel")
pytestmark = pytest.mark.skipif(not (CASTEL / "castel" / "image_0029.png").exists(),
                                reason="ViSP castel images not present")

# tower corners of chateau_parts/chateau_tower.cao (metres, object frame)
TOWER = np.array([[-0.03944, 0.17876, 0.03900], [-0.03944, 0.08076, 0.03900], [0.040560, 0.08076, 0.03900],
                  [0.040560, 0.17876, 0.03900], [-0.04000, 0.08076, -0.04300], [-0.04300, 0.17876, -0.04300]])
FRONT, LEFT = [0, 1, 2, 3], [1, 0, 5, 4]


def _intrinsics() -> np.ndarray:
    import xml.etree.ElementTree as ET

    cam = ET.parse(CASTEL / "chateau.xml").getroot().find("camera")
    f = {k: float(cam.find(k).text) for k in ("px", "py", "u0", "v0")}
    return np.array([[f["px"], 0, f["u0"]], [0, f["py"], f["v0"]], [0, 0, 1.0]])


def _face_corners(gray: np.ndarray, poly: np.ndarray, n: int) -> np.ndarray:
    """Strong corners inside the face (its outline shrunk to 80 %), kept as the tracker takes
    given points."""
    c = poly.mean(axis=0)
    mask = np.zeros(gray.shape, np.uint8)
    cv2.fillPoly(mask, [(c + (poly - c) * 0.8).astype(np.int32)], 255)
    pts = cv2.goodFeaturesToTrack(gray, n, 0.02, 12, mask=mask, blockSize=7).reshape(-1, 2).astype(float)
    xy, why = snap_to_corners(gray, pts)
    return xy[[not w for w in why]]


@pytest.fixture(scope="module")
def castel():
    grays = [cv2.imread(str(CASTEL / "castel" / f"image_{k:04d}.png"), cv2.IMREAD_GRAYSCALE) for k in range(30)]
    pose = np.loadtxt(CASTEL / "chateau.0.pos")
    uv = cv2.projectPoints(TOWER, pose[3:], pose[:3], _intrinsics(), None)[0].reshape(-1, 2)
    front, left = _face_corners(grays[0], uv[FRONT], 20), _face_corners(grays[0], uv[LEFT], 14)
    names = [f"front{i}" for i in range(len(front))] + [f"left{i}" for i in range(len(left))]
    xy = np.vstack([front, left])
    target = PointsTarget("castel", tuple(names), tuple(map(tuple, xy)), "first", tuple(range(len(front))), (), "")
    tracker = PointTracker(target)
    pos = np.array([tracker.update(g).positions(len(names)) for g in grays])
    return pos, np.arange(len(front)), np.arange(len(front), len(names))


def _plane_rms(pos: np.ndarray, sel: np.ndarray) -> list[float]:
    out = []
    for k in range(1, len(pos)):
        ok = np.isfinite(pos[k, sel]).all(axis=1)
        if ok.sum() < 6:
            out.append(np.nan)
            continue
        H, _ = cv2.findHomography(pos[0, sel][ok], pos[k, sel][ok], 0)
        q = cv2.perspectiveTransform(pos[0, sel][ok].reshape(-1, 1, 2), H).reshape(-1, 2)
        out.append(float(np.sqrt(np.mean(np.sum((q - pos[k, sel][ok]) ** 2, axis=1)))))
    return out


def test_castel_front_face_stays_on_one_plane_without_losing_points(castel):
    pos, front, _ = castel
    assert len(front) >= 10
    kept = np.isfinite(pos[:, front]).all(axis=2).mean(axis=1)
    rms = _plane_rms(pos, front)
    print(f"front face: {len(front)} corners, kept {kept.min():.0%} at worst; homography RMS "
          f"median {np.nanmedian(rms):.2f} px, max {np.nanmax(rms):.2f} px")
    assert kept.min() >= 0.8
    # frame to frame only, these corners drift off the plane by 2.3 px RMS (5.2 px max)
    assert np.nanmax(rms) < 1.0


def test_castel_left_face_corners_that_are_kept_stay_on_their_plane(castel):
    """The left face is not declared coplanar: only the structure's parallax check holds it."""
    pos, _, left = castel
    rms = [r for r in _plane_rms(pos, left) if np.isfinite(r)]
    kept = np.isfinite(pos[:, left]).all(axis=2).mean()
    print(f"left face: {len(left)} corners, {kept:.0%} of point-frames kept; homography RMS median "
          f"{np.median(rms):.2f} px, max {np.max(rms):.2f} px")
    assert kept >= 0.6 and np.max(rms) < 2.0
