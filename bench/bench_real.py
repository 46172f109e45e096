"""Real-image benchmark: uvs on the ViSP castle sequence (mbt-depth/castel) and rbt/sequence
against calibrated references built independently of uvs.

Data: the public ViSP data set (GPL-2), read at run time from the path given by
``--visp-images`` or the environment variable ``VISP_INPUT_IMAGE_PATH`` (the folder that holds
``mbt-depth/``); nothing of it is copied. Uses 30 real 640×480 frames of a model castle, the
intrinsics of ``chateau.xml`` (no distortion), the CAD model ``chateau_parts/*.cao`` and the
first pose ``chateau.0.pos``.

Reference (uses the true A and the CAD model; uvs never sees either):
  up to 400 corner features inside the CAD faces of the tower, the terrace and the front wall in
  frame 0 are back-projected onto their CAD planes through the first pose, tracked frame to frame
  by pyramidal LK (forward–backward < 0.3 px), and every frame's pose is solved by PnP (RANSAC,
  then Levenberg–Marquardt) with the true A. Its resolution: reprojection RMS, the rotation's
  standard deviation from the Gauss–Newton covariance, and the change in the relative rotations
  when the first pose is perturbed by 0.5° / 3 mm (the CAD-to-image registration).

uvs, as a user would run it: a ``kind: points`` target on the tower corners seen in frame 0,
tracked through the frames by uvs's own tracker (vision.track.Tracker, as ``uvs replay`` runs it),
then ``measure`` for every estimator, each frame against a desired frame (frame 0, then frame 15).
The clicks are the registered CAD corners (when the tracker refuses one as lying between two
image corners, the bench clicks again on the one nearer the CAD corner, as a user would).
Calibrated PnP with the true A on uvs's own tracked points (against the CAD corners) is scored the
same way.

The same targets then go through ``uvs replay`` (bench/real_replay.py) once per ``--calibration``
mode (per-frame: before the camera was learned once per log; causal and whole-log: after), with
the first, a middle and the last frame as the desired image. ViSP's dot sequences ``cube/`` and
``mire-2/`` (bench/real_dots.py) have no calibration: consistency checks only, and the result of
a points target on their dots.

Run:  python bench/bench_real.py [--visp-images PATH] [--sequences castel,rbt,cube,mire-2]
Writes bench/results/real.md (about four minutes on one core).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import yaml

from uvs_cli.vision.camera import CameraModel, camera_view, measure_with_camera, whole_log_estimate
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.target import load_target
from uvs_cli.vision.track import Tracker
from uvs_cli.vision.vanishing import POINTS_ESTIMATORS

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_scenes import project_so3, rot_angle_deg  # noqa: E402
import real_dots  # noqa: E402
import real_replay  # noqa: E402


# ---------------------------------------------------------------------------------------------
# data set readers

def read_visp_camera(path: Path) -> np.ndarray:
    import xml.etree.ElementTree as ET
    cam = ET.parse(path).getroot().find("camera")
    v = {k: float(cam.find(k).text) for k in ("px", "py", "u0", "v0")}
    return np.array([[v["px"], 0.0, v["u0"]], [0.0, v["py"], v["v0"]], [0.0, 0.0, 1.0]])


def read_cao(path: Path) -> tuple[np.ndarray, list[tuple[str, list[int]]]]:
    """Points and named face polygons of a ViSP .cao part file (V1, points + face points)."""
    rows = [ln.split("#")[0].split() for ln in path.read_text().splitlines()]
    rows = [r for r in rows if r]
    k = 1
    n = int(rows[k][0])
    pts = np.array([[float(x) for x in r[:3]] for r in rows[k + 1:k + 1 + n]])
    k += 1 + n
    k += 1 + int(rows[k][0])          # segments
    k += 1 + int(rows[k][0])          # faces made of segments
    nf = int(rows[k][0])
    faces = []
    for r in rows[k + 1:k + 1 + nf]:
        m = int(r[0])
        idx = [int(x) for x in r[1:1 + m]]
        name = next((x.split("=")[1] for x in r[1 + m:] if x.startswith("name=")), f"face{len(faces)}")
        faces.append((name, idx))
    return pts, faces


def read_pos(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """ViSP .pos: t (3) then θu (3) of cMo → (R_cam_obj, t_cam_obj)."""
    v = np.loadtxt(path)
    return cv2.Rodrigues(v[3:6].reshape(3, 1))[0], v[:3].copy()


# ---------------------------------------------------------------------------------------------
# the reference

LK = dict(winSize=(21, 21), maxLevel=3, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 0.003))
FB_MAX = 0.3


def _polygon_mask(shape, uv: np.ndarray, shrink: int) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(uv).astype(np.int32)], 255)
    if shrink > 0:
        m = cv2.erode(m, np.ones((2 * shrink + 1, 2 * shrink + 1), np.uint8))
    return m


def backproject(uv: np.ndarray, A: np.ndarray, R: np.ndarray, t: np.ndarray, plane_pts: np.ndarray) -> np.ndarray:
    """Object-frame 3-D points where the pixel rays meet the plane through ``plane_pts``."""
    n = np.cross(plane_pts[1] - plane_pts[0], plane_pts[2] - plane_pts[0])
    n /= np.linalg.norm(n)
    n_c, d_c = R @ n, float((R @ n) @ (R @ plane_pts[0] + t))
    rays = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(A).T
    X_c = rays * (d_c / (rays @ n_c))[:, None]
    return (X_c - t) @ R                     # R^T (X_c - t)


def pose_covariance_deg(obj, img, A, rvec, tvec) -> float:
    """1-σ rotation uncertainty (deg, RMS over axes) from the Gauss–Newton covariance σ² (JᵀJ)⁻¹."""
    proj, J = cv2.projectPoints(obj, rvec, tvec, A, None)
    r = (proj.reshape(-1, 2) - img).ravel()
    J = J[:, :6]
    s2 = float(r @ r) / max(len(r) - 6, 1)
    C = s2 * np.linalg.inv(J.T @ J)
    return float(np.degrees(np.sqrt(np.trace(C[:3, :3]) / 3)))


def track_features(frames: list[np.ndarray], A: np.ndarray, pose0, parts: list[tuple[np.ndarray, list]],
                   use_faces: set[str], max_features: int = 400) -> dict:
    """Corner features inside the CAD faces (seen through ``pose0`` in frame 0, 8 px inside their
    outlines), each with its face's plane, LK-tracked frame to frame with a forward–backward check."""
    R0, t0 = pose0
    g0 = frames[0]
    planes, uv0 = [], []
    for pts, faces in parts:
        for name, idx in faces:
            if name not in use_faces:
                continue
            P = pts[idx]
            uvf = cv2.projectPoints(P, cv2.Rodrigues(R0)[0], t0, A, None)[0].reshape(-1, 2)
            m = _polygon_mask(g0.shape, uvf, 8)
            f = cv2.goodFeaturesToTrack(g0, max_features // len(use_faces), 0.01, 7, mask=m, blockSize=7)
            if f is None:
                continue
            f = cv2.cornerSubPix(g0, f.astype(np.float32), (5, 5), (-1, -1),
                                 (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.001)).reshape(-1, 2)
            planes += [P] * len(f)
            uv0.append(f)
    cur = np.vstack(uv0).astype(np.float32)
    alive = np.ones(len(cur), bool)
    tracks, masks = [cur.copy()], [alive.copy()]
    for k in range(1, len(frames)):
        p1, st, _ = cv2.calcOpticalFlowPyrLK(frames[k - 1], frames[k], cur, None, **LK)
        pb, stb, _ = cv2.calcOpticalFlowPyrLK(frames[k], frames[k - 1], p1, None, **LK)
        fb = np.linalg.norm((pb - cur).reshape(-1, 2), axis=1)
        alive &= (st.ravel() == 1) & (stb.ravel() == 1) & (fb < FB_MAX)
        cur = p1.reshape(-1, 2)
        tracks.append(cur.copy())
        masks.append(alive.copy())
    return dict(planes=planes, tracks=tracks, masks=masks)


def _structure(feat: dict, A, pose0) -> np.ndarray:
    R0, t0 = pose0
    uv = feat["tracks"][0].astype(np.float64)
    return np.array([backproject(uv[i:i + 1], A, R0, t0, P)[0] for i, P in enumerate(feat["planes"])])


def solve_poses(feat: dict, A, pose0, inliers: list[np.ndarray] | None = None) -> dict:
    """Every frame's pose by PnP (RANSAC, then LM) on the back-projected features, true A."""
    obj = _structure(feat, A, pose0)
    rvec, tvec = cv2.Rodrigues(pose0[0])[0], pose0[1].reshape(3, 1).copy()
    poses, rms, sig, n_used, sels, cost = [], [], [], [], [], 0.0
    for k, (uv, alive) in enumerate(zip(feat["tracks"], feat["masks"])):
        idx = np.flatnonzero(alive)
        o, im = obj[idx], uv[idx].astype(np.float64)
        if inliers is None:
            ok, rv, tv, inl = cv2.solvePnPRansac(o, im, A, None, rvec.copy(), tvec.copy(), True,
                                                 500, 2.0, 0.999, flags=cv2.SOLVEPNP_ITERATIVE)
            sel = idx[inl.ravel()] if ok and inl is not None else idx
        else:
            sel, rv, tv = inliers[k], rvec, tvec
        rv, tv = cv2.solvePnPRefineLM(obj[sel], uv[sel].astype(np.float64), A, None, rv, tv)
        rvec, tvec = rv, tv
        pr = cv2.projectPoints(obj[sel], rv, tv, A, None)[0].reshape(-1, 2)
        r2 = np.sum((pr - uv[sel]) ** 2, axis=1)
        cost += float(r2.sum())
        rms.append(float(np.sqrt(r2.mean())))
        sig.append(pose_covariance_deg(obj[sel], uv[sel].astype(np.float64), A, rv, tv))
        n_used.append(len(sel))
        sels.append(sel)
        poses.append((cv2.Rodrigues(rv)[0], tv.ravel().copy()))
    return dict(poses=poses, rms=np.array(rms), sigma_deg=np.array(sig), n=np.array(n_used),
                n0=len(obj), inliers=sels, cost=cost)


def refine_registration(feat: dict, A, pose0, inliers, iterations: int = 300):
    """The CAD-to-image registration of frame 0 that makes the back-projected structure agree
    best with every later frame (sum of squared PnP residuals over all frames): a bundle
    adjustment with the structure tied to the CAD planes, by Nelder–Mead on 6 parameters
    (rotation in degrees, translation in mm, about the given first pose)."""
    R0, t0 = pose0

    def pose(x):
        return cv2.Rodrigues(np.radians(x[:3]).reshape(3, 1))[0] @ R0, t0 + x[3:] * 1e-3

    def f(x):
        return solve_poses(feat, A, pose(x), inliers)["cost"]

    x = np.zeros(6)
    simplex = [x] + [x + np.eye(6)[i] * (0.5 if i < 3 else 3.0) for i in range(6)]
    vals = [f(v) for v in simplex]
    for _ in range(iterations):
        o = np.argsort(vals)
        simplex, vals = [simplex[i] for i in o], [vals[i] for i in o]
        c = np.mean(simplex[:-1], axis=0)
        xr = c + (c - simplex[-1])
        fr = f(xr)
        if fr < vals[0]:
            xe = c + 2 * (c - simplex[-1])
            fe = f(xe)
            simplex[-1], vals[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < vals[-2]:
            simplex[-1], vals[-1] = xr, fr
        else:
            xc = c + 0.5 * (simplex[-1] - c)
            fc = f(xc)
            if fc < vals[-1]:
                simplex[-1], vals[-1] = xc, fc
            else:
                simplex = [simplex[0]] + [simplex[0] + 0.5 * (v - simplex[0]) for v in simplex[1:]]
                vals = [vals[0]] + [f(v) for v in simplex[1:]]
    best = simplex[int(np.argmin(vals))]
    return pose(best), best


def build_reference(frames, A, pose0, parts, use_faces) -> dict:
    feat = track_features(frames, A, pose0, parts, use_faces)
    ref = first = solve_poses(feat, A, pose0)
    pose_r = pose0
    # refine_registration (a bundle adjustment tied to the CAD planes) lowers the RMS from
    # 0.66 to 0.57 px but slides 4 cm along a weakly observed direction, after which the CAD
    # tower corners project 18 px from the image corners (0.7 px with the data set's pose): the
    # reference keeps chateau.0.pos and reports its sensitivity instead
    # sensitivity of the relative rotations to the registration: a 0.2° / 1 mm change of it
    rng = np.random.default_rng(0)
    drift = []
    for _ in range(4):
        dR = cv2.Rodrigues(rng.normal(size=3) * np.radians(0.2) / np.sqrt(3))[0]
        alt = solve_poses(feat, A, (dR @ pose_r[0], pose_r[1] + rng.normal(size=3) * 0.001 / np.sqrt(3)),
                          first["inliers"])
        for k in range(1, len(frames)):
            Ra = ref["poses"][k][0] @ ref["poses"][0][0].T
            Rb = alt["poses"][k][0] @ alt["poses"][0][0].T
            drift.append(rot_angle_deg(Ra.T @ Rb))
    ref["registration_deg"] = np.array(drift)
    return ref


# ---------------------------------------------------------------------------------------------
# uvs on the tower corners

TOWER_VISIBLE = ["t0", "t1", "t2", "t3", "t4", "t5"]   # CAD tower points 0..5 (7 and 6 are hidden)


def tower_target(uv0: dict[str, np.ndarray], tmp: Path) -> Path:
    """What a user can write for the tower: its six visible corners (front face t0 t1 t2 t3,
    left face t1 t0 t5 t4), O_1..O_4 the front face, and every set of parallel edges the tower
    has: verticals, the front face's horizontals, the left face's horizontals and the
    horizontal diagonals of the top and bottom squares."""
    doc = {"kind": "points", "frame": "first",
           "points": {n: [round(float(uv0[n][0]), 2), round(float(uv0[n][1]), 2)] for n in TOWER_VISIBLE},
           "coplanar_points": ["t0", "t1", "t2", "t3"],
           "vanishing_families": [
               [["t1", "t0"], ["t2", "t3"], ["t4", "t5"]],      # vertical (CAD +y)
               [["t1", "t2"], ["t0", "t3"]],                    # front horizontals (CAD +x)
               [["t1", "t4"], ["t0", "t5"]],                    # left horizontals (CAD -z)
               [["t4", "t2"], ["t5", "t3"]],                    # horizontal diagonals
           ]}
    p = tmp / "tower.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def run_uvs(frames, target_path: Path, desired: list[int], A: np.ndarray, ref_poses, tower_obj: np.ndarray):
    target = load_target(target_path)
    tracker = Tracker(target)
    tracked = [tracker.update(g, None) for g in frames]
    n = target.n_points
    pos = np.array([c.positions(n) for c in tracked])
    ests = list(POINTS_ESTIMATORS)
    out = {e: [] for e in ests + ["pnp_true_A"]}
    statuses = {e: {} for e in ests}
    for d in desired:
        Rd = ref_poses[d][0]
        for k in range(len(frames)):
            if k == d:
                continue
            R_ref = ref_poses[k][0] @ Rd.T
            true = rot_angle_deg(R_ref)
            for e in ests:
                vr = measure(target, tracked[k], tracked[d], e)
                statuses[e][vr.status] = statuses[e].get(vr.status, 0) + 1
                err = rot_angle_deg(project_so3(np.linalg.inv(A) @ vr.rbar @ A).T @ R_ref) if vr.ok else None
                out[e].append((d, k, true, err, vr.status))
            Rs = []
            for j in (d, k):
                ok = np.isfinite(pos[j]).all(axis=1) & np.isfinite(tower_obj).all(axis=1)
                if ok.sum() < 4:
                    Rs.append(None)
                    continue
                _, rv, tv = cv2.solvePnP(tower_obj[ok], pos[j][ok], A, None, flags=cv2.SOLVEPNP_SQPNP)
                rv, tv = cv2.solvePnPRefineLM(tower_obj[ok], pos[j][ok], A, None, rv, tv)
                Rs.append(cv2.Rodrigues(rv)[0])
            err = rot_angle_deg((Rs[1] @ Rs[0].T).T @ R_ref) if all(r is not None for r in Rs) else None
            out["pnp_true_A"].append((d, k, true, err, "ok" if err is not None else "lost"))
    out["camera_once"] = camera_once_check(target, tracked, desired, A, ests)
    return out, statuses, pos


def camera_once_check(target, tracked, desired: list[int], A: np.ndarray, ests) -> dict:
    """Whether the camera-once path reaches a points target at the measure level: the
    whole-log self-calibration on its frames (vision.camera.whole_log_estimate over camera_view
    of every tracked frame), and measure_with_camera given the most favourable camera there is,
    the true A as a determined estimate, against the per-frame estimator on the same pair."""
    views = [camera_view(target, c) for c in tracked]
    est = whole_log_estimate(views)
    true_cam = CameraModel(A, np.zeros(5), len(tracked), 1, True, 0.0)
    res = {"whole_log": "no estimate" if est is None else "an estimate",
           "boards_per_view": max(len(v.boards) for v in views)}
    for e in ests:
        n = same = used = no_plane = 0
        for d in desired:
            for k in range(len(tracked)):
                if k == d:
                    continue
                a = measure_with_camera(target, tracked[k], tracked[d], true_cam, fallback=e)
                b = measure(target, tracked[k], tracked[d], e)
                n += 1
                same += a.status == b.status and (not a.ok or np.array_equal(a.rbar, b.rbar))
                used += a.quality.get("camera_used") == 1.0
                no_plane += a.quality.get("camera_no_metric_plane") == 1.0
        res[e] = dict(n=n, same=same, used=used, no_plane=no_plane)
    return res


def replay_runs(frames, tp: Path, A, ref_poses, tmp: Path, desired: list[int]) -> dict:
    """``uvs replay`` in every calibration mode: the default estimator (best) against the first,
    the middle and the last frame; the paper's estimator against the first (to keep the run
    short: each run tracks the whole sequence again)."""
    runs = real_replay.replay_modes(frames, tp, A, ref_poses, tmp, desired + [len(frames) - 1], ("best",))
    runs.update(real_replay.replay_modes(frames, tp, A, ref_poses, tmp, desired[:1], ("paper",)))
    return runs


DESIRED = [0, 15]          # desired frames: the first, and one mid-sequence


def reclick(message: str, uv: dict, meant) -> dict:
    """``meant``: where the user means each point (a dict by name, or an array by tower index)."""
    import re
    m = re.search(r"point '(\w+)' at .*?at \(([-\d.]+), ([-\d.]+)\) and \(([-\d.]+), ([-\d.]+)\)", message)
    if not m:
        raise ValueError(message)
    name = m.group(1)
    a = np.array([float(m.group(2)), float(m.group(3))])
    b = np.array([float(m.group(4)), float(m.group(5))])
    c = meant[name] if isinstance(meant, dict) else meant[int(name[1:])]
    out = dict(uv)
    out[name] = a if np.linalg.norm(a - c) <= np.linalg.norm(b - c) else b
    return out


def castel(root: Path) -> dict:
    D = root / "mbt-depth" / "castel"
    if not (D / "castel").is_dir():
        raise SystemExit(f"{D}: no castel/ image folder (is --visp-images the visp-images folder?)")
    A = read_visp_camera(D / "chateau.xml")
    frames = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((D / "castel").glob("image_*.png"))]
    pose0 = read_pos(D / "chateau.0.pos")
    parts = [read_cao(p) for p in sorted((D / "chateau_parts").glob("*.cao"))]
    faces = {"tower_front", "tower_left", "floor", "front_door"}
    ref = build_reference(frames, A, pose0, parts, faces)
    tower_pts, _ = read_cao(D / "chateau_parts" / "chateau_tower.cao")
    # the user's clicks: the tower corners where the data set's own first pose puts them (they
    # sit on the image corners within a few pixels)
    uv0 = cv2.projectPoints(tower_pts, cv2.Rodrigues(pose0[0])[0], pose0[1], A, None)[0].reshape(-1, 2)
    uv = {f"t{i}": uv0[i] for i in range(6)}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(6):
            tp = tower_target(uv, Path(tmp))
            try:
                res, statuses, pos = run_uvs(frames, tp, DESIRED, A, ref["poses"], tower_pts[:6])
                break
            except ValueError as exc:
                # the tracker refuses a click between two corners and names both; a user clicks
                # again on the one nearer the tower corner they meant
                uv = reclick(str(exc), uv, uv0)
        replay = replay_runs(frames, tp, A, ref["poses"], Path(tmp), DESIRED)
    # tracking error of uvs's tracker against the reference's projection of the CAD corners
    trk = []
    for k, (R, t) in enumerate(ref["poses"]):
        p = cv2.projectPoints(tower_pts[:6], cv2.Rodrigues(R)[0], t, A, None)[0].reshape(-1, 2)
        trk.append(np.linalg.norm(pos[k] - p, axis=1))
    true = [rot_angle_deg(ref["poses"][k][0] @ ref["poses"][0][0].T) for k in range(len(frames))]
    return dict(name="mbt-depth/castel", A=A, ref=ref, res=res, statuses=statuses, n_frames=len(frames),
                track_px=np.array(trk), true_from0=np.array(true), what="tower corners",
                ref_what="corner features on the CAD faces of the tower, terrace and front wall, back-projected "
                         "through chateau.0.pos, LK-tracked, PnP (RANSAC + LM)",
                replay=replay,
                registration_note=f"in frame 0 uvs's tracked tower corners sit {np.nanmedian(trk[0]):.1f} px "
                                  "median from the registered CAD corners",
                about="A model castle; target: the six visible corners of the box-shaped tower (front face "
                      "O_1..O_4), families: verticals, the two faces' horizontals, the top/bottom horizontal "
                      "diagonals. The tower offers only three independent directions (every other parallel set "
                      "is horizontal), so any four families have three coplanar directions.")


# ---------------------------------------------------------------------------------------------
# rbt/sequence: a hand-held RGB camera in an office, an AprilTag board on the wall, a 2x2 puzzle cube

# the cube's front face as a user clicks it in frame 0: its 3x3 grid of vertices, seam ends and
# centre (col i left to right, row j top to bottom)
CUBE_CLICKS = {"g00": (245, 254), "g10": (293, 253), "g20": (339, 254),
               "g01": (244, 309), "g11": (291, 309), "g21": (337, 308),
               "g02": (241, 366), "g12": (288, 361), "g22": (333, 357)}


def _tag_detector() -> cv2.aruco.ArucoDetector:
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    p.cornerRefinementMinAccuracy = 0.01
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), p)


