#!/usr/bin/env python3
"""Replay throughput: `uvs replay` (pipeline.replay) against a hand-written sequential script.

    python bench/bench_replay.py [--rounds 3] [--jobs 2]

The log: 90 frames of the SPEC §5 rig at 800×600 rgb8 (sensor_msgs/Image, uncompressed MCAP,
~130 MB), the camera moving from the start to the desired pose; generated once into bench/out/.

Contenders, each in a fresh subprocess (so peak memory is its own), alternated round by round so
machine load hits both alike:
- ``sequential``: the script a user would write — read the log (LogReader.iter_frames decodes),
  detect, track, measure (+ the estimator's causal filter), control — writing nothing;
- ``replay``: pipeline.replay with --jobs workers, copying the whole log into OUT (zstd) plus the
  derived channels.
Reported: median wall time and frames/s, the ratio, and the peak RSS of the whole process tree
(sampled from /proc every 20 ms, so the workers and the fork server count too).
Writes bench/results/replay.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
RESULTS = ROOT / "bench" / "results" / "replay.md"
LOG = OUT / "rig_800x600_rgb8.mcap"
CONFIG = OUT / "replay_bench.yaml"
N_FRAMES, SIZE = 90, (800, 600)
A_BENCH = np.array([[1000.0, 4.0, 410.0], [0.0, 975.0, 295.0], [0.0, 0.0, 1.0]])  # SPEC A × 1.25


def _tools():
    sys.path.insert(0, str(ROOT / "tools"))
    import make_golden  # noqa: E402

    return make_golden


def make_log() -> None:
    """Render the bench log (once) and its config."""
    OUT.mkdir(parents=True, exist_ok=True)
    mg = _tools()
    if not CONFIG.exists():
        mg.write_config(CONFIG, target=mg.TARGET.resolve(),
                        bounds={"a11": [700, 1300], "a22": [700, 1300], "a12_max": 10,
                                "a13_max": 500, "a23_max": 400})
    if LOG.exists():
        return
    import cv2

    from uvs_cli.logs.writer import OutputWriter
    from uvs_cli.sim.render import render_rig
    from uvs_cli.vision.target import load_target

    target = load_target(mg.TARGET)
    rng = np.random.default_rng(1)
    tmp = LOG.with_suffix(".part")
    with OutputWriter(tmp, "ros2", compression="none") as w:
        for k, (R, t) in enumerate(mg.trajectory(N_FRAMES)):
            gray = render_rig(target, mg.placements(), A_BENCH, R, t, SIZE, 1.0, rng)
            rgb = cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB)
            stamp = mg.STAMP0_NS + int(round(k * 1e9 / 30))
            w.write_message("/camera/image_raw", "sensor_msgs/msg/Image",
                            mg.image_msg(rgb, stamp, "rgb8"), stamp)
    tmp.rename(LOG)


# ------------------------------------------------------------------ contenders (child process)

def run_sequential() -> dict:
    """What a careful user would hand-write with the library: one loop, nothing written."""
    from uvs_cli.config import load_config
    from uvs_cli.control.controller import Controller, Measurement
    from uvs_cli.logs.reader import decode_image, open_log
    from uvs_cli.pipeline import to_gray
    from uvs_cli.vision.detect import detect_corners
    from uvs_cli.vision.estimators import filter_for, measure
    from uvs_cli.vision.track import Tracker

    cfg = load_config(CONFIG)
    t0 = time.perf_counter()
    target = cfg.load_target()
    reader = open_log(LOG)
    topic = reader.choose_topic(cfg.topic)
    last = None
    for fr in reader.iter_frames(topic, decode=False):  # desired: last, as in the config
        last = fr
    des = detect_corners(target, to_gray(decode_image(last.raw)[0]))
    tracker, filt = Tracker(target, cfg.max_track_frames), filter_for(cfg.estimator)
    ctrl = Controller(cfg.controller_config())
    n = valid = 0
    for fr in reader.iter_frames(topic):
        t = fr.stamp_ns * 1e-9
        gray = to_gray(fr.image)
        corners = tracker.update(gray, detect_corners(target, gray))
        vr = measure(target, corners, des, estimator=cfg.estimator)
        if filt is not None:
            vr = filt.update(vr, t)
        if vr.status == "ok":
            out = ctrl.step(Measurement(vr.rbar, vr.alpha, vr.points, vr.points_des), t, "ok")
        else:
            out = ctrl.step(None, t, vr.status)
        n += 1
        valid += out.valid
    return {"seconds": time.perf_counter() - t0, "frames": n, "valid": int(valid)}


def run_replay(jobs: int, compression: str = "zstd") -> dict:
    from uvs_cli.config import load_config
    from uvs_cli.pipeline import ReplayOptions, replay

    cfg = load_config(CONFIG)
    out = OUT / f"rig_replay_j{jobs}.uvs.mcap"
    t0 = time.perf_counter()
    s = replay(ReplayOptions(log=LOG, config=cfg, out=out, jobs=jobs, compression=compression))
    dt = time.perf_counter() - t0
    size = out.stat().st_size
    out.unlink()
    return {"seconds": dt, "frames": s.frames, "valid": s.valid, "out_bytes": size}


# ------------------------------------------------------------------ parent: timing + memory

_TICK = os.sysconf("SC_CLK_TCK")


def _tree(pid: int) -> list[int]:
    """pid and all its descendants (the workers are grandchildren, via the fork server)."""
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            children.setdefault(ppid, []).append(int(d))
        except (OSError, ValueError, IndexError):
            continue
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def _sample(pids: list[int], cpu: dict[int, float]) -> int:
    """Total VmRSS (kB) of ``pids``; records each one's CPU seconds so far into ``cpu``."""
    total = 0
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            cpu[p] = (int(fields[11]) + int(fields[12])) / _TICK  # utime + stime
            with open(f"/proc/{p}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        total += int(line.split()[1])
        except (OSError, ValueError, IndexError):
            pass
    return total


def measure_child(args: list[str]) -> dict:
    proc = subprocess.Popen([sys.executable, __file__, "--child", *args], stdout=subprocess.PIPE)
    peak = [0]
    cpu: dict[int, float] = {}
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            peak[0] = max(peak[0], _sample(_tree(proc.pid), cpu))
            time.sleep(0.02)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    out, _ = proc.communicate()
    stop.set()
    th.join()
    if proc.returncode:
        raise SystemExit(f"child {args} failed with {proc.returncode}")
    res = json.loads(out.decode().strip().splitlines()[-1])
    res["peak_rss_mb"] = peak[0] / 1024
    res["cpu_s"] = sum(cpu.values())  # whole tree, interpreter start-up and imports included
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        kind = args.child[0]
        res = run_sequential() if kind == "sequential" else run_replay(int(args.child[1]), args.child[2])
        print(json.dumps(res))
        return 0
    make_log()
    j = str(args.jobs)
    contenders = {"sequential": ["sequential"],
                  f"replay --jobs {j}": ["replay", j, "zstd"],
                  f"replay --jobs {j} --compression lz4": ["replay", j, "lz4"],
                  "replay --jobs 1": ["replay", "1", "zstd"]}
    runs: dict[str, list[dict]] = {k: [] for k in contenders}
    for r in range(args.rounds):
        for name, a in contenders.items():
            res = measure_child(a)
            runs[name].append(res)
            print(f"round {r + 1}: {name:34s} {res['seconds']:6.2f} s  {res['frames'] / res['seconds']:6.1f} fps  "
                  f"cpu {res['cpu_s']:5.2f} s  peak {res['peak_rss_mb']:6.0f} MB", flush=True)
    med = {k: statistics.median(x["seconds"] for x in v) for k, v in runs.items()}
    best = {k: min(x["seconds"] for x in v) for k, v in runs.items()}
    peak = {k: max(x["peak_rss_mb"] for x in v) for k, v in runs.items()}
    cpu = {k: statistics.median(x["cpu_s"] for x in v) for k, v in runs.items()}
    base = med["sequential"]
    size_mb = LOG.stat().st_size / 1e6
    lines = [
        "# Replay throughput (bench/bench_replay.py)",
        "",
        f"Log: {N_FRAMES} frames, {SIZE[0]}×{SIZE[1]} rgb8 sensor_msgs/Image, uncompressed MCAP of "
        f"{size_mb:.0f} MB (the SPEC §5 rig, camera approaching the desired pose; desired: last).",
        f"Machine: {os.cpu_count()} cores (shared with other jobs while measured); {args.rounds} rounds, "
        "contenders alternated within each round, each in a fresh process.",
        "`sequential` = read + decode + detect + track + measure + control in one loop, writing nothing. "
        "`replay` = pipeline.replay, copying all input messages into OUT (zstd) plus /uvs/*.",
        "",
        "| contender | median s | best s | frames/s (median) | ratio to sequential (median) | ratio (best) "
        "| CPU s, process tree (median) | peak RSS, process tree |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k in runs:
        n = runs[k][0]["frames"]
        lines.append(f"| {k} | {med[k]:.2f} | {best[k]:.2f} | {n / med[k]:.1f} | {base / med[k]:.2f}× | "
                     f"{best['sequential'] / best[k]:.2f}× | {cpu[k]:.2f} | {peak[k]:.0f} MB |")
    lines += ["", f"Valid frames: {runs['sequential'][0]['valid']}/{N_FRAMES} (sequential), "
              f"{runs[f'replay --jobs {args.jobs}'][0]['valid']}/{N_FRAMES} (replay). OUT size: "
              f"{runs[f'replay --jobs {args.jobs}'][0]['out_bytes'] / 1e6:.0f} MB.", ""]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
