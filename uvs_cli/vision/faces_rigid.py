"""The faces of a target as one rigid body: each frame's tracked faces fused into one camera
motion (vision.faces uses it after tracking every face on its own).

Why: a face's texture pins some directions of its homography well and others hardly. Seen
obliquely, or with relief that shifts with the view (a window's recess, a door frame), its far
corners can move several pixels at the same correlation, and frame after frame the track
drifts along them: on ViSP's castel the tower's walls were 9–45 px off by the last frame. The
faces of one rigid object move together,

    H_f = A [R r1_f, R r2_f, R t_f + t],

(r1_f, r2_f, t_f) the face's pose in the frame the target was given in, (R, t) the camera's
motion since. Fusing each face's track weighted by the information its texture gives on its
corners (vision.faces_align.corner_information, their inverse covariance), each face's
well-pinned directions fix the others'.

The camera A: Zhang's closed form over the homographies of the faces as given (their corners
clicked in that frame, so known exactly there; ``from_given``), which needs three faces or more
on planes not all parallel: known rectangles on three planes determine A from one image (a face
too oblique to be tracked still counts: its corners were given). It is fixed for the log, so
the tracks, which drift, never move it. With fewer faces, or an A no camera has
(``plausible_camera``), no fusion is made and every face keeps its own track.

Each fit is a Gauss–Newton on the six motion parameters (R ← exp([ω]×) R, t ← t + δt, the
gauge fixed by the given frame), from the last frame's motion, with exact Jacobians and a
convergence test on the corners' moves.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uvs_cli.geometry.se3 import exp_so3, skew
from uvs_cli.geometry.zhang import plane_pose, zhang_intrinsics
from uvs_cli.vision.faces_structure import image_conditioning
from uvs_cli.vision.faces_target import FaceSpec

MIN_GIVEN = 3            # faces given (in one frame) that Zhang's closed form needs
# what a camera's A can be (a body whose A is not is not used: the given corners or sizes do not
# fit one rigid object, as on rbt/sequence, whose roughly clicked cube gave cx = 691 px on a
# 640 px image and a skew of a quarter of the focal length)
MAX_SKEW_SHARE = 0.1     # |a12| at most this share of the focal length
MAX_ASPECT = 2.0         # fy / fx within [1/MAX_ASPECT, MAX_ASPECT]
MIN_FACES = 2            # faces tracked in a frame for a fusion (one alone: its own track)
ITERATIONS = 20
STEP_TOL_PX = 1e-4       # converged when no corner moves more than this (px)

__all__ = ["RigidFaces", "MIN_FACES", "plausible_camera"]


def plausible_camera(A: np.ndarray, size: tuple[int, int]) -> bool:
    """Whether A can be a camera's for images of ``size``: positive focal lengths of like
    size (MAX_ASPECT), a small skew (MAX_SKEW_SHARE) and the principal point in the image."""
    if not np.all(np.isfinite(A)):
        return False
    fx, fy, skew, cx, cy = A[0, 0], A[1, 1], A[0, 1], A[0, 2], A[1, 2]
    w, h = size
    return bool(fx > 0 and fy > 0 and 1 / MAX_ASPECT <= fy / fx <= MAX_ASPECT
                and abs(skew) <= MAX_SKEW_SHARE * max(fx, fy) and 0 <= cx <= w and 0 <= cy <= h)


@dataclass
class RigidFaces:
    """The faces' camera A, their poses and corners in the given frame's camera (metres), and
    the last fitted motion (R, t) since the given frame."""

    A: np.ndarray
    poses: dict[int, tuple[np.ndarray, np.ndarray]]   # face -> (R_f, t_f) in the given frame
    points: dict[int, np.ndarray]                     # face -> (4, 3) its corners there
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def from_given(cls, specs: list[FaceSpec], given: list[np.ndarray], use: list[int],
                   size: tuple[int, int]) -> "RigidFaces | None":
        """The body from the faces' given homographies, A from those of faces ``use``; None
        when they are fewer than MIN_GIVEN or do not determine a plausible A."""
        if len(use) < MIN_GIVEN:
            return None
        A = zhang_intrinsics([given[k] for k in use], image_conditioning(size))
        if A is None or not plausible_camera(A, size):
            return None
        poses = {k: plane_pose(A, H) for k, H in enumerate(given)}
        points = {k: np.column_stack([spec.corners_m, np.zeros(4)]) @ Rf.T + tf
                  for k, (spec, (Rf, tf)) in enumerate(zip(specs, poses.values()))}
        return cls(A, poses, points)

    def copy(self) -> "RigidFaces":
        return RigidFaces(self.A, self.poses, self.points, self.R.copy(), self.t.copy())

    def homography(self, k: int) -> np.ndarray:
        """Face k's homography (metres -> pixels) under the last fitted motion."""
        Rf, tf = self.poses[k]
        return self.A @ np.column_stack([self.R @ Rf[:, 0], self.R @ Rf[:, 1], self.R @ tf + self.t])

    def project(self, k: int, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Face k's four corners (8,) under (R, t) and their Jacobian (8, 6) in (ω, δt)."""
        X = self.points[k] @ R.T + t                         # (4,3) current camera frame
        U = X @ self.A.T
        x = U[:, :2] / U[:, 2:3]
        J = np.zeros((8, 6))
        for i in range(4):
            u = U[i]
            dpi = np.array([[1 / u[2], 0, -u[0] / u[2] ** 2], [0, 1 / u[2], -u[1] / u[2] ** 2]]) @ self.A
            # X = R P + t, R ← exp([ω]×) R: ∂X/∂ω = −[R P]×, ∂X/∂t = I
            J[2 * i:2 * i + 2, :3] = dpi @ (-skew(X[i] - t))
            J[2 * i:2 * i + 2, 3:] = dpi
        return x.ravel(), J

    def fit(self, tracks: dict[int, tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray] | None:
        """The motion that fits ``tracks`` ({face: (its tracked corners (4,2), their
        information (8,8))}) best, from the last motion; it becomes the last motion. None when
        fewer than MIN_FACES faces are given or the fit does not converge (the last motion is
        then kept)."""
        if len(tracks) < MIN_FACES:
            return None
        R, t = self.R.copy(), self.t.copy()
        for _ in range(ITERATIONS):
            N = np.zeros((6, 6))
            g = np.zeros(6)
            Js = {}
            for k, (c, L) in tracks.items():
                x, J = self.project(k, R, t)
                r = x - np.asarray(c, float).ravel()
                N += J.T @ L @ J
                g += J.T @ L @ r
                Js[k] = J
            try:
                d = -np.linalg.solve(N, g)
            except np.linalg.LinAlgError:
                return None
            if not np.all(np.isfinite(d)):
                return None
            R, t = exp_so3(np.asarray(d[:3], np.float64)) @ R, t + d[3:]
            move = max(float(np.max(np.abs(J @ d))) for J in Js.values())
            if move < STEP_TOL_PX:
                self.R, self.t = R, t
                return R, t
        return None
