"""The real-image bench's helpers (bench/real_dots.py, bench/real_replay.py) on synthetic
images and rows: no data set needed. The one check on the ViSP images skips when
VISP_INPUT_IMAGE_PATH does not name them."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import real_dots  # noqa: E402
import real_replay  # noqa: E402


def _disks(centres: np.ndarray, radius: float, shape=(288, 384)) -> np.ndarray:
    """White anti-aliased disks on black (drawn at 1/16 px resolution)."""
    img = np.full(shape, 30, np.uint8)
    for c in centres:
        cv2.circle(img, tuple(int(round(v * 16)) for v in c), int(round(radius * 16)), 230, -1,
                   lineType=cv2.LINE_AA, shift=4)
    return img


def _plane_points(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(xy.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)


GRID = np.array([[i, j] for j in range(4) for i in range(4) if i in (0, 3) or j in (0, 3)], float)


def _homography(k: int) -> np.ndarray:
    """A plane seen from a camera moving along a path: grid units → pixels."""
    a = 0.05 * k
    R = cv2.Rodrigues(np.array([0.2 * np.sin(a), 0.3 * a, 0.1 * a]))[0]
    A = np.array([[400.0, 0, 192], [0, 400, 144], [0, 0, 1]])
    t = np.array([-0.06 + 0.004 * k, -0.05, 0.6])
    H = A @ np.column_stack([R[:, 0] * 0.04, R[:, 1] * 0.04, t])
    return H / H[2, 2]


def test_track_dots_follows_moving_disks_to_subpixel():
    frames, truth = [], []
    for k in range(12):
        c = _plane_points(_homography(k), GRID)
        frames.append(_disks(c, 4.0))
        truth.append(c)
    truth = np.array(truth)
    clicks = truth[0] + np.array([1.5, -1.0])          # clicks off by a couple of pixels
    got = real_dots.track_dots(frames, clicks)
    assert np.isfinite(got).all()
    # disk centroids of a drawn disk sit on its centre (the projection of a small circle's
    # centre moves by far less than 0.1 px here)
    assert np.max(np.linalg.norm(got - truth, axis=2)) < 0.1


def test_track_dots_marks_a_vanished_dot_lost_and_keeps_it_lost():
    c = np.array([[100.0, 100.0], [200.0, 120.0]])
    frames = [_disks(c, 4.0), _disks(c[:1], 4.0), _disks(c, 4.0)]
    got = real_dots.track_dots(frames, c)
    assert np.isfinite(got[:, 0]).all()
    assert np.isfinite(got[0, 1]).all() and np.isnan(got[1:, 1]).all()


def test_homography_rms_zero_on_a_plane_and_not_off_it():
    src = _plane_points(_homography(0), GRID)
    dst = _plane_points(_homography(7), GRID)
    assert real_dots.homography_rms(src, dst) < 1e-4          # findHomography: DLT + LM, float tolerance
    bent = dst.copy()
    bent[3] += (2.0, 0.0)                              # one dot off the plane's image
    assert real_dots.homography_rms(src, bent) > 0.3
    src[:8] = np.nan                                   # four points only: not a check
    assert np.isnan(real_dots.homography_rms(src, dst))


def test_centre_prediction_exact_for_a_plane():
    sq = np.array([[0, 0], [3, 0], [3, 3], [0, 3]], float)
    ctr = np.array([1.5, 1.5])
    H0, Hk = _homography(0), _homography(9)
    p0, pk = _plane_points(H0, sq), _plane_points(Hk, sq)
    c0, ck = _plane_points(H0, ctr)[0], _plane_points(Hk, ctr)[0]
    assert real_dots.centre_prediction_px(p0, pk, c0, ck) < 1e-4     # float32 corners in OpenCV
    assert abs(real_dots.centre_prediction_px(p0, pk, c0, ck + (0.0, 1.0)) - 1.0) < 1e-4


def test_desired_spec_names_the_frame_the_replay_picks():
    assert real_replay.desired_spec(0, 30) == "first"
    assert real_replay.desired_spec(29, 30) == "last"
    s = real_replay.desired_spec(15, 30)
    # uvs picks the first frame at or after the time, compared in whole nanoseconds
    elapsed = [real_replay.stamp_ns(k) - real_replay.T0_NS for k in range(30)]
    assert next(k for k, e in enumerate(elapsed) if e >= round(s * 1e9)) == 15


def test_summary_counts_worse_than_the_true_rotation_and_camera_use():
    rows = [(0, 1, 2.0, 1.0, "ok", {"camera_used": "1"}),
            (0, 2, 2.0, 3.0, "ok", {"camera_used": "0", "camera_no_metric_plane": "1"}),
            (0, 3, 5.0, None, "lost_out_of_image", {})]
    s = real_replay.summary(rows)
    assert (s["n"], s["accepted"], s["worse"]) == (3, 2, 1)
    assert s["camera"] == {"camera_used": 1, "camera_no_metric_plane": 1, "camera_undetermined": 0}
    assert s["statuses"] == {"ok": 2, "lost_out_of_image": 1}


def test_same_as_tells_identical_from_different():
    a = {"rbar": [np.eye(3).ravel(), None]}
    assert real_replay.same_as(a, {"rbar": [np.eye(3).ravel(), None]}) == "identical"
    assert "differs" in real_replay.same_as(a, {"rbar": [None, None]})
    assert "ΔR̄" in real_replay.same_as(a, {"rbar": [np.eye(3).ravel() + 1e-9, None]})


def _visp() -> Path | None:
    p = os.environ.get("VISP_INPUT_IMAGE_PATH")
    return Path(p) if p and (Path(p) / "cube").is_dir() else None


@pytest.mark.skipif(_visp() is None, reason="VISP_INPUT_IMAGE_PATH does not hold ViSP's cube/")
def test_cube_clicks_land_on_twelve_dots_of_one_plane():
    frames = real_dots.read_frames(_visp() / "cube")[:5]
    dots = real_dots.track_dots(frames, np.array(list(real_dots.CUBE_CLICKS.values()), float))
    assert np.isfinite(dots).all()
    assert real_dots.homography_rms(dots[0], dots[-1]) < 0.5
