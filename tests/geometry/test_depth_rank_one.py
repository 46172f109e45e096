"""λ of SPEC §2: the value that leaves M = R̄⁻¹G − λI closest to rank one.

Checked against exact rational scenes (sympy), against its own definition (the fixed point
λ = (tr M − σ₁ u₁ᵀv₁)/3 and the derivatives Newton uses), and against ground truth on random
noisy scenes, where it must beat the earlier rule (the median eigenvalue of M) when the camera
hardly moves along the plane's normal.
"""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
import pytest
import sympy as sp

from exact_scene_geometry import random_A, random_rotation
from uvs_cli.geometry.depth import _stationarity, depth_ratios, pixel_homography, rank_one_scale, rank_one_scale_many
from uvs_cli.geometry.homography import inv3


def _eigenvalue_rule(G, rbar, p_des):
    """The earlier SPEC §2 rule, for comparison: λ = the median real part of M's eigenvalues."""
    lam = sorted(np.linalg.eigvals(inv3(rbar) @ G).real.tolist())[1]
    return lam / (p_des @ G[2, :2] + G[2, 2])


def _cayley(k):
    """An exact rational rotation (I − K)⁻¹(I + K) of the skew matrix of k."""
    K = sp.Matrix([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return (sp.eye(3) - K).inv() * (sp.eye(3) + K)


R = sp.Rational
EXACT_CASES = {
    # (rotation's Cayley vector, translation x_f, plane normal n (unnormalised), distance d, scale of G)
    "general": ((R(1, 7), R(-1, 5), R(1, 9)), (R(1, 20), R(-1, 30), R(1, 10)), (R(1, 5), R(-1, 10), 1), R(4, 5), R(-3)),
    # x_f ⟂ R n: cᵀb = 0, M = λ(I + b cᵀ) is a Jordan block and its eigenvalue λ is defective
    "along_plane": ((R(1, 11), R(1, 13), R(-1, 17)), None, (R(1, 6), R(1, 8), 1), R(9, 10), R(7, 3)),
    "pure_rotation": ((R(-1, 9), R(1, 4), R(1, 10)), (0, 0, 0), (R(1, 6), R(1, 8), 1), R(1), R(1, 2)),
}


@pytest.mark.parametrize("case", list(EXACT_CASES))
def test_exact_rational_scene_gives_exact_alpha(case):
    k, x_f, n, d, scale = EXACT_CASES[case]
    A = sp.Matrix([[810, 3, 322], [0, 774, 241], [0, 0, 1]])
    Rot = _cayley(k)
    n = sp.Matrix(n)
    if x_f is None:           # a translation along the plane, seen from the current camera
        m = Rot * n
        x_f = sp.Matrix([R(1, 10), R(-1, 20), 0])
        x_f = x_f - m * (m.dot(x_f) / m.dot(m))
    x_f = sp.Matrix(x_f)
    n_unit2 = n.dot(n)
    # points of the plane {X : nᵀX = d} (n unnormalised keeps everything rational)
    e1 = sp.Matrix([n[2], 0, -n[0]])
    e2 = n.cross(e1)
    X = [n * (d / n_unit2) + a * e1 + b * e2 for a, b in
         ((R(1, 10), R(1, 20)), (R(-1, 8), R(1, 30)), (R(1, 12), R(-1, 9)), (R(-1, 14), R(-1, 25)),
          (R(1, 40), R(1, 50)))]
    Xc = [Rot * x + x_f for x in X]
    alpha_exact = [x[2] / xc[2] for x, xc in zip(X, Xc)]
    H = Rot + x_f * n.T / d                     # X_c = H X for X on the plane (nᵀX = d)
    G = scale * A * H * A.inv()
    rbar = A * Rot * A.inv()
    M = rbar.inv() * G
    assert (M - scale * sp.eye(3)).rank() == (0 if case == "pure_rotation" else 1)
    p_des = [(A * x) / (A * x)[2] for x in X]
    P = np.array([[float(p[0]), float(p[1])] for p in p_des])
    Gf = np.array(G.evalf(30).tolist(), dtype=float)
    rbar_f = np.array(rbar.evalf(30).tolist(), dtype=float)
    alpha = depth_ratios(Gf, rbar_f, P)
    np.testing.assert_allclose(alpha, np.array([float(a) for a in alpha_exact]), rtol=1e-12)


def _random_noisy_M(rng):
    A = random_A(rng)
    Rm = random_rotation(rng, 0.3)
    b, c = rng.normal(size=3) * 0.05, rng.normal(size=3)
    M = 1.7 * (np.eye(3) + np.outer(b, c)) + rng.normal(size=(3, 3)) * 1e-3
    return A, Rm, M


def test_derivatives_are_exact():
    rng = np.random.default_rng(3)
    for _ in range(20):
        _, _, M = _random_noisy_M(rng)
        lam = 1.7 + rng.normal() * 0.01
        f, fp, fpp = _stationarity(M, lam)
        h = 1e-5
        fm, fpm, _ = _stationarity(M, lam - h)
        fq, fpq, _ = _stationarity(M, lam + h)
        S = np.linalg.svd(M - lam * np.eye(3), compute_uv=False)
        assert f == pytest.approx(S[1] ** 2 + S[2] ** 2, rel=1e-12)
        assert fp == pytest.approx((fq - fm) / (2 * h), rel=1e-5, abs=1e-12)
        assert fpp == pytest.approx((fpq - fpm) / (2 * h), rel=1e-5, abs=1e-9)


def test_converges_to_the_fixed_point_and_its_minimum():
    rng = np.random.default_rng(4)
    for _ in range(50):
        _, _, M = _random_noisy_M(rng)
        res = rank_one_scale(M)
        assert res.converged and res.iterations <= 10
        U, S, Vt = np.linalg.svd(M - res.lam * np.eye(3))
        fixed = (np.trace(M) - S[0] * U[:, 0] @ Vt[0]) / 3
        assert res.lam == pytest.approx(fixed, rel=1e-13)
        # the plain fixed-point iteration (linear convergence) ends at the same λ
        lam = sorted(np.linalg.eigvals(M).real)[1]
        for _ in range(400):
            U, S, Vt = np.linalg.svd(M - lam * np.eye(3))
            lam = (np.trace(M) - S[0] * U[:, 0] @ Vt[0]) / 3
        assert res.lam == pytest.approx(lam, rel=1e-12)
        f = _stationarity(M, res.lam)[0]
        for dl in (-1e-4, 1e-4):
            assert _stationarity(M, res.lam + dl)[0] > f


def _noisy_plane_scene(rng, normal_motion: float, noise_px: float = 0.02):
    """A random A, a small motion, 30 points of a 0.2 m patch 0.5–1.2 m ahead, detected with
    Gaussian noise; ``normal_motion`` is the share of the translation along the plane's normal
    (in the current camera) that is kept. α is scored at the true desired pixels, so that the
    two rules differ only by their λ."""
    A = random_A(rng)
    Rm = random_rotation(rng, 0.05)
    n = np.array([rng.normal() * 0.3, rng.normal() * 0.3, 1.0])
    n /= np.linalg.norm(n)
    d = rng.uniform(0.5, 1.2)
    e1 = np.cross(n, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    g = np.array([(i, j) for i in np.linspace(-0.1, 0.1, 6) for j in np.linspace(-0.1, 0.1, 5)])
    X = n * d + g[:, :1] * e1 + g[:, 1:] * e2
    t = rng.normal(size=3) * 0.02
    m = Rm @ n
    t -= m * (m @ t) * (1.0 - normal_motion)
    Xc = X @ Rm.T + t

    def project(P):
        q = P @ A.T
        return q[:, :2] / q[:, 2:3]
    pd, pc = project(X), project(Xc)
    G = pixel_homography(pd + rng.normal(size=pd.shape) * noise_px, pc + rng.normal(size=pc.shape) * noise_px)
    rbar = A @ Rm @ np.linalg.inv(A)
    return G, rbar, pd[:4], (X[:, 2] / Xc[:, 2])[:4]


@pytest.mark.parametrize("normal_motion, margin", [(0.1, 1.8), (0.01, 1.2), (1.0, 1.8)])
def test_beats_the_eigenvalue_rule_against_ground_truth(normal_motion, margin):
    """Median and p90 of |α/α_true − 1| over 300 random scenes: the rank-one λ at least
    ``margin`` times better when the camera hardly moves along the normal (where the earlier rule
    is worst), and better on general motion too."""
    rng = np.random.default_rng(11)
    new, old = [], []
    for _ in range(300):
        G, rbar, p, a_true = _noisy_plane_scene(rng, normal_motion)
        new.append(np.median(np.abs(depth_ratios(G, rbar, p) / a_true - 1)))
        old.append(np.median(np.abs(_eigenvalue_rule(G, rbar, p) / a_true - 1)))
    for q in (50, 90):
        assert margin * np.percentile(new, q) < np.percentile(old, q), (q, np.percentile(new, q), np.percentile(old, q))


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 4), st.integers(0, 2**31 - 1), st.sampled_from(["noisy", "exact", "identity", "nan"]))
def test_many_at_once_take_the_steps_each_takes_alone(k, seed, kind):
    """rank_one_scale_many gives each matrix exactly what rank_one_scale gives it alone (λ,
    residual, iterations, converged), from one matrix up, with an exact rank-one case (the
    first step converges), λI (σ₁ not simple: no Newton step) and a non-finite one in the stack."""
    rng = np.random.default_rng(seed)
    Ms = [_random_noisy_M(rng)[2] for _ in range(k)]
    j = int(rng.integers(k))
    if kind == "exact":
        Ms[j] = 1.3 * (np.eye(3) + np.outer(rng.normal(size=3), rng.normal(size=3)) * 0.1)
    elif kind == "identity":
        Ms[j] = 2.0 * np.eye(3)
    elif kind == "nan":
        Ms[j] = np.full((3, 3), np.nan)
    many = rank_one_scale_many(np.array(Ms))
    for M, got in zip(Ms, many):
        alone = rank_one_scale(M)
        assert (got.iterations, got.converged) == (alone.iterations, alone.converged)
        np.testing.assert_array_equal([got.lam, got.residual], [alone.lam, alone.residual])
