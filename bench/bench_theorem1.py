#!/usr/bin/env python3
"""Theorem 1 on rendered images, per seed: final true pose error after the configured duration.

    python bench/bench_theorem1.py [--seeds 8] [--jobs 2] [--config C --name N]

Each seed draws a true A (skew included, inside the config's bounds) and a start pose 15–30°
and 0.1–0.2 m from the desired pose (uvs_cli.sim.study.theorem1_run), with the approach config's
gains, σ = 1 noise, 10 s at 10 Hz, 640×480. Writes bench/results/theorem1.md.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "fixtures" / "configs" / "approach.yaml"


def main() -> None:
    from uvs_cli.sim.study import theorem1_run
    from uvs_cli.workers import forkserver_context

    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--config", default=str(CONFIG))
    ap.add_argument("--name", default="theorem1", help="results file bench/results/<name>.md")
    args = ap.parse_args()
    config = Path(args.config).resolve()
    seeds = list(range(args.seeds))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(
            args.jobs, mp_context=forkserver_context()) as ex:
        runs = list(ex.map(theorem1_run, seeds, [str(config)] * len(seeds), [tmp] * len(seeds)))
    wall = time.perf_counter() - t0
    rows = ["| seed | a11 | a22 | a12 | a13 | a23 | start ° | start mm | final ° | final mm | "
            "‖e‖ last 1 s (max) | ‖q̄_v‖ last 1 s (max) | valid |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        A = np.array(r.A)
        e, q = np.array(r.e_norm), np.array(r.qv_norm)
        rows.append(f"| {r.seed} | {A[0,0]:.0f} | {A[1,1]:.0f} | {A[0,1]:.1f} | {A[0,2]:.0f} | {A[1,2]:.0f} "
                    f"| {r.start_angle_deg:.1f} | {r.start_distance_m * 1000:.0f} | {r.final_angle_deg:.3f} "
                    f"| {r.final_distance_m * 1000:.2f} | {np.nanmax(e[-10:]):.3f} | {np.nanmax(q[-10:]):.1e} "
                    f"| {r.valid}/{r.frames} |")
    fa = np.array([r.final_angle_deg for r in runs])
    fd = np.array([r.final_distance_m for r in runs]) * 1000
    frames = sum(r.frames for r in runs)
    text = "\n".join([
        "# Theorem 1 on rendered images", "",
        f"`python bench/bench_theorem1.py --seeds {args.seeds} --jobs {args.jobs} --config "
        f"{config.relative_to(ROOT)}`; gains satisfy (31), σ = 1, 10 s at 10 Hz, 640×480.", "",
        *rows, "",
        f"final angle: median {np.median(fa):.3f}°, max {fa.max():.3f}°; final distance: median "
        f"{np.median(fd):.2f} mm, max {fd.max():.2f} mm (requirement: ≤ 0.2° and ≤ 3 mm).", "",
        f"simulator throughput: {frames} frames in {wall:.1f} s wall on {args.jobs} processes "
        f"({frames / wall:.1f} frames/s).", ""])
    out = ROOT / "bench" / "results" / f"{args.name}.md"
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
