"""ViSP's dot sequences for bench/bench_real.py: ``cube/`` (a cube with a ring of twelve white
dots on each black face, 80 frames) and ``mire-2/`` (a flat black plate with four small white
dots around a large one, 501 frames).

Neither comes with a calibration or a pose, so there is no reference rotation: what is reported
is consistency only. The bench's own dot tracker (the centroid of the bright connected
component nearest each dot's predicted position, in a window around it, thresholded by Otsu's
rule: ViSP's vpDot in spirit) follows the dots from the clicks of the first frame; the plane of
the dots then gives checks that need no calibration:

- cube: the twelve dots of the front face lie on one plane, so one homography maps the first
  frame's twelve onto each frame's: its RMS residual (12 points, 8 parameters);
- mire-2: the homography of the four small dots (exact) predicts where the large dot's centre
  goes: the distance to where it is measured.

uvs's tracker on a points target on the same dots is scored against the dot tracker (px), and
the target is run through ``uvs replay`` (the message when it is refused).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import yaml

from uvs_cli.vision.measurement import VP_CONDITIONING_MIN as VP_GATE

# the cube's front face in its first frame, as a user clicks it: its 4×4 ring of dots, column i
# left to right, row j top to bottom (the dot tracker refines each click to its dot's centroid)
CUBE_CLICKS = {"d00": (193, 87), "d10": (209, 86), "d20": (224, 85), "d30": (240, 83),
               "d01": (194, 102), "d31": (241, 98), "d02": (195, 117), "d32": (242, 113),
               "d03": (196, 132), "d13": (212, 131), "d23": (228, 130), "d33": (243, 128)}
# mire-2's first frame: the four small dots (top-left, top-right, bottom-right, bottom-left) and
# the large centre dot
MIRE_CLICKS = {"tl": (85, 179), "tr": (215, 167), "br": (242, 248), "bl": (93, 266)}
MIRE_CENTRE = (160, 213)


def read_frames(folder: Path) -> list[np.ndarray]:
    paths = sorted(folder.glob("image.*.png"))
    if not paths:
        raise SystemExit(f"{folder}: no image.NNNN.png frames (is --visp-images the visp-images folder?)")
    return [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths]


# ---------------------------------------------------------------------------------------------
# the dot tracker (the bench's, not uvs's)

def dot_at(gray: np.ndarray, guess: np.ndarray, radius: int, area: float | None = None
           ) -> tuple[np.ndarray, float] | None:
    """(centroid, area) of the bright blob nearest ``guess`` in a (2·radius+1)² window, split
    from its surround by Otsu's threshold of the window, the centroid weighted by brightness;
    None when there is none, when it touches the window's edge (it merged with the surround) or
    when its area is off by more than a factor 2.5 from ``area`` (the last frame's)."""
    h, w = gray.shape
    x0, y0 = int(round(guess[0])) - radius, int(round(guess[1])) - radius
    xa, ya, xb, yb = max(x0, 0), max(y0, 0), min(x0 + 2 * radius + 1, w), min(y0 + 2 * radius + 1, h)
    if xb - xa < 5 or yb - ya < 5:
        return None
    win = gray[ya:yb, xa:xb]
    thr, bw = cv2.threshold(win, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    n, lab, stats, cents = cv2.connectedComponentsWithStats(bw, connectivity=8)
    best, best_d = None, np.inf
    for i in range(1, n):
        x, y, bw_, bh, a = stats[i]
        if a < 4 or x <= 1 or y <= 1 or x + bw_ >= win.shape[1] - 1 or y + bh >= win.shape[0] - 1:
            continue
        d = float(np.linalg.norm(cents[i] + (xa, ya) - guess))
        if d < best_d:
            best, best_d = i, d
    if best is None:
        return None
    a = float(stats[best][4])
    if area is not None and not (area / 2.5 <= a <= area * 2.5):
        return None
    # the centroid weighted by brightness above the dark surround over the blob grown by one
    # pixel: the blob's edge pixels count by how much of them is dot, not all or nothing
    grown = cv2.dilate((lab == best).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    dark = float(np.median(win[bw == 0]))
    wgt = np.where(grown, np.clip(win.astype(float) - dark, 0.0, None), 0.0)
    ys, xs = np.mgrid[0:win.shape[0], 0:win.shape[1]]
    c = np.array([(wgt * xs).sum(), (wgt * ys).sum()]) / wgt.sum()
    return c + (xa, ya), a


def track_dots(frames: list[np.ndarray], clicks: np.ndarray) -> np.ndarray:
    """(n_frames, n, 2) dot centroids, NaN where a dot is lost (and stays lost): each frame
    searched around the last position plus the last motion, in a window sized by the dot."""
    n = len(clicks)
    out = np.full((len(frames), n, 2), np.nan)
    prev = np.asarray(clicks, float).copy()
    vel = np.zeros_like(prev)
    area = np.full(n, np.nan)
    alive = np.ones(n, bool)
    for k, g in enumerate(frames):
        for i in np.flatnonzero(alive):
            if np.isfinite(area[i]):
                got = dot_at(g, prev[i] + vel[i], int(max(8, 2.0 * np.sqrt(area[i]))), area[i])
            else:           # the click: the smallest window the dot fits in
                got = next((d for r in (10, 20, 40) if (d := dot_at(g, prev[i], r)) is not None), None)
            if got is None:
                alive[i] = False
                continue
            c, a = got
            if k:
                vel[i] = c - prev[i]
            prev[i], area[i] = c, a
            out[k, i] = c
    return out


def homography_rms(src: np.ndarray, dst: np.ndarray) -> float:
    """RMS (px) of the least-squares homography src → dst over the points seen in both (NaN
    when fewer than 5: four fit it exactly)."""
    ok = np.isfinite(src).all(axis=1) & np.isfinite(dst).all(axis=1)
    if ok.sum() < 5:
        return float("nan")
    H, _ = cv2.findHomography(src[ok], dst[ok], 0)
    p = cv2.perspectiveTransform(src[ok].reshape(-1, 1, 2), H).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum((p - dst[ok]) ** 2, axis=1))))


