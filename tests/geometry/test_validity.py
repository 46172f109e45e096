"""The SPEC §2 validity rules (geometry.validity) against constructed matrices and lines."""

import numpy as np
import pytest

from uvs_cli.geometry.validity import chi2_quantile, eigen_defect, line_residuals, vp_covariance, vp_covariances
from uvs_cli.geometry.validity_rules import check_rbar
from uvs_cli.vision.measurement import similarity_defect

A = np.array([[800.0, 4.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])


def _rot(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    th = np.radians(deg)
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def test_real_eigenvalues_1_mu_1_over_mu_pass_the_old_invariant_but_not_the_eigenvalue_test():
    S = A @ _rot([1, 2, 3], 40)
    X = S @ np.diag([1.35, 1.0, 1 / 1.35]) @ np.linalg.inv(S)
    assert abs(similarity_defect(X)) < 1e-9 * np.abs(X).max() ** 2   # what was checked before
    defect, _, lam = eigen_defect(X)
    assert defect == pytest.approx(0.35, abs=1e-9)
    # the frame: (1.35, 1, 0.74)
    X2 = S @ np.diag([1.35, 1.0, 0.74]) @ np.linalg.inv(S)
    assert eigen_defect(X2)[0] > 0.3


def test_a_rotation_similar_matrix_has_no_eigen_defect():
    for deg in (0.0, 1e-4, 5.0, 63.0, 179.0):
        X = A @ _rot([0.3, -1, 0.2], deg) @ np.linalg.inv(A)
        assert eigen_defect(X)[0] < 1e-9


def test_chi2_quantile_matches_known_values():
    # χ²(ν) upper quantiles at p = 1e-6 (by bisection on the regularised gamma function)
    for nu, q in ((10, 46.863), (100, 182.127)):
        assert chi2_quantile(nu) == pytest.approx(q, rel=0.03)


def test_vp_covariance_of_two_lines_matches_monte_carlo():
    rng = np.random.default_rng(1)
    P1 = np.array([[-1.0, -0.5], [0.0, -0.2]])
    P2 = np.array([[-1.0, 0.6], [0.0, 0.25]])
    def vp(a, b):
        l1 = np.cross(np.r_[a[0], 1], np.r_[a[1], 1])
        l2 = np.cross(np.r_[b[0], 1], np.r_[b[1], 1])
        v = np.cross(l1, l2)
        return v / np.linalg.norm(v) * np.sign(v[2])
    v0 = vp(P1, P2)
    s = 1e-3
    C = vp_covariance([P1, P2], v0, s)
    samples = np.array([vp(P1 + rng.normal(0, s, P1.shape), P2 + rng.normal(0, s, P2.shape))
                        for _ in range(4000)])
    C_mc = np.cov(samples.T)
    assert np.trace(C) == pytest.approx(np.trace(C_mc), rel=0.1)


def _scene(R_cd, n_lines=3):
    """Families of lines of a cube's directions seen by A (desired: identity pose)."""
    dirs = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [1, -2, 1.5]])  # no three coplanar
    rng = np.random.default_rng(0)
    X0 = rng.uniform(-0.25, 0.25, (n_lines, 3)) + [0, 0, 1.5]
    t = np.array([0.02, -0.01, 0.05])
    out = []
    for R, tt in ((np.eye(3), np.zeros(3)), (R_cd, t)):
        vps, lines = [], []
        for d in dirs:
            fam = []
            for x in X0:
                pts = np.array([x, x + 0.15 * d / np.linalg.norm(d), x + 0.3 * d / np.linalg.norm(d)])
                p = (A @ (R @ pts.T + tt[:, None])).T
                fam.append(p[:, :2] / p[:, 2:3])
            v = A @ R @ d
            vps.append(v / np.linalg.norm(v))
            lines.append(fam)
        out.append((np.array(vps), lines))
    return out


