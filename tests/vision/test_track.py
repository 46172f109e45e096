"""Lucas–Kanade tracking through occlusions: flags, accuracy, expiry and the homography check."""

import cv2
import numpy as np

from uvs_cli.sim.render import look_at, project_corners, render_rig
from uvs_cli.vision.detect import BoardCorners, FrameCorners, detect_corners
from uvs_cli.vision.track import Tracker

from conftest import A_SKEW

SIZE = (640, 480)


def _sequence(target, rig, n, hide_from, hide_corner=12, board=1, seed=0):
    """Frames of a slow camera move; from frame ``hide_from`` a grey patch hides part of a board."""
    rng = np.random.default_rng(seed)
    eyes = np.linspace([0.75, 0.18, 0.55], [0.70, 0.12, 0.57], n)
    for k, e in enumerate(eyes):
        R, t = look_at(e, [0.05, 0.03, 0.10])
        img = render_rig(target, rig, A_SKEW, R, t, SIZE, 1.0, rng)
        gt = project_corners(target, rig, A_SKEW, R, t)
        if k >= hide_from:
            u, v = gt[board][hide_corner].astype(int)
            cv2.rectangle(img, (u - 25, v - 25), (u + 25, v + 25), 128, -1)
        yield img, gt


def test_tracking_fills_hidden_corners_then_expires(target, rig):
    tracker = Tracker(target, max_track_frames=4)
    history = []
    for img, gt in _sequence(target, rig, 9, hide_from=2):
        det = detect_corners(target, img)
        out = tracker.update(img, det)
        b, d = out.boards[1], det.boards[1]
        assert set(d.ids) <= set(b.ids)
        assert not b.tracked[np.isin(b.ids, d.ids)].any()       # detections are never "tracked"
        err = np.linalg.norm(b.xy - gt[1][b.ids], axis=1)
        assert np.all(err < 0.6)
        history.append((len(d), len(b), int(b.tracked.sum())))
    n_det_hidden = history[2][0]
    assert n_det_hidden < 25                          # the patch really hides corners
    assert history[2][1] > n_det_hidden               # ... and tracking brings some back
    assert all(h[2] > 0 for h in history[2:6])        # carried for max_track_frames frames
    assert history[6][2] == 0 and history[6][1] == history[6][0]   # then dropped


def test_tracked_outlier_is_dropped_by_homography_check(target, rig):
    frames = list(_sequence(target, rig, 2, hide_from=1, hide_corner=12))
    tracker = Tracker(target)
    det0 = detect_corners(target, frames[0][0])
    b = det0.boards[1]
    xy = b.xy.copy()
    hidden = np.linalg.norm(frames[1][1][1][b.ids] - frames[1][1][1][12], axis=1) < 20
    victim = np.flatnonzero(hidden)[0]
    xy[victim] += [6.0, -5.0]                         # a wrong corner position remembered
    corrupted = FrameCorners((det0.boards[0], BoardCorners(b.ids, xy, b.tracked)), det0.size)
    tracker.update(frames[0][0], corrupted)
    det1 = detect_corners(target, frames[1][0])
    out = tracker.update(frames[1][0], det1)
    assert b.ids[victim] not in set(det1.boards[1].ids)
    assert b.ids[victim] not in set(out.boards[1].ids)   # LK followed the wrong spot: rejected
    assert out.boards[1].tracked.any()                   # the honest neighbours survive


def test_detection_reanchors_after_reset_of_view(target, rig):
    tracker = Tracker(target)
    for img, gt in _sequence(target, rig, 3, hide_from=99):
        out = tracker.update(img, detect_corners(target, img))
        assert not any(b.tracked.any() for b in out.boards)
    # an empty frame (no detection, unrelated image): carried corners must fail the checks
    blank = np.full((SIZE[1], SIZE[0]), 128, np.uint8)
    out = tracker.update(blank, detect_corners(target, blank))
    assert out.n_corners == 0
