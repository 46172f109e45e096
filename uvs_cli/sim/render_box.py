"""Render a textured cube (a different checker texture on each face) through a pinhole camera.

The scene of issue #8: an ordinary object with no fiducials, whose checker corners are tracked
from a first frame and whose grid lines are the vanishing families. Each visible face's texture
is warped by ``S A [R U, R V, R O + t] T_tex⁻¹`` (cv2.warpPerspective) where the face is
X = O + s U + t V for (s, t) in [0, 1]², T_tex maps (s, t) to texture pixels with OpenCV's
pixel-centre convention and S is the supersampling map (the same conventions as sim.render, so
ground truth from ``project_points`` agrees with the rendered corners to a few hundredths of a
pixel). A convex cube's visible faces never overlap, so no depth order is needed.

Frames (SPEC §1, §5): X_cam = R_cam_world X_world + t_cam_world, world z up.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from uvs_cli.sim.render import finish_render

BACKGROUND = 128
_NEAR = 1e-3

# face name -> (origin, U, V) on the unit cube [-1, 1]³ (scaled by the half side); U × V is the
# outward normal, so a face is seen when the camera is on the side U × V points to
FACES: dict[str, tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]] = {
    "top": ((-1, -1, 1), (2, 0, 0), (0, 2, 0)),
    "bottom": ((-1, 1, -1), (2, 0, 0), (0, -2, 0)),
    "front": ((1, -1, -1), (0, 2, 0), (0, 0, 2)),      # +x
    "back": ((-1, 1, -1), (0, -2, 0), (0, 0, 2)),      # -x
    "right": ((1, 1, -1), (-2, 0, 0), (0, 0, 2)),      # +y
    "left": ((-1, -1, -1), (2, 0, 0), (0, 0, 2)),      # -y
}


@dataclass(frozen=True)
class FaceTexture:
    """An n×n checker with grey levels (dark, light): its (n-1)² inner corners are X-junctions,
    which cv2.cornerSubPix re-centres without bias."""

    cells: int
    dark: int
    light: int


@dataclass(frozen=True)
class NoiseTexture:
    """Random smooth texture (faces targets, vision.faces): grey levels of a ``cells`` x
    ``cells`` grid of uniform random values from ``seed``, plus a second octave at twice the
    resolution and half the amplitude, interpolated bilinearly to the texture's pixels and
    spread over [dark, light]. Blob-like at every scale a face is seen at, with no repeating
    structure that a tracker could slip along."""

    cells: int = 16
    seed: int = 0
    dark: int = 25
    light: int = 230


@dataclass(frozen=True)
class DotTexture:
    """A ``cells`` x ``cells`` grid of discs (``ink``) on a plain ``ground``, one at each cell's
    centre, of radius ``radius`` cells: a face printed with dots (``kind: dots`` targets)."""

    cells: int = 4
    radius: float = 0.18
    ground: int = 30
    ink: int = 235


def noise_textures(faces=tuple(FACES), cells: int = 16, seed: int = 0) -> tuple[tuple[str, NoiseTexture], ...]:
    """A Box's ``textures``: a different random texture on every face."""
    return tuple((f, NoiseTexture(cells, seed + 101 * k)) for k, f in enumerate(faces))


DEFAULT_TEXTURES: dict[str, FaceTexture] = {
    "top": FaceTexture(5, 30, 225), "front": FaceTexture(4, 55, 200),
    "right": FaceTexture(4, 20, 175), "back": FaceTexture(3, 70, 230),
    "left": FaceTexture(6, 40, 190), "bottom": FaceTexture(2, 90, 160),
}