def _T(lines):
    xy = np.vstack([P for fam in lines for P in fam])
    c = xy.mean(axis=0)
    s = np.sqrt(2) / np.sqrt(np.mean(np.sum((xy - c) ** 2, axis=1)))
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])


def test_a_true_rbar_passes_every_rule_and_its_flip_or_a_stretch_fails():
    R = _rot([0.2, 1, 0.1], 25)
    (vd, ld), (vc, lc) = _scene(R)
    Tc, Td = _T(lc), _T(ld)
    rbar = A @ R @ np.linalg.inv(A)
    v = check_rbar(rbar, vc, vd, lc, ld, Tc, Td, 0.0, 30)
    assert v.ok, v.reason
    # a vanishing point sent to its opposite (a family labelled backwards in one image)
    vc_f = vc.copy()
    vc_f[2] = -vc_f[2]
    v = check_rbar(rbar, vc_f, vd, lc, ld, Tc, Td, 0.0, 30)
    assert v.status == "flipped_vanishing_point" and "family 3" in v.reason
    # R̄ with real eigenvalues (1.35, 1, 0.74): refused (whatever rule catches it first)
    S = A @ _rot([1, 2, 3], 30)
    bad = S @ np.diag([1.35, 1.0, 0.74]) @ np.linalg.inv(S)
    assert not check_rbar(bad @ rbar, vc, vd, lc, ld, Tc, Td, 0.0, 30).ok


def test_a_consistent_non_rotation_is_refused_by_the_eigenvalue_rule():
    """Both images' lines transformed by the same M with eigenvalues (1.35, 1, 0.74): the lines
    agree with R̄ = M exactly, only the eigenvalue rule can tell."""
    (vd, ld), _ = _scene(np.eye(3))
    S = A @ _rot([1, 2, 3], 30)
    M = S @ np.diag([1.35, 1.0, 0.74]) @ np.linalg.inv(S)
    M = M / np.cbrt(np.linalg.det(M))
    def warp(P):
        p = np.c_[P, np.ones(len(P))] @ M.T
        return p[:, :2] / p[:, 2:3]
    lc = [[warp(P) for P in fam] for fam in ld]
    vc = (M @ vd.T).T
    vc = vc / np.linalg.norm(vc, axis=1, keepdims=True)
    v = check_rbar(M, vc, vd, lc, ld, _T(lc), _T(ld), 0.0, 30)
    assert v.status == "not_a_rotation", v
    r, nu = line_residuals(M, vd, lc)
    assert nu and np.abs(r).max() < 1e-6


def _rho(sigma, n=40, seed=0):
    """Residual norms of n corners with 2-D Gaussian noise σ."""
    return np.linalg.norm(np.random.default_rng(seed).normal(0, sigma, (n, 2)), axis=1)


def test_corners_off_their_planes_and_lines_off_the_vanishing_points_are_bad_fits():
    R = _rot([0.2, 1, 0.1], 25)
    (vd, ld), (vc, lc) = _scene(R)
    rbar = A @ R @ np.linalg.inv(A)
    Tc, Td = _T(lc), _T(ld)
    assert check_rbar(rbar, vc, vd, lc, ld, Tc, Td, _rho(0.1), 72).ok
    # every corner 3 px off: no sub-pixel detector does that
    v = check_rbar(rbar, vc, vd, lc, ld, Tc, Td, _rho(3.0), 72)
    assert v.status == "bad_fit" and "corner_noise" in v.failed
    # one corner 5 px off among good ones: the robust σ̂ stays small and the outlier shows
    rho = _rho(0.1)
    rho[7] = 5.0
    v = check_rbar(rbar, vc, vd, lc, ld, Tc, Td, rho, 72)
    assert v.status == "bad_fit" and v.failed == ("corner_outlier",) and "5.00 px" in v.reason
    assert v.values["corner_sigma_px"] < 0.15
    # a line point 5 px off its line
    lc2 = [[P.copy() for P in fam] for fam in lc]
    P = lc2[1][0]
    d = (P[2] - P[0]) / np.linalg.norm(P[2] - P[0])
    P[2] += 10.0 * np.array([-d[1], d[0]])         # 10 px across its line
    v = check_rbar(rbar, vc, vd, lc2, ld, Tc, Td, _rho(0.1), 72)
    assert v.status == "bad_fit" and v.failed[0] == "line_residual" and "px" in v.reason


