"""Benchmark of face tracking (vision.faces) on rendered turns around a textured box.

Scene: the 0.2 m cube of sim.render_box with a different random texture on every face, 640×480,
noise σ = 1 grey level, a skewed true A; the camera turns 60° around the cube at 0.85 m
(azimuth 15° -> 75°, elevation 35°): the front face turns away until it is dropped as oblique,
the right face, too oblique to track in the first frame, turns into view and is picked up.
The target is given in the first frame (true corners, to 0.001 px). Desired image for R̄: the
first frame. The true A and poses are used only to score.

Measured: corner error of every tracked face against the render; CPU time of
FaceTracker.update per frame (process time, OpenCV on one thread, so the number does not
depend on how busy the shared machine's other core is); R̄ from the faces as boards
(vision.faces_measure: the pinhole fit, and the paper's DLT of face vanishing points).

Run:  python bench/bench_faces.py [--sequences 2] [--frames 41]
Writes bench/results/faces.md.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import cv2
import numpy as np

from uvs_cli.sim.render_box import Box, face_corners_px, faces_target_dict, noise_textures, render_box, turn_poses
from uvs_cli.vision.faces import FaceTracker
from uvs_cli.vision.faces_measure import common_faces, faces_paper, faces_pinhole
from uvs_cli.vision.faces_target import parse_faces_target

ROOT = Path(__file__).resolve().parents[1]
SIZE = (640, 480)
A_TRUE = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
FAMILIES = [("top", "rows"), ("top", "diag"), ("front", "cols"), ("front", "diag"),
            ("right", "diag"), ("right", "antidiag")]


def rot_error_deg(rbar: np.ndarray, R_true: np.ndarray) -> float:
    """Angle of the SO(3) projection of A⁻¹ R̄ A against the true rotation."""
    U, _, Vt = np.linalg.svd(np.linalg.inv(A_TRUE) @ rbar @ A_TRUE)
    R = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return float(np.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1))))


STAGES: dict[str, float] = {}


def _timed(name: str, fn):
    """fn, its process time added to STAGES[name] (for the cost breakdown)."""
    def wrapped(*a, **k):
        c0 = time.process_time()
        try:
            return fn(*a, **k)
        finally:
            STAGES[name] = STAGES.get(name, 0.0) + time.process_time() - c0
    return wrapped


def instrument() -> None:
    import uvs_cli.vision.faces as faces
    faces.FaceTracker._klt = _timed("KLT forward–backward + RANSAC", faces.FaceTracker._klt)
    faces.align = _timed("refinement against the template (inverse compositional)", faces.align)
    faces.FaceTracker._features = _timed("KLT corners detected (goodFeaturesToTrack)", faces.FaceTracker._features)
    faces.FaceTracker._look_for = _timed("faces not tracked: prediction, pick-up, re-acquisition",
                                         faces.FaceTracker._look_for)
    faces.FaceTracker._anchor = _timed("a picked-up face's metric frame (pinhole fit)", faces.FaceTracker._anchor)


def calibrated_rotation(box: Box, target, frame, faces: list[int]) -> np.ndarray:
    """R_cam_world by cv2.solvePnP with the true A (zero skew is all OpenCV's model has, so the
    pixels are first mapped through A⁻¹) on the 3-D lattice points of ``faces``."""
    obj, img = [], []
    for i in faces:
        spec = target.faces[i]
        O, U, V = box.face_world(spec.name)
        m = spec.corner_xy()
        obj.append(O + np.outer(m[:, 0] / box.side, U) + np.outer(m[:, 1] / box.side, V))
        q = np.column_stack([m, np.ones(len(m))]) @ frame.faces[i].H.T @ np.linalg.inv(A_TRUE).T
        img.append(q[:, :2] / q[:, 2:3])
    ok, rvec, _ = cv2.solvePnP(np.vstack(obj), np.vstack(img), np.eye(3), None, flags=cv2.SOLVEPNP_ITERATIVE)
    return cv2.Rodrigues(rvec)[0]


def run_sequence(seed: int, n: int) -> dict:
    box = Box(textures=noise_textures(seed=17 * seed))
    poses = turn_poses(n, 15.0, 75.0, box=box)
    t0 = time.perf_counter()
    images = [render_box(box, A_TRUE, R, t, SIZE, 1.0, np.random.default_rng(1000 * seed + k), 2)
              for k, (R, t) in enumerate(poses)]
    render_s = time.perf_counter() - t0
    doc = faces_target_dict(box, A_TRUE, *poses[0])
    doc["vanishing_families"] = [{"face": f, "axis": a} for f, a in FAMILIES]
    target = parse_faces_target("bench", doc, "")
    tracker = FaceTracker(target)
    frames, cpu = [], []
    for img in images:
        c0 = time.process_time()
        frames.append(tracker.update(img))
        cpu.append(time.process_time() - c0)
    errs: dict[str, list[float]] = {n_: [] for n_ in target.names}
    events = []
    for k, (fr, (R, t)) in enumerate(zip(frames, poses)):
        for f in fr.faces:
            if f.H is not None:
                errs[f.name].append(float(np.linalg.norm(f.corners - face_corners_px(box, f.name, A_TRUE, R, t),
                                                         axis=1).max()))
            if k and (f.state == "picked_up" or (f.state == "lost" and frames[k - 1].faces[
                    target.names.index(f.name)].state != "lost")):
                events.append(f"frame {k}: {f.name} {f.state}{' (' + f.reason + ')' if f.reason else ''}")
    n_tracked = [sum(f.H is not None for f in fr.faces) for fr in frames]
    cpu = [1e3 * c for c in cpu]
    plain = [c for k, c in enumerate(cpu) if k and n_tracked[k] == 2
             and not any(f.state == "picked_up" for f in frames[k].faces)]
    rot = {"pinhole": [], "paper": [], "calibrated": []}
    undetermined, one_face = 0, 0
    R0 = poses[0][0]
    for k in range(1, n):
        R_true = poses[k][0] @ R0.T
        if len(common_faces(frames[k], frames[0])) < 2:
            one_face += 1           # the only face seen in both is the top one: no R̄
            continue
        fit = faces_pinhole(target, frames[k], frames[0])
        if fit is not None and fit.determined and fit.converged:
            rot["pinhole"].append(rot_error_deg(fit.rbar, R_true))
        else:
            undetermined += 1
        # the reference a calibrated camera gives: PnP (true A, the cube's 3-D model) of the
        # common faces' lattices in each frame, through their tracked homographies
        common = common_faces(frames[k], frames[0])
        Rk, R0_hat = (calibrated_rotation(box, target, frames[j], common) for j in (k, 0))
        rot["calibrated"].append(rot_error_deg(A_TRUE @ Rk @ R0_hat.T @ np.linalg.inv(A_TRUE), R_true))
        rb = faces_paper(target, frames[k], frames[0])
        if rb is not None:
            rot["paper"].append(rot_error_deg(rb, R_true))
    return dict(errs=errs, events=events, cpu=cpu, plain=plain, rot=rot, undetermined=undetermined, one_face=one_face,
                render_s=render_s, n=n, n_tracked=n_tracked)


def _q(x, q):
    return float(np.percentile(x, q)) if len(x) else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sequences", type=int, default=2)
    ap.add_argument("--frames", type=int, default=41)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "faces.md"))
    args = ap.parse_args()
    cv2.setNumThreads(1)
    instrument()
    runs = [run_sequence(s, args.frames) for s in range(args.sequences)]
    n_updates = sum(r["n"] for r in runs)
    load = os.getloadavg()[0]
    lines = ["# Faces benchmark (bench/bench_faces.py)", "",
             f"{args.sequences} sequences × {args.frames} frames, 640×480, noise σ = 1 grey level, a 0.2 m cube "
             "with a different random texture on every face (sim.render_box), true A = "
             f"{A_TRUE.tolist()} (skew 2). The camera turns 60° around the cube at 0.85 m "
             "(azimuth 15° → 75°, elevation 35°); the faces target (top, front, right) is given in "
             "frame 0 at the true corners. Seeds 0..; desired image for R̄: frame 0.", "",
             "Corner error (largest of a face's four corners against the render, every frame it is tracked):", "",
             "| sequence | face | frames tracked | median px | p90 px | max px |", "|---|---|---|---|---|---|"]
    for s, r in enumerate(runs):
        for name, e in r["errs"].items():
            lines.append(f"| {s} | {name} | {len(e)}/{r['n']} | {_q(e, 50):.3f} | {_q(e, 90):.3f} | "
                         f"{max(e) if e else float('nan'):.3f} |")
    lines += ["", "Events (a face dropped, or picked up):", ""]
    for s, r in enumerate(runs):
        lines.append(f"- sequence {s}: " + "; ".join(r["events"]))
    plain = np.concatenate([r["plain"] for r in runs])
    every = np.concatenate([r["cpu"][1:] for r in runs])
    lines += ["", "CPU time of FaceTracker.update (process time, OpenCV on one thread; measured under a "
              f"load average of {load:.1f} on this shared 2-core machine, which inflates it):", "",
              "| frames | n | median ms | p90 ms | max ms |", "|---|---|---|---|---|",
              f"| two faces tracked, nothing picked up | {len(plain)} | {_q(plain, 50):.1f} | {_q(plain, 90):.1f} | "
              f"{plain.max():.1f} |",
              f"| every frame after the first | {len(every)} | {_q(every, 50):.1f} | {_q(every, 90):.1f} | "
              f"{every.max():.1f} |", "",
              "The first frame (templates, features, descriptors of every face) costs "
              f"{np.median([r['cpu'][0] for r in runs]):.1f} ms; a pick-up or a template taken again "
              "costs one such face. Frames with a face that was picked up cost more while its metric "
              "frame is settled (a pose fit each frame, vision.faces_structure).", "",
              "Where the time goes (mean per frame over every frame, nested stages counted in their own "
              "line and in the one that calls them):", "",
              "| stage | ms/frame |", "|---|---|"]
    total = sum(sum(r["cpu"]) for r in runs) / n_updates
    for name, secs in STAGES.items():
        lines.append(f"| {name} | {1e3 * secs / n_updates:.2f} |")
    lines += [f"| total FaceTracker.update | {total:.2f} |", "",
              "R̄ from the faces tracked in both frames (frames 1.. against frame 0): angle of the "
              "SO(3)-projected A⁻¹R̄A against the true rotation (true A used only to score):", "",
              "| estimator | median ° | p90 ° | max ° | frames |", "|---|---|---|---|---|"]
    for est, label in (("calibrated", "calibrated PnP reference (true A and 3-D model, same tracked faces)"),
                       ("pinhole", "pinhole (faces as boards: one A, poses, motion)"),
                       ("paper", "paper (face vanishing points H·(d,0) → DLT (11)–(16))")):
        v = np.concatenate([r["rot"][est] for r in runs])
        lines.append(f"| {label} | {_q(v, 50):.3f} | {_q(v, 90):.3f} | {v.max() if len(v) else float('nan'):.3f} | "
                     f"{len(v)}/{sum(r['n'] - 1 for r in runs)} |")
    und, one = sum(r["undetermined"] for r in runs), sum(r["one_face"] for r in runs)
    lines += ["", f"Frames with one face in common with frame 0 (the front face dropped, the right one not "
              f"seen in frame 0), so no R̄ from either: {one}. Pinhole frames left out besides (the two "
              f"views do not determine A, or the fit did not converge): {und}.", "",
              f"Rendering took {np.mean([r['render_s'] / r['n'] for r in runs]) * 1e3:.0f} ms a frame (wall)."]
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
