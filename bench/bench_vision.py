"""Accuracy benchmark of the R̄ estimators and of α, plus detection + tracking cost.

Scene (issue #4): the reference two-face ChArUco rig (two 0.18 m boards), 800×600 images with
additive noise σ = 2 grey levels, a skewed true A, camera 0.6–0.8 m from the rig, each sequence
starting 10–25° and 0.1–0.2 m from the desired pose and moving towards it (30 Hz). The true A is
used only to score: error = angle of A⁻¹ R̄ A (projected onto SO(3)) against the true R.

This is one scene designed with the estimators: its accuracy figures are not representative.
bench/bench_scenes.py measures accuracy on random scene families against calibrated PnP.

Run:  python bench/bench_vision.py [--sequences 4] [--frames 30] [--seed 0]
Writes bench/results/vision.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from uvs_cli.geometry.se3 import exp_so3
from uvs_cli.sim.render import (corner_depths, look_at, project_corners, reference_placements,
                                render_rig, rig_points_world)
from uvs_cli.vision.detect import detect_corners
from uvs_cli.vision.estimators import ESTIMATORS, FILTERED, measure, resolve_estimator
from uvs_cli.vision.rbar_filter import filter_for
from uvs_cli.vision.target import load_target
from uvs_cli.vision.frontend import Counts, TrackingFrontend, starts_segment
from uvs_cli.vision.track import Tracker

ROOT = Path(__file__).resolve().parents[1]
TARGET = ROOT / "fixtures" / "targets" / "two_face_charuco.yaml"
SIZE = (800, 600)
A_TRUE = np.array([[900.0, 3.0, 410.0], [0.0, 880.0, 290.0], [0.0, 0.0, 1.0]])
A_OFF = np.array([[900.0 * 1.02, 3.0, 420.0], [0.0, 880.0 * 1.02, 300.0], [0.0, 0.0, 1.0]])
SIGMA = 2.0
RIG_CENTRE = np.array([0.08, 0.0, 0.08])


def rot_angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def project_so3(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    return R if np.linalg.det(R) > 0 else U @ np.diag([1, 1, -1]) @ Vt


def log_so3(R: np.ndarray) -> np.ndarray:
    th = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    if th < 1e-12:
        return np.zeros(3)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * th / (2 * np.sin(th))


def all_visible(target, rig, R, t, margin=20) -> bool:
    for uv in project_corners(target, rig, A_TRUE, R, t):
        if not np.all(np.isfinite(uv)):
            return False
        if uv[:, 0].min() < margin or uv[:, 1].min() < margin:
            return False
        if uv[:, 0].max() > SIZE[0] - margin or uv[:, 1].max() > SIZE[1] - margin:
            return False
    return True


def desired_pose(rng):
    d = np.array([1.0, 0.1, 0.85]) + rng.normal(0, 0.08, 3)
    eye = RIG_CENTRE + rng.uniform(0.62, 0.72) * d / np.linalg.norm(d)
    return eye, look_at(eye, RIG_CENTRE)


def start_pose(target, rig, R_des, eye_des, rng):
    """Camera 10–25° and 0.1–0.2 m from the desired one, 0.6–0.8 m from the rig, rig in view."""
    for _ in range(10000):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        ang = np.radians(rng.uniform(10, 25))
        R_rel = exp_so3(axis * ang)                  # R = R_cur_des
        off = rng.normal(size=3)
        eye = eye_des + rng.uniform(0.1, 0.2) * off / np.linalg.norm(off)
        if not 0.6 <= np.linalg.norm(eye - RIG_CENTRE) <= 0.8:
            continue
        R_cw = R_rel @ R_des
        t_cw = -R_cw @ eye
        if all_visible(target, rig, R_cw, t_cw):
            return eye, R_cw
    raise RuntimeError("no start pose found")


def pnp_rotation(target, rig, frame, A) -> np.ndarray | None:
    obj, img = [], []
    for i, b in enumerate(frame.boards):
        if len(b):
            obj.append(rig_points_world(target, rig, i, b.ids))
            img.append(b.xy)
    if not obj or sum(len(o) for o in obj) < 6:
        return None
    obj, img = np.vstack(obj), np.vstack(img)
    ok, rvec, tvec = cv2.solvePnP(obj, img, A, None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, A, None, rvec, tvec)
    return cv2.Rodrigues(rvec)[0]


def run(n_seq: int, n_frames: int, seed: int) -> dict:
    target = load_target(TARGET)
    rig = reference_placements()
    rng = np.random.default_rng(seed)
    # *_tv: corners by track-then-verify (vision.frontend, as the replay: segments as vision.frontend.starts_segment)
    names = list(ESTIMATORS) + ["rigid_filtered", "paper_filtered", "pnp_true_A", "pnp_A_off",
                                "best_tv", "paper_tv"]
    errs: dict[str, list[float]] = {n: [] for n in names}
    alpha_err: dict[str, list[float]] = {"best": [], "paper": [], "combined": [], "refined": [],
                                         "rigid_filtered": [], "best_tv": [], "paper_tv": []}
    corner_err: dict[str, list[float]] = {"detected + fill-in": [], "track-then-verify": []}
    tv_counts = Counts()
    fe = None
    status: dict[str, dict[str, int]] = {n: {} for n in names}
    t_det, t_trk, t_meas = [], [], []
    ids = list(target.coplanar.corner_ids)
    for s in range(n_seq):
        eye_d, (R_d, t_d) = desired_pose(rng)
        eye_s, R_s = start_pose(target, rig, R_d, eye_d, rng)
        des = detect_corners(target, render_rig(target, rig, A_TRUE, R_d, t_d, SIZE, SIGMA, rng))
        R_des_pnp_true = pnp_rotation(target, rig, des, A_TRUE)
        R_des_pnp_off = pnp_rotation(target, rig, des, A_OFF)
        z_des = corner_depths(target, rig, target.coplanar.board_index, R_d, t_d)[ids]
        w_total = log_so3(R_s @ R_d.T)
        tracker = Tracker(target)
        filters = {n: filter_for(n) for n in ("rigid_filtered", "paper_filtered")}
        if fe is not None:
            tv_counts.add(fe.counts)
        fe = None
        for k in range(n_frames):
            if starts_segment(k):
                if fe is not None:
                    tv_counts.add(fe.counts)
                fe = TrackingFrontend(target)
            t = k / 30.0
            sk = 1.0 - np.exp(-k / 12.0)           # exponential approach, like the servo loop
            R_rel = exp_so3((1 - sk) * w_total)    # R_cur_des
            eye = eye_s + sk * (eye_d - eye_s)
            R_c = R_rel @ R_d
            t_c = -R_c @ eye
            img = render_rig(target, rig, A_TRUE, R_c, t_c, SIZE, SIGMA, rng)
            t0 = time.perf_counter()
            det = detect_corners(target, img)
            t1 = time.perf_counter()
            cur = tracker.update(img, det)
            t2 = time.perf_counter()
            cur_tv = fe.update(img)
            gt = project_corners(target, rig, A_TRUE, R_c, t_c)
            for key, fc in (("detected + fill-in", cur), ("track-then-verify", cur_tv)):
                for b, g in zip(fc.boards, gt):
                    corner_err[key].extend(np.linalg.norm(b.xy - g[b.ids], axis=1))
            R_true = R_c @ R_d.T
            alpha_true = z_des / corner_depths(target, rig, target.coplanar.board_index, R_c, t_c)[ids]
            Ainv = np.linalg.inv(A_TRUE)
            results = {}
            for est in ESTIMATORS:
                ta = time.perf_counter()
                results[est] = measure(target, cur, des, est)
                if est == "best":
                    t_meas.append(time.perf_counter() - ta)
            for n, f in filters.items():
                results[n] = f.update(results[FILTERED[n]], t)
            results["best_tv"] = measure(target, cur_tv, des, "best")
            results["paper_tv"] = measure(target, cur_tv, des, "paper")
            for name, res in results.items():
                status[name][res.status] = status[name].get(res.status, 0) + 1
                if res.status == "ok":
                    errs[name].append(rot_angle_deg(project_so3(Ainv @ res.rbar @ A_TRUE) @ R_true.T))
                    if name in alpha_err:
                        alpha_err[name].extend(np.abs(res.alpha / alpha_true - 1))
            for name, A_used, R_des_pnp in (("pnp_true_A", A_TRUE, R_des_pnp_true),
                                            ("pnp_A_off", A_OFF, R_des_pnp_off)):
                R_cur_pnp = pnp_rotation(target, rig, cur, A_used)
                ok = R_cur_pnp is not None and R_des_pnp is not None
                status[name]["ok" if ok else "fail"] = status[name].get("ok" if ok else "fail", 0) + 1
                if ok:
                    errs[name].append(rot_angle_deg(R_cur_pnp @ R_des_pnp.T @ R_true.T))
            t_det.append(t1 - t0)
            t_trk.append(t2 - t1)
    tv_counts.add(fe.counts)
    return dict(errs=errs, alpha=alpha_err, status=status, t_det=t_det, t_trk=t_trk,
                t_meas=t_meas, frames=n_seq * n_frames, corner_err=corner_err, tv_counts=tv_counts)


def run_tracking(n_frames: int, seed: int) -> dict:
    """One converging sequence whose middle third is motion-blurred (9 px) and has a grey patch
    over part of board A: detection alone vs detection + tracking, and their cost."""
    target = load_target(TARGET)
    rig = reference_placements()
    rng = np.random.default_rng(seed + 1000)
    eye_d, (R_d, t_d) = desired_pose(rng)
    eye_s, R_s = start_pose(target, rig, R_d, eye_d, rng)
    des = detect_corners(target, render_rig(target, rig, A_TRUE, R_d, t_d, SIZE, SIGMA, rng))
    w_total = log_so3(R_s @ R_d.T)
    tracker = Tracker(target)
    blur = np.zeros((9, 9), np.float32)
    blur[4, :] = 1 / 9
    Ainv = np.linalg.inv(A_TRUE)
    out = {"det_only": [], "tracked": [], "t_det": [], "t_trk": [], "n_carried": [], "hard": 0}
    for k in range(n_frames):
        sk = 1.0 - np.exp(-k / 12.0)
        R_c = exp_so3((1 - sk) * w_total) @ R_d
        t_c = -R_c @ (eye_s + sk * (eye_d - eye_s))
        img = render_rig(target, rig, A_TRUE, R_c, t_c, SIZE, SIGMA, rng)
        if n_frames // 3 <= k < 2 * n_frames // 3:
            out["hard"] += 1
            img = cv2.filter2D(img, -1, blur)
            u, v = project_corners(target, rig, A_TRUE, R_c, t_c)[0][7].astype(int)
            cv2.rectangle(img, (u - 30, v - 30), (u + 30, v + 30), 128, -1)
        t0 = time.perf_counter()
        det = detect_corners(target, img)
        t1 = time.perf_counter()
        cur = tracker.update(img, det)
        t2 = time.perf_counter()
        out["t_det"].append(t1 - t0)
        out["t_trk"].append(t2 - t1)
        out["n_carried"].append(int(sum(b.tracked.sum() for b in cur.boards)))
        R_true = R_c @ R_d.T
        for name, fc in (("det_only", det), ("tracked", cur)):
            res = measure(target, fc, des, "best")
            e = rot_angle_deg(project_so3(Ainv @ res.rbar @ A_TRUE) @ R_true.T) if res.ok else None
            out[name].append(e)
    return out


LABELS = {
    "paper": "(a) paper: family vanishing points → DLT (11)–(16)",
    "best": f"(b) best (default) = {resolve_estimator('best')}",
    "pinhole": "pinhole: one camera matrix for both images, each board's pose, the motion",
    "refined": "refined: ML over all corners of both images, R̄ similar to a rotation",
    "rigid": "rigid: refined + the boards move as one rigid body",
    "rigid_filtered": "rigid + causal RbarFilter (α-β)",
    "naive": "(c) naive: OLS lines per row/col → DLT",
    "pnp_true_A": "(d) cv2.solvePnP, true A, rig 3-D model",
    "pnp_A_off": "(e) cv2.solvePnP, A off (+2 % f, +10 px cx, cy)",
    "homography": "homography VPs → DLT",
    "combined": "combined: both homographies with relative scale",
    "paper_filtered": "paper + causal RbarFilter (α-β)",
    "best_tv": "(b) best, corners by track-then-verify (replay default)",
    "paper_tv": "(a) paper, corners by track-then-verify",
}


def report(r: dict, args) -> str:
    lines = [
        "# Vision benchmark (bench/bench_vision.py)", "",
        f"{r['frames']} frames ({args.sequences} sequences × {args.frames}), {SIZE[0]}×{SIZE[1]}, "
        f"noise σ = {SIGMA} grey levels, two 0.18 m ChArUco boards (SPEC §5 rig), camera "
        "0.6–0.8 m away, each sequence starting 10–25° and 0.1–0.2 m from the desired pose and "
        f"converging to it; true A = {A_TRUE.tolist()} (skew 3). Seed {args.seed}.", "",
        "Rotation error: angle of SO(3)-projected A⁻¹R̄A against the true R (true A used only to score).", "",
        "| estimator | median ° | p90 ° | frames ok |", "|---|---|---|---|",
    ]
    order = ["paper", "best", "naive", "pnp_true_A", "pnp_A_off", "homography", "combined",
             "refined", "rigid", "pinhole", "rigid_filtered", "paper_filtered", "best_tv", "paper_tv"]
    for n in order:
        e = np.array(r["errs"][n])
        ok = r["status"][n].get("ok", 0)
        med = f"{np.median(e):.3f}" if len(e) else "–"
        p90 = f"{np.percentile(e, 90):.3f}" if len(e) else "–"
        lines.append(f"| {LABELS[n]} | {med} | {p90} | {ok}/{r['frames']} |")
    lines += ["", "Depth ratio α = z*/z_i of O_1..O_4 (all four points, every ok frame):", "",
              "| R̄ used | median relative error | p90 |", "|---|---|---|"]
    for n, a in r["alpha"].items():
        a = np.array(a)
        lines.append(f"| {n} | {100 * np.median(a):.3f} % | {100 * np.percentile(a, 90):.3f} % |")
    c = r["tv_counts"]
    lines += ["", "Corners against the rendered ground truth, both ways of getting them on the same "
              f"frames (track-then-verify: {c.detected} segment starts detected, {c.tracked} frames "
              f"tracked, {c.redetected} detected again after a failed check):", "",
              "| corners | RMS px | median px | p99 px |", "|---|---|---|---|"]
    for name, e in r["corner_err"].items():
        e = np.array(e)
        lines.append(f"| {name} | {np.sqrt(np.mean(e ** 2)):.3f} | {np.median(e):.3f} | "
                     f"{np.percentile(e, 99):.3f} |")
    lines += ["", "Cost per 800×600 frame (median, this machine, shared):", "",
              f"- detection (markers once per dictionary + ChArUco per board): {1e3 * np.median(r['t_det']):.1f} ms",
              f"- tracking (LK + homography check): {1e3 * np.median(r['t_trk']):.2f} ms",
              f"- detection + tracking: {1e3 * np.median(np.add(r['t_det'], r['t_trk'])):.1f} ms",
              f"- measure(best): {1e3 * np.median(r['t_meas']):.2f} ms", ""]
    tr = r.get("tracking")
    if tr:
        n = len(tr["t_det"])
        lines += [f"Tracking ({n} frames, {tr['hard']} of them motion-blurred by 9 px with a grey patch "
                  "hiding part of board A):", "",
                  "| corners from | frames ok | median ° (ok frames) |", "|---|---|---|"]
        for name in ("det_only", "tracked"):
            e = [x for x in tr[name] if x is not None]
            lines.append(f"| {'detection only' if name == 'det_only' else 'detection + tracking'} | "
                         f"{len(e)}/{n} | {np.median(e):.3f} |")
        lines += ["", f"- detection {1e3 * np.median(tr['t_det']):.1f} ms, tracking "
                  f"{1e3 * np.median(tr['t_trk']):.2f} ms (median), tracking on frames that carry "
                  f"corners {1e3 * np.median([t for t, c in zip(tr['t_trk'], tr['n_carried']) if c] or [0]):.2f} ms; "
                  f"up to {max(tr['n_carried'])} corners carried", ""]
    lines += [
        "Notes:",
        "- (c) and (a) differ only in how lines and their common point are fitted (OLS y = mx + c "
        "and an inhomogeneous intersection vs conditioned total least squares and the smallest "
        "singular vector); both then use the DLT (11)–(16).",
        "- (d)/(e) estimate each image's pose against the rig's 3-D model (all corners of both "
        "boards, SQPnP then LM) and compose R = R_cur R_des^T; they need A and the rig geometry, "
        "which the servo does not have.",
        "- The α-β filter (RbarFilter, causal) is not used by `best`: on this converging motion "
        "its lag costs about what its smoothing gains.",
        "- Renders are 4× supersampled; the detector's own error on clean renders is ~0.04 px "
        "(median), so even noise-free frames are not exact.", ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sequences", type=int, default=4)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "vision.md")
    args = ap.parse_args()
    r = run(args.sequences, args.frames, args.seed)
    r["tracking"] = run_tracking(args.frames, args.seed)
    text = report(r, args)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
