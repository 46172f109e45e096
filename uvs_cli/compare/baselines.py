"""Calibrated baseline controllers for the comparison study, and the paper's controller behind the same call.

Every controller here answers ``step(view, t) -> Command``: ``view`` holds the pixels of every rig
corner in the current image (what a detector hands over), the command is the camera twist
(v_c, ω_c) expressed in the current camera frame F (SPEC §1). Each calibrated baseline is given an
intrinsics estimate Â (the true A, or a perturbed one) and uses it wherever its textbook law
needs A; the uncalibrated controller of the paper only gets Â as the starting guess φ̂(0).

Conventions (SPEC §1): ``R_cur_des`` maps F* coordinates to F, ``X = R X* + x_f``; a static point
obeys Ẋ = -v_c - ω_c × X. For a rotation R = rot(u, θ), θu(R) is its axis-angle vector; with (17)
q_v = -sin(θ/2) u, so the paper's ω_c = -K q̄_v and the laws below all turn the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.depth import pixel_homography
from ..geometry.se3 import nearest_rotation
from ..status import Status
from .rig import RigModel

__all__ = [
    "View",
    "Command",
    "theta_u",
    "point_interaction",
    "PBVS",
    "TwoHalfD",
    "IBVS",
    "Uncalibrated",
    "board_homography",
    "paper_measurement",
]


@dataclass(frozen=True)
class View:
    """Pixels (N,2) of every rig corner in the rig's stacked order (NaN rows: not seen)."""

    corners: np.ndarray


@dataclass(frozen=True)
class Command:
    v: np.ndarray  # (3,) m/s in F
    omega: np.ndarray  # (3,) rad/s in F
    valid: bool = True
    status: Status = Status.OK


_LM_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-12)


def _stop(status: Status) -> Command:
    return Command(np.zeros(3), np.zeros(3), False, status)


