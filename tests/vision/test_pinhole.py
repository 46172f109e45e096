"""The ``pinhole`` estimator (vision.pinhole): exact derivatives, Zhang's closed form, and the
fit against ground truth on random cameras and poses, down to four corners a board."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uvs_cli.geometry import zhang
from uvs_cli.geometry.se3 import nearest_rotation
from uvs_cli.sim.render import look_at, project_corners
from uvs_cli.vision import pinhole
from uvs_cli.vision.detect import BoardCorners, FrameCorners
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.features import board_homography, similarity

from conftest import A_SKEW


def _frame(target, rig, A, pose, ids=None, noise=0.0, rng=None):
    gt = project_corners(target, rig, A, *pose)
    boards = []
    for u in gt:
        keep = np.arange(len(u)) if ids is None else np.asarray(ids)
        xy = u[keep] + (noise * rng.normal(size=(len(keep), 2)) if noise else 0.0)
        boards.append(BoardCorners(keep, xy, np.zeros(len(keep), bool)))
    return FrameCorners(tuple(boards), (640, 480))


def _fit(target, cur, des):
    hc = [board_homography(target.boards[i], cur.boards[i]) for i in range(len(target.boards))]
    hd = [board_homography(target.boards[i], des.boards[i]) for i in range(len(target.boards))]
    fit = pinhole.pinhole_fit(target.boards, cur.boards, des.boards, hc, hd)
    return fit, [h for h, _ in hc], [h for h, _ in hd]


def _rbar_true(A, poses):
    (R_c, _), (R_d, _) = poses
    return A @ R_c @ R_d.T @ np.linalg.inv(A)


def test_the_jacobian_is_exact(target, rig, poses):
    rng = np.random.default_rng(1)
    cur = _frame(target, rig, A_SKEW, poses[0], noise=0.3, rng=rng)
    des = _frame(target, rig, A_SKEW, poses[1], noise=0.3, rng=rng)
    fit, Hc, Hd = _fit(target, cur, des)
    assert fit is not None
    # rebuild the model at a point off its start, with rotations off zero (J_l ≠ I)
    A0 = zhang.zhang_intrinsics(Hd + Hc, similarity(np.vstack([b.xy for b in cur.boards + des.boards])))
    dp = [zhang.plane_pose(A0, H) for H in Hd]
    grids = tuple((np.column_stack([s.corner_xy(d.ids), np.zeros(len(d))]), d.xy,
                   np.column_stack([s.corner_xy(c.ids), np.zeros(len(c))]), c.xy)
                  for s, c, d in zip(target.boards, cur.boards, des.boards))
    model = pinhole._Model(800.0, fit.R, tuple(R for R, _ in dp), grids)
    x = np.concatenate([[1.0, 0.97, 0.01, 0.41, 0.29], [0.02, -0.03, 0.01], fit.x_f]
                       + [np.concatenate([[0.01, 0.02, -0.02], t]) for _, t in dp])
    r, J = model(x, True)
    Jn = np.zeros_like(J)
    for j in range(len(x)):
        h = 1e-7 * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        Jn[:, j] = (model(xp, False)[0] - model(xm, False)[0]) / (2 * h)
    assert np.max(np.abs(J - Jn) / np.abs(J).max(axis=0)) < 1e-6


def test_zhang_recovers_a_skewed_camera_exactly(target, rig, poses):
    cur = _frame(target, rig, A_SKEW, poses[0])
    des = _frame(target, rig, A_SKEW, poses[1])
    _, Hc, Hd = _fit(target, cur, des)
    T = similarity(np.vstack([b.xy for b in cur.boards + des.boards]))
    A = zhang.zhang_intrinsics(Hd + Hc, T)
    np.testing.assert_allclose(A, A_SKEW, rtol=0, atol=1e-6 * A_SKEW[0, 0])
    assert zhang.zhang_intrinsics(Hd[:1] + Hc[:1], T) is None        # two homographies: 4 < 5


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(f=st.floats(450, 1400), aspect=st.floats(0.9, 1.1), skew=st.floats(-8, 8),
       cx=st.floats(250, 400), cy=st.floats(180, 300),
       eye_c=st.tuples(st.floats(0.45, 0.9), st.floats(-0.3, 0.3), st.floats(0.4, 0.8)),
       eye_d=st.tuples(st.floats(0.45, 0.9), st.floats(-0.3, 0.3), st.floats(0.4, 0.8)),
       four=st.booleans())
def test_the_fit_is_exact_on_exact_corners_of_random_cameras(target, rig, f, aspect, skew, cx, cy,
                                                             eye_c, eye_d, four):
    """Any camera, any two views of the rig; with ``four`` only four corners a board (the least
    a homography takes): R̄ is A R A⁻¹ to rounding, and the fit says it converged."""
    A = np.array([[f, skew, cx], [0.0, aspect * f, cy], [0.0, 0.0, 1.0]])
    ps = (look_at(list(eye_c), [0.05, 0.02, 0.1]), look_at(list(eye_d), [0.08, 0.0, 0.08]))
    ids = [0, 3, 12, 15] if four else None
    n = min(len(project_corners(target, rig, A, *ps[0])[i]) for i in range(2))
    ids = [i for i in (ids or range(n)) if i < n]
    cur, des = _frame(target, rig, A, ps[0], ids), _frame(target, rig, A, ps[1], ids)
    fit, _, _ = _fit(target, cur, des)
    assert fit is not None and fit.converged
    R = _rbar_true(A, ps)
    assert np.abs(fit.rbar - R).max() < 1e-7 * np.abs(R).max()
    assert np.abs(fit.A - A).max() < 1e-6 * f
    assert fit.rms_px < 1e-6


def test_noise_is_not_amplified(target, rig, poses):
    """With 0.1 px of corner noise, the rotation of A⁻¹R̄A is within the few hundredths of a
    degree a calibrated PnP gets from the same corners (bench/results/scenes.md), far from the
    degree that would show a mistake."""
    rng = np.random.default_rng(3)
    errs = []
    for _ in range(10):
        cur = _frame(target, rig, A_SKEW, poses[0], noise=0.1, rng=rng)
        des = _frame(target, rig, A_SKEW, poses[1], noise=0.1, rng=rng)
        fit, _, _ = _fit(target, cur, des)
        M = np.linalg.inv(A_SKEW) @ fit.rbar @ A_SKEW
        (R_c, _), (R_d, _) = poses
        E = M @ (R_c @ R_d.T).T
        errs.append(np.degrees(np.arccos(np.clip((np.trace(E) - 1) / 2, -1, 1))))
    assert np.median(errs) < 0.1


def test_measure_with_pinhole_and_its_fallback(target, rig, poses):
    cur = _frame(target, rig, A_SKEW, poses[0])
    des = _frame(target, rig, A_SKEW, poses[1])
    vr = measure(target, cur, des, "pinhole")
    assert vr.status == "ok" and vr.quality["pinhole_converged"] == 1.0
    assert "pinhole_rejected" not in vr.quality
    np.testing.assert_allclose(vr.rbar, _rbar_true(A_SKEW, poses), atol=1e-7)
    # one board moved on the rig between the two images: by 8 px in the current image the
    # physical model still fits to under a pixel, but far above the corners' noise, so the
    # SPEC §2 residual rule refuses the frame; by 20 px it does not fit at all, and the answer
    # is rigid's (itself falling back), with the quality record saying so
    b1 = cur.boards[1]
    for shift, status in ((8.0, "bad_fit"), (20.0, None)):
        moved = FrameCorners((cur.boards[0], BoardCorners(b1.ids, b1.xy + [shift, 0.0], b1.tracked)), cur.size)
        fb, rigid = measure(target, moved, des, "pinhole"), measure(target, moved, des, "rigid")
        if status is not None:
            assert fb.status == status and "pinhole_rejected" not in fb.quality
            continue
        assert fb.quality["pinhole_rejected"] == 1.0 and fb.quality["pinhole_rms_px"] > 1.0
        assert fb.status == rigid.status
        np.testing.assert_array_equal(fb.rbar, rigid.rbar)
    one = [(np.eye(3), 0.0)]
    assert pinhole.pinhole_fit(target.boards[:1], cur.boards[:1], des.boards[:1], one, one) is None


def test_views_that_leave_a_undetermined_fall_back_to_rigid(target, rig):
    """Two views of the rig 0.15° apart, 0.1 px of noise: they carry the rotation but not A (its
    predicted σ is far above MAX_SIGMA_F), so the fit is not run and the answer is rigid's, with
    the fallback in the quality record. 2° apart the same noise leaves A determined to a few
    per cent, and the fit converges quickly, to R̄ within the noise's few hundredths of a degree
    of the truth (as rigid's, on this small rig)."""
    rng = np.random.default_rng(5)
    des_pose = look_at([0.62, 0.0, 0.62], [0.08, 0.0, 0.08])
    for d, determined in ((0.002, False), (0.03, True)):
        cur_pose = look_at([0.62 + d, d / 2, 0.62], [0.08, 0.0, 0.08])
        for _ in range(3):
            cur = _frame(target, rig, A_SKEW, cur_pose, noise=0.1, rng=rng)
            des = _frame(target, rig, A_SKEW, des_pose, noise=0.1, rng=rng)
            fit, _, _ = _fit(target, cur, des)
            vr, rigid = measure(target, cur, des, "pinhole"), measure(target, cur, des, "rigid")
            # (no closed-form start at all is the same answer: Zhang's B not positive definite)
            assert (fit is not None and fit.determined) == determined and vr.status == "ok"
            assert ("pinhole_rejected" in vr.quality) == (not determined)
            if not determined:
                assert fit is None or (fit.sigma_f > 2 * pinhole.MAX_SIGMA_F and fit.iterations == 0)
                np.testing.assert_array_equal(vr.rbar, rigid.rbar)
                continue
            assert fit.sigma_f < 0.6 * pinhole.MAX_SIGMA_F
            assert fit.converged and fit.iterations <= 25
            M = nearest_rotation(np.linalg.inv(A_SKEW) @ fit.rbar @ A_SKEW)
            E = M @ (cur_pose[0] @ des_pose[0].T).T
            assert np.degrees(np.arccos(np.clip((np.trace(E) - 1) / 2, -1, 1))) < 0.25


def test_best_is_pinhole_and_each_frame_names_what_ran():
    from uvs_cli.vision.estimators import estimator_used, resolve_estimator
    assert resolve_estimator("best") == "pinhole"
    assert estimator_used("best", {}) == "pinhole"
    assert estimator_used("best", {"pinhole_rejected": 1.0}) == "rigid"
    assert estimator_used("pinhole", {"pinhole_rejected": 1.0, "ml_rejected": 1.0}) == "refined"
    assert estimator_used("rigid", {"ml_rejected": 2.0}) == "combined"
    assert estimator_used("rigid_filtered", {"ml_rejected": 1.0}) == "refined_filtered"
    assert estimator_used("plane_parallax", {}) == "plane_parallax"   # a points target's


def test_each_board_is_weighed_by_its_own_noise(target, rig, poses):
    """A board whose corners are 5× noisier gets a fraction of the other's weight (not all of
    the 5×: each board's σ is shrunk towards the image's pooled one); a board of five corners
    (2 degrees of freedom) is pulled most of the way to the pooled σ."""
    rng = np.random.default_rng(11)
    cur = _frame(target, rig, A_SKEW, poses[0])
    b0, b1 = cur.boards
    noisy = FrameCorners((BoardCorners(b0.ids, b0.xy + 0.05 * rng.normal(size=b0.xy.shape), b0.tracked),
                          BoardCorners(b1.ids, b1.xy + 0.25 * rng.normal(size=b1.xy.shape), b1.tracked)), cur.size)
    homs = [board_homography(target.boards[i], noisy.boards[i]) for i in range(2)]
    w0, w1 = pinhole._board_weights(noisy.boards, [e for _, e in homs])
    assert 2.5 < w0 / w1 < 5.0
    pooled = pinhole._image_sigma(noisy.boards, [e for _, e in homs])
    for w, (_, rms), b, true in zip((w0, w1), homs, noisy.boards, (0.05, 0.25)):
        own = np.sqrt(len(b) * rms ** 2 / (2 * len(b) - 8))
        assert abs(own - true) < 0.3 * true                       # the board's own σ is right
        assert min(own, pooled) <= 1.0 / w <= max(own, pooled)    # and the weight is between
    k = [0, 3, 5, 12, 15]                                 # five corners, not on one line
    five = FrameCorners((BoardCorners(b0.ids[k], noisy.boards[0].xy[k], b0.tracked[k]), noisy.boards[1]), cur.size)
    homs5 = [board_homography(target.boards[i], five.boards[i]) for i in range(2)]
    pooled = pinhole._image_sigma(five.boards, [e for _, e in homs5])
    own = np.sqrt(5 * homs5[0][1] ** 2 / 2)
    s5 = 1.0 / pinhole._board_weights(five.boards, [e for _, e in homs5])[0]
    assert min(own, pooled) < s5 < max(own, pooled)
    assert abs(s5 - pooled) < abs(s5 - own)      # 8 prior degrees of freedom against 2


def _start(target, cur, des):
    hc = [board_homography(target.boards[i], cur.boards[i]) for i in range(len(target.boards))]
    hd = [board_homography(target.boards[i], des.boards[i]) for i in range(len(target.boards))]
    return pinhole.pinhole_start(target.boards, cur.boards, des.boards, hc, hd)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10_000), k=st.integers(2, 5))
