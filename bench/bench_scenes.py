"""Accuracy of every R̄ estimator on families of random scenes, against calibrated PnP.

Each family draws random scenes (one desired and one current image each) and renders them with
the project's renderers (sim.render for ChArUco rigs, sim.render_box for the textured cube of a
``kind: points`` target); nothing about a scene is tuned to the estimators:

- ChArUco rigs: 2–3 boards with random dictionary (ArUco and AprilTag), squares and size, each
  board's face seen 20–60° off its normal and turned in its plane, the camera 0.4–2 m away,
  random focal length, principal point, skew; then blur, noise and JPEG per family.
- points targets on boxes: the cube's corners given in the desired frame (click error up to
  1 px), tracked through the frames to the current pose by uvs's tracker, with two-line
  diagonal families.

Per scene the current pose differs from the desired one by 3–30°. Scores (the true A is used
only to score): rotation error = angle of SO(3)-projected A⁻¹R̄A against the true R; α error
relative; "PnP" = cv2.solvePnP (SQPnP + LM) with the TRUE A on the same detected (or tracked)
corners of both images, R = R_cur R_desᵀ.

Run:  python bench/bench_scenes.py [--scenes 120] [--seed 0] [--families a,b]
Writes bench/results/scenes.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_vision import project_so3, rot_angle_deg  # noqa: E402  (one scoring for both benches)
from uvs_cli.sim.render import BoardPlacement, corner_depths, project_corners, render_rig, rig_points_world
from uvs_cli.sim.render_box import Box, FaceTexture, face_grid, point_depths, point_name, points_world, \
    project_points, render_box, visible_faces
from uvs_cli.vision.detect import detect_corners
from uvs_cli.vision.estimators import ESTIMATORS, measure
from uvs_cli.vision.target import load_target
from uvs_cli.vision.track import Tracker

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------
# geometry helpers (scoring only)

def rbar_error_deg(rbar: np.ndarray, A: np.ndarray, R_true: np.ndarray) -> float:
    return rot_angle_deg(project_so3(np.linalg.inv(A) @ rbar @ A).T @ R_true)


def rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    return cv2.Rodrigues((np.asarray(axis, float) / np.linalg.norm(axis) * angle).reshape(3, 1))[0]


def unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, float) / np.linalg.norm(v)


def camera_looking(eye: np.ndarray, centre: np.ndarray, roll: float) -> tuple[np.ndarray, np.ndarray]:
    """(R_cam_world, t_cam_world): optical axis towards ``centre``, rolled by ``roll`` rad."""
    z = unit(centre - eye)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    x = unit(np.cross(z, up))
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    R = rodrigues(np.array([0, 0, 1.0]), roll) @ R
    return R, -R @ eye


def pnp(obj: np.ndarray, img: np.ndarray, A: np.ndarray) -> np.ndarray | None:
    """R_cam_world by SQPnP + LM with the true A (None below 6 points).

    OpenCV's camera model has no skew (cv2.projectPoints of a skewed A differs from A·X by
    skew·y/z), so the pixels are first mapped through A₀A⁻¹, A₀ = A without its skew: exactly
    the image a camera A₀ would see, where PnP with A₀ is the calibrated PnP of A."""
    ok = np.all(np.isfinite(img), axis=1)
    obj, img = obj[ok], img[ok]
    if len(obj) < 6:
        return None
    A0 = A.copy()
    A0[0, 1] = 0.0
    q = np.column_stack([img, np.ones(len(img))]) @ (A0 @ np.linalg.inv(A)).T
    img, A = np.ascontiguousarray(q[:, :2] / q[:, 2:3]), A0
    okp, rvec, tvec = cv2.solvePnP(obj, img, A, None, flags=cv2.SOLVEPNP_SQPNP)
    if not okp:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, A, None, rvec, tvec)
    return cv2.Rodrigues(rvec)[0]


def degrade(img: np.ndarray, fam: "Family", rng: np.random.Generator) -> np.ndarray:
    """Optics blur, then sensor noise, then JPEG compression (the order of a real camera)."""
    out = img.astype(np.float32)
    if fam.blur[1] > 0:
        s = rng.uniform(*fam.blur)
        if s > 0.05:
            out = cv2.GaussianBlur(out, (0, 0), s)
    sigma = rng.uniform(*fam.noise)
    if sigma > 0:
        out = out + rng.standard_normal(out.shape, dtype=np.float32) * np.float32(sigma)
    out = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    if fam.jpeg is not None:
        q = int(rng.integers(fam.jpeg[0], fam.jpeg[1] + 1))
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, q])
        out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out


def random_A(fam: "Family", rng: np.random.Generator) -> np.ndarray:
    w, h = fam.size
    f = rng.uniform(*fam.focal) * w
    return np.array([[f, rng.uniform(*fam.skew), w / 2 + rng.uniform(-0.05, 0.05) * w],
                     [0.0, f * rng.uniform(0.97, 1.03), h / 2 + rng.uniform(-0.05, 0.05) * h],
                     [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# families

@dataclass(frozen=True)
class Family:
    name: str
    label: str
    kind: str = "charuco"                       # "charuco" | "points"
    dictionaries: tuple[str, ...] = ("DICT_5X5_100",)
    n_boards: tuple[int, int] = (2, 2)
    squares: tuple[int, int] = (5, 7)           # squares per side (each side drawn in range)
    board_m: tuple[float, float] = (0.12, 0.25)  # board side length
    distance: tuple[float, float] = (0.4, 0.9)
    size: tuple[int, int] = (800, 600)
    focal: tuple[float, float] = (0.9, 1.3)     # focal length / image width
    skew: tuple[float, float] = (0.0, 0.0)
    blur: tuple[float, float] = (0.0, 0.0)      # Gaussian σ px
    noise: tuple[float, float] = (1.0, 2.0)     # grey levels
    jpeg: tuple[int, int] | None = None         # quality range
    min_px: float = 80.0                        # smallest board (or box) extent in pixels
    max_px: float = 1e9
    face_deg: tuple[float, float] = (20.0, 60.0)


FAMILIES = (
    Family("near", "2 boards DICT_5X5_100, 5–7 squares, 0.4–0.9 m, noise σ 1–2"),
    Family("dicts", "2–3 boards, DICT_4X4_50 / DICT_6X6_250 / DICT_APRILTAG_36h11, 4–7 squares, 0.5–1.2 m",
           dictionaries=("DICT_4X4_50", "DICT_6X6_250", "DICT_APRILTAG_36h11"), n_boards=(2, 3),
           distance=(0.5, 1.2), squares=(4, 7), board_m=(0.15, 0.3)),
    Family("far_small", "2 boards DICT_4X4_50, 3–5 squares, 1.2–2 m, each board 80–160 px across, 640×480",
           dictionaries=("DICT_4X4_50",), distance=(1.2, 2.0), size=(640, 480), focal=(1.0, 1.4),
           board_m=(0.3, 0.45), squares=(3, 5), min_px=80, max_px=160),
    Family("skew_jpeg_blur", "2 boards, 4–6 squares, skew 0–8 px, blur σ 0.3–1.2 px, noise σ 2–5, JPEG q 40–85",
           squares=(4, 6), skew=(0.0, 8.0), blur=(0.3, 1.2), noise=(2.0, 5.0), jpeg=(40, 85),
           distance=(0.4, 1.0), board_m=(0.15, 0.3)),
    Family("points_box", "points target on a cube (0.12–0.3 m, 3 faces), two-line diagonal families, 0.5–1.2 m",
           kind="points", distance=(0.5, 1.2), board_m=(0.12, 0.3), noise=(1.0, 3.0), min_px=80),
)


CRASH_DIR = Path(tempfile.gettempdir()) / "uvs_bench_scenes_crashes"


def _score(target, cur, des, est, A, R_true, alpha_true, where) -> tuple:
    """(status, rotation error °, largest α error) of one estimator; an exception is counted as
    the status ``crash:<type>`` and the inputs are saved (pickle) for a reproduction."""
    try:
        vr = measure(target, cur, des, est)
    except Exception as exc:  # noqa: BLE001 - a crash is a result of the benchmark
        import pickle
        CRASH_DIR.mkdir(exist_ok=True)
        f = CRASH_DIR / f"{where[0]}_{where[1]}_{est}.pkl"
        f.write_bytes(pickle.dumps({"target_yaml": Path(target.path).read_text(), "cur": cur, "des": des,
                                    "estimator": est, "error": repr(exc)}))
        print(f"  {where}: {est} raised {exc!r}; inputs saved to {f}", flush=True)
        return (f"crash:{type(exc).__name__}", None, None)
    e = rbar_error_deg(vr.rbar, A, R_true) if vr.ok else None
    a = float(np.max(np.abs(vr.alpha / alpha_true - 1))) if vr.ok else None
    return (vr.status, e, a)


# ---------------------------------------------------------------------------------------------
# ChArUco scenes

def charuco_scene(fam: Family, rng: np.random.Generator, tmp: Path, idx: int):
    """A random target (boards) and rig placement, a true A and a (desired, current) pose pair."""
    for _ in range(20):
        scene = _charuco_scene_once(fam, rng, tmp, idx)
        if scene is not None:
            return scene
    raise RuntimeError(f"{fam.name}: no scene found")


def _charuco_scene_once(fam: Family, rng: np.random.Generator, tmp: Path, idx: int):
    dname = str(rng.choice(fam.dictionaries))
    nb = int(rng.integers(fam.n_boards[0], fam.n_boards[1] + 1))
    side = rng.uniform(*fam.board_m)
    boards, first = [], 0
    for b in range(nb):
        sx, sy = (int(rng.integers(fam.squares[0], fam.squares[1] + 1)) for _ in range(2))
        sq = side / max(sx, sy)
        boards.append({"name": f"B{b}", "squares": [sx, sy], "square_length": round(sq, 5),
                       "marker_length": round(sq * rng.uniform(0.65, 0.8), 5), "first_marker_id": first})
        first += (sx * sy) // 2
    if "4X4_50" in dname and first > 50:
        dname = "DICT_4X4_100"
    sx0, sy0 = boards[0]["squares"]
    nx = sx0 - 1
    ids = [0 * nx + 0, 0 * nx + (nx - 1), (sy0 - 2) * nx + (nx - 1), (sy0 - 2) * nx + 0]
    doc = {"dictionary": dname, "boards": boards, "coplanar_points": {"board": "B0", "corner_ids": ids},
           "vanishing_families": [{"board": b["name"], "axis": a} for b in boards for a in ("rows", "cols")]}
    path = tmp / f"{fam.name}{idx}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    target = load_target(path)

    A = random_A(fam, rng)
    for _ in range(100):
        # viewing direction of the desired camera from the rig (elevation 10–60°)
        az, el = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(10, 60))
        v = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        e1 = unit(np.cross(v, [0, 0, 1.0]))
        e2 = np.cross(v, e1)
        phi0 = rng.uniform(0, 2 * np.pi)
        place = {}
        for b, spec in enumerate(target.boards):
            phi = phi0 + 2 * np.pi * b / nb + rng.uniform(-0.3, 0.3)
            u = np.cos(phi) * e1 + np.sin(phi) * e2
            th = np.radians(rng.uniform(*fam.face_deg))
            n = np.cos(th) * v + np.sin(th) * u          # faces tilt outward: a convex corner
            w, h = spec.size_m
            c = u * (0.62 if nb == 2 else 0.75) * max(w, h)
            # board z points into the board (away from the camera side): z = -n
            a = unit(np.cross(-n, [0.3, 0.5, 0.8]))
            psi = np.radians(rng.uniform(15, 75) + 90 * rng.integers(0, 4))
            x = np.cos(psi) * a + np.sin(psi) * np.cross(-n, a)
            y = np.cross(-n, x)
            place[spec.name] = BoardPlacement(tuple(c), tuple(x), tuple(y))
        D = rng.uniform(*fam.distance)
        if fam.max_px < 1e9:
            # distance from the wanted board size in pixels (cos 40°: a typical face angle)
            grid = side * (min(b["squares"][0] for b in boards) - 1) / max(b["squares"][0] for b in boards)
            D = float(np.clip(A[0, 0] * grid * 0.77 / rng.uniform(fam.min_px, fam.max_px), *fam.distance))
        centre = np.zeros(3)
        R_d, t_d = camera_looking(centre + D * v, centre + rng.normal(0, 0.02, 3), rng.uniform(-0.5, 0.5))
        if not _rig_ok(target, place, A, R_d, t_d, fam):
            continue
        for _ in range(60):
            eye = centre + D * v + rng.normal(0, 1, 3) * D * rng.uniform(0.05, 0.35)
            if not fam.distance[0] * 0.9 <= np.linalg.norm(eye) <= fam.distance[1] * 1.1:
                continue
            R_c, t_c = camera_looking(eye, centre + rng.normal(0, 0.03, 3), rng.uniform(-0.5, 0.5))
            ang = rot_angle_deg(R_c @ R_d.T)
            if 3 <= ang <= 30 and _rig_ok(target, place, A, R_c, t_c, fam):
                return target, place, A, (R_d, t_d), (R_c, t_c)
    return None


def _rig_ok(target, place, A, R, t, fam: Family, margin: float = 12) -> bool:
    w, h = fam.size
    allp = []
    for b, uv in enumerate(project_corners(target, place, A, R, t)):
        if not np.all(np.isfinite(uv)):
            return False
        if uv[:, 0].min() < margin or uv[:, 1].min() < margin or uv[:, 0].max() > w - margin \
                or uv[:, 1].max() > h - margin:
            return False
        spec = target.boards[b]
        Rb = place[spec.name].rotation()
        eye = -R.T @ t
        cen = np.asarray(place[spec.name].center)
        # printed side (-z) towards the camera, seen 15–65° off its normal
        cosang = float(-Rb[:, 2] @ unit(eye - cen))
        if not np.cos(np.radians(fam.face_deg[1] + 5)) <= cosang <= np.cos(np.radians(fam.face_deg[0] - 5)):
            return False
        allp.append(max(np.ptp(uv[:, 0]), np.ptp(uv[:, 1])))
    # every board's extent (its corner grid) in pixels within the family's range
    return fam.min_px <= min(allp) and max(allp) <= fam.max_px


def run_charuco(fam: Family, rng: np.random.Generator, tmp: Path, idx: int) -> dict:
    for _ in range(20):
        target, place, A, (R_d, t_d), (R_c, t_c) = charuco_scene(fam, rng, tmp, idx)
        try:
            imgs = [degrade(render_rig(target, place, A, R, t, fam.size), fam, rng) for R, t in ((R_d, t_d), (R_c, t_c))]
            break
        except cv2.error:
            # CharucoBoard.generateImage rejects some coarse texture sizes (marker ROI rounding); draw again
            continue
    des, cur = (detect_corners(target, im) for im in imgs)
    R_true = R_c @ R_d.T
    bi, ids = target.coplanar
    ids = list(ids)
    alpha_true = corner_depths(target, place, bi, R_d, t_d)[ids] / corner_depths(target, place, bi, R_c, t_c)[ids]
    out = {"true_deg": rot_angle_deg(R_true), "est": {}}
    for est in ESTIMATORS:
        out["est"][est] = _score(target, cur, des, est, A, R_true, alpha_true, (fam.name, idx))
    Rs = []
    for fc, (R, t) in ((des, (R_d, t_d)), (cur, (R_c, t_c))):
        obj = [rig_points_world(target, place, i, b.ids) for i, b in enumerate(fc.boards) if len(b)]
        img = [b.xy for b in fc.boards if len(b)]
        Rs.append(pnp(np.vstack(obj), np.vstack(img), A) if obj else None)
    out["pnp"] = rot_angle_deg((Rs[1] @ Rs[0].T).T @ R_true) if all(r is not None for r in Rs) else None
    truth = [project_corners(target, place, A, R, t) for R, t in ((R_d, t_d), (R_c, t_c))]
    px = []
    for fc, tr in zip((des, cur), truth):
        for b, bc in enumerate(fc.boards):
            if len(bc):
                px.append(np.linalg.norm(bc.xy - tr[b][bc.ids], axis=1))
    out["corner_px"] = np.concatenate(px) if px else np.zeros(0)
    out["n_corners"] = (des.n_corners, cur.n_corners)
    return out


# ---------------------------------------------------------------------------------------------
# points targets on a cube

def box_target(box: Box, A, R, t, rng, tmp: Path, idx: int):
    """Corners of the three faces the camera sees best; O_1..O_4 on the best-seen face; families:
    each face's grid rows and columns (all lines) and two-line diagonals."""
    eye = -R.T @ t
    faces = []
    for f in visible_faces(box, R, t):
        O, U, V = box.face_world(f)
        n = unit(np.cross(U, V))
        faces.append((float(n @ unit(eye - (O + (U + V) / 2))), f))
    faces = [f for c, f in sorted(faces, reverse=True) if c > np.cos(np.radians(75))][:3]
    if len(faces) < 2:
        return None
    names, fams = [], []
    for f in faces:
        n = box.texture(f).cells
        names += face_grid(f, n)
        P = point_name
        fams.append([[P(f, 1, j), P(f, n - 1, j)] for j in range(1, n)])             # along s
        fams.append([[P(f, i, 1), P(f, i, n - 1)] for i in range(1, n)])             # along t
        fams.append([[P(f, 1, 1), P(f, n - 1, n - 1)], [P(f, 1, 2), P(f, n - 2, n - 1)]])  # two-line diagonal
    uv = project_points(box, names, A, R, t) + rng.uniform(-1, 1, (len(names), 2))
    f0 = faces[0]
    n0 = box.texture(f0).cells
    o4 = [point_name(f0, 1, 1), point_name(f0, n0 - 1, 1), point_name(f0, n0 - 1, n0 - 1), point_name(f0, 1, n0 - 1)]
    grid0 = face_grid(f0, n0)
    doc = {"kind": "points", "frame": "first",
           "points": {n: [round(float(u), 3), round(float(v), 3)] for n, (u, v) in zip(names, uv)},
           "coplanar_points": o4 + [n for n in grid0 if n not in o4],
           "vanishing_families": fams}
    path = tmp / f"box{idx}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return load_target(path)


