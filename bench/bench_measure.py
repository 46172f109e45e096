#!/usr/bin/env python3
"""measure per frame: the camera fitted anew in each frame (before) against the camera learned once.

    python bench/bench_measure.py [--rounds 5] [--frames 90]

On bench_replay's log (the SPEC §5 rig at 800×600, 90 frames, the camera approaching the
desired pose; rendered into bench/out/ once), the corners of every frame are detected first
(not timed); then, in one process with one OpenCV thread, each round times in turn:

- ``per-frame, frame by frame``: ``measure(…, "best")`` on each frame alone (``--calibration
  per-frame`` in a loop of one's own, ServoStep.frame);
- ``per-frame, segments``: ``measure_many`` over the replay's segments (vision.frontend.starts_segment) (what the
  replay's workers do with ``--calibration per-frame``);
- ``camera once: measure``: ``measure_with_camera`` with a determined Â (the step's measurement
  in ``--calibration causal`` and ``whole-log`` once Â is known);
- ``camera once: estimate``: ``CameraEstimate.add`` of each frame's view, refits included (the
  causal estimate's own cost, per frame of the log);
- ``camera once: both``: the sum, what causal calibration costs a frame.

CPU time (process_time) per frame; the median over rounds, and the least. Writes (replaces) the
section "measure per frame" of bench/results/replay.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parent))

import replay_logs as br  # noqa: E402

HEAD = "## measure per frame: the camera fitted in each frame, or learned once"


def _corners(n: int):
    from uvs_cli.config import load_config
    from uvs_cli.logs.reader import open_log
    from uvs_cli.vision.detect import detect_corners, to_gray

    stem, target_path = br.RIGS["two-face 6×6 DICT_5X5_100"]
    log = br.OUT / f"{stem}_{br.N_FRAMES}_rgb8.mcap"          # bench_replay's 90-frame rgb8 log
    br.make_log(log, target_path, br.N_FRAMES, jpeg=False)
    cfg = load_config(br.config_for(stem, target_path))
    target = cfg.load_target()
    frames = list(open_log(log).iter_frames(cfg.topic))[:n]
    corners = [detect_corners(target, to_gray(f.image)) for f in frames]
    return target, corners, corners[-1]          # desired: the last frame, as in the config


def _time(fn) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def run(rounds: int, n: int) -> tuple[dict[str, list[float]], dict]:
    from uvs_cli.vision.camera import CameraEstimate, camera_view, measure_with_camera, whole_log_estimate
    from uvs_cli.vision.estimators import measure, measure_many
    from uvs_cli.vision.frontend import segment_starts

    cv2.setNumThreads(1)
    target, corners, des = _corners(n)
    model = whole_log_estimate([camera_view(target, des)] + [camera_view(target, c) for c in corners])
    assert model is not None and model.determined, "the bench log does not determine Â"
    starts = segment_starts(len(corners)) + [len(corners)]
    segments = [corners[i:j] for i, j in zip(starts[:-1], starts[1:])]

    def estimate() -> None:
        est = CameraEstimate()
        est.add(camera_view(target, des))
        for c in corners:
            est.add(camera_view(target, c))

    contenders = {
        "per-frame (before), frame by frame: measure(best)": lambda: [measure(target, c, des, "best") for c in corners],
        "per-frame (before), segments of 10: measure_many(best)":
            lambda: [measure_many(target, s, des, "best") for s in segments],
        "camera once (after): measure_with_camera(Â)": lambda: [measure_with_camera(target, c, des, model)
                                                                for c in corners],
        "camera once (after): CameraEstimate.add, refits included": estimate,
    }
    for fn in contenders.values():           # caches warm (detectors, lru caches)
        fn()
    times: dict[str, list[float]] = {k: [] for k in contenders}
    for _ in range(rounds):
        for k, fn in contenders.items():     # alternated, so machine load hits them alike
            times[k].append(1000 * _time(fn) / len(corners))
    both = "camera once (after): both (what causal calibration costs a frame)"
    times[both] = [a + b for a, b in zip(times["camera once (after): measure_with_camera(Â)"],
                                          times["camera once (after): CameraEstimate.add, refits included"])]
    est = CameraEstimate()
    est.add(camera_view(target, des))
    for c in corners:
        est.add(camera_view(target, c))
    return times, {"frames": len(corners), "refits": list(est.refits)}


def lines_of(times: dict[str, list[float]], info: dict, rounds: int) -> list[str]:
    before = statistics.median(times["per-frame (before), frame by frame: measure(best)"])
    out = [HEAD, "",
           f"bench/bench_measure.py: CPU ms a frame on the {info['frames']}-frame bench log, one process, one "
           f"OpenCV thread, {rounds} rounds with the contenders alternated (the causal estimate refitted at "
           f"{info['refits']} views).", "",
           "| measure | ms/frame (median of rounds) | least | against per-frame, frame by frame |",
           "|---|---|---|---|"]
    for k, v in times.items():
        out.append(f"| {k} | {statistics.median(v):.2f} | {min(v):.2f} | {statistics.median(v) / before:.2f}× |")
    out.append("")
    return out


def write(lines: list[str]) -> None:
    text = br.RESULTS.read_text() if br.RESULTS.exists() else ""
    if HEAD in text:
        a = text.index(HEAD)
        b = text.find("\n## ", a + len(HEAD))
        text = text[:a] + "\n".join(lines) + ("\n" + text[b + 1:] if b >= 0 else "\n")
    else:
        text = text.rstrip("\n") + "\n\n" + "\n".join(lines) + "\n"
    br.RESULTS.write_text(text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--frames", type=int, default=br.N_FRAMES)
    args = ap.parse_args()
    times, info = run(args.rounds, args.frames)
    lines = lines_of(times, info, args.rounds)
    print("\n".join(lines))
    write(lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
