"""The log's own camera estimate (vision.selfcal, vision.camera) against ground truth.

- exact views (projected corners, no noise): A and the rig exactly;
- a rendered log with skew (the SPEC §5 approach, detected corners): Â at the last frame within
  1 % of the true fx, fy and 3 px of cx, cy and the skew, and within a few of its own 1σ;
- a refit started from the last fit (selfcal.WarmStart) reaches the closed-form start's optimum
  and information, so the schedule does not depend on where a fit started;
- the refit schedule depends on the views alone, and adding views together (add_many, the
  replay's way) gives every frame the very Â one by one gives it, to the last bit, also when the
  views hold different numbers of corners; so does measuring frames together with one Â;
- measuring with a known camera: SPEC §2's rules still run, a known A beats the per-frame fit
  on the same frames, and an undetermined camera falls back to the per-frame estimator.
"""

import numpy as np
import pytest

from uvs_cli.geometry.homography import dlt
from uvs_cli.sim.render import board_pose_cam, look_at, render_rig
from uvs_cli.vision.camera import (CameraEstimate, CameraModel, camera_view, fit_views, measure_many_with_camera,
                                  measure_with_camera)
from uvs_cli.vision.detect import detect_corners
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.selfcal import (CameraView, ViewBoard, WarmStart, a_covariance, selfcal_fit,
                                    view_informations)

