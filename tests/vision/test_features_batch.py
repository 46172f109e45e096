"""features.fit_families (every line of many frames in one pass) against fit_family on each:
random corner subsets down to the fewest a fit takes, with noise, lines of two points, and
families it must refuse."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uvs_cli.sim.render import look_at, project_corners
from uvs_cli.vision.detect import BoardCorners
from uvs_cli.vision.features import fit_families, fit_family

from conftest import A_SKEW


def _same_line(a, b):
    """Homogeneous lines are equal up to sign."""
    return min(np.abs(a - b).max(), np.abs(a + b).max())


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10_000), sizes=st.lists(st.sampled_from([0, 3, 4, 5, 8, 25]), min_size=1, max_size=6),
       noise=st.sampled_from([0.0, 0.05, 0.5]))
def test_fit_families_is_fit_family_on_each(target, rig, seed, sizes, noise):
    rng = np.random.default_rng(seed)
    pose = look_at([0.7 + rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2), 0.6], [0.05, 0.02, 0.1])
    gt = project_corners(target, rig, A_SKEW, *pose)
    items = []
    for n in sizes:
        for f in target.families:
            u = gt[f.board_index]
            ids = np.sort(rng.choice(len(u), size=min(n, len(u)), replace=False))
            xy = u[ids] + noise * rng.normal(size=(len(ids), 2))
            items.append((target.boards[f.board_index], BoardCorners(ids, xy, np.zeros(len(ids), bool)), f.axis))
    together = fit_families(items)
    for (spec, corners, axis), b in zip(items, together):
        a = fit_family(spec, corners, axis)
        assert (a is None) == (b is None)
        if a is None:
            continue
        np.testing.assert_allclose(b.vp, a.vp, rtol=0, atol=1e-9)
        assert len(a.lines) == len(b.lines)
        assert max(_same_line(x, y) for x, y in zip(a.lines, b.lines)) < 1e-9
        assert b.line_rms_px == pytest.approx(a.line_rms_px, rel=1e-6, abs=1e-7)
        assert b.vp_rms == pytest.approx(a.vp_rms, rel=1e-6, abs=1e-12)
        assert all(np.array_equal(p, q) for p, q in zip(a.line_points, b.line_points))


def test_fit_families_of_nothing():
    assert fit_families([]) == []


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10_000), sizes=st.lists(st.sampled_from([0, 3, 4, 5, 6, 12, 25]), min_size=1, max_size=8),
       noise=st.sampled_from([0.0, 0.05, 1.0]))
def test_board_homographies_is_board_homography_on_each(target, rig, seed, sizes, noise):
    _check_homographies(target, rig, seed, sizes, noise)


@pytest.mark.parametrize("sizes", [[6, 6, 6], [12, 12], [25, 25, 25, 25]])
def test_the_gauge_path_of_the_batched_solver_is_each_problems_own(target, rig, sizes):
    assert _check_homographies(target, rig, 3, sizes, 0.5)


def _check_homographies(target, rig, seed, sizes, noise) -> bool:
    """Down to four corners (the DLT alone) and five (the least a refinement takes), exact and
    noisy: the same H (its scale and sign fixed alike) and RMS as board_homography, and the
    same refinement steps (levenberg_marquardt_batch with the gauge ‖h‖ = 1)."""
    from uvs_cli.geometry.homography import dlt
    from uvs_cli.geometry.lsq import levenberg_marquardt, levenberg_marquardt_batch
    from uvs_cli.vision.features import board_homographies, board_homography, homogeneous, similarity

    rng = np.random.default_rng(seed)
    pose = look_at([0.7 + rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2), 0.6], [0.05, 0.02, 0.1])
    gt = project_corners(target, rig, A_SKEW, *pose)
    items = []
    for n in sizes:
        bi = int(rng.integers(0, 2))
        u = gt[bi]
        ids = np.sort(rng.choice(len(u), size=min(n, len(u)), replace=False))
        items.append((target.boards[bi], BoardCorners(ids, u[ids] + noise * rng.normal(size=(len(ids), 2)),
                                                      np.zeros(len(ids), bool))))
    together = board_homographies(items)
    for (spec, corners), b in zip(items, together):
        a = board_homography(spec, corners)
        assert (a is None) == (b is None)
        if a is None:
            continue
        np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-9)
        assert b[1] == pytest.approx(a[1], rel=1e-7, abs=1e-9)
    # the gauge path of the batched solver, step for step
    funs, h0s = [], []
    for spec, corners in items:
        if len(corners) < 5:
            continue
        bh, xy = homogeneous(spec.corner_xy(corners.ids)), np.asarray(corners.xy)
        T = similarity(xy)
        obs = (homogeneous(xy) @ T.T)[:, :2]

        def fun(h, jac, bh=bh, obs=obs):
            q = bh @ h.reshape(3, 3).T
            w = 1.0 / q[:, 2]
            uv = q[:, :2] * w[:, None]
            if not jac:
                return (uv - obs).ravel(), None
            D = np.zeros((len(bh), 2, 3))
            D[:, 0, 0] = D[:, 1, 1] = w
            D[:, :, 2] = -uv * w[:, None]
            return (uv - obs).ravel(), (D[:, :, :, None] * bh[:, None, None, :]).reshape(-1, 9)
        funs.append(fun)
        h0s.append((T @ dlt(bh, homogeneous(xy))).ravel() * rng.uniform(0.5, 2.0))
    if len(funs) < 2 or len({len(f(h, False)[0]) for f, h in zip(funs, h0s)}) != 1:
        return False
    canon = lambda h: h / np.linalg.norm(h)  # noqa: E731
    alone = [levenberg_marquardt(f, h, gauge=lambda h: h[None, :], canonical=canon, max_iterations=30)
             for f, h in zip(funs, h0s)]

    def batch(X, idx, jac):
        out = [funs[i](x, jac) for x, i in zip(X, idx)]
        return np.array([r for r, _ in out]), (np.array([J for _, J in out]) if jac else None)
    got = levenberg_marquardt_batch(batch, np.array(h0s), max_iterations=30, gauge=lambda X: X[:, None, :],
                                    canonical=lambda X: X / np.linalg.norm(X, axis=1)[:, None])
    for a, b in zip(alone, got):
        assert (a.iterations, a.converged, a.reason) == (b.iterations, b.converged, b.reason)
        np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9)
    return True
