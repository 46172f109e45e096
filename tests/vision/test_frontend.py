"""Track, then verify (vision.frontend): carried corners are as good as detected ones, and a frame
where tracking and detection would disagree is detected again."""

import cv2
import numpy as np
import pytest

from uvs_cli.sim.render import look_at, project_corners, render_rig
from uvs_cli.vision.detect import detect_corners
from uvs_cli.vision.frontend import KEYFRAME_EVERY, TrackingFrontend, segment_corners
from uvs_cli.vision.track import Tracker

from conftest import A_SKEW

SIZE = (640, 480)


def _frames(target, rig, n, seed=0, end=(0.70, 0.12, 0.57)):
    rng = np.random.default_rng(seed)
    for e in np.linspace([0.75, 0.18, 0.55], end, n):
        R, t = look_at(e, [0.05, 0.03, 0.10])
        yield render_rig(target, rig, A_SKEW, R, t, SIZE, 1.0, rng), project_corners(target, rig, A_SKEW, R, t)


def _shifted(img, dx, dy):
    M = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), borderMode=cv2.BORDER_REPLICATE)


def _same_corners(a, b, atol=0.0):
    """Same ids; same positions (within ``atol``: detection in a region of interest refines in
    float32 on a crop, ~1e-5 px from the whole-frame result)."""
    for ba, bb in zip(a.boards, b.boards):
        assert np.array_equal(ba.ids, bb.ids)
        assert np.allclose(ba.xy, bb.xy, rtol=0, atol=atol)


def test_tracked_corners_are_as_accurate_as_detected(target, rig):
    """Against the rendered ground truth: carried + cornerSubPix within 0.05 px RMS of what
    detection in every frame gives, and no corner lost or invented."""
    fe = TrackingFrontend(target)
    err_t, err_d = [], []
    for img, gt in _frames(target, rig, 8):
        out, det = fe.update(img), detect_corners(target, img)
        for b, d, g in zip(out.boards, det.boards, gt):
            assert np.array_equal(b.ids, d.ids)
            err_t.append(np.linalg.norm(b.xy - g[b.ids], axis=1))
            err_d.append(np.linalg.norm(d.xy - g[d.ids], axis=1))
    assert fe.counts.detected == 1 and fe.counts.tracked == 7 and fe.counts.redetected == 0
    rms = lambda e: float(np.sqrt(np.mean(np.concatenate(e) ** 2)))  # noqa: E731
    assert rms(err_t) < rms(err_d) + 0.05
    assert rms(err_d) < 0.3


@pytest.mark.parametrize("shift", [(90.0, 40.0), (-150.0, 0.0)])
def test_board_moved_beyond_lk_reach_is_redetected(target, rig, shift):
    """The whole view jumps between two frames by more than LK can follow: the checks fail and
    the frame's corners are exactly those detection finds there."""
    img = next(_frames(target, rig, 1))[0]
    moved = _shifted(img, *shift)
    fe = TrackingFrontend(target)
    fe.update(img)
    out = fe.update(moved)
    assert fe.counts.redetected == 1 and fe.counts.tracked == 0
    _same_corners(out, Tracker(target).update(moved, detect_corners(target, moved)), 1e-3)


def test_shift_by_one_square_is_not_taken_for_no_motion(target, rig):
    """A ChArUco grid shifted by exactly one square looks locally the same: corners carried
    onto their neighbours would fit a homography perfectly. It is detected again, with the
    right ids (LK's own checks or the motion bound refuse it)."""
    img = next(_frames(target, rig, 1))[0]
    det = detect_corners(target, img)
    b = det.boards[0]
    row = b.ids // (target.boards[0].squares[0] - 1)
    sel = b.xy[row == row[0]]
    step = sel[1] - sel[0]                           # one square along a row, in pixels
    moved = _shifted(img, *step)
    fe = TrackingFrontend(target)
    fe.update(img)
    out = fe.update(moved)
    assert fe.counts.tracked == 0 and fe.counts.redetected == 1
    _same_corners(out, Tracker(target).update(moved, detect_corners(target, moved)), 1e-3)


def test_tracking_off_is_detection_with_fill_in(target, rig):
    frames = [f for f, _ in _frames(target, rig, 4)]
    got, counts = segment_corners(target, frames, track=False)
    tr = Tracker(target)
    for g, f in zip(got, frames):
        _same_corners(g, tr.update(f, detect_corners(target, f)))
    assert counts.detected == 4 and counts.tracked == 0


def test_segments_are_independent(target, rig):
    """A segment's corners depend on its own frames only: the same from any starting state."""
    frames = [f for f, _ in _frames(target, rig, 6)]
    a, _ = segment_corners(target, frames[3:])
    fe = TrackingFrontend(target)
    b = [fe.update(f) for f in frames[3:]]
    for x, y in zip(a, b):
        _same_corners(x, y)
    assert KEYFRAME_EVERY >= 2


def test_boards_refined_together_as_each_alone(target, rig):
    """refine_corners_many (a frame's boards at once, as tracking refines them) gives each
    board's corners exactly what refine_corners gives it alone, started off by up to 0.4 px;
    a board with no corner stays empty."""
    from uvs_cli.vision.subpix import refine_corners, refine_corners_many

    img, _ = next(_frames(target, rig, 1))
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    det = detect_corners(target, gray)
    rng = np.random.default_rng(5)
    specs = list(target.boards) + [target.boards[0]]
    ids = [b.ids for b in det.boards] + [np.zeros(0, int)]
    starts = [b.xy + rng.uniform(-0.4, 0.4, b.xy.shape) for b in det.boards] + [np.zeros((0, 2))]
    together = refine_corners_many(gray, specs, ids, starts)
    for s, i, p, got in zip(specs, ids, starts, together):
        np.testing.assert_array_equal(got, refine_corners(gray, s, i, p) if len(i) else np.zeros((0, 2)))
    assert all(len(b) for b in det.boards)