@pytest.mark.parametrize("seed", range(20))
def test_noisy_lines_of_a_true_rotation_pass(seed):
    """Corner noise σ on every line point of both images, R̄ the DLT of the noisy vanishing
    points (the estimate's own error included): the rules accept it (P_FALSE = 1e-6 per rule)."""
    from uvs_cli.geometry.lines import common_point
    from uvs_cli.geometry.rbar import rbar_from_vanishing_points

    rng = np.random.default_rng(seed)
    R = _rot(rng.normal(size=3), rng.uniform(5, 40))
    (vd, ld), (vc, lc) = _scene(R)
    sigma = 0.3
    lc = [[P + rng.normal(0, sigma, P.shape) for P in fam] for fam in lc]
    ld = [[P + rng.normal(0, sigma, P.shape) for P in fam] for fam in ld]

    def fam_vp(lines, v_ref):
        rows = []
        for P in lines:
            c = P.mean(0)
            _, _, vt = np.linalg.svd(P - c)
            n = vt[-1]
            rows.append([n[0], n[1], -n @ c])
        v = common_point(np.array(rows)).point
        return v if v @ v_ref > 0 else -v

    vc2 = np.array([fam_vp(f, v) for f, v in zip(lc, vc)])
    vd2 = np.array([fam_vp(f, v) for f, v in zip(ld, vd)])
    rbar = rbar_from_vanishing_points(vc2, vd2)
    v = check_rbar(rbar, vc2, vd2, lc, ld, _T(lc), _T(ld), _rho(sigma, seed=seed), 72)
    assert v.ok, (v.failed, v.reason)


def test_vp_covariances_of_many_families_are_each_familys_own():
    """All families in one pass (as check_rbar calls it) equal each family alone, and each
    alone equals the closed form of the module docstring computed line by line with an SVD."""
    rng = np.random.default_rng(7)
    fams, V, sig = [], [], []
    for f in range(5):
        v = np.r_[rng.normal(size=2) * 3, rng.choice([0.0, 1.0])]     # finite or at infinity
        lines = []
        for _ in range(rng.integers(2, 6)):
            m = int(rng.integers(2, 7))
            c = rng.normal(size=2)
            d = v[:2] - v[2] * c
            t = np.sort(rng.uniform(-1, 1, m))
            lines.append(c + t[:, None] * d / np.linalg.norm(d) + rng.normal(0, 1e-3, (m, 2)))
        fams.append(lines)
        V.append(v)
        sig.append(rng.uniform(1e-4, 1e-2))
    C = vp_covariances(fams, np.array(V), np.array(sig))
    for lines, v, s, Cf in zip(fams, V, sig, C):
        np.testing.assert_allclose(Cf, vp_covariance(lines, v, s), rtol=1e-9, atol=1e-18)
        u = v / np.linalg.norm(v)
        rows, var = [], []
        for P in lines:
            c = P.mean(axis=0)
            d = np.linalg.svd(P - c)[2][0]
            n = np.array([-d[1], d[0]])
            rows.append(np.r_[n, -n @ c])
            var.append(s ** 2 * (u[2] ** 2 / len(P) + (d @ (u[:2] - u[2] * c)) ** 2
                                 / np.sum(((P - c) @ d) ** 2)))
        L = np.array(rows)
        Pv = np.eye(3) - np.outer(u, u)
        Mp = np.linalg.pinv(Pv @ L.T @ L @ Pv, rcond=1e-12)
        np.testing.assert_allclose(Cf, Mp @ L.T @ np.diag(var) @ L @ Mp, rtol=1e-7,
                                   atol=1e-12 * np.abs(Cf).max())


