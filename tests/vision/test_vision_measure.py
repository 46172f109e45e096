"""Corners, vanishing points, R̄ and α on synthetic renders (A with skew) against ground truth."""

import numpy as np
import pytest

from uvs_cli.sim.render import (BoardPlacement, board_pose_cam, corner_depths, project_corners,
                                render_rig)
from uvs_cli.vision.detect import BoardCorners, FrameCorners, detect_corners
from uvs_cli.vision.estimators import ESTIMATORS, measure

from conftest import A_SKEW

SIZE = (640, 480)


def _angle_deg(R_a, R_b):
    """Angle between R_a (projected onto SO(3)) and the rotation R_b, from the chord
    ‖R - R_b‖_F = 2√2 sin(θ/2): accurate to rounding at θ → 0, where arccos((tr - 1)/2) cannot
    resolve angles below ~1e-6° (1 - cos θ is then below the double-precision spacing)."""
    U, _, Vt = np.linalg.svd(R_a)
    chord = np.linalg.norm(U @ Vt - R_b) / (2 * np.sqrt(2))
    return float(np.degrees(2 * np.arcsin(min(chord, 1.0))))


def _truth_frame(target, rig, pose):
    gt = project_corners(target, rig, A_SKEW, *pose)
    return FrameCorners(tuple(BoardCorners(np.arange(len(u)), u, np.zeros(len(u), bool)) for u in gt), SIZE)


@pytest.fixture(scope="module")
def frames(target, rig, poses):
    rng = np.random.default_rng(3)
    imgs = [render_rig(target, rig, A_SKEW, *p, SIZE, 1.0, rng) for p in poses]
    return [detect_corners(target, im) for im in imgs]


def test_detected_corners_match_ground_truth(target, rig, poses, frames):
    for pose, f in zip(poses, frames):
        gt = project_corners(target, rig, A_SKEW, *pose)
        for i, b in enumerate(f.boards):
            assert len(b) >= 20 and not b.tracked.any()
            assert np.all(np.diff(b.ids) > 0)
            d = np.linalg.norm(b.xy - gt[i][b.ids], axis=1)
            assert np.median(d) < 0.08 and d.max() < 0.5


def test_vanishing_points_match_ground_truth(target, rig, poses, frames):
    """Angle between the rays A⁻¹v of measured and true vanishing points, sign included."""
    Ainv = np.linalg.inv(A_SKEW)
    for estimator, tol in (("paper", 0.6), ("best", 0.6)):
        for pose, f in zip(poses, frames):
            res = measure(target, f, f, estimator)
            assert res.status == "ok"
            assert res.vanishing_points.shape == (len(target.families), 3)
            np.testing.assert_allclose(np.linalg.norm(res.vanishing_points, axis=1), 1, atol=1e-12)
            for fam, vp in zip(target.families, res.vanishing_points):
                spec = target.boards[fam.board_index]
                R, _ = board_pose_cam(spec, rig[spec.name], *pose)
                d_true = R[:, :2] @ spec.axis_direction(fam.axis)
                ray = Ainv @ vp
                cosang = ray @ d_true / np.linalg.norm(ray) / np.linalg.norm(d_true)
                assert np.degrees(np.arccos(min(cosang, 1.0))) < tol, (estimator, fam)


def test_rbar_exact_on_true_corners(target, rig, poses):
    cur, des = (_truth_frame(target, rig, p) for p in poses)
    (Rc, _), (Rd, _) = poses
    rbar_true = A_SKEW @ Rc @ Rd.T @ np.linalg.inv(A_SKEW)
    for est in ESTIMATORS:
        res = measure(target, cur, des, est)
        assert res.status == "ok", est
        np.testing.assert_allclose(res.rbar, rbar_true, rtol=0, atol=1e-8 * np.abs(rbar_true).max())
        assert np.linalg.det(res.rbar) == pytest.approx(1.0, abs=1e-12)