@dataclass(frozen=True)
class Box:
    """A cube of side ``side`` (metres) centred at ``center``, turned by ``yaw`` about world z."""

    side: float = 0.2
    center: tuple[float, float, float] = (0.0, 0.0, 0.1)
    yaw: float = 0.0
    textures: tuple[tuple[str, FaceTexture], ...] = tuple(DEFAULT_TEXTURES.items())

    def rotation(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def texture(self, face: str) -> FaceTexture:
        return dict(self.textures)[face]

    def face_world(self, face: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(O, U, V) of a face in world coordinates."""
        o, u, v = (np.asarray(x, float) * self.side / 2 for x in FACES[face])
        R = self.rotation()
        return R @ o + np.asarray(self.center, float), R @ u, R @ v

    def point_world(self, face: str, i: int, j: int) -> np.ndarray:
        """World coordinates of inner checker corner (i, j), 1 <= i, j < cells: s = i/n, t = j/n."""
        n = self.texture(face).cells
        O, U, V = self.face_world(face)
        return O + U * (i / n) + V * (j / n)


def point_name(face: str, i: int, j: int) -> str:
    return f"{face}_{i}_{j}"


def parse_name(name: str) -> tuple[str, int, int]:
    face, i, j = name.rsplit("_", 2)
    return face, int(i), int(j)


def points_world(box: Box, names: list[str]) -> np.ndarray:
    return np.array([box.point_world(*parse_name(n)) for n in names]).reshape(-1, 3)


def project_points(box: Box, names: list[str], A: np.ndarray, R_cam_world: np.ndarray,
                   t_cam_world: np.ndarray) -> np.ndarray:
    """(n,2) ground-truth pixels of named corners (NaN behind the camera; hidden faces are not
    masked — see ``visible_faces``)."""
    X = points_world(box, names) @ np.asarray(R_cam_world).T + np.asarray(t_cam_world)
    p = X @ np.asarray(A, float).T
    uv = p[:, :2] / p[:, 2:3]
    uv[X[:, 2] <= _NEAR] = np.nan
    return uv


def point_depths(box: Box, names: list[str], R_cam_world: np.ndarray, t_cam_world: np.ndarray) -> np.ndarray:
    return points_world(box, names) @ np.asarray(R_cam_world)[2] + np.asarray(t_cam_world)[2]


def camera_centre(R_cam_world: np.ndarray, t_cam_world: np.ndarray) -> np.ndarray:
    return -np.asarray(R_cam_world).T @ np.asarray(t_cam_world)


def face_to_image(box: Box, face: str, A: np.ndarray, R_cam_world: np.ndarray,
                  t_cam_world: np.ndarray) -> np.ndarray:
    """H (3,3): a face's metric frame -> pixels, for a ``kind: faces`` target of the cube: the
    face's corners in the order O, O+U, O+U+V, O+V at (0,0), (side,0), (side,side), (0,side)."""
    O, U, V = box.face_world(face)
    R, t = np.asarray(R_cam_world, float), np.asarray(t_cam_world, float)
    return np.asarray(A, float) @ np.column_stack([R @ U / box.side, R @ V / box.side, R @ O + t])


def face_corners_px(box: Box, face: str, A: np.ndarray, R_cam_world: np.ndarray,
                    t_cam_world: np.ndarray) -> np.ndarray:
    """(4,2) true pixels of a face's corners, in face_to_image's order."""
    H = face_to_image(box, face, A, R_cam_world, t_cam_world)
    s = box.side
    q = np.array([[0, 0, 1], [s, 0, 1], [s, s, 1], [0, s, 1.0]]) @ H.T
    return q[:, :2] / q[:, 2:3]


def visible_faces(box: Box, R_cam_world: np.ndarray, t_cam_world: np.ndarray) -> list[str]:
    eye = camera_centre(R_cam_world, t_cam_world)
    out = []
    for face in FACES:
        O, U, V = box.face_world(face)
        if float(np.cross(U, V) @ (eye - (O + (U + V) / 2))) > 0:
            out.append(face)
    return out


def _interp_matrix(n: int, px: int) -> np.ndarray:
    """(px, n) bilinear weights from n grid values (at cell centres) to px texture pixels."""
    x = np.clip((np.arange(px) + 0.5) * n / px - 0.5, 0, n - 1)
    i0 = np.minimum(np.floor(x).astype(int), n - 2)
    f = x - i0
    M = np.zeros((px, n))
    M[np.arange(px), i0] = 1 - f
    M[np.arange(px), i0 + 1] = f
    return M


def _noise_texture(tex: NoiseTexture, px: int) -> np.ndarray:
    rng = np.random.default_rng(tex.seed)
    img = np.zeros((px, px))
    for n, amp in ((tex.cells, 1.0), (2 * tex.cells, 0.5)):
        M = _interp_matrix(n, px)
        img += amp * (M @ rng.uniform(-1, 1, (n, n)) @ M.T)
    lo, hi = img.min(), img.max()
    img = (img - lo) / (hi - lo) if hi > lo else img * 0
    return np.rint(tex.dark + (tex.light - tex.dark) * img).astype(np.uint8)


def _dot_texture(tex: DotTexture, px: int) -> np.ndarray:
    img = np.full((px, px), tex.ground, np.uint8)
    cell = px / tex.cells
    for i in range(tex.cells):
        for j in range(tex.cells):
            # pixel-centre convention: texture pixel k covers [k - 1/2, k + 1/2]
            c = (int(round(((i + 0.5) * cell - 0.5) * 16)), int(round(((j + 0.5) * cell - 0.5) * 16)))
            cv2.circle(img, c, int(round(tex.radius * cell * 16)), tex.ink, -1, cv2.LINE_AA, shift=4)
    return img


@lru_cache(maxsize=64)
def _texture(tex, px: int) -> np.ndarray:
    if isinstance(tex, NoiseTexture):
        return _noise_texture(tex, px)
    if isinstance(tex, DotTexture):
        return _dot_texture(tex, px)
    n = tex.cells
    cell = px // n
    k = (np.arange(n * cell) // cell)
    board = (k[:, None] + k[None, :]) % 2
    return np.where(board == 0, tex.dark, tex.light).astype(np.uint8)


def _texture_px(tex: FaceTexture, H_px: np.ndarray) -> int:
    c = np.array([[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float) @ H_px.T
    c = c[:, :2] / c[:, 2:3]
    span = max(np.linalg.norm(c[(k + 1) % 4] - c[k]) for k in range(4))
    cell = 8
    while cell * tex.cells < 2.0 * span and cell < 1024:
        cell *= 2
    return cell * tex.cells


def render_box(box: Box, A: np.ndarray, R_cam_world: np.ndarray, t_cam_world: np.ndarray,
               size: tuple[int, int], noise_sigma: float = 0.0, rng: np.random.Generator | None = None,
               supersample: int = 4, occluders: list[tuple[float, float, float]] = ()) -> np.ndarray:
    """Grey uint8 image (h, w) of the cube. ``occluders``: flat discs (u, v, radius) in image
    pixels drawn over the scene (something passing in front of the camera)."""
    w, h = int(size[0]), int(size[1])
    s = int(supersample)
    S = np.array([[s, 0, (s - 1) / 2], [0, s, (s - 1) / 2], [0, 0, 1.0]])
    canvas = np.full((h * s, w * s), BACKGROUND, np.uint8)
    R, t = np.asarray(R_cam_world, float), np.asarray(t_cam_world, float)
    for face in visible_faces(box, R, t):
        O, U, V = box.face_world(face)
        corners = np.array([O, O + U, O + U + V, O + V]) @ R.T + t
        if np.any(corners[:, 2] <= _NEAR):
            continue
        H_px = S @ np.asarray(A, float) @ np.column_stack([R @ U, R @ V, R @ O + t])
        tex_spec = box.texture(face)
        px = _texture_px(tex_spec, H_px)
        tex = _texture(tex_spec, px)
        T_tex = np.array([[px, 0, -0.5], [0, px, -0.5], [0, 0, 1.0]])
        cv2.warpPerspective(tex, H_px @ np.linalg.inv(T_tex), (w * s, h * s), dst=canvas,
                            flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
    for u, v, r in occluders:
        cv2.circle(canvas, (int(round((u + 0.5) * s * 16)), int(round((v + 0.5) * s * 16))),
                   int(round(r * s * 16)), 100, -1, lineType=cv2.LINE_AA, shift=4)
    return finish_render(canvas, s, noise_sigma, rng, "render_box")


# ---------------------------------------------------------------------------------------------
# the reference points target of the cube (tests, bench, fixtures/targets/box_points.yaml)

def face_grid(face: str, n: int) -> list[str]:
    return [point_name(face, i, j) for j in range(1, n) for i in range(1, n)]


def reference_families(box: Box) -> dict[str, list[list[str]]]:
    """Families of the +z / +x / +y faces whose directions avoid the creases (no three of the
    four chosen directions coplanar): top rows (x) and diagonals (x+y), front columns (z) and
    diagonals (y+z), right diagonals (-x+z). Names of pairs, oriented along increasing s or t."""
    nt, nf, nr = (box.texture(f).cells for f in ("top", "front", "right"))
    P = point_name
    return {
        "top_x": [[P("top", 1, j), P("top", nt - 1, j)] for j in range(1, nt)],
        # along the top/front crease: with top_x and top_diag three coplanar directions (degenerate)
        "top_y": [[P("top", i, 1), P("top", i, nt - 1)] for i in range(1, nt)],
        "top_diag": [[P("top", 1, 1), P("top", nt - 1, nt - 1)], [P("top", 1, 2), P("top", nt - 2, nt - 1)],
                     [P("top", 2, 1), P("top", nt - 1, nt - 2)]],
        "front_z": [[P("front", i, 1), P("front", i, nf - 1)] for i in range(1, nf)],
        "front_diag": [[P("front", 1, 1), P("front", nf - 1, nf - 1)], [P("front", 1, 2), P("front", nf - 2, nf - 1)],
                       [P("front", 2, 1), P("front", nf - 1, nf - 2)]],
        "right_diag": [[P("right", 1, 1), P("right", nr - 1, nr - 1)], [P("right", 1, 2), P("right", nr - 2, nr - 1)],
                       [P("right", 2, 1), P("right", nr - 1, nr - 2)]],
    }


def reference_target_dict(box: Box, A: np.ndarray, R_cam_world: np.ndarray, t_cam_world: np.ndarray,
                          click_error_px: float = 0.0, rng: np.random.Generator | None = None,
                          families: list[str] | None = None, frame: str | float = "first") -> dict:
    """A ``kind: points`` target for the cube seen from the given camera: the inner corners of
    the top, front and right faces at their true pixels (plus a uniform 'click' error of up to
    ``click_error_px``); O_1..O_4 the outer inner corners of the top face, the whole top grid
    coplanar; ``families`` picks from ``reference_families`` (default: all but ``top_y``)."""
    nt, nf, nr = (box.texture(f).cells for f in ("top", "front", "right"))
    top = face_grid("top", nt)
    o4 = [point_name("top", 1, 1), point_name("top", nt - 1, 1), point_name("top", nt - 1, nt - 1),
          point_name("top", 1, nt - 1)]
    names = top + face_grid("front", nf) + face_grid("right", nr)
    uv = project_points(box, names, A, R_cam_world, t_cam_world)
    if click_error_px > 0:
        uv = uv + (rng or np.random.default_rng(0)).uniform(-click_error_px, click_error_px, uv.shape)
    fams = reference_families(box)
    chosen = [k for k in fams if k != "top_y"] if families is None else families
    return {
        "kind": "points",
        "frame": frame,
        "points": {n: [round(float(u), 3), round(float(v), 3)] for n, (u, v) in zip(names, uv)},
        "coplanar_points": o4 + [n for n in top if n not in o4],
        "vanishing_families": [fams[k] for k in chosen],
    }


def orbit_poses(n: int, start: tuple[float, float, float] = (0.62, 0.42, 0.55),
                sweep_deg: float = 25.0, rise: float = 0.12, approach: float = 0.2,
                look_at_pt: tuple[float, float, float] = (0.0, 0.0, 0.08)) -> list[tuple[np.ndarray, np.ndarray]]:
    """n camera poses of a smooth motion around the cube: the eye turns ``sweep_deg`` about
    world z, rises by ``rise`` m and closes in by the fraction ``approach``, with an ease-in-out
    profile, always looking at ``look_at_pt`` (sim.render.look_at)."""
    from uvs_cli.sim.render import look_at

    c = np.asarray(look_at_pt, float)
    e0 = np.asarray(start, float) - c
    out = []
    for k in range(n):
        s = 0.5 - 0.5 * np.cos(np.pi * k / max(n - 1, 1))
        a = np.radians(sweep_deg) * s
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
        e = (Rz @ e0) * (1 - approach * s) + np.array([0, 0, rise * s])
        out.append(look_at(c + e, c))
    return out


def write_box_log(path, poses: list, A: np.ndarray, size: tuple[int, int], noise: float = 1.0,
                  seed: int = 0, rate: float = 30.0, topic: str = "/camera/image_raw",
                  box: Box = Box(), stamp0_ns: int = 1_700_000_000_000_000_000,
                  supersample: int = 3, occluders: dict[int, list] | None = None) -> list[int]:
    """A ROS 2 family MCAP of the cube seen from ``poses`` (mono8 sensor_msgs/Image at ``rate``;
    frame k's noise drawn from seed + k; ``occluders[k]``: discs drawn over frame k, see
    ``render_box``). Returns the header stamps (ns)."""
    from uvs_cli.logs.writer import OutputWriter

    stamps = []
    with OutputWriter(path, "ros2", compression="zstd") as w:
        for k, (R, t) in enumerate(poses):
            img = render_box(box, A, R, t, size, noise, np.random.default_rng(seed + k), supersample,
                             (occluders or {}).get(k, ()))
            stamp = stamp0_ns + int(round(k * 1e9 / rate))
            sec, nsec = divmod(stamp, 1_000_000_000)
            msg = {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "camera"},
                   "height": img.shape[0], "width": img.shape[1], "encoding": "mono8",
                   "is_bigendian": 0, "step": img.shape[1], "data": img.reshape(-1)}
            w.write_message(topic, "sensor_msgs/msg/Image", msg, stamp)
            stamps.append(stamp)
    return stamps


# ---------------------------------------------------------------------------------------------
# the cube as a ``kind: faces`` target (tests/vision/test_faces.py, bench/bench_faces.py)

def turn_poses(n: int, start_deg: float = 15.0, end_deg: float = 75.0, elevation_deg: float = 35.0,
               distance: float = 0.85, box: Box = Box()) -> list[tuple[np.ndarray, np.ndarray]]:
    """n cameras on a horizontal arc around the cube, looking at its centre from ``distance``
    m at ``elevation_deg``, the azimuth (from world +x, towards +y) going from ``start_deg`` to
    ``end_deg`` at constant speed: the front (+x) face turns away and the right (+y) face into
    view."""
    from uvs_cli.sim.render import look_at

    c = np.asarray(box.center, float)
    e = np.radians(elevation_deg)
    out = []
    for k in range(n):
        a = np.radians(start_deg + (end_deg - start_deg) * k / max(n - 1, 1))
        out.append(look_at(c + distance * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)]), c))
    return out


def faces_target_dict(box: Box, A: np.ndarray, R_cam_world: np.ndarray, t_cam_world: np.ndarray,
                      faces: tuple[str, ...] = ("top", "front", "right"), frame: str | float = "first") -> dict:
    """A ``kind: faces`` target of the cube's faces at their true corners in the given view
    (rounded to 0.001 px, as a script would write them); O_1..O_4 the top face's corners;
    families: the rows and columns of every face."""
    return {
        "kind": "faces",
        "frame": frame,
        "faces": [{"name": f, "corners": [[round(float(u), 3), round(float(v), 3)]
                                          for u, v in face_corners_px(box, f, A, R_cam_world, t_cam_world)],
                   "size": [box.side, box.side]} for f in faces],
        "coplanar_points": {"face": faces[0]},
        "vanishing_families": [{"face": f, "axis": a} for f in faces for a in ("rows", "cols")],
    }