def centre_prediction_px(corners0: np.ndarray, corners_k: np.ndarray, centre0: np.ndarray,
                         centre_k: np.ndarray) -> float:
    """Distance (px) between the large dot's centre measured in frame k and where the exact
    homography of the four small dots (frame 0 → k) puts its frame-0 centre."""
    if not (np.isfinite(corners_k).all() and np.isfinite(centre_k).all()):
        return float("nan")
    H = cv2.getPerspectiveTransform(corners0.astype(np.float32), corners_k.astype(np.float32))
    p = cv2.perspectiveTransform(centre0.reshape(1, 1, 2).astype(np.float64), H).reshape(2)
    return float(np.linalg.norm(p - centre_k))


# ---------------------------------------------------------------------------------------------
# the points targets a user can write for them

def cube_target(uv: dict[str, np.ndarray], tmp: Path) -> Path:
    """The front face's twelve dots: O_1..O_4 its corner dots, every dot coplanar; families: the
    face's rows, columns, diagonals and anti-diagonals (all four in the face's plane)."""
    doc = {"kind": "points", "frame": "first",
           "points": {n: [round(float(u), 2), round(float(v), 2)] for n, (u, v) in uv.items()},
           "coplanar_points": ["d00", "d30", "d33", "d03"] + [n for n in uv if n not in ("d00", "d30", "d33", "d03")],
           "vanishing_families": [
               [["d00", "d30"], ["d01", "d31"], ["d02", "d32"], ["d03", "d33"]],
               [["d00", "d03"], ["d10", "d13"], ["d20", "d23"], ["d30", "d33"]],
               [["d00", "d33"], ["d10", "d32"], ["d01", "d23"]],
               [["d30", "d03"], ["d20", "d02"], ["d31", "d13"]],
           ]}
    p = tmp / "cube_dots.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def mire_target(uv: dict[str, np.ndarray], tmp: Path) -> Path:
    """The four small dots: O_1..O_4; families: the plate's two edge directions (all a flat
    plate with four dots offers)."""
    doc = {"kind": "points", "frame": "first",
           "points": {n: [round(float(u), 2), round(float(v), 2)] for n, (u, v) in uv.items()},
           "coplanar_points": ["tl", "tr", "br", "bl"],
           "vanishing_families": [[["tl", "tr"], ["bl", "br"]], [["tl", "bl"], ["tr", "br"]]]}
    p = tmp / "mire_dots.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