def run_points(fam: Family, rng: np.random.Generator, tmp: Path, idx: int, n_frames: int = 8) -> dict:
    for _ in range(400):
        side = rng.uniform(*fam.board_m)
        tex = {"top": FaceTexture(int(rng.integers(4, 7)), 30, 220), "front": FaceTexture(int(rng.integers(4, 7)), 45, 205),
               "right": FaceTexture(int(rng.integers(4, 7)), 25, 185), "back": FaceTexture(4, 60, 230),
               "left": FaceTexture(5, 40, 190), "bottom": FaceTexture(3, 90, 160)}
        box = Box(side, (0.0, 0.0, side / 2), rng.uniform(0, 2 * np.pi), tuple(tex.items()))
        A = random_A(fam, rng)
        D = rng.uniform(*fam.distance)
        az, el = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(20, 55))
        v = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        c = np.array(box.center)
        R_d, t_d = camera_looking(c + D * v, c + rng.normal(0, 0.01, 3), rng.uniform(-0.3, 0.3))
        target = box_target(box, A, R_d, t_d, rng, tmp, idx)
        if target is None or not _box_ok(box, target, A, R_d, t_d, fam):
            continue
        # current pose: orbit 3–30° (axis mostly vertical, like walking around), same faces seen
        for _ in range(40):
            ang = np.radians(rng.uniform(5, 30)) * rng.choice([-1, 1])
            axis = unit(np.array([0, 0, 1.0]) + rng.normal(0, 0.4, 3))
            eye = c + rodrigues(axis, ang) @ (D * v) * rng.uniform(0.85, 1.15)
            R_c, t_c = camera_looking(eye, c + rng.normal(0, 0.02, 3), rng.uniform(-0.3, 0.3))
            if 3 <= rot_angle_deg(R_c @ R_d.T) <= 30 and _box_ok(box, target, A, R_c, t_c, fam):
                return _run_box(fam, rng, box, target, A, (R_d, t_d), (R_c, t_c), n_frames)
    raise RuntimeError("points_box: no scene found")