A_TRUE = np.array([[800.0, 4.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])   # SPEC §5, skew 4
START = dict(eye=(0.75, 0.18, 0.55), look_at=(0.05, 0.03, 0.10))
GOAL = dict(eye=(0.62, 0.0, 0.62), look_at=(0.08, 0.0, 0.08))
SIZE = (640, 480)


def _pose(s: float):
    """The camera at s ∈ [0, 1] of the way from the goal to the start."""
    eye = (1 - s) * np.array(GOAL["eye"]) + s * np.array(START["eye"])
    at = (1 - s) * np.array(GOAL["look_at"]) + s * np.array(START["look_at"])
    return look_at(eye, at)


def _rotation_error_deg(M: np.ndarray) -> float:
    """The angle of the rotation nearest M (chord formula: exact near 0, where arccos is not)."""
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    return float(np.degrees(2 * np.arcsin(min(1.0, np.linalg.norm(R - np.eye(3)) / (2 * np.sqrt(2))))))


def _exact_view(target, rig, R, t) -> CameraView:
    boards = []
    for i, spec in enumerate(target.boards):
        Rb, tb = board_pose_cam(spec, rig[spec.name], R, t)
        xy = spec.corner_xy()
        g = np.column_stack([xy, np.zeros(len(xy))])
        q = (g @ Rb.T + tb) @ A_TRUE.T
        uv = q[:, :2] / q[:, 2:3]
        H = dlt(np.column_stack([xy, np.ones(len(xy))]), np.column_stack([uv, np.ones(len(xy))]))
        H = H * np.sign(H[2, 2])
        boards.append(ViewBoard(i, g, uv, H, 1.0))
    return CameraView(tuple(boards))


def test_exact_views_give_the_exact_camera_and_rig(target, rig):
    views = [_exact_view(target, rig, *_pose(s)) for s in np.linspace(0.0, 1.0, 6)]
    fit = selfcal_fit(views)
    assert fit is not None and fit.converged
    np.testing.assert_allclose(fit.A, A_TRUE, rtol=0, atol=1e-7)
    # the rig: board B in board A's frame, from the placements
    ref, other = fit.boards
    R0, t0 = board_pose_cam(target.boards[ref], rig[target.boards[ref].name], *_pose(0.0))
    R1, t1 = board_pose_cam(target.boards[other], rig[target.boards[other].name], *_pose(0.0))
    Rb, tb = fit.rig[other]
    np.testing.assert_allclose(Rb, R0.T @ R1, atol=1e-9)
    np.testing.assert_allclose(tb, R0.T @ (t1 - t0), atol=1e-9)


def test_a_view_whose_pose_is_not_determined_adds_nothing_and_breaks_nothing(target, rig):
    """A view whose corners all weigh zero (its pose free: J_pᵀJ_p singular) made the fit raise
    LinAlgError, and `uvs replay` exit 3; it now adds no information and the others' A holds."""
    views = [_exact_view(target, rig, *_pose(s)) for s in np.linspace(0.0, 1.0, 6)]
    dead = CameraView(tuple(ViewBoard(b.index, b.grid, b.obs + 3.0, b.H, 0.0) for b in views[2].boards))
    fit = selfcal_fit(views[:3] + [dead] + views[3:])
    assert fit is not None and fit.converged
    np.testing.assert_allclose(fit.A, A_TRUE, rtol=0, atol=1e-7)
    assert np.all(np.isfinite(fit.info))


@pytest.fixture(scope="module")
def rendered_log(target, rig):
    """The desired image (at the goal) and 16 frames from the start towards it, σ = 1 grey
    level of noise, detected corners, with each frame's true rotation to the desired camera."""
    rng = np.random.default_rng(7)
    R_d, t_d = _pose(0.0)
    des = detect_corners(target, render_rig(target, rig, A_TRUE, R_d, t_d, SIZE, 1.0, rng))
    frames = []
    for s in np.linspace(1.0, 0.0, 16):
        R, t = _pose(float(s))
        cur = detect_corners(target, render_rig(target, rig, A_TRUE, R, t, SIZE, 1.0, rng))
        frames.append((cur, R @ R_d.T))
    return des, frames


def _estimate(target, rendered_log) -> tuple[CameraEstimate, list]:
    """The causal estimate over the rendered log, and its Â after each frame."""
    des, frames = rendered_log
    est = CameraEstimate()
    est.add(camera_view(target, des))
    history = []
    for cur, _ in frames:
        est.add(camera_view(target, cur))
        history.append(est.current)
    return est, history


@pytest.fixture(scope="module")
def causal(target, rendered_log):
    return _estimate(target, rendered_log)


def test_causal_estimate_at_the_last_frame_is_within_the_aim(causal):
    est, _ = causal
    cam = est.current
    assert cam is not None and cam.converged and cam.determined
    A = cam.A
    assert abs(A[0, 0] / A_TRUE[0, 0] - 1) < 0.01 and abs(A[1, 1] / A_TRUE[1, 1] - 1) < 0.01, A
    assert abs(A[0, 1] - A_TRUE[0, 1]) < 3 and abs(A[0, 2] - A_TRUE[0, 2]) < 3 and abs(A[1, 2] - A_TRUE[1, 2]) < 3, A
    err = np.array([A[0, 0], A[1, 1], A[0, 1], A[0, 2], A[1, 2]]) - np.array(
        [A_TRUE[0, 0], A_TRUE[1, 1], A_TRUE[0, 1], A_TRUE[0, 2], A_TRUE[1, 2]])
    assert np.all(np.abs(err) < 5 * cam.sigma), (err, cam.sigma)
    assert 2 <= len(est.refits) <= 12, est.refits


@pytest.mark.parametrize("first", [2, 5])
def test_a_refit_from_the_last_fit_reaches_the_closed_form_fits_optimum_and_information(
        target, rendered_log, first):
    """The warm start (the last fit's A, rig and poses; new views' poses off their homography)
    and Zhang's closed form end at the same A and rig to the convergence test's tolerance, and
    so does what the schedule decides on: tr Cov(Â) of the fit's information plus that of later
    views (view_informations, about the fitted rig). The fit's information is taken about the
    fitted rig too (ω_b = 0): about the start's rig instead, that sum depended on the start by
    ~1e-3, and a refit decided on it came views earlier or later."""
    des, frames = rendered_log
    views = [camera_view(target, des)] + [camera_view(target, cur) for cur, _ in frames]
    early = selfcal_fit(views[:first])
    assert early is not None and early.converged
    n = first + 4
    warm = WarmStart(early, early.poses + (None,) * (n - first))
    cold, hot = selfcal_fit(views[:n]), selfcal_fit(views[:n], warm=warm)
    assert cold is not None and hot is not None and cold.converged and hot.converged
    np.testing.assert_allclose(hot.A, cold.A, rtol=1e-8, atol=1e-8)
    for b in cold.boards:
        np.testing.assert_allclose(hot.rig[b][0], cold.rig[b][0], atol=1e-9)
        np.testing.assert_allclose(hot.rig[b][1], cold.rig[b][1], atol=1e-9)
    later = views[n:]

    def trace_with_later(fit) -> float:
        info = fit.info + sum(i for i, _ in view_informations(fit, later))
        return float(np.trace(a_covariance(info, fit.f0)))
    tc, th = trace_with_later(cold), trace_with_later(hot)
    assert abs(th / tc - 1) < 1e-8, (tc, th)
    assert abs(hot.rms_px / cold.rms_px - 1) < 1e-8


def test_refit_schedule_depends_on_the_views_only(target, rendered_log, causal):
    est, _ = causal
    des, frames = rendered_log
    again = CameraEstimate()
    again.add(camera_view(target, des))
    for cur, _ in frames:
        again.add(camera_view(target, cur))
    assert again.refits == est.refits
    np.testing.assert_array_equal(again.current.A, est.current.A)


def test_a_settled_estimate_takes_no_more_views_and_was_the_unsettled_one_until_then(
        target, rendered_log, causal, monkeypatch):
    """Once every 1σ of Â is below SETTLED_SIGMA of f, no view is taken in (no information, no
    refit, nothing kept); up to then the estimate is the one that never settles, refit for
    refit."""
    import uvs_cli.vision.camera as camera

    des, frames = rendered_log
    full, history = causal
    sigmas = [np.max(m.sigma) / m.A[0, 0] for m in history if m is not None]
    level = 0.5 * (sigmas[0] + sigmas[-1])           # crossed within the log
    monkeypatch.setattr(camera, "SETTLED_SIGMA", level)
    est, got = _estimate(target, rendered_log)
    k = next(i for i, m in enumerate(got) if est.settled and m is est.current)
    assert 0 < k < len(frames) - 1 and est.settled
    assert np.max(est.current.sigma) <= level * 0.5 * (est.current.A[0, 0] + est.current.A[1, 1])
    assert len(est.views) == k + 2                   # the desired image and frames 0..k
    assert est.refits == full.refits[:len(est.refits)] and len(est.refits) < len(full.refits)
    for a, b in zip(history[:k + 1], got[:k + 1]):
        assert a.version == b.version
        np.testing.assert_array_equal(a.A, b.A)
    assert all(m is est.current for m in got[k:])
    assert est.add_many([camera_view(target, c) for c, _ in frames[:3]]) == [est.current] * 3


def test_fit_views_keeps_every_view_up_to_the_cap_then_spreads_them():
    views = [CameraView((ViewBoard(0, np.zeros((1, 3)), np.zeros((1, 2)), np.eye(3), float(i)),)) for i in range(10)]
    empty = CameraView(())
    assert fit_views(views, 10) == (views, 1.0)
    got, scale = fit_views([empty] + views + [empty], 4)    # views with no board never count
    assert [v.boards[0].weight for v in got] == [0.0, 3.0, 6.0, 9.0] and scale == 10 / 4
    got, scale = fit_views(views, 1)
    assert len(got) == 1 and scale == 10.0


def test_a_capped_estimate_fits_few_views_and_stays_within_the_aim(target, rendered_log):
    """A refit over at most 6 of the 17 views (the replay caps at MAX_FIT_VIEWS, so that a
    long log's refits stop growing): still refitted as the information grows, every fit over
    at most 6 views, and Â at the last frame within the aim of the uncapped estimate."""
    des, frames = rendered_log
    est = CameraEstimate(max_views=6)
    est.add(camera_view(target, des))
    used = []
    for cur, _ in frames:
        if est.add(camera_view(target, cur)):
            used.append(est.current.n_views)
    assert len(est.refits) >= 2 and est.refits[-1] > 6, est.refits
    assert max(used) <= 6, used
    A = est.current.A
    assert est.current.determined
    assert abs(A[0, 0] / A_TRUE[0, 0] - 1) < 0.01 and abs(A[1, 1] / A_TRUE[1, 1] - 1) < 0.01, A
    assert abs(A[0, 1] - A_TRUE[0, 1]) < 3 and abs(A[0, 2] - A_TRUE[0, 2]) < 3 and abs(A[1, 2] - A_TRUE[1, 2]) < 3, A


def _fewer_corners(view: CameraView, k: int) -> CameraView:
    """``view`` with k corners fewer on its last board (k = 0: as it is)."""
    b = view.boards[-1]
    keep = slice(0, len(b.grid) - k)
    return CameraView(view.boards[:-1] + (ViewBoard(b.index, b.grid[keep], b.obs[keep], b.H, b.weight),))


def test_views_added_together_give_every_frame_the_same_camera(target, rendered_log, causal):
    des, frames = rendered_log
    views = [_fewer_corners(camera_view(target, cur), i % 3) for i, (cur, _) in enumerate(frames)]
    one, many = CameraEstimate(), CameraEstimate()
    one.add(camera_view(target, des))
    many.add(camera_view(target, des))
    history = []
    for v in views:
        one.add(v)
        history.append(one.current)
    got = [m for i in range(0, len(views), 5) for m in many.add_many(views[i:i + 5])]
    assert one.refits == many.refits and len(one.refits) >= 2
    for a, b in zip(history, got):
        assert (a is None) == (b is None)
        if a is not None:
            assert a.version == b.version
            np.testing.assert_array_equal(a.A, b.A)
            np.testing.assert_array_equal(a.sigma, b.sigma)
    np.testing.assert_array_equal(one._info, many._info)


def test_frames_measured_together_with_one_camera_as_one_by_one(target, rendered_log, causal):
    des, frames = rendered_log
    est, _ = causal
    for cam in (est.current, None):            # determined, and no camera (the fallback)
        together = measure_many_with_camera(target, [c for c, _ in frames], des, cam)
        for (cur, _), r in zip(frames, together):
            alone = measure_with_camera(target, cur, des, cam)
            assert alone.status == r.status and alone.quality == r.quality
            np.testing.assert_array_equal(alone.rbar, r.rbar)
            np.testing.assert_array_equal(alone.alpha, r.alpha)


def test_known_camera_measures_better_than_the_per_frame_fit(target, rendered_log):
    des, frames = rendered_log
    cam = CameraModel(A_TRUE, np.zeros(5), 1, 1, True, 0.0)
    known, best = [], []
    for cur, R_true in frames[:-1]:
        r = measure_with_camera(target, cur, des, cam)
        assert r.ok and r.quality["camera_used"] == 1.0 and "failed" in r.checks   # SPEC §2 rules ran
        assert r.estimator == "known_camera"
        b = measure(target, cur, des, "best")
        Ai = np.linalg.inv(A_TRUE)
        known.append(_rotation_error_deg((Ai @ r.rbar @ A_TRUE) @ R_true.T))
        best.append(_rotation_error_deg((Ai @ b.rbar @ A_TRUE) @ R_true.T))
        assert np.all(r.alpha > 0)
    assert np.median(known) < np.median(best), (np.median(known), np.median(best))


def test_undetermined_camera_falls_back_to_the_per_frame_estimator(target, rendered_log):
    des, frames = rendered_log
    cur = frames[3][0]
    vague = CameraModel(A_TRUE, np.full(5, 50.0), 2, 1, True, 0.1)
    for cam in (None, vague):
        r = measure_with_camera(target, cur, des, cam)
        ref = measure(target, cur, des, "best")
        assert r.quality["camera_used"] == 0.0 and r.quality["camera_undetermined"] == 1.0
        np.testing.assert_array_equal(r.rbar, ref.rbar)
        assert r.status == ref.status


def test_trial_steps_start_their_poses_where_the_reduced_jacobian_predicts(target, rendered_log, monkeypatch):
    """The outer fit's trial steps start the views' poses at the first-order prediction of the
    last reduced Jacobian instead of the last solved poses: the same optimum (the poses are
    solved to rounding either way) in fewer inner iterations."""
    import uvs_cli.vision.selfcal as selfcal

    des, frames = rendered_log
    views = [camera_view(target, des)] + [camera_view(target, cur) for cur, _ in frames]
    inner: list[int] = []
    solve = selfcal.levenberg_marquardt_batch

    def counted(*args, **kw):
        fits = solve(*args, **kw)
        inner.append(sum(f.iterations for f in fits))
        return fits
    monkeypatch.setattr(selfcal, "levenberg_marquardt_batch", counted)
    predicted = selfcal_fit(views)
    n_predicted = sum(inner)
    inner.clear()
    # the same fit with no prediction: every response forgotten as soon as it is made
    monkeypatch.setattr(selfcal._Problem, "_response", property(lambda self: None, lambda self, v: None))
    plain = selfcal_fit(views)
    n_plain = sum(inner)
    assert predicted is not None and plain is not None and predicted.converged and plain.converged
    np.testing.assert_allclose(predicted.A, plain.A, rtol=1e-11, atol=1e-9)
    assert predicted.iterations == plain.iterations
    assert n_predicted < 0.95 * n_plain, (n_predicted, n_plain)