# ---------------------------------------------------------------------------------------------
# the runs

def nominal_bounds(frames: list[np.ndarray]) -> dict:
    """Bounds a user without a calibration gives for a 384×288 camera: focal length between
    half and twice the image width, principal point within the image."""
    h, w = frames[0].shape
    return {"a11": [0.5 * w, 2.0 * w], "a22": [0.5 * w, 2.0 * w], "a12_max": 10.0,
            "a13_max": float(w), "a23_max": float(h)}


def uvs_points(frames: list[np.ndarray], target_path: Path, dots: np.ndarray) -> dict:
    """uvs's own tracker (as ``uvs replay`` runs it) on the target: distance (px) of each
    tracked point to the dot tracker's centroid; {error} when the target is refused."""
    from uvs_cli.errors import UvsError
    from uvs_cli.vision.estimators import measure
    from uvs_cli.vision.target import load_target
    from uvs_cli.vision.track import Tracker

    try:
        target = load_target(target_path)
        tracker = Tracker(target)
        tracked = [tracker.update(g, None) for g in frames]
        pos = np.array([c.positions(target.n_points) for c in tracked])
    except (ValueError, UvsError) as exc:
        return {"error": str(exc).replace(str(target_path.parent), "<tmp>")}
    d = np.linalg.norm(pos - dots[:, :target.n_points], axis=2)
    # each frame's own vanishing-point conditioning (a frame against itself: the score that
    # the desired image and every frame must pass)
    cond = np.array([measure(target, c, c, "paper").quality.get("vp_conditioning", np.nan) for c in tracked])
    return {"dist": d, "lost": int(np.sum(~np.isfinite(pos[..., 0]))), "vp_conditioning": cond}


def replay_statuses(frames, target_path: Path, tmp: Path, modes: tuple[str, ...]) -> dict:
    """Per calibration mode: the exit code and the per-frame statuses of ``uvs replay`` with
    ``desired: first`` (or its one-line message when it exits 2)."""
    from real_replay import run_replay

    out = {}
    for mode in modes:
        rp = run_replay(frames, target_path, np.eye(3), tmp, calibration=mode, bounds=nominal_bounds(frames))
        if "states" in rp:
            st: dict[str, int] = {}
            for s in rp["states"][1:]:
                st[s["status"]] = st.get(s["status"], 0) + 1
            rp["statuses"] = st
            rp["camera_used"] = sum(1 for q in rp["quality"] if q.get("camera_used") == "1")
            del rp["states"], rp["quality"]
        out[mode] = rp
    return out


def cube(root: Path, tmp: Path, modes: tuple[str, ...]) -> dict:
    frames = read_frames(root / "cube")
    names = list(CUBE_CLICKS)
    dots = track_dots(frames, np.array([CUBE_CLICKS[n] for n in names], float))
    rms = np.array([homography_rms(dots[0], dots[k]) for k in range(1, len(frames))])
    tp = cube_target({n: dots[0, i] for i, n in enumerate(names)}, tmp)
    return dict(name="cube", n_frames=len(frames), shape=frames[0].shape, dots=dots, check=rms,
                uvs=uvs_points(frames, tp, dots), replay=replay_statuses(frames, tp, tmp, modes))


def mire(root: Path, tmp: Path, modes: tuple[str, ...]) -> dict:
    frames = read_frames(root / "mire-2")
    names = list(MIRE_CLICKS)
    dots = track_dots(frames, np.array([MIRE_CLICKS[n] for n in names] + [MIRE_CENTRE], float))
    err = np.array([centre_prediction_px(dots[0, :4], dots[k, :4], dots[0, 4], dots[k, 4])
                    for k in range(1, len(frames))])
    tp = mire_target({n: dots[0, i] for i, n in enumerate(names)}, tmp)
    return dict(name="mire-2", n_frames=len(frames), shape=frames[0].shape, dots=dots, check=err,
                uvs=uvs_points(frames, tp, dots), replay=replay_statuses(frames, tp, tmp, modes))