def _box_ok(box, target, A, R, t, fam: Family, margin: float = 15) -> bool:
    w, h = fam.size
    uv = project_points(box, list(target.names), A, R, t)
    if not np.all(np.isfinite(uv)):
        return False
    if uv[:, 0].min() < margin or uv[:, 1].min() < margin or uv[:, 0].max() > w - margin or uv[:, 1].max() > h - margin:
        return False
    faces = {n.rsplit("_", 2)[0] for n in target.names}
    eye = -R.T @ t
    for f in faces:                    # every used face in view, not too grazing
        O, U, V = box.face_world(f)
        if float(unit(np.cross(U, V)) @ unit(eye - (O + (U + V) / 2))) < np.cos(np.radians(72)):
            return False
    ext = max(np.ptp(uv[:, 0]), np.ptp(uv[:, 1]))
    return fam.min_px <= ext <= fam.max_px


def _interp_pose(P0, P1, s: float):
    (R0, t0), (R1, t1) = P0, P1
    e0, e1 = -R0.T @ t0, -R1.T @ t1
    rv = cv2.Rodrigues(R1 @ R0.T)[0]
    R = cv2.Rodrigues(rv * s)[0] @ R0
    e = (1 - s) * e0 + s * e1
    return R, -R @ e


def two_corners(message: str) -> tuple[str, np.ndarray, np.ndarray] | None:
    """(point, corner a, corner b) when the tracker refuses a click between two image corners."""
    import re
    m = re.search(r"point '(\w+)' at .*?at \(([-\d.]+), ([-\d.]+)\) and \(([-\d.]+), ([-\d.]+)\)", message)
    if not m:
        return None
    return m.group(1), np.array([float(m.group(2)), float(m.group(3))]), np.array([float(m.group(4)), float(m.group(5))])


