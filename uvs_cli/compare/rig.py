"""The rig as the comparison study knows it: explicit 3-D corner positions, per-board plane coordinates.

This is the comparison's own model, given in COMPARE.yaml (``rig:``), never read from a target file:
PBVS needs the rig's 3-D geometry, which the uncalibrated controller never sees. The other
controllers only use each board's planar grid (for plane-to-image homographies) and the four
coplanar points O_1..O_4.

Corner id ``k`` of a board with ``squares: [sx, sy]`` sits at row ``k // (sx-1)``, column
``k % (sx-1)`` (SPEC §4), at board-plane coordinates ``((col+1) L, (row+1) L)`` (OpenCV ChArUco
chessboard corners, origin at the board's top-left corner). A board is placed by its centre and
in-plane axes in the world (SPEC §5): ``X_w = center + (x_b - sx L/2) x_axis + (y_b - sy L/2) y_axis``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sim.render import look_at  # SPEC §5 camera from eye/look_at, shared with the simulator

__all__ = ["BoardModel", "RigModel", "look_at", "project"]


@dataclass(frozen=True)
class BoardModel:
    name: str
    squares: tuple[int, int]
    square_length: float
    center: np.ndarray  # (3,) world
    x_axis: np.ndarray  # (3,) unit, world
    y_axis: np.ndarray  # (3,) unit, world

    @property
    def n_corners(self) -> int:
        return (self.squares[0] - 1) * (self.squares[1] - 1)

    def plane_xy(self) -> np.ndarray:
        """(n,2) board-plane coordinates of corners 0..n-1 (metres)."""
        k = np.arange(self.n_corners)
        cols, rows = k % (self.squares[0] - 1), k // (self.squares[0] - 1)
        return np.stack([(cols + 1) * self.square_length, (rows + 1) * self.square_length], axis=1)

    def corners_world(self) -> np.ndarray:
        """(n,3) world coordinates of corners 0..n-1."""
        xy = self.plane_xy()
        half = 0.5 * self.square_length * np.asarray(self.squares, dtype=float)
        return self.center + (xy[:, :1] - half[0]) * self.x_axis + (xy[:, 1:] - half[1]) * self.y_axis


@dataclass(frozen=True)
class RigModel:
    """Every corner of every board stacked in board order; O_1..O_4 as indices into that stack."""

    boards: tuple[BoardModel, ...]
    coplanar_board: int
    coplanar_ids: tuple[int, int, int, int]

    def board_slice(self, i: int) -> slice:
        start = sum(b.n_corners for b in self.boards[:i])
        return slice(start, start + self.boards[i].n_corners)

    @property
    def n_corners(self) -> int:
        return sum(b.n_corners for b in self.boards)

    def points_world(self) -> np.ndarray:
        return np.vstack([b.corners_world() for b in self.boards])

    @property
    def coplanar_index(self) -> np.ndarray:
        """Indices of O_1..O_4 into the stacked corners."""
        return self.board_slice(self.coplanar_board).start + np.asarray(self.coplanar_ids)


def project(A: np.ndarray, R_cam_world: np.ndarray, t_cam_world: np.ndarray, X_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (n,2) and depths (n,) of world points, p = A m (4)."""
    X_c = X_w @ R_cam_world.T + t_cam_world
    z = X_c[:, 2]
    p = (X_c / z[:, None]) @ A.T
    return p[:, :2], z
