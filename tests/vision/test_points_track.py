"""Tracking a kind: points target on rendered logs of the textured cube, against the render's
ground truth (issue #8): accuracy over smooth motion, loss and recovery, and one status per cause."""

import cv2
import numpy as np
import pytest

from uvs_cli.sim.render import look_at
from uvs_cli.sim.render_box import camera_centre
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.points import BORDER_PX
from uvs_cli.vision.track import Tracker

from points_scene import make_scene, rot_error_deg


def _run(scene, n, occlude=None, blur=None, poses=None):
    """Track frames 0..n-1 (frame k's noise from seed k) and measure each against frame 0.
    ``occlude``: {frame: point index} drawn over by a flat disc; ``blur``: {frame: point index}
    whose neighbourhood is blurred (σ 6 px)."""
    target = scene.target()
    poses = poses or scene.poses
    tracker, des, out = Tracker(target), None, []
    for k in range(n):
        scene_k = type(scene)(poses, scene.target_path)
        truth = scene_k.truth(k, target.names)
        occ = []
        if occlude and k in occlude:
            u, v = truth[occlude[k]]
            occ = [(u, v, 7.0)]
        img = scene_k.render(k, np.random.default_rng(k), occ)
        if blur and k in blur:
            u, v = np.round(truth[blur[k]]).astype(int)
            img[v - 12:v + 13, u - 12:u + 13] = cv2.GaussianBlur(img, (0, 0), 6)[v - 12:v + 13, u - 12:u + 13]
        c = tracker.update(img, None)
        des = c if des is None else des
        out.append((c, measure(target, c, des), truth))
    return target, out


@pytest.fixture(scope="module")
def smooth(tmp_path_factory):
    scene = make_scene(tmp_path_factory.mktemp("smooth"), 40)
    return scene, _run(scene, 40)


def test_tracking_error_under_half_a_pixel_over_smooth_motion(smooth):
    scene, (target, frames) = smooth
    err = np.array([np.linalg.norm(c.positions(target.n_points) - truth, axis=1) for c, _, truth in frames])
    assert np.all(np.isfinite(err)), "no point may be lost on smooth motion"
    med, p95 = float(np.median(err)), float(np.percentile(err, 95))
    print(f"tracking error over {len(frames)} frames: median {med:.3f} px, p95 {p95:.3f} px")
    assert med < 0.5 and p95 < 1.0
    # the clicks were up to 1 px off; re-centring on the corners takes that out in frame 0
    click = np.linalg.norm(target.points - frames[0][2], axis=1)
    assert np.median(click) > 0.4 and np.median(err[0]) < 0.2


def test_measurement_on_smooth_motion_is_valid_and_near_the_true_rotation(smooth):
    scene, (target, frames) = smooth
    assert [vr.status for _, vr, _ in frames] == ["ok"] * len(frames)
    R0 = scene.poses[0][0]
    errs = [rot_error_deg(vr.rbar, scene.poses[k][0] @ R0.T) for k, (_, vr, _) in enumerate(frames)]
    print(f"rotation error: median {np.median(errs):.3f}°, max {np.max(errs):.3f}°")
    assert np.median(errs) < 1.5 and np.max(errs) < 3.0
    # true rotation grows to ~12°: a broken R̄ would be far off
    assert rot_error_deg(np.eye(3), scene.poses[-1][0] @ R0.T) > 8.0