def test_frames_checked_together_get_each_their_own_verdict():
    """check_rbar_many on a mix of frames (a true R̄, a flipped vanishing point, a stretched R̄,
    corners off their planes, an outlier, a line point off its line, noisy lines, and a frame
    with too few families for the propagation): each verdict, failing rules, reason and number
    is the one check_rbar gives the frame alone."""
    from uvs_cli.geometry.validity_rules import check_rbar_many

    rng = np.random.default_rng(4)
    frames = []
    for deg, axis in ((25, [0.2, 1, 0.1]), (8, [1, 0, 0.3]), (40, [0.1, 0.2, 1])):
        R = _rot(axis, deg)
        (vd, ld), (vc, lc) = _scene(R)
        rbar = A @ R @ np.linalg.inv(A)
        base = dict(rbar=rbar, vp_c=vc, vp_d=vd, lines_c=lc, lines_d=ld, T_c=_T(lc), T_d=_T(ld),
                    corner_residuals=_rho(0.1, seed=deg), sigma_dof=72)
        frames.append(base)
        flipped = vc.copy()
        flipped[1] = -flipped[1]
        frames.append(dict(base, vp_c=flipped))
        S = A @ _rot([1, 2, 3], 30)
        frames.append(dict(base, rbar=S @ np.diag([1.35, 1.0, 0.74]) @ np.linalg.inv(S) @ rbar))
        frames.append(dict(base, corner_residuals=_rho(3.0)))
        out = _rho(0.1)
        out[3] = 5.0
        frames.append(dict(base, corner_residuals=out))
        lc2 = [[P.copy() for P in fam] for fam in lc]
        lc2[0][1][1] += 8.0
        frames.append(dict(base, lines_c=lc2))
        noisy_c = [[P + rng.normal(0, 0.3, P.shape) for P in fam] for fam in lc]
        frames.append(dict(base, lines_c=noisy_c, T_c=_T(noisy_c)))
        frames.append(dict(base, vp_c=vc[:3], vp_d=vd[:3], lines_c=lc[:3], lines_d=ld[:3]))
    together = check_rbar_many(frames)
    assert len({v.status for v in together}) >= 3          # the mix exercises several rules
    for kw, got in zip(frames, together):
        alone = check_rbar(**kw)
        assert (got.status, got.failed, got.reason) == (alone.status, alone.failed, alone.reason)
        assert got.values.keys() == alone.values.keys()
        for k, v in alone.values.items():
            assert got.values[k] == pytest.approx(v, rel=1e-9, abs=1e-12, nan_ok=True), k


def test_a_frame_whose_propagation_fails_does_not_fail_the_others():
    """A frame whose vanishing point covariance cannot be computed (a vanishing point of NaNs:
    the SVD does not converge) is checked without propagation, as alone; the frames checked
    with it keep their own verdicts."""
    from uvs_cli.geometry.validity_rules import check_rbar_many

    R = _rot([0.2, 1, 0.1], 25)
    (vd, ld), (vc, lc) = _scene(R)
    good = dict(rbar=A @ R @ np.linalg.inv(A), vp_c=vc, vp_d=vd, lines_c=lc, lines_d=ld, T_c=_T(lc),
                T_d=_T(ld), corner_residuals=_rho(0.1), sigma_dof=72)
    broken = vc.copy()
    broken[0] = np.nan
    frames = [good, dict(good, vp_c=broken), good]
    with np.errstate(invalid="ignore"):
        alone = [check_rbar(**kw) for kw in frames]
        together = check_rbar_many(frames)
    assert np.isnan(alone[1].values["rbar_noise"]) and alone[0].ok
    for a, b in zip(alone, together):
        assert (a.status, a.failed) == (b.status, b.failed)
        for k, v in a.values.items():
            assert b.values[k] == pytest.approx(v, rel=1e-9, abs=1e-12, nan_ok=True), k