def _stats(x: np.ndarray) -> str:
    x = x[np.isfinite(x)]
    if not len(x):
        return "no frame"
    return f"median {np.median(x):.2f} px, p90 {np.percentile(x, 90):.2f} px, max {x.max():.2f} px over {len(x)} frames"


def write_dots(runs: list[dict]) -> list[str]:
    L = ["## Dot targets: cube/ and mire-2/ (no calibration: consistency only)", "",
         "ViSP's `cube/` (a cube with a ring of twelve white dots on each black face, 384×288) and `mire-2/` "
         "(a hand-held flat black plate with four small white dots around a large one, 384×288) come with no "
         "camera matrix and no pose, so there is no reference rotation and nothing here is an accuracy: the "
         "numbers are consistency checks that need no calibration. Reference: the bench's own dot tracker (the "
         "centroid of the bright blob nearest each dot's predicted position, Otsu-thresholded in a window sized by "
         "the dot), from clicks in the first frame. Checks: for cube, the RMS residual of one homography from the "
         "first frame's twelve front-face dots to each frame's (they are coplanar; 12 points, 8 parameters); for "
         "mire-2, the distance between the large dot's measured centre and where the exact homography of the four "
         "small dots puts its first-frame centre (it includes the offset between an ellipse's centre and the "
         "projected circle's centre, a fraction of a pixel at these tilts).", ""]
    for r in runs:
        lost = int(np.sum(~np.isfinite(r["dots"][..., 0])))
        what = ("front-face homography RMS" if r["name"] == "cube" else "large-dot centre against the four-dot "
                "homography")
        L += [f"### {r['name']}: {r['n_frames']} frames, {r['shape'][1]}×{r['shape'][0]}", "",
              f"- dot tracker: {r['dots'].shape[1]} dots, lost {lost} of {r['dots'].shape[0] * r['dots'].shape[1]} "
              f"dot-frames",
              f"- {what}: {_stats(r['check'])}"]
        u = r["uvs"]
        if "error" in u:
            L.append(f"- a `kind: points` target on the dots is refused by load_target: {u['error']}")
        else:
            L.append(f"- uvs's tracker on a `kind: points` target on the same dots: distance to the dot tracker "
                     f"{_stats(np.nanmedian(u['dist'], axis=1))} (per-frame median over the dots), lost "
                     f"{u['lost']} of {u['dist'].size} point-frames; in the first frame, where the clicks are the "
                     f"dot tracker's centroids, already {np.nanmedian(u['dist'][0]):.2f} px median (max "
                     f"{np.nanmax(u['dist'][0]):.2f} px): the points tracker moves each click onto an image "
                     f"corner feature, and a dot's centre is none")
            c = u["vp_conditioning"]
            L.append(f"- vanishing-point conditioning of each frame (the gate is {VP_GATE}): median {np.nanmedian(c):.4f}, "
                     f"max {np.nanmax(c):.4f}, above the gate in {int(np.sum(c > VP_GATE))} of {len(c)} frames "
                     f"(all four families lie in the face's plane, so every triple of directions is coplanar)")
        L += ["", "The points target through `uvs replay` (`desired: first`):", "",
              "| calibration | exit | frames measured with Â | statuses / message |", "|---|---|---|---|"]
        for mode, rp in r["replay"].items():
            if "error" in rp:
                L.append(f"| {mode} | {rp['rc']} | – | {rp['error']} |")
            else:
                sts = ", ".join(f"{k} {v}" for k, v in sorted(rp["statuses"].items()))
                L.append(f"| {mode} | {rp['rc']} | {rp['camera_used']} | {sts} |")
        L.append("")
    return L


# ---------------------------------------------------------------------------------------------
# cube/ with two faces in view: the clicks, the two-face frames and a self-calibrated reference