def test_point_occluded_for_ten_frames_invalid_while_gone_correct_after(tmp_path):
    scene = make_scene(tmp_path, 26)
    target = scene.target()
    o1 = target.o_points[0]
    _, clear = _run(scene, 26)
    _, occl = _run(scene, 26, occlude={k: o1 for k in range(10, 20)})
    status = [vr.status for _, vr, _ in occl]
    assert status[:10] == ["ok"] * 10
    for k in range(10, 20):
        c, vr, _ = occl[k]
        assert not vr.ok and vr.status == "lost_" + c.lost[o1] and c.lost[o1], (k, vr.status)
    assert status[20:] == ["ok"] * 6
    for k in range(20, 26):
        (c0, v0, truth), (c1, v1, _) = clear[k], occl[k]
        assert np.linalg.norm(c1.positions(target.n_points)[o1] - truth[o1]) < 0.5
        np.testing.assert_allclose(c1.positions(target.n_points), c0.positions(target.n_points), atol=0.05)
        np.testing.assert_allclose(v1.rbar, v0.rbar, rtol=1e-3, atol=1e-3)
        assert rot_error_deg(v1.rbar, scene.poses[k][0] @ scene.poses[0][0].T) < 2.0
        np.testing.assert_allclose(v1.alpha, v0.alpha, rtol=1e-3)
        z = scene.depths(k, target.names)[list(target.o_points)]
        z0 = scene.depths(0, target.names)[list(target.o_points)]
        np.testing.assert_allclose(v1.alpha, z0 / z, rtol=0.04)   # R̄ ~1° off at 320×240


def test_forward_backward_failure_has_its_own_status_and_recovers(tmp_path):
    scene = make_scene(tmp_path, 12)
    target = scene.target()
    o2 = target.o_points[1]
    _, frames = _run(scene, 12, blur={8: o2})
    c, vr, _ = frames[8]
    assert c.lost[o2] == "forward_backward" and vr.status == "lost_forward_backward"
    assert [f[1].status for f in frames[:8]] == ["ok"] * 8
    assert [f[1].status for f in frames[9:]] == ["ok"] * 3


def test_point_leaving_the_image_has_its_own_status(tmp_path):
    scene = make_scene(tmp_path, 1)
    R0, t0 = scene.poses[0]
    eye, right = camera_centre(R0, t0), R0[0]
    pan = [look_at(eye + right * 0.012 * k, np.array([0, 0, 0.08]) + right * 0.012 * k) for k in range(30)]
    target, frames = _run(scene, 30, poses=pan)
    o = list(target.o_points)
    seen_out = False
    for c, vr, truth in frames:
        if np.any(truth[o, 0] < BORDER_PX - 0.5):   # an O point is past the border
            seen_out = True
            assert vr.status == "lost_out_of_image", vr.status
        elif np.all(truth[:, 0] > 25):                # well inside: nothing may be lost
            assert vr.status == "ok"
    assert seen_out and frames[0][1].status == "ok"


def test_three_coplanar_directions_are_a_degenerate_family(tmp_path):
    """top rows, top diagonals and top columns lie in one plane: their vanishing points are
    collinear, and with four families that leaves no usable set."""
    scene = make_scene(tmp_path, 6, families=["top_x", "top_diag", "top_y", "front_z"])
    target, frames = _run(scene, 6)
    assert [vr.status for _, vr, _ in frames] == ["degenerate_vanishing_points"] * 6
    assert all(np.isfinite(c.positions(target.n_points)).all() for c, _, _ in frames)
    # the same points with a fourth direction off that plane are fine
    ok = make_scene(tmp_path, 6, families=["top_x", "top_diag", "front_diag", "front_z"], name="ok.yaml")
    assert all(vr.ok for _, vr, _ in _run(ok, 6)[1])


def test_a_point_off_the_plane_is_recovered_by_the_common_motion(tmp_path):
    """A front-face point (not coplanar with O_1..O_4) hidden for 10 frames: the frames stay
    valid (its families keep two lines), and it comes back where the others' motion puts it."""
    scene = make_scene(tmp_path, 26)
    target = scene.target()
    p = list(target.names).index("front_2_2")
    assert p not in target.coplanar
    _, frames = _run(scene, 26, occlude={k: p for k in range(10, 20)})
    assert all(vr.ok for _, vr, _ in frames)
    assert all(c.lost[p] for c, _, _ in frames[10:20])
    for c, _, truth in frames[20:]:
        assert not c.lost[p] and np.linalg.norm(c.positions(target.n_points)[p] - truth[p]) < 0.5