def detect_tags(gray: np.ndarray) -> dict[int, np.ndarray]:
    c, ids, _ = _tag_detector().detectMarkers(gray)
    return {} if ids is None else {int(i): cc.reshape(4, 2).astype(float) for i, cc in zip(ids.ravel(), c)}


def tag_reference(frames, A, size: float) -> dict:
    """The tag board's layout (corners in tag 0's frame, averaged over the frames that see
    every tag, each tag's pose by IPPE), then every frame's camera pose by PnP on all its tag
    corners with the true A."""
    s = size / 2
    square = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], float)
    dets = [detect_tags(g) for g in frames]
    # the tags of frame 0 that detection finds in at least 80 % of the frames (motion blur
    # loses some tags in some frames; tracking in uvs does not depend on it)
    ids = sorted(i for i in dets[0] if sum(i in d for d in dets) >= 0.8 * len(dets))
    acc = {i: [] for i in ids}
    for d in dets:
        if not all(i in d for i in ids):
            continue
        poses = {}
        for i in ids:
            ok, rv, tv = cv2.solvePnP(square, d[i], A, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
            poses[i] = (cv2.Rodrigues(rv)[0], tv.ravel())
        R0, t0 = poses[ids[0]]
        for i in ids:
            R, t = poses[i]
            acc[i].append(((square @ R.T + t) - t0) @ R0)
    layout = {i: np.mean(acc[i], axis=0) for i in ids}
    poses, rms, sig = [], [], []
    for d in dets:
        use = [i for i in ids if i in d]
        if len(use) < 2:
            poses.append(poses[-1] if poses else (np.eye(3), np.zeros(3)))
            rms.append(np.nan)
            sig.append(np.nan)
            continue
        obj = np.vstack([layout[i] for i in use])
        img = np.vstack([d[i] for i in use])
        ok, rv, tv = cv2.solvePnP(obj, img, A, None, flags=cv2.SOLVEPNP_SQPNP)
        rv, tv = cv2.solvePnPRefineLM(obj, img, A, None, rv, tv)
        pr = cv2.projectPoints(obj, rv, tv, A, None)[0].reshape(-1, 2)
        rms.append(float(np.sqrt(np.mean(np.sum((pr - img) ** 2, axis=1)))))
        sig.append(pose_covariance_deg(obj, img, A, rv, tv))
        poses.append((cv2.Rodrigues(rv)[0], tv.ravel()))
    return dict(poses=poses, rms=np.array(rms), sigma_deg=np.array(sig), layout=layout, ids=ids,
                n=np.array([4 * sum(i in d for i in ids) for d in dets]), n0=4 * len(ids), dets=dets)


def board_cube_target(tags: dict[int, np.ndarray], ids: list[int], clicks: dict, tmp: Path) -> Path:
    """Points: every tag corner and the cube's front-face grid. O_1..O_4: the outer corners of
    the tag block (then every tag corner). Families: each tag's two edge directions and one
    diagonal (parallel across tags), the cube face's rows, columns and diagonals."""
    pts = {}
    for i in ids:
        for c in range(4):
            pts[f"k{i}_{c}"] = [round(float(tags[i][c][0]), 2), round(float(tags[i][c][1]), 2)]
    pts.update({k: [float(u), float(v)] for k, (u, v) in clicks.items()})
    allk = np.array([tags[i] for i in ids]).reshape(-1, 2)
    names = [f"k{i}_{c}" for i in ids for c in range(4)]
    ctr = allk.mean(axis=0)
    # outer corners: extreme in the four diagonal directions
    o4 = [names[int(np.argmax(allk @ np.array(d)))] for d in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    fams = [[[f"k{i}_1", f"k{i}_0"] for i in ids], [[f"k{i}_2", f"k{i}_3"] for i in ids][:0] +
            [[f"k{i}_1", f"k{i}_2"] for i in ids], [[f"k{i}_0", f"k{i}_2"] for i in ids],
            [["g00", "g20"], ["g01", "g21"], ["g02", "g22"]],
            [["g00", "g02"], ["g10", "g12"], ["g20", "g22"]],
            [["g00", "g22"], ["g10", "g21"], ["g01", "g12"]]]
    del ctr
    doc = {"kind": "points", "frame": "first", "points": pts,
           "coplanar_points": o4 + [n for n in names if n not in o4], "vanishing_families": fams}
    p = tmp / "board_cube.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def rbt(root: Path) -> dict:
    import json
    D = root / "rbt" / "sequence"
    if not D.is_dir():
        raise SystemExit(f"{D}: missing (is --visp-images the visp-images folder?)")
    cam = json.loads((D / "cam.json").read_text())
    A = np.array([[cam["px"], 0.0, cam["u0"]], [0.0, cam["py"], cam["v0"]], [0.0, 0.0, 1.0]])
    size = float(json.loads((D / "apriltag_data.json").read_text())["tag_size"])
    frames = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2GRAY) for p in sorted(D.glob("color_image_*.png"))]
    ref = tag_reference(frames, A, size)
    ref["registration_deg"] = np.zeros(1)
    ids = ref["ids"]
    clicks = dict(CUBE_CLICKS)
    obj = np.vstack([ref["layout"][i] for i in ids])
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(12):
            tp = board_cube_target(ref["dets"][0], ids, clicks, Path(tmp))
            try:
                t = load_target(tp)
                n_tag = 4 * len(ids)
                res, statuses, pos = run_uvs(frames, tp, RBT_DESIRED, A, ref["poses"],
                                             np.vstack([obj, np.full((t.n_points - n_tag, 3), np.nan)]))
                break
            except ValueError as exc:
                clicks = {k: v for k, v in reclick(str(exc), {**clicks}, CUBE_CLICKS).items()}
        replay = replay_runs(frames, tp, A, ref["poses"], Path(tmp), RBT_DESIRED)
    trk = []
    for k, (R, tv) in enumerate(ref["poses"]):
        p = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], tv, A, None)[0].reshape(-1, 2)
        trk.append(np.linalg.norm(pos[k][:len(obj)] - p, axis=1))
    true = [rot_angle_deg(ref["poses"][k][0] @ ref["poses"][0][0].T) for k in range(len(frames))]
    return dict(name="rbt/sequence", A=A, ref=ref, res=res, statuses=statuses, n_frames=len(frames),
                track_px=np.array(trk), true_from0=np.array(true), what="tag corners", replay=replay,
                ref_what="AprilTag 36h11 corners detected by cv2.aruco, board layout from per-tag IPPE poses "
                         "averaged over the frames, PnP (SQPnP + LM)",
                about="A hand-held RGB-D camera in an office: an AprilTag board on the wall and a 2×2 puzzle "
                      "cube (≈140 px) on the desk. Target: the 28 corners of the 7 tags (coplanar, O_1..O_4 the "
                      "block's outer corners) and the 3×3 vertex/seam grid of the cube's front face (clicked in "
                      "frame 0); families: the tags' two edge directions and diagonal, the cube face's rows, "
                      "columns and diagonals. The cube face is seen at a small angle to the wall, so the "
                      "vanishing-point conditioning is weak.")


