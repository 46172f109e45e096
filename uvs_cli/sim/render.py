"""Render a ChArUco rig through a pinhole camera with an upper-triangular A (skew allowed).

Each board's ``generateImage`` texture is warped by ``S A [r1 r2 t] T_tex⁻¹`` (cv2.warpPerspective)
where T_tex maps board metres to texture pixels with OpenCV's pixel-centre convention (a board
point at x metres sits at texture coordinate x·ppm - 0.5) and S is the supersampling map; the
supersampled canvas is box-filtered down (INTER_AREA). Ground truth comes from
``project_corners`` with the same A, so rendered corners agree with it to a few hundredths of a
pixel.

Frames (SPEC §1, §5): X_cam = R_cam_world X_world + t_cam_world; a board's frame has x = x_axis,
y = y_axis, z = x × y pointing into the board (its printed side faces -z); the board frame origin
is the board's top-left corner, as in OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from uvs_cli.vision.target import BoardSpec, Target, cv_board

BACKGROUND = 128      # mid-grey
BOARD_BACK = 170      # a board seen from behind: plain backing, nothing detectable
_NEAR = 1e-3          # metres; boards reaching behind this plane are not drawn


@dataclass(frozen=True)
class BoardPlacement:
    """A board in the world (SPEC §5): its centre and in-plane axes (need not be exactly unit)."""

    center: tuple[float, float, float]
    x_axis: tuple[float, float, float]
    y_axis: tuple[float, float, float]

    def rotation(self) -> np.ndarray:
        """R_world_board: columns are the orthonormalised board axes x, y, z = x × y."""
        x = np.asarray(self.x_axis, float)
        x = x / np.linalg.norm(x)
        y = np.asarray(self.y_axis, float)
        y = y - x * (x @ y)
        y = y / np.linalg.norm(y)
        return np.stack([x, y, np.cross(x, y)], axis=1)


def look_at(eye, target) -> tuple[np.ndarray, np.ndarray]:
    """SPEC §5 camera: z toward ``target``, x = unit(z × up), y = z × x, up = world +z.

    Returns (R_cam_world, t_cam_world) with X_cam = R_cam_world X_world + t_cam_world.
    """
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    nx = np.linalg.norm(x)
    if nx < 1e-9:
        raise ValueError("look_at: viewing direction parallel to world up")
    x = x / nx
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def board_pose_world(spec: BoardSpec, placement: BoardPlacement) -> tuple[np.ndarray, np.ndarray]:
    """(R_world_board, t_world_board): X_world = R b + t for board-frame point b (metres)."""
    R = placement.rotation()
    w, h = spec.size_m
    t = np.asarray(placement.center, float) - R @ np.array([w / 2, h / 2, 0.0])
    return R, t


def board_pose_cam(spec: BoardSpec, placement: BoardPlacement, R_cam_world: np.ndarray,
                   t_cam_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_cam_board, t_cam_board) composing the board placement with world → camera."""
    R_wb, t_wb = board_pose_world(spec, placement)
    return R_cam_world @ R_wb, R_cam_world @ t_wb + np.asarray(t_cam_world, float)


def board_to_image(spec: BoardSpec, placement: BoardPlacement, A: np.ndarray,
                   R_cam_world: np.ndarray, t_cam_world: np.ndarray) -> np.ndarray:
    """H = A [r1 r2 t]: board metres (x, y, 1) → pixels, positive third row for visible points."""
    R, t = board_pose_cam(spec, placement, R_cam_world, t_cam_world)
    return np.asarray(A, float) @ np.column_stack([R[:, 0], R[:, 1], t])


def rig_points_world(target: Target, placements: dict[str, BoardPlacement],
                     board_index: int, ids: np.ndarray | None = None) -> np.ndarray:
    """(k,3) world coordinates of a board's chessboard corners (the rig's 3-D model)."""
    spec = target.boards[board_index]
    R, t = board_pose_world(spec, placements[spec.name])
    xy = spec.corner_xy(ids)
    return xy @ R[:, :2].T + t


def project_corners(target: Target, placements: dict[str, BoardPlacement], A: np.ndarray,
                    R_cam_world: np.ndarray, t_cam_world: np.ndarray) -> list[np.ndarray]:
    """Ground-truth pixels, per board in target order, of every chessboard corner (row = id).

    Returns a list of (n_corners, 2) arrays; points behind the camera are NaN.
    """
    out = []
    for i, spec in enumerate(target.boards):
        H = board_to_image(spec, placements[spec.name], A, R_cam_world, t_cam_world)
        xy = spec.corner_xy()
        p = np.column_stack([xy, np.ones(len(xy))]) @ H.T
        uv = p[:, :2] / p[:, 2:3]
        uv[p[:, 2] <= 0] = np.nan
        out.append(uv)
    return out