def theta_u(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector θu of a rotation matrix (cv2.Rodrigues handles θ near 0 and π)."""
    return cv2.Rodrigues(np.ascontiguousarray(R, dtype=float))[0].ravel()


def _normalized(A_hat: np.ndarray, p: np.ndarray) -> np.ndarray:
    """m̂ = Â⁻¹ p for pixel rows p (n,2) -> (n,3)."""
    ph = np.hstack([p, np.ones((len(p), 1))])
    return np.linalg.solve(A_hat, ph.T).T


def point_interaction(x: float, y: float, z: float) -> np.ndarray:
    """(3,6) interaction of (x, y, ln z) of a static point under Ẋ = -v - ω × X: ṡ = L [v; ω]."""
    return np.array(
        [
            [-1.0 / z, 0.0, x / z, x * y, -(1.0 + x * x), y],
            [0.0, -1.0 / z, y / z, 1.0 + y * y, -x * y, -x],
            [0.0, 0.0, -1.0 / z, -y, x, 0.0],
        ]
    )


class PBVS:
    """Position-based VS: pose by cv2.solvePnP with Â on the rig's 3-D corners, law on (t, θu).

    Frames: the error is the pose of the current camera F expressed in the desired camera frame F*,
    ``s = (t, θu)`` with ``t = c*t_c = -Rᵀ x_f`` and ``θu = θu(c*R_c) = θu(Rᵀ)``; the command is in F:
    ``v_c = -λ_v c*R_cᵀ t`` and ``ω_c = -λ_ω θu`` (Chaumette & Hutchinson 2006, "c*t_c" variant),
    which gives ṫ = -λ_v t and a geodesic rotation. The goal is a 3-D pose (``R_des_world``,
    ``t_des_world``: the desired camera in the rig's frame), as PBVS is used with a model: an
    error in Â then biases the estimated pose and so the pose the loop settles at. (Taught by
    showing instead, i.e. the goal itself estimated with Â from the desired image, the bias
    cancels at the goal; the study's ``goal: image`` option.)
    """

    def __init__(self, A_hat: np.ndarray, rig: RigModel, R_des_world: np.ndarray, t_des_world: np.ndarray,
                 lambda_v: float = 1.0, lambda_w: float = 1.0) -> None:
        self.A_hat = np.asarray(A_hat, dtype=float)
        self.X_w = rig.points_world()
        self.R_des_world, self.t_des_world = np.asarray(R_des_world, float), np.asarray(t_des_world, float)
        self.lambda_v, self.lambda_w = lambda_v, lambda_w

    def estimate_pose(self, view: View) -> tuple[np.ndarray, np.ndarray] | None:
        """(R_cam_world, t_cam_world) from the seen corners with Â.

        The pixels are normalised by Â⁻¹ first and PnP runs with an identity camera matrix:
        OpenCV's camera model has no skew term, so passing Â itself would silently drop â12.
        SQPNP (global) then Levenberg–Marquardt on the reprojection error.
        """
        seen = np.isfinite(view.corners).all(axis=1)
        if seen.sum() < 6:
            return None
        obj = self.X_w[seen]
        img = np.ascontiguousarray(_normalized(self.A_hat, view.corners[seen])[:, :2])
        ok, rvec, tvec = cv2.solvePnP(obj, img, np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, np.eye(3), None, rvec, tvec, _LM_CRITERIA)
        return cv2.Rodrigues(rvec)[0], tvec.ravel()

    def step(self, view: View, t: float) -> Command:
        pose = self.estimate_pose(view)
        if pose is None:
            return _stop(Status.PNP_FAILED)
        R_cur_world, t_cur_world = pose
        R_cur_des = R_cur_world @ self.R_des_world.T
        x_f = t_cur_world - R_cur_des @ self.t_des_world
        R_des_cur = R_cur_des.T
        t_des_cur = -R_des_cur @ x_f
        return Command(-self.lambda_v * (R_des_cur.T @ t_des_cur), -self.lambda_w * theta_u(R_des_cur))


def board_homography(plane_xy: np.ndarray, pixels: np.ndarray) -> np.ndarray | None:
    """Plane-to-image homography of one board (pixels ~ H [x_b, y_b, 1]) from its seen corners.

    geometry's conditioned float64 DLT: cv2.findHomography is ~1e-3 off on exact data, which
    would put a floor under the baselines' convergence."""
    seen = np.isfinite(pixels).all(axis=1)
    if seen.sum() < 4:
        return None
    return pixel_homography(plane_xy[seen], pixels[seen])


def _pixel_homography(p_des: np.ndarray, p_cur: np.ndarray) -> np.ndarray | None:
    """G with p_cur ~ G p_des from the corners seen in both images."""
    seen = np.isfinite(p_des).all(axis=1) & np.isfinite(p_cur).all(axis=1)
    if seen.sum() < 4:
        return None
    return pixel_homography(p_des[seen], p_cur[seen])


class TwoHalfD:
    """2½-D visual servoing (Malis, Chaumette & Boudet 1999) with the paper's point and log-depth features.

    Rotation: G (p ~ G p*) of the coplanar board's corners, decomposed with Â by
    cv2.decomposeHomographyMat into (R, t/d*, n*); of the four solutions the one kept has n*
    closest (up to sign) to the board normal measured in the desired image with Â (from that
    board's plane-to-image homography), so no 3-D model is needed.
    Translation features: e = (x̂ - x̂*, ŷ - ŷ*, -ln α̂) of O_feature with m̂ = Â⁻¹ p and
    α̂ = z*/z = 1/(e3ᵀ Ĥ m̂*), Ĥ = R̂ + (t/d*) n*ᵀ; the paper's (26)-(27) in normalised units.
    Law (in F): ω_c = λ_ω θu(R̂_cur_des) (= -λ_ω θu(c*R_c)), and
    v_c = L̂_v⁻¹ (-λ_v e - L̂_ω ω_c) with the point's interaction at ẑ = ẑ*/α̂ (ẑ* given).
    """

    def __init__(self, A_hat: np.ndarray, rig: RigModel, view_des: View, z_des: float, feature_index: int = 1,
                 lambda_v: float = 1.0, lambda_w: float = 1.0) -> None:
        self.A_hat = np.asarray(A_hat, dtype=float)
        self.sl = rig.board_slice(rig.coplanar_board)
        self.p_des = view_des.corners[self.sl]
        self.feature = int(rig.coplanar_index[feature_index - 1])
        self.m_des = _normalized(self.A_hat, view_des.corners[[self.feature]])[0]
        self.z_des = float(z_des)
        self.lambda_v, self.lambda_w = lambda_v, lambda_w
        H_plane = board_homography(rig.boards[rig.coplanar_board].plane_xy(), self.p_des)
        if H_plane is None:
            raise ValueError("the coplanar board is not seen in the desired view")
        r = np.linalg.solve(self.A_hat, H_plane)
        n = np.cross(r[:, 0], r[:, 1])
        self.n_des = n / np.linalg.norm(n) * np.sign(n @ self.m_des)

    def rotation(self, view: View) -> tuple[np.ndarray, np.ndarray] | None:
        """(R̂_cur_des, Ĥ) from the homography decomposition with Â."""
        G = _pixel_homography(self.p_des, view.corners[self.sl])
        if G is None:
            return None
        # decompose Â⁻¹ G Â with K = I: OpenCV's K has no skew term. G has any scale and sign;
        # the sign is fixed by m = α H m* with α > 0 (near the goal OpenCV returns H/σ2 as "R")
        H_n = np.linalg.solve(self.A_hat, G @ self.A_hat)
        if float(H_n[2] @ self.m_des) < 0:
            H_n = -H_n
        n_sol, Rs, ts, ns = cv2.decomposeHomographyMat(H_n, np.eye(3))
        # (R, t, n) and (R, -t, -n) give the same H, so only |n·n̂*| matters; near the goal
        # (t -> 0) n is ill-defined but every solution's R is then the same
        k = int(np.argmax([abs(float(n.ravel() @ self.n_des)) for n in ns]))
        best = (nearest_rotation(Rs[k]), Rs[k] + ts[k].reshape(3, 1) @ ns[k].reshape(1, 3))
        return best

    def step(self, view: View, t: float) -> Command:
        rot = self.rotation(view)
        if rot is None or not np.isfinite(view.corners[self.feature]).all():
            return _stop(Status.NO_HOMOGRAPHY)
        R_cur_des, H = rot
        alpha = 1.0 / float(H[2] @ self.m_des)
        if not alpha > 0:
            return _stop(Status.NEGATIVE_DEPTH)
        m = _normalized(self.A_hat, view.corners[[self.feature]])[0]
        e = np.array([m[0] - self.m_des[0], m[1] - self.m_des[1], -np.log(alpha)])
        L = point_interaction(m[0], m[1], self.z_des / alpha)
        omega = self.lambda_w * theta_u(R_cur_des)
        v = np.linalg.solve(L[:, :3], -self.lambda_v * e - L[:, 3:] @ omega)
        return Command(v, omega)


class IBVS:
    """Image-based VS on O_1..O_4: s = (x̂_i, ŷ_i) with m̂ = Â⁻¹ p, v = -λ L̂⁺ (s - s*) in F.

    L̂ stacks the points' interaction rows built with Â and the desired depths z_i* (given):
    ``interaction: desired`` uses L(s*, z*) (constant), ``current`` L(s, z*), ``mean`` their
    average (Malis 2004), the usual choices when only the desired depth is known.
    """

    def __init__(self, A_hat: np.ndarray, rig: RigModel, view_des: View, z_des: np.ndarray,
                 lam: float = 1.0, interaction: str = "mean") -> None:
        if interaction not in ("desired", "current", "mean"):
            raise ValueError(f"interaction must be desired|current|mean, got {interaction!r}")
        self.A_hat = np.asarray(A_hat, dtype=float)
        self.idx = rig.coplanar_index
        self.s_des = _normalized(self.A_hat, view_des.corners[self.idx])[:, :2]
        self.z_des = np.asarray(z_des, dtype=float)
        self.lam, self.interaction = lam, interaction
        self.L_des = self._stack(self.s_des)

    def _stack(self, s: np.ndarray) -> np.ndarray:
        return np.vstack([point_interaction(x, y, z)[:2] for (x, y), z in zip(s, self.z_des)])

    def step(self, view: View, t: float) -> Command:
        p = view.corners[self.idx]
        if not np.isfinite(p).all():
            return _stop(Status.POINTS_LOST)
        s = _normalized(self.A_hat, p)[:, :2]
        if self.interaction == "desired":
            L = self.L_des
        elif self.interaction == "current":
            L = self._stack(s)
        else:
            L = 0.5 * (self.L_des + self._stack(s))
        u = -self.lam * np.linalg.pinv(L) @ (s - self.s_des).ravel()
        return Command(u[:3], u[3:])


def _vanishing_points(rig: RigModel, view: View) -> np.ndarray | None:
    """Two vanishing points per board (its grid's row and column directions), unit homogeneous.

    The board's plane-to-image homography maps the points at infinity [1,0,0] and [0,1,0] of its
    grid to its first two columns: the vanishing points of the row and column families (SPEC §4),
    as the 'best' estimator of SPEC §3 does.
    """
    vps = []
    for i, board in enumerate(rig.boards):
        H = board_homography(board.plane_xy(), view.corners[rig.board_slice(i)])
        if H is None:
            return None
        vps += [H[:, 0] / np.linalg.norm(H[:, 0]), H[:, 1] / np.linalg.norm(H[:, 1])]
    return np.array(vps)


def paper_measurement(rig: RigModel, view: View, view_des: View, vp_des: np.ndarray):
    """The paper's measurement from corner pixels: R̄ (11)-(16), α_i (SPEC §2), O_1..O_4 -> Measurement."""
    from ..control.controller import Measurement
    from ..geometry.depth import depth_ratios
    from ..geometry.rbar import rbar_from_vanishing_points

    vp = _vanishing_points(rig, view)
    if vp is None:
        return None, Status.NO_TARGET
    rbar = rbar_from_vanishing_points(vp, vp_des)
    sl = rig.board_slice(rig.coplanar_board)
    seen = np.isfinite(view.corners[sl]).all(axis=1)
    G = pixel_homography(view_des.corners[sl][seen], view.corners[sl][seen])
    idx = rig.coplanar_index
    alpha = depth_ratios(G, rbar, view_des.corners[idx])
    if not np.all(alpha > 0) or not np.isfinite(view.corners[idx]).all():
        return None, Status.BAD_DEPTH
    return Measurement(rbar=rbar, alpha=alpha, points=view.corners[idx].copy(),
                       points_des=view_des.corners[idx].copy()), Status.OK


class Uncalibrated:
    """The paper's controller (control.Controller, (30) and (40)-(41)) fed from corner pixels.

    It never sees A: R̄ comes from the vanishing points of the boards' grids (11)-(16) and α from
    the coplanar board's pixel homography (SPEC §2). Â enters only through φ̂(0) (the caller's
    choice: true_phi(Â, ẑ*) or zeros), as a best guess the adaptation (41) then corrects.
    """

    def __init__(self, controller, rig: RigModel, view_des: View) -> None:
        self.controller = controller
        self.rig, self.view_des = rig, view_des
        vp_des = _vanishing_points(rig, view_des)
        if vp_des is None:
            raise ValueError("a board is not seen in the desired view")
        self.vp_des = vp_des

    def step(self, view: View, t: float) -> Command:
        meas, status = paper_measurement(self.rig, view, self.view_des, self.vp_des)
        out = self.controller.step(meas, t, status=status)
        if not out.valid:
            return _stop(out.status)
        return Command(np.asarray(out.v, float), np.asarray(out.omega, float), True, out.status)
