"""Exact synthetic scenes (no images) for the geometry tests: A within bounds, poses, rig directions.

Imported by the tests in this folder (pytest's prepend mode puts the folder on sys.path).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uvs_cli.geometry.se3 import exp_so3

BOUNDS = dict(a11=(600.0, 1000.0), a22=(600.0, 1000.0), a12_max=10.0, a13_max=400.0, a23_max=300.0)


def random_A(rng: np.random.Generator) -> np.ndarray:
    b = BOUNDS
    return np.array([
        [rng.uniform(*b["a11"]), rng.uniform(-1, 1) * b["a12_max"], rng.uniform(-1, 1) * b["a13_max"]],
        [0.0, rng.uniform(*b["a22"]), rng.uniform(-1, 1) * b["a23_max"]],
        [0.0, 0.0, 1.0],
    ])


def random_rotation(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return exp_so3(axis * rng.uniform(0.0, max_angle))


@dataclass
class Scene:
    A: np.ndarray
    R: np.ndarray          # R_cur_des
    x_f: np.ndarray
    X_des: np.ndarray      # (n,3) coplanar points in F*
    dirs: np.ndarray       # (m,3) 3-D directions in F*

    def project(self, X: np.ndarray) -> np.ndarray:
        P = X @ self.A.T
        return P[:, :2] / P[:, 2:3]

    @property
    def X_cur(self) -> np.ndarray:
        return self.X_des @ self.R.T + self.x_f

    @property
    def p_des(self) -> np.ndarray:
        return self.project(self.X_des)

    @property
    def p_cur(self) -> np.ndarray:
        return self.project(self.X_cur)

    @property
    def vp_des(self) -> np.ndarray:
        return self.dirs @ self.A.T

    @property
    def vp_cur(self) -> np.ndarray:
        return self.dirs @ (self.A @ self.R).T

    @property
    def rbar_true(self) -> np.ndarray:
        return self.A @ self.R @ np.linalg.inv(self.A)


def random_scene(rng: np.random.Generator, n_points: int = 4, n_dirs: int = 4,
                 max_angle: float = np.pi * 0.6, max_shift: float = 0.3) -> Scene:
    """Plane points 0.4–1.5 m ahead of F*, a pose keeping them in front of F, random directions."""
    A = random_A(rng)
    while True:
        n = rng.normal(size=3)
        n[2] = abs(n[2]) + 1.0  # plane facing the camera, not edge-on
        n /= np.linalg.norm(n)
        d = rng.uniform(0.4, 1.5)
        # points on n·X = d around the optical axis
        e1 = np.cross(n, [1.0, 0, 0]); e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        c = rng.uniform(-0.2, 0.2, 2)
        X0 = n * d
        X_des = np.array([X0 + (c[0] + rng.uniform(-0.2, 0.2)) * e1 + (c[1] + rng.uniform(-0.2, 0.2)) * e2
                          for _ in range(n_points)])
        R = random_rotation(rng, max_angle)
        x_f = rng.uniform(-max_shift, max_shift, 3)
        X_cur = X_des @ R.T + x_f
        if X_des[:, 2].min() > 0.2 and X_cur[:, 2].min() > 0.2:
            break
    dirs = rng.normal(size=(n_dirs, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    return Scene(A, R, x_f, X_des, dirs)


def scale_rows(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    """Homogeneous rows times arbitrary non-zero scales of either sign."""
    s = rng.uniform(0.1, 10.0, x.shape[0]) * rng.choice([-1.0, 1.0], x.shape[0])
    return x * s[:, None]
