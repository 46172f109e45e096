#!/usr/bin/env python3
"""Replay throughput: `uvs replay` (uvs_cli.replay) against a hand-written sequential script.

    python bench/bench_replay.py [--rounds 5] [--jobs 2]
    python bench/bench_replay.py --accuracy     # the accuracy table only, updated in place

The log: 90 frames of the SPEC §5 rig at 800×600 rgb8 (sensor_msgs/Image, uncompressed MCAP,
~130 MB), the camera moving from the start to the desired pose; generated once into bench/out/.
Also the same 90 frames as JPEG sensor_msgs/CompressedImage (quality 90, ~6 MB), the other way
cameras are commonly recorded, and the 90 frames ten times over (900 frames) for peak memory.
The accuracy table also scores a resting scene (the same approach in 72 frames, then 18 frames at
the goal that differ by noise only), where tracked corners must land where detection puts them.

Contenders, each in a fresh subprocess (so peak memory is its own), alternated round by round so
machine load hits them alike:
- ``sequential``: the script a user would write — read the log (LogReader.iter_frames decodes),
  detect, track (fill-in), measure (+ the estimator's causal filter), control — writing nothing;
- ``replay``: uvs_cli.replay as the `uvs replay` command runs it (workers forked, default
  tracking-then-verify and --compression auto), copying the whole log into OUT plus the
  derived channels; and variants: --compression zstd, --no-track, --jobs 1.
Reported: median wall time and frames/s, the ratio to the script (per round, median), the
process tree's CPU and peak RSS (sampled from /proc every 20 ms, workers included), and the CPU
per frame of each stage before and after track-then-verify. The verdict on the aim is printed;
exit status 1 when it is missed, or when tracking costs accuracy on the resting scene
(REST_AIM_DEG at rest, WHOLE_AIM over the log). Writes bench/results/replay.md.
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
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
RESULTS = ROOT / "bench" / "results" / "replay.md"
LOG = OUT / "rig_800x600_rgb8.mcap"
LONG = OUT / "rig_800x600_rgb8_x10.mcap"  # 900 frames: peak memory must not grow with the log
LONG_PASSES = 10
JPEG = OUT / "rig_800x600_jpeg.mcap"  # the same frames as sensor_msgs/CompressedImage (jpeg 90)
REST = OUT / "rig_800x600_rest.mcap"  # the approach in 80 % of the frames, then at the goal: noise only
REST_FRACTION = 0.2
CONFIG = OUT / "replay_bench.yaml"
N_FRAMES, SIZE = 90, (800, 600)
AIM_RATIO = 2.0  # the default replay at least 2x the sequential script's frames/s (exit 1 when missed)
A_BENCH = np.array([[1000.0, 4.0, 410.0], [0.0, 975.0, 295.0], [0.0, 0.0, 1.0]])  # SPEC A × 1.25


def _tools():
    sys.path.insert(0, str(ROOT / "tools"))
    import make_golden  # noqa: E402

    return make_golden


def rest_poses() -> list:
    """The resting scene: the bench approach in the first 80 % of the frames, then the goal."""
    mg = _tools()
    n_rest = int(round(REST_FRACTION * N_FRAMES))
    moving = mg.trajectory(N_FRAMES - n_rest)
    return moving + [moving[-1]] * n_rest


def make_log(log: Path = LOG, poses: list | None = None) -> None:
    """Render the bench log (once; ``poses``: another scene's) and its config."""
    OUT.mkdir(parents=True, exist_ok=True)
    mg = _tools()
    if not CONFIG.exists():
        mg.write_config(CONFIG, target=mg.TARGET.resolve(),
                        bounds={"a11": [700, 1300], "a22": [700, 1300], "a12_max": 10,
                                "a13_max": 500, "a23_max": 400})
    if log.exists():
        return
    import cv2

    from uvs_cli.logs.writer import OutputWriter
    from uvs_cli.sim.render import render_rig
    from uvs_cli.vision.target import load_target

    target = load_target(mg.TARGET)
    rng = np.random.default_rng(1)
    tmp = log.with_suffix(".part")
    with OutputWriter(tmp, "ros2", compression="none") as w:
        for k, (R, t) in enumerate(poses or mg.trajectory(N_FRAMES)):
            gray = render_rig(target, mg.placements(), A_BENCH, R, t, SIZE, 1.0, rng)
            rgb = cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB)
            stamp = mg.STAMP0_NS + int(round(k * 1e9 / 30))
            w.write_message("/camera/image_raw", "sensor_msgs/msg/Image",
                            mg.image_msg(rgb, stamp, "rgb8"), stamp)
    tmp.rename(log)


