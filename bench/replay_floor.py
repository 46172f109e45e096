#!/usr/bin/env python3
"""The least a replay of bench_replay's long logs can cost: a lean design's CPU a frame.

    python bench/replay_floor.py [--rounds 3]

On each 900-frame JPEG log of bench/bench_replay.py (rendered into bench/out/ once), in one
process with one OpenCV thread, the stages of a replay that keeps only what no design can skip,
with the camera known (the rendering's A: what a settled estimate gives):

- read: the MCAP's messages deserialised (mcap, rosbags);
- decode: the JPEG to grey;
- corners: ChArUco detection every 10th frame, pyramidal LK from the frame before in between,
  forwards only (``--check`` adds the backward pass and the sub-pixel re-centring uvs does);
- pose: a homography per board (cv2.findHomography) and each board's pose under A by IPPE
  (cv2.solvePnP), R̄ = A R A⁻¹ and the quaternion (21)-(22).

No validity rule, no adaptive estimate, nothing written: a floor, not a tool. CPU ms a frame
(process_time), the median over rounds. Writes (replaces) bench/results/replay_floor.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

import replay_logs as br  # noqa: E402
from anchor_script import boards, detect  # noqa: E402

RESULTS = br.ROOT / "bench" / "results" / "replay_floor.md"
EVERY = 10
LK = dict(winSize=(11, 11), maxLevel=2, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))
SUBPIX = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)


def _raw(log: Path, topic: str) -> list[bytes]:
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with open(log, "rb") as f:
        return [bytes(store.deserialize_cdr(m.data, "sensor_msgs/msg/CompressedImage").data)
                for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def _grid(board: dict) -> dict[int, np.ndarray]:
    sx, sy = board["squares"]
    s = board["square_length"]
    return {i: np.array([(i % (sx - 1) + 1) * s, (i // (sx - 1) + 1) * s, 0.0]) for i in range((sx - 1) * (sy - 1))}


def _corners(grays: list[np.ndarray], dets: list, check: bool) -> list[dict]:
    out, prev, cur = [], None, None
    for k, g in enumerate(grays):
        if k % EVERY == 0 or not cur:
            cur = detect(g, dets)
        else:
            names = list(cur)
            p0 = np.vstack([np.array(list(cur[n].values()), np.float32) for n in names]).reshape(-1, 1, 2)
            p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, g, p0, None, **LK)
            if check:
                pb, stb, _ = cv2.calcOpticalFlowPyrLK(g, prev, p1, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **LK)
                st = st & stb & (np.linalg.norm((pb - p0).reshape(-1, 2), axis=1) < 0.5)[:, None]
                p1 = cv2.cornerSubPix(g, p1, (3, 3), (-1, -1), SUBPIX)
            nxt, i = {}, 0
            for n in names:
                ids = list(cur[n])
                nxt[n] = {j: p1[i + q, 0] for q, j in enumerate(ids) if st[i + q, 0]}
                i += len(ids)
            cur = nxt
        prev = g
        out.append(cur)
    return out


def _poses(frames: list[dict], grids: dict, A: np.ndarray) -> float:
    """The frames' R̄ and q̄0, their sum returned (so that nothing is optimised away)."""
    Ai, R_d, total = np.linalg.inv(A), None, 0.0
    for cur in frames:
        Rs = []
        for name, c in cur.items():
            if len(c) < 4:
                continue
            o = np.array([grids[name][j] for j in c])
            p = np.array(list(c.values()), np.float64)
            cv2.findHomography(o[:, :2], p, 0)
            ok, rv, _ = cv2.solvePnP(o, p, A, None, flags=cv2.SOLVEPNP_IPPE)
            if ok:
                Rs.append(cv2.Rodrigues(rv)[0])
        if not Rs:
            continue
        R_d = Rs[0] if R_d is None else R_d
        rbar = A @ (Rs[0] @ R_d.T) @ Ai
        total += 0.5 * np.sqrt(max(1.0 + np.trace(rbar), 0.0))
    return total


def _round(lg: dict, check: bool) -> dict[str, float]:
    target = yaml.safe_load(Path(br.RIGS[lg["rig"]][1]).read_text())
    dets, grids = boards(target), {b["name"]: _grid(b) for b in target["boards"]}
    times = {}
    t = time.process_time()
    raws = _raw(lg["path"], lg["topic"])
    times["read"] = time.process_time() - t
    t = time.process_time()
    grays = [cv2.imdecode(np.frombuffer(r, np.uint8), cv2.IMREAD_GRAYSCALE) for r in raws]
    times["decode"] = time.process_time() - t
    t = time.process_time()
    frames = _corners(grays, dets, check)
    times["corners"] = time.process_time() - t
    t = time.process_time()
    _poses(frames, grids, br.A_BENCH)
    times["pose"] = time.process_time() - t
    return {k: 1e3 * v / len(raws) for k, v in times.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    lines = ["# The floor of a lean replay (bench/replay_floor.py)", "",
             "CPU ms a frame, one process, one OpenCV thread, median of "
             f"{args.rounds} rounds, on bench_replay's 900-frame JPEG logs, the camera known. "
             "`check`: LK backwards too and the corners re-centred by cornerSubPix, as uvs tracks.", "",
             "| log | corners | read | decode | corners | pose | total |", "|---|---|---|---|---|---|---|"]
    for lg in (x for x in br.logs() if x["kind"] == "long"):
        for check in (False, True):
            runs = [_round(lg, check) for _ in range(args.rounds)]
            med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
            lines.append(f"| {lg['rig']}, {lg['frames']} frames jpeg | {'check' if check else 'forwards'} | "
                         + " | ".join(f"{med[k]:.2f}" for k in ("read", "decode", "corners", "pose"))
                         + f" | {sum(med.values()):.2f} |")
            print(lines[-1], flush=True)
    RESULTS.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