def corner_depths(target: Target, placements: dict[str, BoardPlacement], board_index: int,
                  R_cam_world: np.ndarray, t_cam_world: np.ndarray) -> np.ndarray:
    """(n_corners,) camera-frame depth z of each corner of a board (for α ground truth)."""
    X = rig_points_world(target, placements, board_index)
    return X @ np.asarray(R_cam_world)[2] + np.asarray(t_cam_world)[2]


@lru_cache(maxsize=64)
def _texture(spec: BoardSpec, px_per_square: int) -> np.ndarray:
    sx, sy = spec.squares
    board = cv_board(spec)
    return board.generateImage((sx * px_per_square, sy * px_per_square), marginSize=0, borderBits=1)


def _texture_level(spec: BoardSpec, H_px: np.ndarray) -> int:
    """Pixels per square of the texture: about 1–2 texture pixels per (supersampled) canvas pixel
    at the board's finest scale, so the linear warp neither aliases nor blurs."""
    w, h = spec.size_m
    c = np.array([[0, 0, 1], [w, 0, 1], [0, h, 1], [w, h, 1]], float) @ H_px.T
    c = c[:, :2] / c[:, 2:3]
    span = max(np.linalg.norm(c[1] - c[0]), np.linalg.norm(c[3] - c[2]),
               np.linalg.norm(c[2] - c[0]), np.linalg.norm(c[3] - c[1]))
    need = 2.0 * span / max(spec.squares)
    level = 8
    while level < need and level < 512:
        level *= 2
    return level


def render_rig(target: Target, placements: dict[str, BoardPlacement], A: np.ndarray,
               R_cam_world: np.ndarray, t_cam_world: np.ndarray, size: tuple[int, int],
               noise_sigma: float = 0.0, rng: np.random.Generator | None = None,
               supersample: int = 4) -> np.ndarray:
    """Grey uint8 image (h, w) of the rig seen by camera (A, R_cam_world, t_cam_world).

    Boards are drawn far to near (painter's order); a board seen from behind is drawn as a plain
    backing. Additive Gaussian noise of std ``noise_sigma`` grey levels comes from ``rng``.
    """
    w, h = int(size[0]), int(size[1])
    s = int(supersample)
    # canvas pixel centre of image pixel u is at (u + 0.5) s - 0.5 (INTER_AREA box filter)
    S = np.array([[s, 0, (s - 1) / 2], [0, s, (s - 1) / 2], [0, 0, 1.0]])
    canvas = np.full((h * s, w * s), BACKGROUND, np.uint8)
    order = []
    for i, spec in enumerate(target.boards):
        if spec.name not in placements:
            continue
        R, t = board_pose_cam(spec, placements[spec.name], R_cam_world, t_cam_world)
        bw, bh = spec.size_m
        corners = np.array([[0, 0, 0], [bw, 0, 0], [bw, bh, 0], [0, bh, 0]]) @ R.T + t
        if np.any(corners[:, 2] <= _NEAR):
            continue
        centre_depth = float(np.mean(corners[:, 2]))
        order.append((centre_depth, i, R, t, corners))
    for _, i, R, t, corners in sorted(order, key=lambda o: -o[0]):
        spec = target.boards[i]
        H_px = S @ np.asarray(A, float) @ np.column_stack([R[:, 0], R[:, 1], t])
        # printed side faces -z_board: visible when the camera lies on that side of the plane
        facing = float(R[:, 2] @ t) > 0
        if not facing:
            poly = corners @ np.asarray(A, float).T
            poly = (poly[:, :2] / poly[:, 2:3]) * s + (s - 1) / 2
            cv2.fillConvexPoly(canvas, np.round(poly * 16).astype(np.int32), BOARD_BACK,
                               lineType=cv2.LINE_AA, shift=4)
            continue
        ppsq = _texture_level(spec, H_px)
        tex = _texture(spec, ppsq)
        ppm = ppsq / spec.square_length
        T_tex = np.array([[ppm, 0, -0.5], [0, ppm, -0.5], [0, 0, 1.0]])
        M = H_px @ np.linalg.inv(T_tex)
        warp_into(canvas, tex, M)
    return finish_render(canvas, s, noise_sigma, rng, "render_rig")


