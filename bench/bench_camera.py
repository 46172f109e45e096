#!/usr/bin/env python3
"""Near the goal: R̄ measured with the log's own causal camera estimate, against calibrated PnP.

    python bench/bench_camera.py [--scenes 120] [--vision-seqs 8] [--seed 0] [-j 2] [--families near,dicts]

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

Aims (the verdict is printed; exit status 1 when one is missed): in every family, the camera
path's median on the frames under 1° at most AIM_NEAR × PnP's on the same frames, and over all
frames at most AIM_ALL × PnP's. Each scene draws from its own generator (seed, family, index),
so ``-j 2`` (scenes in two processes) gives the same numbers as ``-j 1``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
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
# 10 approach frames with the angle left falling as exp(−k/2.2) reach exp(−9/2.2) = 1.7 % of the
# start, as 14 at exp(−k/3) did (1.3 %), for 3/4 of the frames: the run fits in ~20 min at 120
# scenes a family on 2 shared cores
N_FRAMES, TAU, REST = 10, 2.2, 2
SUPERSAMPLE = 2           # the renderer's canvas 2× (not 4×) the image: a quarter of its pixels
VISION_FRAMES = 60
NEAR_DEG = 1.0
MIN_DESIRED_CORNERS = 8   # every board this well seen in the desired image
AIM_NEAR, AIM_ALL = 1.3, 1.2   # camera / PnP medians: frames under NEAR_DEG, all frames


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
            des = detect_corners(target, degrade(render_rig(target, place, A, *P_d, fam.size,
                                                            supersample=SUPERSAMPLE), fam, rng))
            if min(len(b) for b in des.boards) < MIN_DESIRED_CORNERS:
                continue     # a board the desired image hardly shows: no log to servo on; draw again
            frames = [(detect_corners(target, degrade(render_rig(target, place, A, R, t, fam.size,
                                                                 supersample=SUPERSAMPLE), fam, rng)),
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
    des = detect_corners(target, render_rig(target, rig, bv.A_TRUE, R_d, t_d, bv.SIZE, bv.SIGMA, rng,
                                            supersample=SUPERSAMPLE))
    w_total = bv.log_so3(R_s @ R_d.T)
    frames = []
    for k in range(VISION_FRAMES):
        sk = 1.0 - np.exp(-k / 12.0)
        R_c = exp_so3((1 - sk) * w_total) @ R_d
        t_c = -R_c @ (eye_s + sk * (eye_d - eye_s))
        img = render_rig(target, rig, bv.A_TRUE, R_c, t_c, bv.SIZE, bv.SIGMA, rng, supersample=SUPERSAMPLE)
        frames.append((detect_corners(target, img), R_c @ R_d.T))
    return _score_log(target, rig, bv.A_TRUE, des, frames)


def _family(name: str):
    return next(f for f in FAMILIES if f.name == name)


def _task(job: tuple) -> tuple:
    """One scene (in a worker process): ("charuco", family, index, seed) or ("vision", index, seed)."""
    cv2.setNumThreads(1)      # the scenes run in parallel: one thread each
    t0 = time.process_time()
    if job[0] == "vision":
        _, i, seed = job
        out = vision_log(np.random.default_rng([seed, 1, i]))
    else:
        _, name, i, seed = job
        fam = _family(name)
        with tempfile.TemporaryDirectory() as d:
            out = charuco_log(fam, np.random.default_rng([seed, sum(map(ord, name)), i]), Path(d), i)
    return job, out, time.process_time() - t0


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
    out["scenes"] = len(logs)
    return out


def verdict(res: dict) -> tuple[bool, list[str]]:
    """Per family: camera / PnP against AIM_NEAR (frames under 1°) and AIM_ALL (all frames)."""
    ok, lines = True, []
    for name, r in res.items():
        for where, aim in (("near", AIM_NEAR), ("all", AIM_ALL)):
            x = r[where]
            ratio = x["camera"] / x["pnp"]
            met = bool(np.isfinite(ratio) and ratio <= aim)
            ok &= met
            lines.append(f"- {name}, {'frames under 1°' if where == 'near' else 'all frames'}: camera "
                         f"{ratio:.2f}× PnP (aim ≤ {aim}×; per-frame {x['best'] / x['pnp']:.2f}×) — "
                         f"{'met' if met else 'MISSED'}")
    return ok, lines


def write(res: dict, args, wall: float, cpu: float) -> str:
    lines = ["# R̄ with the log's own camera estimate, near the goal (bench/bench_camera.py)", "",
             f"Scenes: {args.scenes} per bench_scenes ChArUco family ({N_FRAMES} approach frames, the "
             f"angle left falling as exp(−k/{TAU:g}), then {REST} at the goal) and {args.vision_seqs} "
             f"bench_vision sequence(s) of {VISION_FRAMES} frames; seed {args.seed}; -j {args.jobs}: "
             f"{wall / 60:.1f} min wall, {cpu / 60:.1f} min CPU in the scenes (2 shared cores). Rendered with a "
             f"{SUPERSAMPLE}× canvas (bench_scenes: 4×), the same images for every contender.",
             "`camera` (after: the camera learned once per log, `--calibration causal`) = measure_with_camera "
             "with the causal CameraEstimate (desired image + frames so far; frames before Â is determined "
             "are measured per frame and count here as that); `per-frame` (before: `--calibration "
             "per-frame`) = the estimator `best` fitting the camera anew in each frame; `PnP` = calibrated "
             "PnP with the true A on the same corners.",
             "Frames: those under 1° (or all), of which valid for camera / best / PnP; the medians are over "
             "the frames all three measured (`common`), of which `with Â` were measured with the estimate "
             "(the rest fell back to `best`). uvs refuses some scenes' frames outright (SPEC §2: "
             "degenerate vanishing points), whichever estimator; PnP has no such rule.",
             "", "| family | scenes | frames < 1° (valid c/b/p; common, with Â) | camera ° | per-frame ° | PnP ° | camera / PnP "
             "| per-frame / PnP | all frames (valid c/b/p; common, with Â) | camera ° | per-frame ° | PnP ° "
             "| camera / PnP | per-frame / PnP |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in res.items():
        n, a = r["near"], r["all"]

        def count(x):
            return f"{x['frames']} ({x['camera_n']}/{x['best_n']}/{x['pnp_n']}; common {x['common']}, with Â {x['used']})"
        lines.append(f"| {name} | {r['scenes']} | {count(n)} | {n['camera']:.4f} | {n['best']:.4f} | "
                     f"{n['pnp']:.4f} | {n['camera'] / n['pnp']:.2f}× | {n['best'] / n['pnp']:.2f}× | "
                     f"{count(a)} | {a['camera']:.4f} | {a['best']:.4f} | {a['pnp']:.4f} | "
                     f"{a['camera'] / a['pnp']:.2f}× | {a['best'] / a['pnp']:.2f}× |")
    ok, vlines = verdict(res)
    lines += ["", f"Aims: camera / PnP ≤ {AIM_NEAR}× on the frames under 1° and ≤ {AIM_ALL}× over all "
              f"frames, in every family — {'met' if ok else 'MISSED'}:", ""] + vlines
    lines += ["", "Â at the last frame of each log (estimate − truth; median |error| and p90 over the "
              "logs whose estimate exists), and the number of views at each refit of the first logs:", "",
              "| family | logs with Â | fx % | fy % | skew px | cx px | cy px |", "|---|---|---|---|---|---|---|"]
    for name, r in res.items():
        errs = r["A_err"]
        cells = []
        for k in ("fx %", "fy %", "skew px", "cx px", "cy px"):
            v = np.abs([e[k] for e in errs]) if errs else np.array([np.nan])
            cells.append(f"{np.median(v):.3f} / {np.percentile(v, 90):.3f}")
        lines.append(f"| {name} | {len(errs)}/{r['scenes']} | " + " | ".join(cells) + " |")
    lines += [""] + [f"- {name}: refits at " + "; ".join(str(rf) for rf in r["refits"][:3])
                     for name, r in res.items()]
    lines += ["", "Wall time per frame of the camera path (add the view, refit when due, measure): " +
              ", ".join(f"{k} {1000 * r['t_cam']:.0f} ms" for k, r in res.items()) +
              " (the machine was shared; indicative only).", ""]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=120)
    ap.add_argument("--vision-seqs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-j", "--jobs", type=int, default=1)
    ap.add_argument("--families", default="near,dicts,far_small,skew_jpeg_blur")
    args = ap.parse_args()
    fams = [f.name for f in FAMILIES if f.kind == "charuco" and f.name in args.families.split(",")]
    # scenes interleaved across families, so that every family advances together
    jobs = [("charuco", name, i, args.seed) for i in range(args.scenes) for name in fams]
    jobs += [("vision", i, args.seed) for i in range(args.vision_seqs)]
    logs: dict[str, dict] = {name: {} for name in fams + ["bench_vision"]}
    t0, cpu = time.perf_counter(), 0.0
    ctx = multiprocessing.get_context("spawn")      # fresh workers: no OpenCV state forked
    with ProcessPoolExecutor(max(1, args.jobs), mp_context=ctx) as pool:
        for n, (job, out, dt) in enumerate(pool.map(_task, jobs, chunksize=1)):
            cpu += dt
            key = ("bench_vision", job[1]) if job[0] == "vision" else (job[1], job[2])
            logs[key[0]][key[1]] = out
            if (n + 1) % 20 == 0 or n + 1 == len(jobs):
                print(f"{n + 1}/{len(jobs)} scenes, {time.perf_counter() - t0:.0f} s", flush=True)
    res = {name: summarise([lg[i] for i in sorted(lg)]) for name, lg in logs.items() if lg}
    text = write(res, args, time.perf_counter() - t0, cpu)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)
    print(text)
    return 0 if verdict(res)[0] else 1


if __name__ == "__main__":
    sys.exit(main())
