"""The calibrated references of bench/bench_real.py, independent of uvs: the ViSP data set's
readers (camera, CAD model, first pose), the castle's CAD-plane feature tracker with its PnP
poses, and rbt/sequence's AprilTag board with its PnP poses (both with the true A)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from bench_scenes import rot_angle_deg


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
# rbt/sequence: the AprilTag board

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