def make_long_log() -> None:
    """The bench log LONG_PASSES times over (forward, backward, ...), ~1.3 GB."""
    if LONG.exists():
        return
    mg = _tools()
    from uvs_cli.logs.reader import open_log
    from uvs_cli.logs.writer import OutputWriter

    frames = list(open_log(LOG).iter_frames("/camera/image_raw", decode=False))
    order = [i if p % 2 == 0 else N_FRAMES - 1 - i for p in range(LONG_PASSES) for i in range(N_FRAMES)]
    tmp = LONG.with_suffix(".part")
    with OutputWriter(tmp, "ros2", compression="none") as w:
        for k, i in enumerate(order):
            stamp = mg.STAMP0_NS + int(round(k * 1e9 / 30))
            from uvs_cli.logs.reader import decode_image
            import cv2
            bgr = decode_image(frames[i].raw)[0]
            w.write_message("/camera/image_raw", "sensor_msgs/msg/Image",
                            mg.image_msg(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), stamp, "rgb8"), stamp)
    tmp.rename(LONG)


def make_jpeg_log() -> None:
    """The bench log's frames as JPEG CompressedImage: what ROS camera drivers' image_raw/compressed
    topics record (small messages: the copy and the pipes cost little, decoding more)."""
    if JPEG.exists():
        return
    import cv2

    from uvs_cli.logs.messages import header_dict
    from uvs_cli.logs.reader import decode_image, open_log
    from uvs_cli.logs.writer import OutputWriter

    tmp = JPEG.with_suffix(".part")
    with OutputWriter(tmp, "ros2", compression="none") as w:
        for fr in open_log(LOG).iter_frames("/camera/image_raw", decode=False):
            ok, jpg = cv2.imencode(".jpg", decode_image(fr.raw)[0], [cv2.IMWRITE_JPEG_QUALITY, 90])
            w.write_message("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
                            {"header": header_dict(fr.stamp_ns, fr.frame_id), "format": "jpeg",
                             "data": jpg.tobytes()}, fr.log_time_ns)
    tmp.rename(JPEG)


# ------------------------------------------------------------------ contenders (child process)

def run_sequential(log: Path = LOG) -> dict:
    """What a careful user would hand-write with the library: one loop, nothing written."""
    from uvs_cli.config import load_config
    from uvs_cli.control.controller import Controller, Measurement
    from uvs_cli.logs.reader import decode_image, open_log
    from uvs_cli.vision.detect import detect_corners, to_gray
    from uvs_cli.vision.estimators import filter_for, measure
    from uvs_cli.vision.track import Tracker

    cfg = load_config(CONFIG)
    t0 = time.perf_counter()
    target = cfg.load_target()
    reader = open_log(log)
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


def run_replay(jobs: int, compression: str = "auto", log: Path = LOG, track: bool = True) -> dict:
    """uvs_cli.replay as `uvs replay` runs it (default: --compression auto, tracking on)."""
    from uvs_cli.config import load_config
    from uvs_cli.replay.run import ReplayOptions, replay
    from uvs_cli.workers import allow_fork

    allow_fork()  # as the `uvs replay` command does: nothing ran OpenCV in this fresh process
    cfg = load_config(CONFIG)
    out = OUT / f"rig_replay_j{jobs}.uvs.mcap"
    t0 = time.perf_counter()
    s = replay(ReplayOptions(log=log, config=cfg, out=out, jobs=jobs, compression=compression, force=True,
                             track=None if track else False))
    dt = time.perf_counter() - t0
    size = out.stat().st_size
    out.unlink()
    return {"seconds": dt, "frames": s.frames, "valid": s.valid, "out_bytes": size}


