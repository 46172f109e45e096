"""geometry.lsq's Levenberg–Marquardt: the geodesic acceleration changes the path, not the optimum."""

import numpy as np
import pytest

from uvs_cli.geometry.lsq import levenberg_marquardt


def _circular_valley(x: np.ndarray, jac: bool):
    """A cost whose valley floor is the unit circle (weight 100 across it), with its optimum at
    (1, 0): every straight step along the valley leaves its floor, so plain LM creeps."""
    rho = np.hypot(x[0], x[1])
    r = np.array([100.0 * (rho - 1.0), x[0] - 1.0, 0.3 * x[1]])
    if not jac:
        return r, None
    return r, np.array([[100.0 * x[0] / rho, 100.0 * x[1] / rho], [1.0, 0.0], [0.0, 0.3]])


@pytest.mark.parametrize("start", [(-1.0, 0.05), (0.0, 1.0), (-0.7, -0.7)])
def test_the_geodesic_acceleration_follows_a_curved_valley(start):
    plain = levenberg_marquardt(_circular_valley, np.array(start), max_iterations=500)
    geo = levenberg_marquardt(_circular_valley, np.array(start), max_iterations=500, geodesic=True)
    assert plain.converged and geo.converged
    np.testing.assert_allclose(geo.x, [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(plain.x, [1.0, 0.0], atol=1e-12)
    assert geo.iterations < 0.7 * plain.iterations


def test_the_geodesic_acceleration_leaves_a_linear_problem_alone():
    """Residuals linear in x have no second derivative: the acceleration is zero and the
    path is plain LM's, step for step."""
    rng = np.random.default_rng(0)
    M, b = rng.normal(size=(12, 4)), rng.normal(size=12)

    def lin(x, jac):
        return M @ x - b, (M if jac else None)

    a = levenberg_marquardt(lin, np.zeros(4))
    g = levenberg_marquardt(lin, np.zeros(4), geodesic=True)
    assert a.iterations == g.iterations
    np.testing.assert_allclose(g.x, np.linalg.lstsq(M, b, rcond=None)[0], atol=1e-12)
    np.testing.assert_allclose(g.x, a.x, atol=1e-13)


# -- levenberg_marquardt_batch: every problem takes the steps it takes alone ------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from uvs_cli.geometry.lsq import levenberg_marquardt_batch  # noqa: E402


def _decay(t: np.ndarray, y: np.ndarray, w: np.ndarray):
    """r = w (a e^{-b t} + c − y) over x = (a, b, c): curved, with non-zero residuals on noisy y;
    w = 0 rows are padding."""
    def fun(x, jac):
        with np.errstate(over="ignore", invalid="ignore"):   # a wild trial step: refused
            e = np.exp(-x[1] * t)
            r = w * (x[0] * e + x[2] - y)
        if not jac:
            return r, None
        return r, w[:, None] * np.column_stack([e, -x[0] * t * e, np.ones_like(t)])
    return fun


def _batch_of(funs):
    def fun(X, idx, jac):
        out = [funs[i](x, jac) for x, i in zip(X, idx)]
        return np.array([r for r, _ in out]), (np.array([J for _, J in out]) if jac else None)
    return fun


@settings(max_examples=40, deadline=None)
@given(k=st.integers(1, 6), seed=st.integers(0, 10_000), geodesic=st.booleans(),
       max_iterations=st.sampled_from([2, 5, 50]))
def test_the_batch_takes_each_problems_own_steps(k, seed, geodesic, max_iterations):
    """Random problems, some far from their optimum (refused steps, damping up and down), some
    cut off by the iteration cap, with padded rows: the same iterations, verdict and reason as
    levenberg_marquardt on each, and the same answer to rounding."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, 12)
    funs, X0 = [], []
    for _ in range(k):
        a, b, c = rng.uniform(0.5, 3.0), rng.uniform(0.2, 2.0), rng.uniform(-1, 1)
        y = a * np.exp(-b * t) + c + rng.normal(scale=rng.choice([0.0, 0.05]), size=t.size)
        w = np.ones_like(t)
        w[rng.integers(6, 12):] = 0.0             # a problem with fewer rows, padded
        funs.append(_decay(t, y, w))
        X0.append([a, b, c] + rng.normal(scale=rng.choice([0.01, 1.0]), size=3))
    alone = [levenberg_marquardt(f, np.array(x), max_iterations=max_iterations, geodesic=geodesic)
             for f, x in zip(funs, X0)]
    batch = levenberg_marquardt_batch(_batch_of(funs), np.array(X0), max_iterations=max_iterations,
                                      geodesic=geodesic)
    for a, b in zip(alone, batch):
        assert (a.iterations, a.converged, a.reason) == (b.iterations, b.converged, b.reason)
        np.testing.assert_allclose(b.x, a.x, rtol=1e-9, atol=1e-12)
        assert b.cost == pytest.approx(a.cost, rel=1e-9, abs=1e-20)


def test_the_batch_reports_a_start_that_is_not_finite_and_solves_the_others():
    t = np.linspace(0.0, 4.0, 12)
    y = 2.0 * np.exp(-t) + 0.5
    funs = [_decay(t, y, np.ones_like(t))] * 3
    X0 = np.array([[2.1, 0.9, 0.4], [np.nan, 1.0, 0.5], [1.5, 1.5, 0.0]])
    got = levenberg_marquardt_batch(_batch_of(funs), X0)
    assert got[1].reason == "not_finite" and not got[1].converged and got[1].iterations == 0
    for g in (got[0], got[2]):
        assert g.converged
        np.testing.assert_allclose(g.x, [2.0, 1.0, 0.5], atol=1e-9)


def test_the_batch_ends_a_singular_problem_and_solves_the_others():
    # a parameter no residual depends on makes JᵀJ singular: alone, that problem has no
    # Gauss–Newton step; in a batch it must not stop the others (one stacked solve failed them all)
    t = np.linspace(0.0, 4.0, 12)
    y = 2.0 * np.exp(-t) + 0.5
    good = _decay(t, y, np.ones_like(t))

    def singular(x, jac):
        r, J = good(x, jac)
        return r, (None if J is None else J * np.array([1.0, 1.0, 0.0]))
    funs = [good, singular, good]
    X0 = np.array([[2.1, 0.9, 0.4], [2.1, 0.9, 0.4], [1.5, 1.5, 0.0]])
    got = levenberg_marquardt_batch(_batch_of(funs), X0)
    assert not got[1].converged and got[1].reason == "not_finite"
    for g in (got[0], got[2]):
        assert g.converged
        np.testing.assert_allclose(g.x, [2.0, 1.0, 0.5], atol=1e-9)


@pytest.mark.parametrize("geodesic", [False, True])
def test_an_exactly_singular_normal_matrix_ends_the_fit_instead_of_raising(geodesic):
    """A direction the residuals do not see at all (here x0 - x1, with no gauge declared) makes
    JᵀJ exactly singular; the fit ends (not_finite: the step is not defined) rather than
    raising, as the batched fit does for such a problem. Whether a nearly singular matrix of
    repeated views is exactly singular depends on the CPU's rounding, so this must not crash."""
    def fun(x, jac):
        r = np.array([x[0] + x[1] - 1.0, 2.0 * (x[0] + x[1] - 1.0)])
        return r, (np.array([[1.0, 1.0], [2.0, 2.0]]) if jac else None)

    res = levenberg_marquardt(fun, np.array([0.3, 0.2]), geodesic=geodesic)
    assert not res.converged and res.reason == "not_finite"
    assert np.all(np.isfinite(res.x))
    batch = levenberg_marquardt_batch(lambda X, idx, jac: (np.stack([fun(x, jac)[0] for x in X]),
                                                           np.stack([fun(x, True)[1] for x in X]) if jac else None),
                                      np.array([[0.3, 0.2]]), geodesic=geodesic)[0]
    assert batch.reason == res.reason and np.array_equal(batch.x, res.x)
