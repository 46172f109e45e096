"""Which estimator for a kind: points target holds at realistic tracking noise? (on demand)

The cube target of sim.render_box (34 corners on three faces, O_1..O_4 on the top face) seen
along a smooth orbit, its corners' true pixels perturbed by Gaussian noise of σ px (what a
tracker on real images delivers: 0.3–1 px), for two target sizes: the cube ~100 px across
(320×240, f = 400) and ~250 px (800×600, f = 900). No rendering: the noise is put on the
corners directly, so only the estimators differ. Score: angle of SO(3)-projected A⁻¹R̄A against
the true R (true A used only to score), against the first frame.

Run:  python bench/bench_points_estimators.py [--frames 60] [--seed 0]
Writes bench/results/points_estimators.md.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import yaml

from uvs_cli.sim.render_box import Box, orbit_poses, project_points, reference_target_dict
from uvs_cli.vision.detect import BoardCorners
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.points import PointCorners
from uvs_cli.vision.target import load_target

ROOT = Path(__file__).resolve().parents[1]
BOX = Box()
SETUPS = {
    "~100 px (320×240)": ((320, 240), np.array([[400.0, 2.0, 160.0], [0.0, 390.0, 120.0], [0.0, 0.0, 1.0]])),
    "~250 px (800×600)": ((800, 600), np.array([[900.0, 3.0, 410.0], [0.0, 880.0, 290.0], [0.0, 0.0, 1.0]])),
}
SIGMAS = (0.1, 0.3, 0.5, 1.0)
# (σ, share of points off by 3-12 px in a random direction): the drift the frame-to-frame
# tracker showed on a real sequence (a quarter of the point-frames more than 3 px off)
OUTLIERS = ((0.5, 0.25),)
ESTIMATORS = ("paper", "plane_parallax")


def rot_err(rbar, R_true, A):
    U, _, Vt = np.linalg.svd(np.linalg.inv(A) @ rbar @ A)
    R = U @ Vt
    return float(np.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1))))


def corners(xy: np.ndarray, size) -> PointCorners:
    ids = np.arange(len(xy))
    return PointCorners((BoardCorners(ids, xy, np.ones(len(ids), bool)),), size, (), ("",) * len(xy),
                        ("tracked",) * len(xy))


def run(frames: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, (size, A) in SETUPS.items():
            poses = orbit_poses(frames, sweep_deg=25, rise=0.1, approach=0.15)
            p = Path(tmp) / "t.yaml"
            p.write_text(yaml.safe_dump(reference_target_dict(BOX, A, *poses[0]), sort_keys=False))
            target = load_target(p)
            names = list(target.names)
            truth = [project_points(BOX, names, A, *ps) for ps in poses]
            R0 = poses[0][0]
            for sigma, share in [(s_, 0.0) for s_ in SIGMAS] + list(OUTLIERS):
                def noisy(xy):
                    out = xy + rng.normal(0, sigma, xy.shape)
                    bad = rng.random(len(xy)) < share
                    ang = rng.uniform(0, 2 * np.pi, bad.sum())
                    out[bad] += rng.uniform(3, 12, bad.sum())[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
                    return out
                des = corners(noisy(truth[0]), size)
                res = {e: [] for e in ESTIMATORS}
                true_rot = []
                for k in range(1, frames):
                    cur = corners(noisy(truth[k]), size)
                    R_true = poses[k][0] @ R0.T
                    true_rot.append(rot_err(np.eye(3), R_true, A))
                    for e in ESTIMATORS:
                        vr = measure(target, cur, des, e)
                        res[e].append(rot_err(vr.rbar, R_true, A) if vr.ok else np.nan)
                out[(name, sigma if not share else f"{sigma} + {share:.0%} of points 3-12 px off")] = \
                    (res, np.array(true_rot))
    return out


def write(out: dict, frames: int, seed: int) -> str:
    lines = ["# Points-target estimators against tracking noise (bench/bench_points_estimators.py)", "",
             f"Cube target (34 corners), smooth 25° orbit, {frames} frames against the first, true corner "
             f"pixels + Gaussian noise σ (desired frame noisy too). Seed {seed}. Rotation error of A⁻¹R̄A "
             "(true A only to score), median / p90 / max in degrees, and frames accepted.", "",
             "| target | σ px | paper | plane_parallax | true rotation median |", "|---|---|---|---|---|"]
    for (name, sigma), (res, tr) in out.items():
        cells = []
        for e in ESTIMATORS:
            r = np.array(res[e])
            ok = np.isfinite(r)
            cells.append(f"{np.median(r[ok]):.2f} / {np.percentile(r[ok], 90):.2f} / {r[ok].max():.2f} ({ok.sum()}/{len(r)})"
                         if ok.any() else "none accepted")
        lines.append(f"| {name} | {sigma} | {cells[0]} | {cells[1]} | {np.median(tr):.1f}° |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "points_estimators.md")
    a = ap.parse_args()
    text = write(run(a.frames, a.seed), a.frames, a.seed)
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