RBT_DESIRED = [0, 49]


# ---------------------------------------------------------------------------------------------

def _q(x, p):
    return float(np.percentile(x, p)) if len(x) else float("nan")


def write(runs: list[dict]) -> str:
    L = ["# Real images (bench/bench_real.py)", "",
         "Public ViSP data set (GPL-2), read from the path given at run time; nothing of it is in this "
         "repository. Rotation error: angle of SO(3)-projected A⁻¹R̄A against the reference's R = "
         "R_k R_dᵀ (the true A is used only to score and by the reference and PnP). At the measure level every "
         "frame is scored against two desired frames d, the first and one mid-sequence; through `uvs replay` "
         "against the first, a middle and the last frame, once per `--calibration` mode: `per-frame` (before: "
         "each frame measured alone) and `causal` (the default) and `whole-log` (after: the camera matrix "
         "learned once per log). 'worse than R': accepted frames whose error exceeds the true rotation itself "
         "(\"no rotation\" would have been closer).", ""]
    L += summary_section(runs)
    for r in runs:
        ref = r["ref"]
        L += [f"## {r['name']}: {r['n_frames']} frames, A = {np.round(r['A'], 2).tolist()}", "",
              r["about"], "", "Reference (calibrated, independent of uvs):", "",
              f"- {r['ref_what']}: {ref['n0']} points in frame 0, {int(np.nanmin(ref['n']))}–{int(np.nanmax(ref['n']))} "
              f"per frame",
              f"- reprojection RMS: median {np.nanmedian(ref['rms']):.2f} px, max {np.nanmax(ref['rms']):.2f} px",
              f"- rotation 1-σ of one frame's pose from the PnP covariance: median {np.nanmedian(ref['sigma_deg']):.3f}°, "
              f"max {np.nanmax(ref['sigma_deg']):.3f}°"]
        if "registration_note" in r:
            L.append(f"- change of the relative rotations when the CAD registration of frame 0 (chateau.0.pos) "
                     f"moves by 0.2° / 1 mm: median {np.median(ref['registration_deg']):.3f}°, "
                     f"max {ref['registration_deg'].max():.3f}° ({r['registration_note']})")
        L += [f"- true rotation from frame 0: median {np.median(r['true_from0'][1:]):.1f}°, "
              f"max {r['true_from0'].max():.1f}°", "",
              f"uvs's tracker on the {r['what']}: distance to the reference's projection of the model points "
              f"median {np.nanmedian(r['track_px']):.1f} px, p90 {np.nanpercentile(r['track_px'], 90):.1f} px, "
              f"lost {int(np.sum(~np.isfinite(r['track_px'])))} of {r['track_px'].size} point-frames.", "",
              "| estimator | median ° | p90 ° | max ° | accepted | worse than R | > 2× PnP (same frame) | "
              "PnP median on its accepted frames | statuses |",
              "|---|---|---|---|---|---|---|---|---|"]
        pnp = {(x[0], x[1]): x[3] for x in r["res"]["pnp_true_A"]}
        for e, rows in r["res"].items():
            if e == "camera_once":
                continue
            errs = np.array([x[3] for x in rows if x[3] is not None])
            over2 = sum(1 for x in rows if x[3] is not None and pnp.get((x[0], x[1])) is not None
                        and x[3] > 2 * pnp[(x[0], x[1])])
            pm = [pnp[(x[0], x[1])] for x in rows if x[3] is not None and pnp.get((x[0], x[1])) is not None]
            pms = f"{np.median(pm):.2f}" if pm else "–"
            worse = sum(1 for x in rows if x[3] is not None and x[3] > x[2])
            st: dict[str, int] = {}
            for x in rows:
                st[x[4]] = st.get(x[4], 0) + 1
            sts = ", ".join(f"{k} {v}" for k, v in sorted(st.items()))
            label = "PnP, true A, uvs's tracked points" if e == "pnp_true_A" else e
            if len(errs):
                L.append(f"| {label} | {np.median(errs):.2f} | {_q(errs, 90):.2f} | {errs.max():.2f} | "
                         f"{len(errs)}/{len(rows)} | {worse} | {over2 if e != 'pnp_true_A' else '–'} | {pms} | {sts} |")
            else:
                L.append(f"| {label} | – | – | – | 0/{len(rows)} | 0 | 0 | – | {sts} |")
        co = r["res"]["camera_once"]
        L += ["", camera_once_text(co), ""]
        L += replay_text(r)
        L.append("")
    return "\n".join(L)


