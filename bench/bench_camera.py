#!/usr/bin/env python3
"""Near the goal: R̄ measured with the log's own causal camera estimate, against calibrated PnP.

    python bench/bench_camera.py [--scenes 2] [--vision-seqs 1] [--seed 0] [--families near,dicts]

Each scene is a short log, not a pair: bench_scenes' random ChArUco scenes (its families: rig,
target, A with or without skew, blur, noise, JPEG; the desired pose and a start 3–30° away)
with the camera approaching the desired pose, the angle left falling as exp(−k/3) over
N_FRAMES frames, then REST frames at the goal; and bench_vision's scene (the reference rig,
800×600, A with skew, an exponential approach from 10–25°, VISION_FRAMES frames). Every frame
is rendered, degraded as its family says, and detected (a scene whose desired image shows
some board with fewer than MIN_DESIRED_CORNERS corners is drawn again). Per frame, scored against the truth
(the true A and poses score only):

- ``camera`` — vision.camera: the causal estimate (CameraEstimate fed the desired image, then
  the frames so far) and measure_with_camera with it; where it is not yet determined, the frame
  is measured by ``best`` (the fallback) and counted so;
- ``best`` — today's default, the per-frame estimator;
- ``pnp`` — calibrated PnP with the TRUE A on the same corners (bench_scenes.pnp).

Reported: median rotation error on the frames whose true rotation to the desired pose is under
1°, and over all frames, per family; the ratio to PnP; the share of frames measured with Â;
the error of Â at the last frame. Writes bench/results/camera.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_vision as bv  # noqa: E402
from bench_scenes import FAMILIES, _interp_pose, charuco_scene, degrade, pnp, rbar_error_deg  # noqa: E402
from bench_vision import rot_angle_deg  # noqa: E402
from uvs_cli.geometry.se3 import exp_so3  # noqa: E402
from uvs_cli.sim.render import reference_placements, render_rig, rig_points_world  # noqa: E402
from uvs_cli.vision.camera import CameraEstimate, camera_view, measure_with_camera  # noqa: E402
from uvs_cli.vision.detect import detect_corners  # noqa: E402
from uvs_cli.vision.estimators import measure  # noqa: E402
from uvs_cli.vision.target import load_target  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "camera.md"
N_FRAMES, TAU, REST = 14, 3.0, 2
VISION_FRAMES = 60
NEAR_DEG = 1.0
MIN_DESIRED_CORNERS = 8   # every board this well seen in the desired image


def _pnp_R(target, place, fc, A):
    obj = [rig_points_world(target, place, i, b.ids) for i, b in enumerate(fc.boards) if len(b)]
    img = [b.xy for b in fc.boards if len(b)]
    return pnp(np.vstack(obj), np.vstack(img), A) if obj else None


def _score_log(target, place, A, des, frames) -> dict:
    """frames: [(corners, R_true)]; the three contenders' errors per frame (None: invalid)."""
    est = CameraEstimate()
    est.add(camera_view(target, des))
    R_des_pnp = _pnp_R(target, place, des, A)
    rows = []
    t_cam = 0.0
    for cur, R_true in frames:
        t0 = time.perf_counter()
        est.add(camera_view(target, cur))
        r = measure_with_camera(target, cur, des, est)
        t_cam += time.perf_counter() - t0
        b = measure(target, cur, des, "best")
        Rp = _pnp_R(target, place, cur, A)
        rows.append({
            "true": rot_angle_deg(R_true),
            "camera": rbar_error_deg(r.rbar, A, R_true) if r.ok else None,
            "used": bool(r.quality.get("camera_used", 0.0)),
            "best": rbar_error_deg(b.rbar, A, R_true) if b.ok else None,
            "pnp": rot_angle_deg((Rp @ R_des_pnp.T).T @ R_true) if Rp is not None and R_des_pnp is not None else None,
        })
    cam = est.current
    a_err = None
    if cam is not None:
        a_err = {"fx %": 100 * (cam.A[0, 0] / A[0, 0] - 1), "fy %": 100 * (cam.A[1, 1] / A[1, 1] - 1),
                 "skew px": cam.A[0, 1] - A[0, 1], "cx px": cam.A[0, 2] - A[0, 2], "cy px": cam.A[1, 2] - A[1, 2]}
    return {"rows": rows, "A_err": a_err, "refits": list(est.refits), "t_cam": t_cam}


def charuco_log(fam, rng, tmp: Path, idx: int) -> dict:
    for _ in range(20):
        target, place, A, P_d, P_c = charuco_scene(fam, rng, tmp, idx)
        s = [float(np.exp(-k / TAU)) for k in range(N_FRAMES)] + [0.0] * REST
        poses = [_interp_pose(P_d, P_c, sk) for sk in s]
        try:
            des = detect_corners(target, degrade(render_rig(target, place, A, *P_d, fam.size), fam, rng))
            if min(len(b) for b in des.boards) < MIN_DESIRED_CORNERS:
                continue     # a board the desired image hardly shows: no log to servo on; draw again
            frames = [(detect_corners(target, degrade(render_rig(target, place, A, R, t, fam.size), fam, rng)),
                       R @ P_d[0].T) for R, t in poses]
            break
        except cv2.error:
            continue     # CharucoBoard.generateImage rejects some texture sizes; draw again
    return _score_log(target, place, A, des, frames)