def breakdown_before(n: int = 45) -> dict[str, float]:
    """CPU per frame (ms) of each stage of the detect-every-frame replay (--no-track, and the
    replay before track-then-verify), one process, one OpenCV thread: the least of 3 passes,
    since other jobs on a shared machine only add."""
    import pickle

    import cv2

    from uvs_cli.config import load_config
    from uvs_cli.logs.reader import frame_of, open_log
    from uvs_cli.logs.writer import OutputWriter
    from uvs_cli.replay.channels import frame_annotations, servo_state
    from uvs_cli.replay.frames import decode_detect
    from uvs_cli.replay.step import Goal, ServoStep
    from uvs_cli.vision.detect import detect_corners, to_gray
    from uvs_cli.vision.estimators import measure

    cv2.setNumThreads(1)
    cfg = load_config(CONFIG)
    target = cfg.load_target()
    t = time.process_time()
    raws = [r for _, r in zip(range(n), open_log(LOG).iter_raw())]
    out = {"read (mcap records)": time.process_time() - t}  # first pass: page cache warm already
    des = decode_detect(target, raws[-1]).corners
    for r in raws[:2]:  # caches (type stores, detectors) warm, as in a long run
        decode_detect(target, r, des, cfg.estimator)

    def cost(name, fn, items, repeat=3):
        """Least CPU time of ``repeat`` passes (other jobs on a shared machine only add)."""
        best_t, res = float("inf"), None
        for _ in range(repeat):
            t0 = time.process_time()
            res = [fn(x) for x in items]
            best_t = min(best_t, time.process_time() - t0)
        out[name] = best_t
        return res

    frames = cost("decode (frame_of)", frame_of, raws)
    grays = [to_gray(f.image) for f in frames]
    corners = cost("detect_corners", lambda g: detect_corners(target, g), grays)
    cost("measure", lambda c: measure(target, c, des, estimator=cfg.estimator), corners)
    dets = cost("worker task total (decode+detect+measure)", lambda r: decode_detect(target, r, des, cfg.estimator), raws)
    cost("pickle raw + result (IPC)", lambda x: (pickle.loads(pickle.dumps(x[0])), pickle.loads(pickle.dumps(x[1]))),
         list(zip(raws, dets)))
    step = ServoStep.for_goal(cfg, Goal(target, None, des), cfg.estimator, track=False)

    def servo(d):
        r = step.step(d)  # the tracker, the worker's measurement reused, the controller
        return r, servo_state(r), frame_annotations(r)

    outs = cost("track + control + state/annotation dicts", servo, dets, repeat=1)  # stateful
    for comp in ("zstd", "lz4"):
        with OutputWriter(OUT / "breakdown.mcap", "ros2", compression=comp) as w:
            cost(f"copy input message into OUT ({comp})", w.copy, raws)
            if comp == "zstd":
                cost("encode + write /uvs/cmd, /uvs/state, /uvs/annotations",
                     lambda x: (w.write_cmd(x[0].stamp_ns, x[0].stamp_ns, "", x[1][0].v_c, x[1][0].omega_c),
                                w.write_state(x[0].stamp_ns, x[0].stamp_ns, "", x[1][1], {}),
                                w.write_annotations(x[0].stamp_ns, x[0].stamp_ns, x[1][2])), list(zip(dets, outs)),
                     repeat=1)
    (OUT / "breakdown.mcap").unlink()
    return {k: 1000 * v / n for k, v in out.items()}