def _reclicked(target, message: str, truth: dict[str, np.ndarray]):
    """The target with the refused click moved onto the named corner nearer the true one (what
    a user does when told a click lies between two corners); None if the message is another."""
    got = two_corners(message)
    if got is None:
        return None
    name, a, b = got
    doc = yaml.safe_load(Path(target.path).read_text())
    c = a if np.linalg.norm(a - truth[name]) <= np.linalg.norm(b - truth[name]) else b
    doc["points"][name] = [round(float(c[0]), 3), round(float(c[1]), 3)]
    Path(target.path).write_text(yaml.safe_dump(doc, sort_keys=False))
    return load_target(target.path)


def _run_box(fam, rng, box, target, A, Pd, Pc, n_frames) -> dict:
    names = list(target.names)
    truth = dict(zip(names, project_points(box, names, A, *Pd)))
    imgs = [degrade(render_box(box, A, *_interp_pose(Pd, Pc, k / (n_frames - 1)), fam.size), fam, rng)
            for k in range(n_frames)]
    for _ in range(10):
        tracker = Tracker(target)
        try:
            des = tracker.update(imgs[0], None)
            break
        except ValueError as exc:
            target = _reclicked(target, str(exc), truth)
            if target is None:
                raise
    cur = des
    for img in imgs[1:]:
        cur = tracker.update(img, None)
    R_d, t_d = Pd
    R_c, t_c = Pc
    R_true = R_c @ R_d.T
    o = list(target.o_points)
    alpha_true = point_depths(box, names, R_d, t_d)[o] / point_depths(box, names, R_c, t_c)[o]
    out = {"true_deg": rot_angle_deg(R_true), "est": {}}
    for est in ("paper", "best"):
        out["est"][est] = _score(target, cur, des, est, A, R_true, alpha_true, (fam.name, "box"))
    X = points_world(box, names)
    pd, pc = des.positions(len(names)), cur.positions(len(names))
    Rs = [pnp(X, pd, A), pnp(X, pc, A)]
    out["pnp"] = rot_angle_deg((Rs[1] @ Rs[0].T).T @ R_true) if all(r is not None for r in Rs) else None
    tr = [project_points(box, names, A, *Pd), project_points(box, names, A, *Pc)]
    e = np.concatenate([np.linalg.norm(p - q, axis=1) for p, q in zip((pd, pc), tr)])
    out["corner_px"] = e[np.isfinite(e)]
    out["n_corners"] = (int(np.isfinite(pd).all(1).sum()), int(np.isfinite(pc).all(1).sum()))
    return out


