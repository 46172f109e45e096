"""Ground-truth camera poses of the simulator (SPEC §1, §5).

World poses are ``(R_cam_world, t_cam_world)``: a world point X_w has camera coordinates
``R_cam_world X_w + t_cam_world``. The servo error pose is SPEC §1's ``(R_cur_des, x_f)``:
``X = R X* + x_f`` maps desired-frame coordinates to the current frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = [
    "WorldPose",
    "relative_pose",
    "world_pose_from_relative",
    "pose_of_current_in_desired",
    "hamilton_quaternion",
    "pose_errors",
    "offset_pose",
    "random_intrinsics",
    "random_start",
    "rotation_angle",
]


@dataclass(frozen=True)
class WorldPose:
    """Camera pose in the world: X_cam = R_cam_world X_w + t_cam_world."""

    R_cam_world: np.ndarray
    t_cam_world: np.ndarray


def relative_pose(cur: WorldPose, des: WorldPose) -> tuple[np.ndarray, np.ndarray]:
    """(R_cur_des, x_f) of SPEC §1 from the two world poses.

    X_w = R_desᵀ (X* - t_des) gives X = R_cur R_desᵀ X* + (t_cur - R_cur R_desᵀ t_des).
    """
    R_cur_des = cur.R_cam_world @ des.R_cam_world.T
    x_f = cur.t_cam_world - R_cur_des @ des.t_cam_world
    return R_cur_des, x_f


def world_pose_from_relative(R_cur_des: np.ndarray, x_f: np.ndarray, des: WorldPose) -> WorldPose:
    """Inverse of :func:`relative_pose`: the current camera's world pose."""
    return WorldPose(R_cur_des @ des.R_cam_world, x_f + R_cur_des @ des.t_cam_world)


def pose_of_current_in_desired(R_cur_des: np.ndarray, x_f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose of F expressed in F* (what /sim/camera_pose carries): (Rᵀ, -Rᵀ x_f)."""
    R_des_cur = R_cur_des.T
    return R_des_cur, -R_des_cur @ x_f


def hamilton_quaternion(R: np.ndarray) -> np.ndarray:
    """ROS (x, y, z, w) quaternion of a rotation matrix (Hamilton, w ≥ 0).

    Shepperd's method: pick the largest of w², x², y², z² to divide by, so no branch loses
    precision near 180°.
    """
    tr = float(np.trace(R))
    cands = np.array([tr, R[0, 0], R[1, 1], R[2, 2]])
    i = int(np.argmax(cands))
    if i == 0:
        w = 0.5 * np.sqrt(1.0 + tr)
        x, y, z = (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)
    elif i == 1:
        x = 0.5 * np.sqrt(1.0 + 2 * R[0, 0] - tr)
        w, y, z = (R[2, 1] - R[1, 2]) / (4 * x), (R[0, 1] + R[1, 0]) / (4 * x), (R[0, 2] + R[2, 0]) / (4 * x)
    elif i == 2:
        y = 0.5 * np.sqrt(1.0 + 2 * R[1, 1] - tr)
        w, x, z = (R[0, 2] - R[2, 0]) / (4 * y), (R[0, 1] + R[1, 0]) / (4 * y), (R[1, 2] + R[2, 1]) / (4 * y)
    else:
        z = 0.5 * np.sqrt(1.0 + 2 * R[2, 2] - tr)
        w, x, y = (R[1, 0] - R[0, 1]) / (4 * z), (R[0, 2] + R[2, 0]) / (4 * z), (R[1, 2] + R[2, 1]) / (4 * z)
    q = np.array([x, y, z, w], dtype=float)
    return -q if w < 0 else q


def rotation_angle(R: np.ndarray) -> float:
    """Angle of a rotation matrix (rad), robust near 0 and π."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return float(np.arctan2(s, c))


def pose_errors(R_cur_des: np.ndarray, x_f: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, camera-centre distance in metres) to the desired pose."""
    return float(np.degrees(rotation_angle(R_cur_des))), float(np.linalg.norm(x_f))


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def offset_pose(des: WorldPose, R_des_cur: np.ndarray, c_des: np.ndarray) -> WorldPose:
    """World pose of a camera whose frame F has orientation R_des_cur and centre c_des in F*."""
    R_cur_des = R_des_cur.T
    x_f = -R_cur_des @ np.asarray(c_des, float)
    return world_pose_from_relative(R_cur_des, x_f, des)


def random_intrinsics(rng: np.random.Generator, size: tuple[int, int] = (640, 480),
                      focal: tuple[float, float] = (650.0, 950.0), skew_max: float = 8.0,
                      center_spread: float = 30.0) -> np.ndarray:
    """A random true A of (5), skew included: a11, a22 ∈ focal, |a12| ≤ skew_max, principal
    point within ±center_spread px of the image centre (a camera whose centre is far off the
    image cannot see the rig it is aimed at, whatever the bounds allow)."""
    w, h = size
    return np.array([[rng.uniform(*focal), rng.uniform(-skew_max, skew_max),
                      w / 2 + rng.uniform(-center_spread, center_spread)],
                     [0.0, rng.uniform(*focal), h / 2 + rng.uniform(-center_spread, center_spread)],
                     [0.0, 0.0, 1.0]])


def random_start(rng: np.random.Generator, desired: WorldPose, aim: np.ndarray,
                 visible: Callable[[WorldPose], bool], angle_deg: tuple[float, float] = (15.0, 30.0),
                 distance_m: tuple[float, float] = (0.1, 0.2), tries: int = 2000) -> WorldPose:
    """A start pose angle_deg and distance_m away from ``desired`` from which ``visible`` holds.

    The eye moves by a random offset of the given length, looks at ``aim`` ± 3 cm, and rolls
    about its optical axis by up to ±30°; the draw is repeated until angle and visibility hold.
    """
    c_des = -desired.R_cam_world.T @ desired.t_cam_world
    for _ in range(tries):
        d = rng.normal(size=3)
        d *= rng.uniform(*distance_m) / np.linalg.norm(d)
        eye, tgt = c_des + d, np.asarray(aim, float) + rng.uniform(-0.03, 0.03, 3)
        z = (tgt - eye) / np.linalg.norm(tgt - eye)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        Rz = _rodrigues(np.array([0.0, 0.0, 1.0]), np.radians(rng.uniform(-30.0, 30.0)))
        R = Rz @ R
        start = WorldPose(R, -R @ eye)
        ang, dist = pose_errors(*relative_pose(start, desired))
        if angle_deg[0] <= ang <= angle_deg[1] and distance_m[0] <= dist <= distance_m[1] and visible(start):
            return start
    raise RuntimeError("no start pose satisfies the angle, distance and visibility constraints")