def warp_into(canvas: np.ndarray, tex: np.ndarray, M: np.ndarray) -> None:
    """canvas[p] = tex(M⁻¹ p) bilinearly where M⁻¹ p falls inside tex (else unchanged), as
    cv2.warpPerspective(..., INTER_LINEAR, BORDER_TRANSPARENT) but the same on every CPU: the
    source coordinates are computed here in float64 and rounded to OpenCV's 1/32-pixel grid,
    and cv2.remap's fixed-point bilinear interpolation of 8-bit images is integer arithmetic.
    (warpPerspective computes the coordinates on its SIMD path, which rounded a few pixels of
    a render differently with and without AVX2.) Only the board's bounding box is mapped."""
    h, w = canvas.shape
    th, tw = tex.shape
    box = np.array([[0, 0, 1], [tw, 0, 1], [tw, th, 1], [0, th, 1]], float) @ np.asarray(M, float).T
    if np.any(box[:, 2] <= 0):
        x0, y0, x1, y1 = 0, 0, w, h
    else:
        uv = box[:, :2] / box[:, 2:3]
        x0, y0 = (max(0, int(np.floor(v)) - 1) for v in uv.min(axis=0))
        x1, y1 = min(w, int(np.ceil(uv[:, 0].max())) + 2), min(h, int(np.ceil(uv[:, 1].max())) + 2)
    if x1 <= x0 or y1 <= y0:
        return
    Minv = np.linalg.inv(np.asarray(M, float))
    xs = np.arange(x0, x1, dtype=float)[None, :]
    ys = np.arange(y0, y1, dtype=float)[:, None]
    # each homogeneous coordinate m0 x + m1 y + m2 summed in that order, broadcast from a row
    # and a column, and the steps below in place: the same float64 numbers as on a full grid
    # of temporaries, three times faster (every simulation and rendered test pays for it)
    fx, fy, w_ = (Minv[k, 0] * xs + Minv[k, 1] * ys + Minv[k, 2] for k in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(fx, w_, out=fx)
        np.divide(fy, w_, out=fy)
    bad = ~(np.isfinite(fx) & np.isfinite(fy))
    bad |= np.abs(fx) > 3e4
    bad |= np.abs(fy) > 3e4
    for f in (fx, fy):  # floor(32 f + 0.5): |32 f| < 1e6 fits int32; a bad one becomes -64
        f *= 32.0
        f += 0.5
        np.floor(f, out=f)
        f[bad] = -64.0
    ix, iy = fx.astype(np.int32), fy.astype(np.int32)
    map1 = np.empty(ix.shape + (2,), np.int16)
    np.right_shift(ix, 5, out=map1[..., 0], casting="unsafe")
    np.right_shift(iy, 5, out=map1[..., 1], casting="unsafe")
    iy &= 31
    iy *= 32
    ix &= 31
    iy += ix
    map2 = iy.astype(np.uint16)
    roi = canvas[y0:y1, x0:x1]
    cv2.remap(tex, map1, map2, cv2.INTER_LINEAR, dst=roi, borderMode=cv2.BORDER_TRANSPARENT)


def finish_render(canvas: np.ndarray, supersample: int, noise_sigma: float,
                  rng: np.random.Generator | None, who: str) -> np.ndarray:
    """Area-average a supersampled canvas down to the image, then add Gaussian grey-level noise
    (rounded, clipped to uint8): the last step of every renderer, so they all share one noise model."""
    h, w = canvas.shape[0] // supersample, canvas.shape[1] // supersample
    img = cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA) if supersample > 1 else canvas
    if noise_sigma > 0:
        if rng is None:
            raise ValueError(f"{who}: noise_sigma > 0 needs an rng")
        noisy = img.astype(np.float32) + rng.standard_normal((h, w), dtype=np.float32) * np.float32(noise_sigma)
        img = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return img


def reference_placements() -> dict[str, BoardPlacement]:
    """The SPEC §5 example rig for the reference target (boards A on the ground, B upright)."""
    return {"A": BoardPlacement((0.16, 0.0, 0.0), (0.707, 0.707, 0.0), (0.707, -0.707, 0.0)),
            "B": BoardPlacement((0.0, 0.0, 0.16), (0.0, 0.707, 0.707), (0.0, 0.707, -0.707))}
