"""The ML fit of R̄ (vision.mlfit through geometry.lsq): exact derivatives, fixed gauge, and a
converged answer that does not depend on where the iteration started (or on rounding)."""

import numpy as np
import pytest

from uvs_cli.sim.render import project_corners
from uvs_cli.vision import mlfit
from uvs_cli.vision.detect import BoardCorners, FrameCorners
from uvs_cli.vision.estimators import _combined_rbar
from uvs_cli.vision.features import board_homography, similarity

from conftest import A_SKEW


def _frame(target, rig, pose, noise, rng):
    gt = project_corners(target, rig, A_SKEW, *pose)
    return FrameCorners(tuple(BoardCorners(np.arange(len(u)), u + noise * rng.normal(size=u.shape),
                                           np.zeros(len(u), bool)) for u in gt), (640, 480))


def _setup(target, rig, poses, noise=0.3, seed=0):
    rng = np.random.default_rng(seed)
    cur, des = _frame(target, rig, poses[0], noise, rng), _frame(target, rig, poses[1], noise, rng)
    Hc = [board_homography(target.boards[i], cur.boards[i])[0] for i in range(2)]
    Hd = [board_homography(target.boards[i], des.boards[i])[0] for i in range(2)]
    T = similarity(np.vstack([b.xy for b in des.boards]))
    r0, _ = _combined_rbar(Hc, Hd, T, T)
    return cur, des, Hc, Hd, T, r0


@pytest.mark.parametrize("rigid", [True, False])
def test_jacobian_hessian_and_gauge_are_exact(target, rig, poses, rigid):
    cur, des, Hc, Hd, T, r0 = _setup(target, rig, poses)
    prob = mlfit._Problem(target.boards, cur.boards, des.boards, T, T, 1e5, rigid)
    x = mlfit.initial_params(prob, Hc, Hd, r0, T, T) + 1e-5 * np.random.default_rng(1).normal(size=prob.n_par)
    r, J = prob(x, True)
    S = prob.second_order(x, r)
    Jn, Hn = np.zeros_like(J), np.zeros_like(S)
    for j in range(len(x)):
        h = 1e-6 * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        (rp, Jp), (rm, Jm) = prob(xp, True), prob(xm, True)
        Jn[:, j] = (rp - rm) / (2 * h)
        Hn[:, j] = (Jp.T @ rp - Jm.T @ rm) / (2 * h)
    scale = np.abs(J).max(axis=0)
    assert np.max(np.abs(J - Jn) / scale) < 1e-5
    # central differences of the analytic gradient: truncation ~h² f‴ ≈ 1e-5 of JᵀJ here
    assert np.max(np.abs(S - (Hn - J.T @ J))) < 1e-4 * np.abs(J.T @ J).max()
    G = prob.gauge(x)
    assert np.abs(J @ G.T).max() < 1e-9 * np.abs(J).max()                    # gauge: no residual moves
    assert np.abs(prob(prob.canonical(x), False)[0] - r).max() < 1e-9


def test_similarity_defect_derivatives_and_scale_invariance():
    X = np.random.default_rng(2).normal(size=(3, 3)) + 3 * np.eye(3)
    s, g = mlfit.similarity_defect_grad(X)
    assert mlfit.similarity_defect(7.0 * X) == pytest.approx(s, rel=1e-12)
    H = mlfit.similarity_defect_hessian(X)
    for j in range(9):
        E = np.zeros(9)
        E[j] = 1e-6
        E = E.reshape(3, 3)
        assert (mlfit.similarity_defect(X + E) - mlfit.similarity_defect(X - E)) / 2e-6 == pytest.approx(g.ravel()[j], abs=1e-8)
        dg = (mlfit.similarity_defect_grad(X + E)[1] - mlfit.similarity_defect_grad(X - E)[1]) / 2e-6
        np.testing.assert_allclose(H[:, j], dg.ravel(), atol=1e-7)
    # zero exactly on matrices similar to a rotation
    R = np.array([[0.36, 0.48, -0.8], [-0.8, 0.6, 0.0], [0.48, 0.64, 0.6]])
    assert abs(mlfit.similarity_defect(A_SKEW @ R @ np.linalg.inv(A_SKEW))) < 1e-12


@pytest.mark.parametrize("rigid", [True, False])
def test_the_fit_converges_to_the_same_optimum_from_any_start(target, rig, poses, rigid):
    """Starts 1e-6 apart (what another BLAS kernel does to the linear estimate) end at the same
    R̄ to 1e-10 relative; the fit stops on its convergence test, not on the iteration cap."""
    cur, des, Hc, Hd, T, r0 = _setup(target, rig, poses)
    prob = mlfit._Problem(target.boards, cur.boards, des.boards, T, T, 1e5, rigid)
    x0 = mlfit.initial_params(prob, Hc, Hd, r0, T, T)
    rng = np.random.default_rng(3)
    fits = [mlfit.ml_rbar(target.boards, cur.boards, des.boards, Hc, Hd, r0, T, T, 1e5, rigid,
                          start=x0 + (1e-6 * rng.normal(size=len(x0)) if k else 0.0)) for k in range(4)]
    assert all(f.converged and f.fit.reason in ("step", "floor") for f in fits), [f.fit.reason for f in fits]
    assert max(f.iterations for f in fits) < 30
    for f in fits[1:]:
        assert np.abs(f.rbar - fits[0].rbar).max() < 1e-10 * np.abs(fits[0].rbar).max()
    warm = mlfit.ml_rbar(target.boards, cur.boards, des.boards, Hc, Hd, r0, T, T, 1e5, rigid, start=fits[0].params)
    assert warm.iterations <= 2 and np.abs(warm.rbar - fits[0].rbar).max() < 1e-10 * np.abs(fits[0].rbar).max()


def test_exact_corners_give_the_exact_rbar(target, rig, poses):
    cur, des, Hc, Hd, T, r0 = _setup(target, rig, poses, noise=0.0)
    (Rc, _), (Rd, _) = poses
    truth = A_SKEW @ Rc @ Rd.T @ np.linalg.inv(A_SKEW)
    for rigid in (True, False):
        f = mlfit.ml_rbar(target.boards, cur.boards, des.boards, Hc, Hd, r0, T, T, 1e5, rigid)
        assert f.converged and f.rms_px < 1e-9
        assert np.abs(f.rbar - truth).max() < 1e-11 * np.abs(truth).max()


def test_rigid_fit_without_translation_is_refused(target, rig, poses):
    """The desired image against itself: no translation ties the boards' scales, and the noise
    pulls the rigid fit to its degenerate boundary; it must not come back as usable."""
    rng = np.random.default_rng(4)
    des = _frame(target, rig, poses[1], 0.3, rng)
    cur = _frame(target, rig, poses[1], 0.3, rng)
    Hc = [board_homography(target.boards[i], cur.boards[i])[0] for i in range(2)]
    Hd = [board_homography(target.boards[i], des.boards[i])[0] for i in range(2)]
    T = similarity(np.vstack([b.xy for b in des.boards]))
    r0, _ = _combined_rbar(Hc, Hd, T, T)
    f = mlfit.ml_rbar(target.boards, cur.boards, des.boards, Hc, Hd, r0, T, T, 1e5, True)
    g = mlfit.ml_rbar(target.boards, cur.boards, des.boards, Hc, Hd, r0, T, T, 1e5, False)
    assert g.usable
    assert not f.usable or f.scale_ratio >= mlfit.ML_RIGID_SCALE_MIN