# ---------------------------------------------------------------------------------------------

def run(families: list[Family], n_scenes: int, seed: int) -> dict:
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for fam in families:
            rng = np.random.default_rng([seed, zlib.crc32(fam.name.encode())])   # per family: runs alone alike
            t0 = time.perf_counter()
            scenes = []
            for i in range(n_scenes):
                fn = run_points if fam.kind == "points" else run_charuco
                scenes.append(fn(fam, rng, Path(tmp), i))
            res[fam.name] = scenes
            print(f"{fam.name}: {n_scenes} scenes in {time.perf_counter() - t0:.0f} s", flush=True)
    return res


def _q(x, p):
    return float(np.percentile(x, p)) if len(x) else float("nan")


def write(res: dict, families: list[Family], n_scenes: int, seed: int) -> str:
    L = ["# Random scene families (bench/bench_scenes.py)", "",
         f"{n_scenes} random scenes per family (one desired and one current image each, 3–30° apart), seed {seed}. "
         "Rotation error: angle of SO(3)-projected A⁻¹R̄A against the true R (the true A is used only to "
         "score). PnP: cv2.solvePnP (SQPnP + LM) with the true A on the same detected or tracked corners of "
         "both images. ratio = estimator median / PnP median over the same (accepted) scenes. '> 1°': accepted scenes with an error above 1°; "
         "'> max(1°, R)': above 1° and above the true rotation. α: largest relative error of the four α_i, "
         "median over accepted scenes.", ""]
    summary = ["## Summary: median rotation error ° of accepted scenes (ratio to PnP with the true A on those scenes)", "",
               "| family | PnP, true A (all scenes) | " + " | ".join(_summary_names(res, families)) + " |",
               "|---|---|" + "---|" * len(_summary_names(res, families))]
    for fam in families:
        sc = res[fam.name]
        pnp_e = np.array([s["pnp"] for s in sc if s["pnp"] is not None])
        px = np.concatenate([s["corner_px"] for s in sc])
        true = np.array([s["true_deg"] for s in sc])
        L += [f"## {fam.name}: {fam.label}", "",
              f"Corner error against the render's truth: median {np.median(px):.3f} px, p90 {_q(px, 90):.3f} px; "
              f"true rotation median {np.median(true):.1f}° (max {true.max():.1f}°).", "",
              "| estimator | median ° | p90 ° | max ° | ratio to PnP | accepted | > 1° | > max(1°, R) | α median | refusals |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        pm = float(np.median(pnp_e)) if len(pnp_e) else float("nan")
        for est in sc[0]["est"]:
            errs = [(s["est"][est][1], s["true_deg"], s["est"][est][2]) for s in sc if s["est"][est][1] is not None]
            e = np.array([x[0] for x in errs])
            a = np.array([x[2] for x in errs])
            bad = sum(1 for x in errs if x[0] > max(1.0, x[1]))
            over1 = sum(1 for x in errs if x[0] > 1.0)
            st: dict[str, int] = {}
            for s in sc:
                if s["est"][est][0] != "ok":
                    st[s["est"][est][0]] = st.get(s["est"][est][0], 0) + 1
            refused = ", ".join(f"{k} {v}" for k, v in sorted(st.items())) or "–"
            paired = [s["pnp"] for s in sc if s["est"][est][1] is not None and s["pnp"] is not None]
            if len(e):
                L.append(f"| {est} | {np.median(e):.3f} | {_q(e, 90):.3f} | {e.max():.3f} | "
                         f"{np.median(e) / np.median(paired):.2f} | {len(e)}/{len(sc)} | {over1} | {bad} | {100 * np.median(a):.2f} % | {refused} |")
            else:
                L.append(f"| {est} | – | – | – | – | 0/{len(sc)} | 0 | 0 | – | {refused} |")
        if len(pnp_e):
            L.append(f"| PnP, true A | {pm:.3f} | {_q(pnp_e, 90):.3f} | {pnp_e.max():.3f} | 1.00 | "
                     f"{len(pnp_e)}/{len(sc)} | – | – | – | – |")
        bins = []
        for lo, hi in ((0, 10), (10, 20), (20, 31)):
            e = [s["est"]["best"][1] for s in sc if s["est"]["best"][1] is not None and lo <= s["true_deg"] < hi]
            p = [s["pnp"] for s in sc if s["est"]["best"][1] is not None and lo <= s["true_deg"] < hi and s["pnp"] is not None]
            if e:
                bins.append(f"{lo}–{hi}°: {np.median(e):.3f}° (PnP {np.median(p):.3f}°, {len(e)} scenes)")
        L += ["", "best by true rotation: " + "; ".join(bins), ""]
        cells = []
        for est in _summary_names(res, families):
            acc = [s for s in sc if est in s["est"] and s["est"][est][1] is not None and s["pnp"] is not None]
            e = [s["est"][est][1] for s in acc]
            cells.append(f"{np.median(e):.3f} ({np.median(e) / np.median([s['pnp'] for s in acc]):.1f}×)" if e else "–")
        summary.append(f"| {fam.name} | {pm:.3f} | " + " | ".join(cells) + " |")
    checks = ["## Targets, default estimator (`best`)", "",
              "| family | median / PnP (same scenes) | ≤ 1.5× | accepted | accepted > 1° | accepted > max(1°, R) |",
              "|---|---|---|---|---|---|"]
    for fam in families:
        sc = res[fam.name]
        acc = [s for s in sc if s["est"]["best"][1] is not None and s["pnp"] is not None]
        if not acc:
            checks.append(f"| {fam.name} | – | – | 0/{len(sc)} | 0 | 0 |")
            continue
        ratio = np.median([s["est"]["best"][1] for s in acc]) / np.median([s["pnp"] for s in acc])
        o1 = sum(s["est"]["best"][1] > 1.0 for s in acc)
        oR = sum(s["est"]["best"][1] > max(1.0, s["true_deg"]) for s in acc)
        checks.append(f"| {fam.name} | {ratio:.2f} | {'yes' if ratio <= 1.5 else 'no'} | {len(acc)}/{len(sc)} | {o1} | {oR} |")
    return "\n".join(L[:3] + summary + [""] + checks + [""] + L[3:])


def _summary_names(res: dict, families: list[Family]) -> list[str]:
    names: list[str] = []
    for fam in families:
        for est in res[fam.name][0]["est"]:
            if est not in names:
                names.append(est)
    return names


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=120)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--families", default=",".join(f.name for f in FAMILIES))
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "scenes.md")
    a = ap.parse_args()
    fams = [f for f in FAMILIES if f.name in a.families.split(",")]
    res = run(fams, a.scenes, a.seed)
    text = write(res, fams, a.scenes, a.seed)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
