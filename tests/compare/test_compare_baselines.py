"""The calibrated baselines against ground truth: interaction matrix, pose/rotation estimates with
the true A, closed-loop convergence with the true A, and PBVS's calibration-error bias."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uvs_cli.compare.baselines import PBVS, TwoHalfD, View, point_interaction, theta_u
from uvs_cli.compare.rig import project
from uvs_cli.compare.study import Case, load_study, perturbed_intrinsics, run_case
from uvs_cli.geometry.se3 import exp_so3, integrate_pose

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "compare" / "converge.yaml"


@pytest.fixture(scope="module")
def study():
    return load_study(FIXTURE)


def _start_view(study):
    R_d, t_d = study.desired.world()
    R_s, t_s = study.starts[0].world()
    X = study.rig.points_world()
    return (R_d, t_d, R_s, t_s, X, View(project(study.A, R_d, t_d, X)[0]), View(project(study.A, R_s, t_s, X)[0]))


def test_point_interaction_matches_the_motion_of_a_static_point():
    # d/dt (x, y, ln z) under the exact SE(3) step of SPEC §1, by central differences
    X = np.array([0.05, -0.08, 0.7])
    v, w = np.array([0.03, -0.02, 0.05]), np.array([0.2, -0.1, 0.3])
    h = 1e-6

    def feat(dt):
        R, x = integrate_pose(np.eye(3), np.zeros(3), v, w, dt)
        P = R @ X + x
        return np.array([P[0] / P[2], P[1] / P[2], np.log(P[2])])

    numeric = (feat(h) - feat(-h)) / (2 * h)
    L = point_interaction(X[0] / X[2], X[1] / X[2], X[2])
    np.testing.assert_allclose(L @ np.r_[v, w], numeric, rtol=1e-6, atol=1e-9)


def test_theta_u_is_the_axis_angle_vector():
    u = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    np.testing.assert_allclose(theta_u(exp_so3(0.7 * u)), 0.7 * u, atol=1e-12)


def test_pbvs_pose_with_true_skewed_A_is_exact(study):
    # OpenCV's camera model has no skew: passing A to solvePnP would be off by ~0.25° here
    R_d, t_d, R_s, t_s, X, view_des, view = _start_view(study)
    assert study.A[0, 1] != 0
    pbvs = PBVS(study.A, study.rig, R_d, t_d)
    R_est, t_est = pbvs.estimate_pose(view)
    np.testing.assert_allclose(R_est, R_s, atol=1e-9)
    np.testing.assert_allclose(t_est, t_s, atol=1e-9)


def test_two_half_d_rotation_with_true_A_is_the_true_rotation(study):
    R_d, t_d, R_s, t_s, X, view_des, view = _start_view(study)
    z = (X @ R_d.T + t_d)[:, 2]
    ctl = TwoHalfD(study.A, study.rig, view_des, z[study.rig.coplanar_index[0]])
    R_est, H = ctl.rotation(view)
    np.testing.assert_allclose(R_est, R_s @ R_d.T, atol=1e-7)
    # α = z*/z of O_1 from the decomposition, against the true depths
    z_cur = (X @ R_s.T + t_s)[:, 2]
    i = study.rig.coplanar_index[0]
    assert 1.0 / float(H[2] @ ctl.m_des) == pytest.approx(z[i] / z_cur[i], rel=1e-7)


@pytest.mark.parametrize("name", ["pbvs", "2.5d", "ibvs"])
def test_baseline_converges_with_true_A(study, name):
    ci = [c.name for c in study.controllers].index(name)
    row = run_case(study, Case(0, ci, 0, 0, 0)).row
    assert row["initial_rot_deg"] > 20 and row["initial_trans_mm"] > 200
    assert row["final_rot_deg"] < 0.1, row
    assert row["final_trans_mm"] < 2.0, row
    assert row["converged"] == "yes" and row["invalid_frames"] == 0


def test_perturbed_intrinsics_have_the_requested_magnitudes(study):
    err = study.calibration_errors[3]
    A_hat = perturbed_intrinsics(study.A, err, seed=5)
    assert abs(A_hat[0, 0] / study.A[0, 0] - 1) == pytest.approx(err.focal)
    assert abs(A_hat[1, 1] / study.A[1, 1] - 1) == pytest.approx(err.focal)
    assert np.hypot(*(A_hat[:2, 2] - study.A[:2, 2])) == pytest.approx(err.principal_point)
    assert abs(A_hat[0, 1] - study.A[0, 1]) == pytest.approx(err.skew)
    np.testing.assert_array_equal(A_hat[[1, 2, 2], [0, 0, 1]], 0)


@pytest.mark.slow  # a run per calibration error; CI runs it
def test_pbvs_final_pose_error_grows_with_calibration_error(study):
    # The known behaviour: PBVS regulates the *estimated* pose to a 3-D goal, so a wrong Â
    # biases where it settles. Trend over the levels, per seed and in the median.
    pbvs = [c.name for c in study.controllers].index("pbvs")
    errs = np.array([[run_case(study, Case(0, pbvs, k, 0, seed)).row["final_trans_mm"]
                      + 10.0 * run_case(study, Case(0, pbvs, k, 0, seed)).row["final_rot_deg"]
                      for k in range(len(study.calibration_errors))] for seed in study.seeds])
    assert np.all(np.diff(np.median(errs, axis=0)) > 0), errs
    assert np.all(errs[:, -1] > errs[:, 0]), errs
    assert np.all(errs[:, 0] < 2.0)


def test_image_based_baselines_settle_at_the_image_goal_despite_calibration_error(study):
    # Teach-by-showing IBVS/2.5-D regulate image features: a wrong Â changes the path, not the goal.
    worst = study.calibration_errors[-1]
    for name in ("ibvs", "2.5d"):
        ci = [c.name for c in study.controllers].index(name)
        row = run_case(study, Case(0, ci, len(study.calibration_errors) - 1, 0, 0)).row
        assert row["calibration"] == worst.name
        assert row["final_rot_deg"] < 0.5 and row["final_trans_mm"] < 5.0, row


def test_paper_measurement_from_exact_corners_is_the_true_rbar_and_alpha(study):
    # the uncalibrated controller's input, against ground truth: R̄ = A R A⁻¹ (12), α_i = z_i*/z_i
    from uvs_cli.compare.baselines import _vanishing_points, paper_measurement

    R_d, t_d, R_s, t_s, X, view_des, view = _start_view(study)
    meas, status = paper_measurement(study.rig, view, view_des, _vanishing_points(study.rig, view_des))
    assert status == "ok"
    A = study.A
    np.testing.assert_allclose(meas.rbar, A @ (R_s @ R_d.T) @ np.linalg.inv(A), atol=1e-8)
    idx = study.rig.coplanar_index
    z_des, z_cur = (X @ R_d.T + t_d)[idx, 2], (X @ R_s.T + t_s)[idx, 2]
    np.testing.assert_allclose(meas.alpha, z_des / z_cur, rtol=1e-9)
    np.testing.assert_allclose(meas.points, view.corners[idx])