def test_rbar_and_alpha_on_renders(target, rig, poses, frames):
    """On (lightly noisy) renders R̄ ≈ A R A⁻¹, det R̄ = 1 and α ≈ z*/z of O_1..O_4."""
    (Rc, tc), (Rd, td) = poses
    R = Rc @ Rd.T
    ids = list(target.coplanar.corner_ids)
    alpha_true = corner_depths(target, rig, 0, Rd, td)[ids] / corner_depths(target, rig, 0, Rc, tc)[ids]
    for est, tol_deg in (("paper", 0.8), ("naive", 0.8), ("homography", 0.6), ("refined", 0.4),
                         ("best", 0.2)):
        res = measure(target, frames[0], frames[1], est)
        assert res.status == "ok"
        assert np.linalg.det(res.rbar) == pytest.approx(1.0, abs=1e-9)
        err = _angle_deg(np.linalg.inv(A_SKEW) @ res.rbar @ A_SKEW, R)
        assert err < tol_deg, (est, err)
        assert np.all(np.abs(res.alpha / alpha_true - 1) < 0.01), est   # measured: <= 0.35 %
        gt = project_corners(target, rig, A_SKEW, Rc, tc)[0][ids]
        assert np.abs(res.points - gt).max() < 0.5


def test_best_relative_rbar_on_clean_renders(target, rig, poses):
    imgs = [render_rig(target, rig, A_SKEW, *p, (800, 600)) for p in poses]
    cur, des = (detect_corners(target, im) for im in imgs)
    (Rc, _), (Rd, _) = poses
    rbar_true = A_SKEW @ Rc @ Rd.T @ np.linalg.inv(A_SKEW)
    res = measure(target, cur, des, "best")
    # entries of R̄ differ by orders of magnitude: compare in conditioned pixel units
    S = np.diag([1 / 400, 1 / 400, 1.0])
    # (exact to 1e-8 on true corners above; here the ~0.04 px detector error is what remains)
    assert np.abs(S @ (res.rbar - rbar_true) @ np.linalg.inv(S)).max() < 0.02
    assert _angle_deg(np.linalg.inv(A_SKEW) @ res.rbar @ A_SKEW, Rc @ Rd.T) < 0.3


def _turned_rig(rig, degrees):
    a = np.radians(degrees)  # board A in the ground plane; crease with B along world y
    turned = dict(rig)
    turned["A"] = BoardPlacement((0.16, 0, 0), (np.sin(a), np.cos(a), 0), (np.cos(a), -np.sin(a), 0))
    return turned


@pytest.mark.parametrize("estimator", ["paper", "best"])
def test_grid_axis_along_crease_is_degenerate(target, rig, poses, estimator):
    aligned = _turned_rig(rig, 0.0)     # board A's x axis runs along the crease (world y)
    rng = np.random.default_rng(1)
    cur, des = (detect_corners(target, render_rig(target, aligned, A_SKEW, *p, SIZE, 1.0, rng)) for p in poses)
    res = measure(target, cur, des, estimator)
    assert res.status == "degenerate_vanishing_points"
    assert res.rbar is None and res.alpha is None
    assert res.quality["vp_conditioning"] < 0.01
    ok = _turned_rig(rig, 30.0)
    cur, des = (detect_corners(target, render_rig(target, ok, A_SKEW, *p, SIZE, 1.0, rng)) for p in poses)
    assert measure(target, cur, des, estimator).status == "ok"


def test_missing_features_give_status_not_exception(target, frames):
    empty = FrameCorners(tuple(BoardCorners.empty() for _ in target.boards))
    for est in ESTIMATORS:
        assert measure(target, empty, frames[1], est).status == "no_target"
        assert measure(target, frames[0], empty, est).status == "no_target"
    # board B gone: the families of B lack corners
    only_a = FrameCorners((frames[0].boards[0], BoardCorners.empty()))
    assert measure(target, only_a, frames[1], "paper").status == "no_target"
    assert measure(target, only_a, frames[1], "best").status == "no_target"