def test_fits_run_together_are_each_fits_own(target, rig, seed, k):
    """Frames with different corner subsets (down to four a board), noise and motions, one of
    them nearly the desired view (the gate leaves it alone): fitted together
    (_BatchModel, levenberg_marquardt_batch), each has its own cost, gradient and normal matrix
    at any point, and ends where it ends alone: the same gate, iterations and verdict, R̄ and
    RMS to rounding."""
    rng = np.random.default_rng(seed)
    des_pose = look_at([0.62, 0.0, 0.62], [0.08, 0.0, 0.08])
    n = min(len(project_corners(target, rig, A_SKEW, *des_pose)[i]) for i in range(2))
    des = _frame(target, rig, A_SKEW, des_pose, noise=0.1, rng=rng)
    starts = []
    for j in range(k):
        d = 0.001 if j == 0 else rng.uniform(0.03, 0.2)
        pose = look_at([0.62 + d, rng.uniform(-d, d), 0.62 - d / 2], [0.08, 0.0, 0.08])
        ids = np.sort(rng.choice(n, size=int(rng.choice([4, 7, n])), replace=False))
        cur = _frame(target, rig, A_SKEW, pose, ids=ids, noise=0.1, rng=rng)
        st0 = _start(target, cur, _frame(target, rig, A_SKEW, des_pose, ids=ids, noise=0.1, rng=rng)
                     if j % 2 else des)
        if st0 is not None:
            starts.append(st0)
    groups: dict = {}
    for s in starts:
        groups.setdefault((s.model.n_par, s.model.shape), []).append(s)
    for group in groups.values():
        batch = pinhole._BatchModel.of([s.model for s in group])
        X = np.array([s.x0 for s in group]) + 1e-3 * rng.normal(size=(len(group), len(group[0].x0)))
        R, J = batch(X, np.arange(len(group)), True)
        for i, s in enumerate(group):
            r1, J1 = s.model(X[i], True)
            assert R[i] @ R[i] == pytest.approx(r1 @ r1, rel=1e-12)
            np.testing.assert_allclose(J[i].T @ R[i], J1.T @ r1, rtol=1e-9, atol=1e-9 * np.abs(J1.T @ r1).max())
            np.testing.assert_allclose(J[i].T @ J[i], J1.T @ J1, rtol=1e-9, atol=1e-12 * np.abs(J1.T @ J1).max())
    together = pinhole.pinhole_solve(starts)
    for s, a in zip(starts, together):
        b = pinhole.pinhole_solve([s])[0]
        assert (a.iterations, a.converged, a.determined) == (b.iterations, b.converged, b.determined)
        # (JᵀJ)⁻¹ amplifies rounding by its condition number, as another CPU's would
        assert a.sigma_f == pytest.approx(b.sigma_f, rel=1e-6)
        assert a.rms_px == pytest.approx(b.rms_px, rel=1e-9, abs=1e-12)
        # both within the convergence test's 1e-10 of the parameters, times their conditioning
        np.testing.assert_allclose(a.rbar, b.rbar, rtol=0, atol=1e-8 * np.abs(b.rbar).max())