def summary_section(runs: list[dict]) -> list[str]:
    """Before and after for every sequence in one table (the per-sequence sections give the
    runs one by one), and why they agree or not, from the runs' own quality records."""
    if not runs:
        return []
    L = ["## Before and after: the camera learned once per log", "",
         "Every `uvs replay` run of a sequence, over the desired frames (refused runs write nothing):", ""]
    for r in runs:
        rows = real_replay.per_mode(r["replay"])
        if len(L) == 4:
            L += ["| sequence " + rows[0], "|---" + rows[1]]
        L += [f"| {r['name']} " + x for x in rows[2:]]
    used = no_plane = measured = 0
    for r in runs:
        for (_, mode, _), rp in r["replay"].items():
            if mode == "per-frame":
                continue
            for x in rp.get("rows", []):
                measured += 1
                used += x[5].get("camera_used") == "1"
                no_plane += x[5].get("camera_no_metric_plane") == "1"
    L += ["", f"Of the {measured} frames that the causal and whole-log runs measured, {used} were measured "
          f"with Â; the quality record of {no_plane} says camera_no_metric_plane. Both sequences use a "
          "`kind: points` target: named pixels with no plane of known metric shape, so there is nothing for "
          "Zhang's model (vision.selfcal) to fit A on, and `causal` and `whole-log` measure every frame with the "
          "per-frame estimator (replay.calibration.StepCamera; the whole-log pre-pass is skipped). The accepted "
          "fraction, the errors and the frames worse than R are therefore those of per-frame, frame for frame; "
          "the camera-once change can only show on targets with a metric plane (ChArUco boards: "
          "bench/results/camera.md).", ""]
    for r in runs:
        runs_r = r["replay"]
        if runs_r and all("rows" not in rp for rp in runs_r.values()):
            first = {": ".join(rp["error"].split(": ")[-2:])
                     for (_, _, d), rp in runs_r.items() if d == 0}
            L += [f"{r['name']}: every run is refused at the desired image, with the same message in every mode "
                  f"(desired first: {', '.join(sorted(first))}): unchanged from before.", ""]
    return L