def breakdown_after(n: int = N_FRAMES) -> dict[str, float]:
    """CPU per frame (ms) of each stage of the default replay, same conditions as
    breakdown_before: what a worker spends on a frame of its segment, what the main process
    spends on its output, and the copy of the input as it is."""
    import cv2

    from uvs_cli.config import load_config
    from uvs_cli.logs.mcap_index import channel_records, locate, read_located
    from uvs_cli.logs.reader import frame_of, open_log
    from uvs_cli.logs.writer import OutputWriter
    from uvs_cli.replay.channels import frame_annotations, servo_state
    from uvs_cli.replay.step import FrameInput, Goal, ServoStep
    from uvs_cli.vision.detect import detect_corners, to_gray
    from uvs_cli.vision.estimators import measure, measure_many
    from uvs_cli.vision.frontend import KEYFRAME_EVERY, Counts, TrackingFrontend

    cv2.setNumThreads(1)
    cfg = load_config(CONFIG)
    target = cfg.load_target()
    reader = open_log(LOG)
    topic = reader.choose_topic(cfg.topic)
    summary = reader.mcap_summary()
    locs = locate(LOG, summary, topic)[:n]
    chans = channel_records(summary, {loc.channel_id for loc in locs})
    out: dict[str, float] = {}

    def cost(name, fn, items, repeat=3):
        best_t, res = float("inf"), None
        for _ in range(repeat):
            t0 = time.process_time()
            res = fn(items)
            best_t = min(best_t, time.process_time() - t0)
        out[name] = best_t
        return res

    def by_segment(fn):
        return lambda items: [fn(items[i:i + KEYFRAME_EVERY]) for i in range(0, len(items), KEYFRAME_EVERY)]

    raws = [r for seg in cost("read (the worker's own, by index)",
                              by_segment(lambda ls: [r for r, _ in read_located(LOG, ls, chans)]), locs)
            for r in seg]
    frames = cost("decode (frame_of)", lambda rs: [frame_of(r) for r in rs], raws)
    grays = cost("grey (to_gray)", lambda fs: [to_gray(f.image) for f in fs], frames)
    des = detect_corners(target, grays[-1])
    counts = Counts()

    def frontend(gs):
        fe = TrackingFrontend(target, cfg.max_track_frames)
        res = [fe.update(g) for g in gs]
        counts.add(fe.counts)
        return res

    corners = [c for seg in cost("corners: track-then-verify (segments of 10)", by_segment(frontend), grays)
               for c in seg]
    cost("corners: detect_corners every frame, for comparison",
         lambda gs: [detect_corners(target, g) for g in gs], grays, repeat=1)
    vrs = [v for seg in cost(f"measure ({cfg.estimator}): a segment's frames together (measure_many)",
                             by_segment(lambda cs: measure_many(target, cs, des, estimator=cfg.estimator)),
                             corners) for v in seg]
    cost(f"measure ({cfg.estimator}) frame by frame, as the script does, for comparison",
         lambda cs: [measure(target, c, des, estimator=cfg.estimator) for c in cs], corners)
    worker = sum(v for k, v in out.items() if not k.startswith("corners: detect") and "for comparison" not in k)
    out["worker total (read + decode + grey + corners + measure)"] = worker
    step = ServoStep.for_goal(cfg, Goal(target, None, des), cfg.estimator)

    def servo(items):
        res = []
        for fr, vr, c in items:
            r = step.step(FrameInput(fr.stamp_ns, size=(800, 600), corners=c, vision=vr))
            res.append((r, servo_state(r), frame_annotations(r)))
        return res

    outs = cost("control + state/annotation dicts (main)", servo, list(zip(frames, vrs, corners)), repeat=1)
    with OutputWriter(OUT / "breakdown.mcap", reader.family) as w:
        cost("encode + write /uvs/cmd, /uvs/state, /uvs/annotations (main's writer thread)",
             lambda items: [(w.write_cmd(f.stamp_ns, f.log_time_ns, "", o[0].v_c, o[0].omega_c),
                             w.write_state(f.stamp_ns, f.log_time_ns, "", o[1], {}),
                             w.write_annotations(f.stamp_ns, f.log_time_ns, o[2]))
                            for f, o in items], list(zip(frames, outs)), repeat=1)
    with OutputWriter(OUT / "breakdown.mcap", reader.family) as w:
        p = w.plan_copy_as_is(LOG, summary)
        t0 = time.process_time()
        w.copy_as_is(p, lambda _: None)
        w.splice_until(p.data_end)
        out["copy the input as it is (CRC checked; main's writer thread)"] = time.process_time() - t0
    (OUT / "breakdown.mcap").unlink()
    res = {k: 1000 * v / len(locs) for k, v in out.items()}
    res["_counts"] = counts
    return res


