"""Benchmark of a kind: points target (issue #8): tracking error and R̄ accuracy on rendered logs
of the textured cube (sim.render_box: a different checker on each face), points given once in
the first frame with a 'click' error of up to 1 px, tracked through 200 frames of smooth motion.

Scene: 800×600 images, noise σ = 2 grey levels, the true A of bench_vision.py (skew 3), a 0.2 m
cube 0.6–0.9 m away; each sequence orbits the cube by 25–35° about the vertical while rising and
closing in (ease-in-out, 30 Hz). Desired image: the first frame. The true A is used only to
score: rotation error = angle of A⁻¹ R̄ A (projected onto SO(3)) against the true R, as in
bench/results/vision.md for the ChArUco rig.

Run:  python bench/bench_points.py [--sequences 2] [--frames 200] [--seed 0]
Writes bench/results/points.md.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from uvs_cli.sim.render_box import Box, orbit_poses, point_depths, project_points, reference_target_dict, render_box
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.target import load_target
from uvs_cli.vision.track import Tracker

ROOT = Path(__file__).resolve().parents[1]
SIZE = (800, 600)
A_TRUE = np.array([[900.0, 3.0, 410.0], [0.0, 880.0, 290.0], [0.0, 0.0, 1.0]])
SIGMA = 2.0
BOX = Box()
ESTIMATORS = (("paper", "paper: family vanishing points → DLT (11)–(16)"),
              ("best", "best (default) = plane_parallax: R̄ ∝ G + e′wᵀ, w from the vanishing points"))


def rot_error_deg(rbar: np.ndarray, R_true: np.ndarray) -> float:
    U, _, Vt = np.linalg.svd(np.linalg.inv(A_TRUE) @ rbar @ A_TRUE)
    R = U @ Vt
    return float(np.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1))))


def sequence(rng: np.random.Generator, n: int):
    az = rng.uniform(-0.25, 0.25)
    d = rng.uniform(0.8, 0.9)
    start = np.array([np.cos(0.6 + az), np.sin(0.6 + az), 0.8]) * d / np.sqrt(1.64)
    return orbit_poses(n, start=tuple(start), sweep_deg=rng.uniform(25, 35), rise=rng.uniform(0.05, 0.12),
                       approach=rng.uniform(0.15, 0.25))


def run(sequences: int, frames: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    track_err, lost, rot = [], 0, {k: [] for k, _ in ESTIMATORS}
    alpha_err = {k: [] for k, _ in ESTIMATORS}
    t_track, t_meas, t_render, true_angle = [], {k: [] for k, _ in ESTIMATORS}, [], []
    status = {k: {} for k, _ in ESTIMATORS}
    with tempfile.TemporaryDirectory() as tmp:
        for s in range(sequences):
            poses = sequence(rng, frames)
            doc = reference_target_dict(BOX, A_TRUE, *poses[0], click_error_px=1.0, rng=rng)
            path = Path(tmp) / f"box{s}.yaml"
            path.write_text(yaml.safe_dump(doc, sort_keys=False))
            target = load_target(path)
            names = list(target.names)
            o = list(target.o_points)
            tracker, des = Tracker(target), None
            R0 = poses[0][0]
            z_des = point_depths(BOX, names, *poses[0])[o]
            for k, (R, t) in enumerate(poses):
                t0 = time.perf_counter()
                img = render_box(BOX, A_TRUE, R, t, SIZE, SIGMA, rng)
                t1 = time.perf_counter()
                c = tracker.update(img, None)
                t2 = time.perf_counter()
                t_render.append(t1 - t0)
                t_track.append(t2 - t1)
                des = c if des is None else des
                pos = c.positions(target.n_points)
                e = np.linalg.norm(pos - project_points(BOX, names, A_TRUE, R, t), axis=1)
                lost += int(np.sum(~np.isfinite(e)))
                track_err.append(e[np.isfinite(e)])
                if k == 0:
                    continue
                R_true = R @ R0.T
                true_angle.append(rot_error_deg(np.eye(3), R_true))
                z = point_depths(BOX, names, R, t)[o]
                for est, _ in ESTIMATORS:
                    t3 = time.perf_counter()
                    vr = measure(target, c, des, est)
                    t_meas[est].append(time.perf_counter() - t3)
                    status[est][vr.status] = status[est].get(vr.status, 0) + 1
                    if vr.ok:
                        rot[est].append(rot_error_deg(vr.rbar, R_true))
                        alpha_err[est].extend(np.abs(vr.alpha / (z_des / z) - 1))
    return dict(track_err=np.concatenate(track_err), lost=lost, rot=rot, alpha=alpha_err,
                t_track=t_track, t_meas=t_meas, t_render=t_render, status=status,
                true_angle=true_angle, n_points=target.n_points)


def write(res: dict, sequences: int, frames: int, seed: int) -> str:
    e = res["track_err"]
    n_meas = sequences * (frames - 1)
    ang = np.array(res["true_angle"])
    lines = [
        "# Points-target benchmark (bench/bench_points.py)",
        "",
        f"{sequences} sequences × {frames} frames, {SIZE[0]}×{SIZE[1]}, noise σ = {SIGMA} grey levels, a 0.2 m cube "
        f"with a different checker on each face (sim.render_box), {res['n_points']} named corners on three faces "
        f"given once in frame 0 with a click error of up to 1 px; smooth orbit of 25–35° at 0.6–0.9 m, "
        f"true A = {A_TRUE.tolist()} (skew 3). Seed {seed}. Desired image: frame 0; the true rotation "
        f"to it grows from 0 to {ang.max():.1f}° (median {np.median(ang):.1f}°).",
        "",
        "Tracking error (every point of every frame, against the render's ground truth):",
        "",
        "| median px | p90 px | p99 px | max px | points lost |",
        "|---|---|---|---|---|",
        f"| {np.median(e):.3f} | {np.percentile(e, 90):.3f} | {np.percentile(e, 99):.3f} | {e.max():.3f} | {res['lost']} |",
        "",
        "Rotation error: angle of SO(3)-projected A⁻¹R̄A against the true R (true A used only to score), "
        "frames 1.. of every sequence against frame 0:",
        "",
        "| estimator | median ° | p90 ° | frames ok |",
        "|---|---|---|---|",
    ]
    for est, label in ESTIMATORS:
        r = np.array(res["rot"][est])
        lines.append(f"| {label} | {np.median(r):.3f} | {np.percentile(r, 90):.3f} | {len(r)}/{n_meas} |")
    lines += ["", "Depth ratio α = z*/z_i of O_1..O_4 (relative error, all ok frames):", "",
              "| estimator | median | p90 |", "|---|---|---|"]
    for est, _ in ESTIMATORS:
        a = np.array(res["alpha"][est])
        lines.append(f"| {est} | {100 * np.median(a):.3f} % | {100 * np.percentile(a, 90):.3f} % |")
    lines += [
        "",
        "Cost per 800×600 frame (median, this machine, shared):",
        "",
        f"- tracking (LK forward + backward, checks, cornerSubPix) of {res['n_points']} points: "
        f"{1e3 * np.median(res['t_track']):.2f} ms",
    ]
    for est, _ in ESTIMATORS:
        lines.append(f"- measure({est}): {1e3 * np.median(res['t_meas'][est]):.2f} ms")
    lines += [
        f"- rendering (not part of uvs): {1e3 * np.median(res['t_render']):.1f} ms",
        "",
        "Notes:",
        "- ChArUco for comparison (bench/results/vision.md, 2 boards, 800×600, σ = 2): paper 0.105° median, "
        "best 0.019°. A points target has far fewer, shorter lines (two points per line, 0.2 m), so its "
        "vanishing points are much noisier; plane_parallax leans on them for only 3 of R̄'s 8 numbers.",
        "- Statuses: " + "; ".join(f"{est}: " + ", ".join(f"{k} {v}" for k, v in sorted(res['status'][est].items()))
                                  for est, _ in ESTIMATORS),
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=2)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "points.md")
    a = ap.parse_args()
    res = run(a.sequences, a.frames, a.seed)
    text = write(res, a.sequences, a.frames, a.seed)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