def camera_once_text(co: dict) -> str:
    ests = [e for e in co if e not in ("whole_log", "boards_per_view")]
    parts = [f"{e}: {co[e]['same']}/{co[e]['n']} pairs identical to per-frame, measured with A on "
             f"{co[e]['used']}, refused as no metric plane on {co[e]['no_plane']}" for e in ests]
    return ("The camera-once path at the measure level: `whole_log_estimate` over every tracked frame gives "
            f"{co['whole_log']}: a points target's camera_view holds {co['boards_per_view']} boards (no "
            "plane of known metric shape for Zhang's model); and `measure_with_camera`, given the true A as a "
            "determined estimate, measures every pair by the per-frame estimator (" + "; ".join(parts) + "). "
            "So no measure-level before/after table: for this target kind they are the same numbers.")


def replay_text(r: dict) -> list[str]:
    runs = r["replay"]
    L = ["The same target through `uvs replay` (a ROS 2 MCAP written from the frames at 30 Hz; `desired` the "
         "first, a middle and the last frame; R̄ read back from /uvs/state; 'measured with Â' counts the "
         "frames whose /uvs/quality says camera_used = 1; 'vs per-frame' compares R̄ frame by frame with "
         "the per-frame run of the same desired frame). Before: `--calibration per-frame`; after: "
         "`causal` (the default) and `whole-log`:", ""]
    L += real_replay.per_mode(runs)
    L += ["", real_replay.verdict(runs), "", "Per desired frame:", ""]
    L += real_replay.table(runs, r["n_frames"])
    L.append("")
    return L


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--visp-images", type=Path, default=os.environ.get("VISP_INPUT_IMAGE_PATH"),
                    help="the visp-images folder (default: $VISP_INPUT_IMAGE_PATH)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "real.md")
    ap.add_argument("--sequences", type=lambda v: v.split(","), default=["castel", "rbt", "cube", "mire-2"],
                    help="comma-separated subset of castel,rbt,cube,mire-2 (default: all)")
    a = ap.parse_args()
    if a.visp_images is None:
        raise SystemExit("give --visp-images PATH or set VISP_INPUT_IMAGE_PATH")
    root = Path(a.visp_images)
    runs = [f(root) for name, f in (("castel", castel), ("rbt", rbt)) if name in a.sequences]
    dots = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, f, modes in (("cube", real_dots.cube, ("per-frame", "causal")),
                               ("mire-2", real_dots.mire, ("causal",))):
            if name in a.sequences:
                (Path(tmp) / name).mkdir()
                dots.append(f(root, Path(tmp) / name, modes))
    text = write(runs) + "\n".join(real_dots.write_dots(dots))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