def accuracy() -> dict[str, dict[str, float]]:
    """R̄ and α of the replay's own output against the rendered truth (the true A and poses, used
    only to score), with track-then-verify (the default) and without: what the replay writes,
    segments measured together included. On the bench log, and on the resting scene (REST),
    whose last 20 % of frames differ from the desired image by noise only: there a corner
    refined differently when tracked than when detected shows as a rotation --no-track has not."""
    from uvs_cli.config import load_config
    from uvs_cli.logs.readback import read_derived
    from uvs_cli.replay.run import ReplayOptions, replay
    from uvs_cli.sim.render import corner_depths
    from uvs_cli.workers import allow_fork

    allow_fork()
    mg = _tools()
    make_log(REST, rest_poses())
    cfg = load_config(CONFIG)
    target = cfg.load_target()
    ids = list(target.coplanar.corner_ids)
    bi = target.coplanar.board_index
    Ai = np.linalg.inv(A_BENCH)
    n_rest = int(round(REST_FRACTION * N_FRAMES))
    out: dict[str, dict[str, float]] = {}
    for scene, log, poses in (("", LOG, mg.trajectory(N_FRAMES)), ("resting scene, ", REST, rest_poses())):
        R_d, t_d = poses[-1]
        z_d = corner_depths(target, mg.placements(), bi, R_d, t_d)[ids]
        for name, track in (("track-then-verify (default)", None), ("--no-track", False)):
            path = OUT / "accuracy.uvs.mcap"
            replay(ReplayOptions(log=log, config=cfg, out=path, jobs=2, force=True, track=track))
            rot, alpha, rest = [], [], []
            for k, st in enumerate(read_derived(path)["/uvs/state"][:-1]):   # the last is the goal itself
                if not st["valid"]:
                    continue
                U, _, Vt = np.linalg.svd(Ai @ np.asarray(st["rbar"]).reshape(3, 3) @ A_BENCH)
                chord = np.linalg.norm(U @ Vt - poses[k][0] @ R_d.T) / (2 * np.sqrt(2))
                rot.append(np.degrees(2 * np.arcsin(min(chord, 1.0))))
                if k >= N_FRAMES - n_rest:
                    rest.append(rot[-1])
                z_c = corner_depths(target, mg.placements(), bi, *poses[k])[ids]
                alpha.extend(np.abs(np.asarray(st["alpha"]) / (z_d / z_c) - 1.0) * 100)
            path.unlink()
            out[scene + name] = {
                "frames": len(rot), "rot_median": float(np.median(rot)), "rot_p90": float(np.percentile(rot, 90)),
                "rot_max": float(np.max(rot)), "alpha_median": float(np.median(alpha)),
                "alpha_p90": float(np.percentile(alpha, 90)),
                "rest_median": float(np.median(rest)) if scene and rest else float("nan")}
    return out


REST_AIM_DEG = 0.01     # tracked at rest within this of --no-track (median of the resting frames)
WHOLE_AIM = 1.05        # tracked whole-log median at most this × --no-track's


def tracking_verdict(acc: dict[str, dict[str, float]]) -> tuple[bool, str]:
    """Whether tracking cost accuracy on the resting scene: its resting frames within REST_AIM_DEG
    of --no-track's, its whole-log median within WHOLE_AIM × --no-track's."""
    trk, det = acc["resting scene, track-then-verify (default)"], acc["resting scene, --no-track"]
    d_rest = trk["rest_median"] - det["rest_median"]
    ratio = trk["rot_median"] / det["rot_median"]
    ok = bool(abs(d_rest) <= REST_AIM_DEG and ratio <= WHOLE_AIM)
    return ok, (f"Aim: on the resting scene the default replay (tracking) within {REST_AIM_DEG}° of --no-track "
                f"at rest ({d_rest:+.4f}°) and its whole-log median within {100 * (WHOLE_AIM - 1):.0f} % "
                f"({100 * (ratio - 1):+.1f} %) — {'met' if ok else 'MISSED'}.")


def accuracy_lines(acc: dict[str, dict[str, float]]) -> list[str]:
    n_rest = int(round(REST_FRACTION * N_FRAMES))
    lines = ["## Accuracy of what the replay writes (R̄ and α of OUT against the rendered truth)", "",
             "| corners | frames | R̄ error median ° | p90 ° | max ° | median ° at rest | α error median % | p90 % |",
             "|---|---|---|---|---|---|---|---|"]
    for k, v in acc.items():
        at_rest = "—" if np.isnan(v["rest_median"]) else f"{v['rest_median']:.4f}"
        lines.append(f"| {k} | {v['frames']} | {v['rot_median']:.4f} | {v['rot_p90']:.4f} | {v['rot_max']:.4f} | "
                     f"{at_rest} | {v['alpha_median']:.3f} | {v['alpha_p90']:.3f} |")
    lines += ["", "(The true A and poses score only; the desired image itself, exact by construction, "
              "is left out. The resting scene: the same approach in "
              f"{N_FRAMES - n_rest} frames, then {n_rest} frames at the goal that differ from the desired "
              "image (the last) by noise only; 'at rest' scores those. bench/bench_vision.py and "
              "bench/bench_scenes.py measure the estimators on other scenes.)", "",
              tracking_verdict(acc)[1], ""]
    return lines


