"""Renderer ground truth: rendered ChArUco corners sit where A [r1 r2 t] puts them."""

from pathlib import Path

import cv2
import numpy as np

from uvs_cli.sim.render import (BoardPlacement, board_pose_cam, corner_depths, look_at,
                                project_corners, reference_placements, render_rig)
from uvs_cli.vision.detect import detect_corners
from uvs_cli.vision.target import load_target

TARGET = Path(__file__).resolve().parents[2] / "fixtures" / "targets" / "two_face_charuco.yaml"
A = np.array([[800.0, 6.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])


def test_look_at_axes_follow_spec():
    R, t = look_at([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(R[2], [-1, 0, 0], atol=1e-12)      # z toward the target
    np.testing.assert_allclose(R[0], [0, 1, 0], atol=1e-12)       # x = unit(z × up)
    np.testing.assert_allclose(R[1], [0, 0, -1], atol=1e-12)      # y = z × x: image down = world down
    np.testing.assert_allclose(R @ [1.0, 0, 0] + t, 0, atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_board_frame_printed_side_and_origin():
    """SPEC §5: printed side faces away from x_axis × y_axis; origin at the board's top-left."""
    target = load_target(TARGET)
    spec = target.boards[0]
    pl = BoardPlacement((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, -1.0, 0.0))  # z_board = -z_world
    R_cw, t_cw = look_at([0.0, -0.3, 0.8], [0.0, 0.0, 0.0])  # camera above, looking down
    R, t = board_pose_cam(spec, pl, R_cw, t_cw)
    assert R[:, 2] @ t > 0          # camera on the printed side
    img = render_rig(target, {"A": pl}, A, R_cw, t_cw, (320, 240))
    assert img.dtype == np.uint8 and img.shape == (240, 320)
    assert (img < 60).mean() > 0.02  # black squares are visible, not the plain backing
    flipped = BoardPlacement((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))  # printed side down
    back = render_rig(target, {"A": flipped}, A, R_cw, t_cw, (320, 240))
    assert (back < 60).mean() == 0 and (back == 170).mean() > 0.02


def test_rendered_corners_match_ground_truth():
    target = load_target(TARGET)
    rig = reference_placements()
    R, t = look_at([0.75, 0.18, 0.55], [0.05, 0.03, 0.10])
    img = render_rig(target, rig, A, R, t, (640, 480))
    gt = project_corners(target, rig, A, R, t)
    found = detect_corners(target, img)
    for i in range(2):
        b = found.boards[i]
        assert len(b) == target.boards[i].n_corners
        err = b.xy - gt[i][b.ids]
        dist = np.linalg.norm(err, axis=1)
        assert np.median(dist) < 0.06 and dist.max() < 0.4
        assert np.linalg.norm(err.mean(axis=0)) < 0.03   # no systematic offset (pixel-centre convention)


def test_noise_is_seeded_and_has_requested_sigma():
    target = load_target(TARGET)
    rig = reference_placements()
    R, t = look_at([0.75, 0.18, 0.55], [0.05, 0.03, 0.10])
    clean = render_rig(target, rig, A, R, t, (320, 240))
    a = render_rig(target, rig, A, R, t, (320, 240), 2.0, np.random.default_rng(5))
    b = render_rig(target, rig, A, R, t, (320, 240), 2.0, np.random.default_rng(5))
    assert np.array_equal(a, b)
    grey = clean == 128
    d = a[grey].astype(float) - 128
    assert abs(d.std() - 2.0) < 0.1 and abs(d.mean()) < 0.05


def test_painters_order_near_board_hides_far_one():
    target = load_target(TARGET)
    # B straight in front of A, both facing the camera on the +x axis; B nearer
    rig = {"A": BoardPlacement((0.0, 0.0, 0.0), (0, 1, 0), (0, 0, -1)),
           "B": BoardPlacement((0.2, 0.0, 0.0), (0, 1, 0), (0, 0, -1))}
    R, t = look_at([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    img = render_rig(target, rig, A, R, t, (640, 480))
    for i, name in enumerate("AB"):
        _, ci, _, mi = cv2.aruco.CharucoDetector(target.cv_board(i)).detectBoard(img)
        found = 0 if ci is None else len(ci)
        assert (found > 0) == (name == "B")
    z = corner_depths(target, rig, 1, R, t)
    np.testing.assert_allclose(z, 0.8, atol=1e-12)