# the cube in frame 60, where the front face and the face below it are both in view, as a user
# clicks them: the front ring as CUBE_CLICKS (d<i><j>), and the lower face's ring (b<i><k>: i
# left to right as the front's columns, k from the shared edge away from it); of that face's
# ring only three rows are in view (4, 2 and 4 dots: the fourth row stays out of view)
CUBE_GIVEN_FRAME = 60
CUBE_CLICKS_60 = {"d00": (139, 95), "d10": (160, 94), "d20": (180, 93), "d30": (200, 92),
                  "d01": (143, 113), "d31": (204, 109), "d02": (146, 131), "d32": (208, 127),
                  "d03": (150, 150), "d13": (171, 148), "d23": (192, 147), "d33": (213, 145),
                  "b00": (149, 171), "b10": (170, 169), "b20": (191, 167), "b30": (211, 165),
                  "b01": (145, 179), "b31": (206, 174),
                  "b02": (142, 187), "b12": (162, 185), "b22": (181, 183), "b32": (201, 181)}
SECOND_FACE_MIN = 8        # "two faces in view": at least this many of the lower face's 10 dots


def track_both_ways(frames: list[np.ndarray], k0: int, clicks: np.ndarray) -> np.ndarray:
    """(n_frames, n, 2): the dot tracker from clicks in frame k0, forwards and backwards."""
    fwd = track_dots(frames[k0:], clicks)
    bwd = track_dots(frames[k0::-1], clicks)[::-1]
    return np.concatenate([bwd[:k0], fwd])


def two_face_frames(dots: np.ndarray, names: list[str]) -> np.ndarray:
    """(n_frames,) bool: at least SECOND_FACE_MIN of the lower face's dots found by the dot
    tracker (followed from the clicks of CUBE_GIVEN_FRAME both ways), and all twelve front ones."""
    low = [i for i, n in enumerate(names) if n.startswith("b")]
    front = [i for i, n in enumerate(names) if n.startswith("d")]
    ok = np.isfinite(dots[..., 0])
    return (ok[:, low].sum(axis=1) >= SECOND_FACE_MIN) & ok[:, front].all(axis=1)


def ring_object(names: list[str]) -> np.ndarray:
    """The front ring's dots on its plane: dot d<i><j> at (i, j, 0), one spacing the unit (only
    the shape matters for a calibration: its scale goes into the translations)."""
    return np.array([[float(n[1]), float(n[2]), 0.0] for n in names], np.float32)


CALIB_FLAGS = cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3


def front_calibration(frames: list[np.ndarray], fix_centre: bool = False) -> dict:
    """Zhang's calibration (cv2.calibrateCameraExtended) from the front ring tracked by the dot
    tracker in every frame (clicks of frame 0): zero skew, no distortion (fitting k1 moves fx by
    0.4 % and the RMS not at all), the principal point free or fixed at the image centre; then
    each frame's pose by PnP (LM) with that A. The reference rotations R_k are the ring's, so
    R_k R_dᵀ is the camera's rotation from frame d to k (the cube is rigid)."""
    names = list(CUBE_CLICKS)
    dots = track_dots(frames, np.array([CUBE_CLICKS[n] for n in names], float))
    ks = [k for k in range(len(frames)) if np.isfinite(dots[k]).all()]
    obj = ring_object(names)
    h, w = frames[0].shape
    K0 = np.array([[float(w), 0.0, w / 2.0], [0.0, float(w), h / 2.0], [0.0, 0.0, 1.0]])
    flags = CALIB_FLAGS | (cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_USE_INTRINSIC_GUESS if fix_centre else 0)
    rms, A, _, _, _, sd, _, per_view = cv2.calibrateCameraExtended(
        [obj] * len(ks), [dots[k].astype(np.float32) for k in ks], (w, h), K0.copy() if fix_centre else None,
        None, flags=flags)
    poses: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(frames)
    for k in ks:
        img = dots[k].astype(np.float64)
        _, rv, tv = cv2.solvePnP(obj.astype(np.float64), img, A, None, flags=cv2.SOLVEPNP_IPPE)
        rv, tv = cv2.solvePnPRefineLM(obj.astype(np.float64), img, A, None, rv, tv)
        poses[k] = (cv2.Rodrigues(rv)[0], tv.reshape(3))
    return {"A": A, "rms": float(rms), "sigma": sd.ravel()[:4], "n_views": len(ks), "poses": poses,
            "per_view_rms": per_view.ravel(), "fix_centre": fix_centre}