def write_accuracy_only() -> int:
    """Re-run the accuracy table alone and replace it in RESULTS (the timing sections stay);
    1 when tracking missed its aim on the resting scene."""
    make_log()
    acc = accuracy()
    lines = accuracy_lines(acc)
    print("\n".join(lines))
    text = RESULTS.read_text() if RESULTS.exists() else ""
    head = "## Accuracy of what the replay writes"
    if head in text:
        a = text.index(head)
        b = text.find("\n## ", a + len(head))
        text = text[:a] + "\n".join(lines) + ("\n" + text[b + 1:] if b >= 0 else "\n")
    else:
        text += "\n" + "\n".join(lines) + "\n"
    RESULTS.write_text(text)
    return 0 if tracking_verdict(acc)[0] else 1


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


def _fmt_stages(title: str, bd: dict[str, float]) -> list[str]:
    return [f"### {title}", "", "| stage | ms/frame |", "|---|---|"] + \
        [f"| {k} | {v:.2f} |" for k, v in bd.items() if not k.startswith("_")] + [""]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--accuracy", action="store_true", help="only the accuracy table, updated in place")
    args = ap.parse_args()
    if args.accuracy:
        return write_accuracy_only()
    if args.child:
        kind = args.child[0]
        log = {"long": LONG, "jpeg": JPEG}.get(args.child[-1], LOG)
        if kind == "sequential":
            res = run_sequential(log)
        else:  # replay JOBS COMPRESSION TRACK LOG
            res = run_replay(int(args.child[1]), args.child[2], log, args.child[3] == "track")
        print(json.dumps(res))
        return 0
    make_log()
    make_long_log()
    make_jpeg_log()
    j = str(args.jobs)
    default = f"replay --jobs {j} (default: tracking, --compression auto)"
    contenders = {
        "sequential": ["sequential", "short"],
        default: ["replay", j, "auto", "track", "short"],
        f"replay --jobs {j} --no-track --compression zstd (the replay before)": ["replay", j, "zstd", "notrack", "short"],
        "sequential, jpeg": ["sequential", "jpeg"],
        f"replay --jobs {j}, jpeg": ["replay", j, "auto", "track", "jpeg"],
    }
    runs: dict[str, list[dict]] = {k: [] for k in contenders}
    for r in range(args.rounds):
        for name, a in contenders.items():
            res = measure_child(a)
            runs[name].append(res)
            print(f"round {r + 1}: {name:64s} {res['seconds']:6.2f} s  {res['frames'] / res['seconds']:6.1f} fps  "
                  f"cpu {res['cpu_s']:5.2f} s  peak {res['peak_rss_mb']:6.0f} MB", flush=True)
    long_run = measure_child(["replay", j, "auto", "track", "long"])  # once: for its peak memory
    print(f"{N_FRAMES * LONG_PASSES} frames: {long_run['seconds']:.2f} s, peak {long_run['peak_rss_mb']:.0f} MB")
    med = {k: statistics.median(x["seconds"] for x in v) for k, v in runs.items()}
    best = {k: min(x["seconds"] for x in v) for k, v in runs.items()}
    peak = {k: max(x["peak_rss_mb"] for x in v) for k, v in runs.items()}
    cpu = {k: statistics.median(x["cpu_s"] for x in v) for k, v in runs.items()}
    # per round ratios (the two ran back to back, so load hits them alike), then their median
    ratios = {k: statistics.median(s["seconds"] / x["seconds"] for s, x in
                                   zip(runs["sequential, jpeg" if "jpeg" in k else "sequential"], v))
              for k, v in runs.items()}
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    lines = [
        "# Replay throughput (bench/bench_replay.py)",
        "",
        f"Log: {N_FRAMES} frames, {SIZE[0]}×{SIZE[1]} rgb8 sensor_msgs/Image, uncompressed MCAP of "
        f"{LOG.stat().st_size / 1e6:.0f} MB (the SPEC §5 rig, camera approaching the desired pose; "
        f"desired: last); the same frames as JPEG CompressedImage ({JPEG.stat().st_size / 1e6:.0f} MB); "
        f"and {LONG_PASSES} times over ({N_FRAMES * LONG_PASSES} frames, {LONG.stat().st_size / 1e9:.1f} GB) "
        "for peak memory.",
        f"Machine: {os.cpu_count()} cores, shared with other jobs while measured (load average "
        f"{load:.1f} at the end); {args.rounds} rounds, contenders alternated within each round, "
        "each in a fresh process.",
        "`sequential` = the hand-written script: read + decode + detect + track (fill-in) + measure + "
        "control in one loop, writing nothing (OpenCV free to use its threads). `replay` = "
        "uvs_cli.replay as `uvs replay` runs it, copying every input message into OUT plus /uvs/*. "
        "Times are inside the process (interpreter start-up and imports excluded); CPU is the "
        "whole process tree including them. Ratio: the script's time over the contender's in the "
        "same round, median over rounds.",
        "",
        "| contender | median s | best s | frames/s (median) | ratio to the script (median of rounds) "
        "| CPU s, process tree (median) | peak RSS, process tree |",
        "|---|---|---|---|---|---|---|",
    ]
    for k in runs:
        n = runs[k][0]["frames"]
        lines.append(f"| {k} | {med[k]:.2f} | {best[k]:.2f} | {n / med[k]:.1f} | {ratios[k]:.2f}× | "
                     f"{cpu[k]:.2f} | {peak[k]:.0f} MB |")
    r2 = runs[default][0]
    rz = runs[f"replay --jobs {j} --no-track --compression zstd (the replay before)"][0]
    lines += ["", f"Valid frames: {runs['sequential'][0]['valid']}/{N_FRAMES} (sequential), "
              f"{r2['valid']}/{N_FRAMES} (replay). OUT size: {r2['out_bytes'] / 1e6:.0f} MB with the "
              f"input's chunks copied as they are (the input is uncompressed), {rz['out_bytes'] / 1e6:.0f} MB "
              f"with --compression zstd; jpeg: {runs[f'replay --jobs {j}, jpeg'][0]['out_bytes'] / 1e6:.1f} MB.",
              f"Peak memory does not grow with the log: {peak[default]:.0f} MB for {N_FRAMES} frames, "
              f"{long_run['peak_rss_mb']:.0f} MB for {N_FRAMES * LONG_PASSES} "
              f"({long_run['frames']} frames in {long_run['seconds']:.1f} s; at most 5 segments of 10 "
              "frames in flight, the writer queue bounded, the input copied in step).", ""]
    acc = accuracy()
    lines += accuracy_lines(acc)
    before, after = breakdown_before(), breakdown_after()
    counts = after.pop("_counts")
    lines += ["## CPU per frame by stage (ms, one process, one OpenCV thread, least of 3 passes)", ""]
    lines += _fmt_stages("Before: detect every frame (the replay before; --no-track --compression zstd)", before)
    lines += _fmt_stages(f"After: the default replay (track-then-verify: {counts.detected} segment starts "
                         f"detected, {counts.tracked} frames tracked, {counts.redetected} detected again)", after)
    worker = after["worker total (read + decode + grey + corners + measure)"]
    main_side = sum(v for k, v in after.items() if "(main" in k or "main's writer thread" in k)
    total = worker + main_side
    seq_cpu = before["read (mcap records)"] + before["decode (frame_of)"] + before["detect_corners"] + before["measure"]
    lines += [f"Default replay: {worker:.1f} ms a frame in the workers, {main_side:.1f} ms in the main "
              f"process: {total:.1f} ms of CPU a frame, so on 2 cores at best {total / 2:.1f} ms a frame "
              f"({2000 / total:.0f} frames/s) once running. The script spends {seq_cpu:.1f} ms of CPU a "
              f"frame (read + decode + detect + measure, one thread), part of detection on OpenCV's "
              f"second thread. Of the replay's {total:.1f} ms, measuring is "
              f"{after[[k for k in after if k.startswith('measure')][0]]:.1f} (frame by frame it "
              f"would be {after[[k for k in after if 'frame by frame' in k][0]]:.1f}).", ""]
    ratio = ratios[default]
    met = ratio >= AIM_RATIO
    lines += [f"Aim: the default `uvs replay --jobs {j}` at least {AIM_RATIO}× the script's frames/s on the "
              f"{N_FRAMES}-frame log: {ratio:.2f}× (median of rounds) — {'met' if met else 'MISSED'}.", ""]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0 if met and tracking_verdict(acc)[0] else 1


if __name__ == "__main__":
    sys.exit(main())