def test_best_rbar_is_similar_to_a_rotation(target, frames):
    """Every A R A⁻¹ has det 1 and the characteristic polynomial of a rotation, so its principal
    2×2 minors sum to its trace; best imposes this, the linear combination does not."""
    def defect(M):
        c2 = sum(np.linalg.det(M[np.ix_(i, i)]) for i in ([0, 1], [0, 2], [1, 2]))
        return c2 - np.trace(M)
    best = measure(target, frames[0], frames[1], "best").rbar
    comb = measure(target, frames[0], frames[1], "combined").rbar
    assert abs(defect(best)) < 1e-4 < abs(defect(comb))
    assert -1 <= np.trace(best) <= 3
    ev = np.linalg.eigvals(best)
    np.testing.assert_allclose(np.abs(ev), 1.0, atol=1e-3)     # eigenvalues 1, e^{±iθ}


def test_rigid_falls_back_when_a_board_moved_on_the_rig(target, rig, poses):
    """rigid assumes one rigid body; if board B slid between the images, the fit says so and
    the linear estimate is kept instead of a wrong rigid one."""
    moved = dict(rig)
    c = np.array(rig["B"].center)
    moved["B"] = BoardPlacement(tuple(c + [0.0, 0.05, 0.03]), rig["B"].x_axis, rig["B"].y_axis)
    cur = _truth_frame(target, moved, poses[0])
    des = _truth_frame(target, rig, poses[1])
    res = measure(target, cur, des, "best")
    assert res.status == "ok" and res.quality.get("ml_rejected") == 1.0
    (Rc, _), (Rd, _) = poses
    assert _angle_deg(np.linalg.inv(A_SKEW) @ res.rbar @ A_SKEW, Rc @ Rd.T) < 1e-6  # still exact


def test_frames_measured_together_are_measured_as_alone(target, rig, poses, frames):
    """measure_many (a replay segment's frames at once) against measure on each frame: rendered
    frames along a path to the goal, the goal itself (the pinhole gate leaves it to rigid), a
    frame with one board hidden (no pinhole start: rigid), one with no target, and every
    estimator. The same status, estimator and quality record, R̄ and α to the last bit: the
    batched fits run frames of as many corners together, unpadded, so a frame's numbers do not
    depend on the others in its batch (nor on how the replay cuts a log into tasks)."""
    from uvs_cli.geometry.se3 import exp_so3
    from uvs_cli.vision.estimators import measure_many

    (R0, t0), des_pose = poses
    rng = np.random.default_rng(7)
    cur = []
    for s in (1.0, 0.6, 0.3, 0.1, 0.02):
        R = exp_so3(s * np.array([0.05, -0.08, 0.04])) @ des_pose[0]
        t = des_pose[1] + s * (t0 - des_pose[1])
        cur.append(detect_corners(target, render_rig(target, rig, A_SKEW, R, t, SIZE, 1.0, rng)))
    des = frames[1]
    hidden = FrameCorners((cur[0].boards[0], BoardCorners.empty()), SIZE)
    empty = FrameCorners((BoardCorners.empty(), BoardCorners.empty()), SIZE)
    b0 = cur[2].boards[0]
    keep = np.arange(len(b0.ids)) % 5 != 0          # some corners of one board not seen
    partial = FrameCorners((BoardCorners(b0.ids[keep], b0.xy[keep], b0.tracked[keep]), cur[2].boards[1]), SIZE)
    batch = cur + [des, hidden, empty, cur[1], partial]
    for estimator in ("best", "rigid", "paper"):
        together = measure_many(target, batch, des, estimator)
        alone = [measure(target, f, des, estimator) for f in batch]
        for a, b in zip(together, alone):
            assert (a.status, a.estimator) == (b.status, b.estimator)
            assert a.quality == b.quality
            for name in ("rbar", "alpha", "points"):
                x, y = getattr(a, name), getattr(b, name)
                assert (x is None and y is None) or np.array_equal(x, y), name
        if estimator == "best":
            q = [r.quality for r in together]
            assert "pinhole_rejected" not in q[0] and q[5].get("pinhole_rejected") == 1.0
            assert together[7].status == "no_target"
