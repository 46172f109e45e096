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