def vision_log(rng) -> dict:
    target = load_target(bv.TARGET)
    rig = reference_placements()
    eye_d, (R_d, t_d) = bv.desired_pose(rng)
    eye_s, R_s = bv.start_pose(target, rig, R_d, eye_d, rng)
    des = detect_corners(target, render_rig(target, rig, bv.A_TRUE, R_d, t_d, bv.SIZE, bv.SIGMA, rng))
    w_total = bv.log_so3(R_s @ R_d.T)
    frames = []
    for k in range(VISION_FRAMES):
        sk = 1.0 - np.exp(-k / 12.0)
        R_c = exp_so3((1 - sk) * w_total) @ R_d
        t_c = -R_c @ (eye_s + sk * (eye_d - eye_s))
        img = render_rig(target, rig, bv.A_TRUE, R_c, t_c, bv.SIZE, bv.SIGMA, rng)
        frames.append((detect_corners(target, img), R_c @ R_d.T))
    return _score_log(target, rig, bv.A_TRUE, des, frames)


def summarise(logs: list[dict]) -> dict:
    rows = [r for lg in logs for r in lg["rows"]]
    out = {}
    for where, sel in (("near", lambda r: r["true"] < NEAR_DEG), ("all", lambda r: True)):
        part = [r for r in rows if sel(r)]
        # like for like: the medians are over the frames every contender measured
        common = [r for r in part if all(r[k] is not None for k in ("camera", "best", "pnp"))]
        out[where] = {"frames": len(part), "used": sum(r["used"] for r in common), "common": len(common)}
        for k in ("camera", "best", "pnp"):
            out[where][k] = float(np.median([r[k] for r in common])) if common else float("nan")
            out[where][k + "_n"] = sum(r[k] is not None for r in part)
    out["A_err"] = [lg["A_err"] for lg in logs if lg["A_err"] is not None]
    out["refits"] = [lg["refits"] for lg in logs]
    out["t_cam"] = sum(lg["t_cam"] for lg in logs) / max(1, len(rows))
    return out


def write(res: dict, args) -> str:
    lines = ["# R̄ with the log's own camera estimate, near the goal (bench/bench_camera.py)", "",
             f"Scenes: {args.scenes} per bench_scenes ChArUco family ({N_FRAMES} approach frames, the "
             f"angle left falling as exp(−k/{TAU:g}), then {REST} at the goal) and {args.vision_seqs} "
             f"bench_vision sequence(s) of {VISION_FRAMES} frames; seed {args.seed}. A short run (shared "
             "machine): medians over few scenes.",
             "`camera` = measure_with_camera with the causal CameraEstimate (desired image + frames so far; "
             "frames before Â is determined are measured by `best` and count here as that); `best` = "
             "today's default per-frame estimator; `pnp` = calibrated PnP with the true A on the same corners.",
             "Frames: those under 1° (or all), of which valid for camera / best / PnP; the medians are over "
             "the frames all three measured (`common`), of which `with Â` were measured with the estimate "
             "(the rest fell back to `best`). uvs refuses some scenes' frames outright (SPEC §2: "
             "degenerate vanishing points), whichever estimator; PnP has no such rule.",
             "", "| family | frames < 1° (valid c/b/p; common, with Â) | camera ° | best ° | PnP ° | camera / PnP | best / PnP "
             "| all frames (valid c/b/p; common, with Â) | camera ° | best ° | PnP ° | camera / PnP | best / PnP |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in res.items():
        n, a = r["near"], r["all"]

        def count(x):
            return f"{x['frames']} ({x['camera_n']}/{x['best_n']}/{x['pnp_n']}; common {x['common']}, with Â {x['used']})"
        lines.append(f"| {name} | {count(n)} | {n['camera']:.4f} | {n['best']:.4f} | "
                     f"{n['pnp']:.4f} | {n['camera'] / n['pnp']:.2f}× | {n['best'] / n['pnp']:.2f}× | "
                     f"{count(a)} | {a['camera']:.4f} | {a['best']:.4f} | {a['pnp']:.4f} | "
                     f"{a['camera'] / a['pnp']:.2f}× | {a['best'] / a['pnp']:.2f}× |")
    lines += ["", "Â at the last frame of each log (estimate − truth), and the number of views at each refit:", ""]
    for name, r in res.items():
        for e, rf in zip(r["A_err"], r["refits"]):
            lines.append(f"- {name}: " + ", ".join(f"{k} {v:+.3f}" for k, v in e.items()) + f"; refits at {rf}")
    lines += ["", "Wall time per frame of the camera path (add the view, refit when due, measure): " +
              ", ".join(f"{k} {1000 * r['t_cam']:.0f} ms" for k, r in res.items()) +
              " (the machine was shared; indicative only).", ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--vision-seqs", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--families", default="near,dicts,far_small,skew_jpeg_blur")
    args = ap.parse_args()
    res = {}
    with tempfile.TemporaryDirectory() as d:
        for fam in [f for f in FAMILIES if f.kind == "charuco" and f.name in args.families.split(",")]:
            rng = np.random.default_rng([args.seed, sum(map(ord, fam.name))])
            logs = []
            for i in range(args.scenes):
                logs.append(charuco_log(fam, rng, Path(d), i))
                print(f"{fam.name} {i}: refits {logs[-1]['refits']} A_err {logs[-1]['A_err']}", flush=True)
            res[fam.name] = summarise(logs)
    if args.vision_seqs:
        rng = np.random.default_rng(args.seed)
        logs = [vision_log(rng) for _ in range(args.vision_seqs)]
        res["bench_vision"] = summarise(logs)
    text = write(res, args)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
