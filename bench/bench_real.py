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

After that, the targets a user writes for each sequence's planes (bench/real_faces.py,
bench/real_dots_kind.py): ``kind: faces`` on castel (the tower's walls and roof, with and without
the terrace) and rbt/sequence (the tag block and the cube's faces), ``kind: dots`` on cube/ (two
faces, clicked in frame 60; scored against a self-calibration of its front face from the same
images) and mire-2/, through ``uvs replay`` with ``--calibration causal`` and ``per-frame``; each
aim's verdict is printed, and the exit code is 1 when one is missed.

Run:  python bench/bench_real.py [--visp-images PATH] [--sequences castel,rbt,cube,mire-2] [--keep-before]
Writes bench/results/real.md (--keep-before: the faces and dots targets only, the points
targets' sections of the file kept).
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
import real_faces  # noqa: E402
import real_replay  # noqa: E402
from real_reference import build_reference, read_cao, read_pos, read_visp_camera, tag_reference  # noqa: E402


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


AFTER = "## After: faces and dots targets"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--visp-images", type=Path, default=os.environ.get("VISP_INPUT_IMAGE_PATH"),
                    help="the visp-images folder (default: $VISP_INPUT_IMAGE_PATH)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "real.md")
    ap.add_argument("--sequences", type=lambda v: v.split(","), default=["castel", "rbt", "cube", "mire-2"],
                    help="comma-separated subset of castel,rbt,cube,mire-2 (default: all)")
    ap.add_argument("--keep-before", action="store_true",
                    help="run the faces and dots targets only, keeping the points targets' sections of --out")
    a = ap.parse_args()
    if a.visp_images is None:
        raise SystemExit("give --visp-images PATH or set VISP_INPUT_IMAGE_PATH")
    root = Path(a.visp_images)
    if a.keep_before:
        old = a.out.read_text() if a.out.exists() else ""
        before = old.split("\n" + AFTER)[0].rstrip("\n") + "\n\n"
        runs = []
    else:
        runs = [f(root) for name, f in (("castel", castel), ("rbt", rbt)) if name in a.sequences]
        dots = []
        with tempfile.TemporaryDirectory() as tmp:
            for name, f, modes in (("cube", real_dots.cube, ("per-frame", "causal")),
                                   ("mire-2", real_dots.mire, ("causal",))):
                if name in a.sequences:
                    (Path(tmp) / name).mkdir()
                    dots.append(f(root, Path(tmp) / name, modes))
        before = write(runs) + "\n".join(real_dots.write_dots(dots)) + "\n\n"
    faces, dots_after = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for name, f in (("castel", real_faces.castel_run), ("rbt", real_faces.rbt_run)):
            if name in a.sequences:
                (Path(tmp) / name).mkdir()
                faces.append(f(root, Path(tmp) / name))
        for name, f in (("cube", real_faces.real_dots_kind.cube), ("mire-2", real_faces.real_dots_kind.mire)):
            if name in a.sequences:
                (Path(tmp) / (name + "_dots")).mkdir()
                dots_after.append(f(root, Path(tmp) / (name + "_dots")))
    after, ok = real_faces.after_section(AFTER, faces, dots_after, {r["name"]: r["replay"] for r in runs}, before)
    text = before + "\n".join(after) + "\n"
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print("\n".join(after))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
