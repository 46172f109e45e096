"""Theorem 1 in geometry: the closed loop with exact features (no images) regulates pose to the goal.

The camera pose is integrated exactly on SE(3) from the commanded (v_c, ω_c); the controller sees
only pixels (coplanar points and vanishing points) and the bounds of A, never A itself.
"""

from __future__ import annotations

import numpy as np
import pytest

from uvs_cli.control.controller import Controller, ControllerConfig, Measurement
from uvs_cli.control.gains import Bounds, check_gains, damping_gains_from_bounds, preconditioned_bounds, preconditioner
from uvs_cli.control.rotation import angular_velocity
from uvs_cli.geometry.depth import depth_ratios, pixel_homography
from uvs_cli.geometry.quaternion import measurable_quaternion, quaternion_from_rotation
from uvs_cli.geometry.rbar import rbar_from_vanishing_points
from uvs_cli.geometry.se3 import exp_so3, integrate_pose

BOUNDS = Bounds(a11=(600.0, 1000.0), a22=(600.0, 1000.0), a12_max=10.0, a13_max=400.0, a23_max=300.0)
T = preconditioner(1.0 / 800.0, 0.0, 0.0)  # centred on the middle of the a13, a23 bounds
DT, DURATION = 1.0 / 30.0, 10.0


def _config(kw=(4.0, 4.0, 4.0), gamma=(0.05, 0.05, 0.05)) -> ControllerConfig:
    gains = damping_gains_from_bounds(preconditioned_bounds(BOUNDS, T), kw[0], kw[1], kw[2], margin=1.1)
    return ControllerConfig(gains=gains, kv=np.array([4.0, 4.0, 4.0]),
                            gamma=tuple(np.float64(g) for g in gamma), feature_index=1, T=T)


def _random_A(rng):
    b = BOUNDS
    return np.array([[rng.uniform(*b.a11), rng.uniform(-1, 1) * b.a12_max, rng.uniform(-1, 1) * b.a13_max],
                     [0.0, rng.uniform(*b.a22), rng.uniform(-1, 1) * b.a23_max], [0.0, 0.0, 1.0]])


def _scene(rng):
    """Plane points about 0.8 m ahead of F*, 5 rig directions, a start pose within 30° and 0.2 m."""
    n = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 1.0])
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [0.0, 1.0, 0.0]); e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    c = n * rng.uniform(0.6, 1.0)
    X_des = np.array([c + 0.1 * (sx * e1 + sy * e2) for sx, sy in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
    dirs = rng.normal(size=(5, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    axis = rng.normal(size=3); axis /= np.linalg.norm(axis)
    R0 = exp_so3(axis * np.deg2rad(rng.uniform(5.0, 30.0)))
    x = rng.normal(size=3); x *= rng.uniform(0.05, 0.2) / np.linalg.norm(x)
    # x is the start position of the camera centre in F*; x_f = -R x
    return X_des, dirs, R0, -R0 @ x


def _measure(A, R, x_f, X_des, dirs, rng) -> Measurement:
    def proj(X):
        P = X @ A.T
        return P[:, :2] / P[:, 2:3]
    X_cur = X_des @ R.T + x_f
    assert X_cur[:, 2].min() > 0.05, "a point went behind the camera"
    p_des, p_cur = proj(X_des), proj(X_cur)
    scale = rng.uniform(0.5, 2.0, (len(dirs), 1))  # vanishing points are homogeneous: any scale
    rbar = rbar_from_vanishing_points(scale * (dirs @ (A @ R).T), dirs @ A.T)
    G = pixel_homography(p_des, p_cur)
    return Measurement(rbar=rbar, alpha=depth_ratios(G, rbar, p_des), points=p_cur, points_des=p_des)


def _run(A, scene, config, rng, duration=DURATION):
    X_des, dirs, R, x_f = scene
    ctl = Controller(config)
    t, out = 0.0, None
    for _ in range(int(round(duration / DT))):
        out = ctl.step(_measure(A, R, x_f, X_des, dirs, rng), t)
        assert out.valid and out.status == "ok"
        R, x_f = integrate_pose(R, x_f, out.v, out.omega, DT)
        t += DT
    return out, R, x_f


# twenty closed loops: CI's slow set (one loop of each kind stays in the default run)
@pytest.mark.slow
def test_theorem_1_twenty_random_cameras_and_starts():
    rng = np.random.default_rng(20240601)
    config = _config()
    worst = np.zeros(4)
    for case in range(20):
        A = _random_A(rng)
        scene = _scene(rng)
        out, R, x_f = _run(A, scene, config, rng)
        q0, qv = quaternion_from_rotation(R)
        errs = np.array([np.linalg.norm(out.qv), np.linalg.norm(out.e), 2 * np.arcsin(min(1.0, np.linalg.norm(qv))),
                         np.linalg.norm(R.T @ x_f)])
        worst = np.maximum(worst, errs)
        assert errs[0] < 1e-6 and errs[1] < 1e-6, f"case {case}: |q̄v|={errs[0]:.2e} |e|={errs[1]:.2e}"
        assert errs[2] < 1e-5 and errs[3] < 1e-5, f"case {case}: rot={errs[2]:.2e} rad trans={errs[3]:.2e} m"
        # the adaptation ran: φ̂ moved away from its zero start
        assert np.abs(out.phi3).sum() > 0
    print(f"worst of 20: |q̄v| {worst[0]:.1e}, |e| {worst[1]:.1e} px, rotation {worst[2]:.1e} rad, translation {worst[3]:.1e} m")
    assert all(c.ok for c in check_gains(preconditioned_bounds(BOUNDS, T), config.gains))


def test_without_preconditioning_also_converges():
    # the paper's raw pixel coordinates with the SPEC §5 example gains (no T)
    rng = np.random.default_rng(7)
    gains = damping_gains_from_bounds(BOUNDS, 1.0, 1.0, 1.0, margin=1.1)
    config = ControllerConfig(gains=gains, kv=np.array([0.002, 0.002, 1.0]),
                              gamma=(np.float64(1e-13), np.float64(1e-13), np.float64(1e-7)))
    A = _random_A(rng)
    out, R, x_f = _run(A, _scene(rng), config, rng, duration=20.0)
    assert np.linalg.norm(out.qv) < 1e-8 and np.linalg.norm(out.e) < 1e-5


def test_flipped_quaternion_sign_diverges():
    """With -q̄_v the rotation loop runs away from the goal: the SPEC §2 sign rule matters."""
    rng = np.random.default_rng(3)
    gains = _config().gains
    for sign, check in [(1.0, lambda a: a < 1e-4), (-1.0, lambda a: a > np.deg2rad(150))]:
        A = T @ _random_A(rng)
        R = exp_so3(np.deg2rad(10.0) * np.array([0.6, -0.8, 0.0]))
        for _ in range(300):
            _, qv_bar = measurable_quaternion(A @ R @ np.linalg.inv(A))
            R, _ = integrate_pose(R, np.zeros(3), np.zeros(3), angular_velocity(sign * qv_bar, gains), DT)
        q0, qv = quaternion_from_rotation(R)
        angle = 2 * np.arctan2(np.linalg.norm(qv), q0)
        assert check(angle), f"sign {sign}: final angle {np.rad2deg(angle):.3g} deg"
