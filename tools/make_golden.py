#!/usr/bin/env python3
"""Regenerate the golden replay fixtures — run explicitly, never from the tests.

    python tools/make_golden.py            # render fixtures/logs/rendered_small.mcap if missing,
                                           # then replay every fixture log into fixtures/golden/
    python tools/make_golden.py --render   # also re-render the small log

For each fixture log ``fixtures/logs/<name>.mcap`` with a config ``fixtures/golden/<name>.config.yaml``
this writes ``fixtures/golden/<name>.golden.mcap``; tests/test_pipeline_golden.py replays the same log
with the same config and compares through ``uvs diff`` (diff_outputs). Regenerate only after a
deliberate change of the numbers, and say why in the commit message.

``render_log`` is also the tests' way of making small logs with known ground truth: the camera
moves on a straight line of eye/look-at points (SPEC §5 conventions) from ``start`` to ``goal``,
seen through an upper-triangular A with skew.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TARGET = ROOT / "fixtures" / "targets" / "two_face_charuco.yaml"
LOGS = ROOT / "fixtures" / "logs"
GOLDEN = ROOT / "fixtures" / "golden"

# SPEC §5 example scene: the true A (skew a12 = 4) and the rig placement.
A_TRUE = np.array([[800.0, 4.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])
RIG = {
    "A": dict(center=(0.16, 0.0, 0.0), x_axis=(0.707, 0.707, 0.0), y_axis=(0.707, -0.707, 0.0)),
    "B": dict(center=(0.0, 0.0, 0.16), x_axis=(0.0, 0.707, 0.707), y_axis=(0.0, 0.707, -0.707)),
}
START = dict(eye=(0.75, 0.18, 0.55), look_at=(0.05, 0.03, 0.10))
GOAL = dict(eye=(0.62, 0.0, 0.62), look_at=(0.08, 0.0, 0.08))
STAMP0_NS = 1_700_000_000_000_000_000


@dataclass
class RenderedLog:
    path: Path
    stamps_ns: list[int]
    poses: list[tuple[np.ndarray, np.ndarray]]  # (R_cam_world, t_cam_world) per frame
    A: np.ndarray
    size: tuple[int, int]


def placements():
    from uvs_cli.sim.render import BoardPlacement

    return {k: BoardPlacement(**v) for k, v in RIG.items()}


def trajectory(n: int, start: dict = START, goal: dict = GOAL) -> list[tuple[np.ndarray, np.ndarray]]:
    """n camera poses, eye and look-at moving linearly from start to goal (last = goal)."""
    from uvs_cli.sim.render import look_at

    poses = []
    for s in np.linspace(0.0, 1.0, n):
        eye = (1 - s) * np.asarray(start["eye"]) + s * np.asarray(goal["eye"])
        at = (1 - s) * np.asarray(start["look_at"]) + s * np.asarray(goal["look_at"])
        poses.append(look_at(eye, at))
    return poses


def image_msg(img: np.ndarray, stamp_ns: int, encoding: str, frame_id: str = "camera") -> dict:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    h, w = img.shape[:2]
    ch = 1 if img.ndim == 2 else img.shape[2]
    return {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id},
            "height": h, "width": w, "encoding": encoding, "is_bigendian": 0, "step": w * ch,
            "data": np.ascontiguousarray(img).reshape(-1)}


def render_log(path: Path, n: int = 12, size: tuple[int, int] = (640, 480), rate: float = 30.0,
               noise: float = 1.0, seed: int = 0, encoding: str = "mono8", A: np.ndarray = A_TRUE,
               topic: str = "/camera/image_raw", extra_topic: bool = True,
               corrupt: set[int] = frozenset(), repeat: int = 1) -> RenderedLog:
    """Render an n-frame ROS 2 family MCAP of the rig; frame k at STAMP0 + k/rate.

    ``corrupt``: frame indices whose Image data is truncated (a bad image). ``extra_topic`` adds a
    non-image message between frames so the byte-for-byte copy covers other channels too.
    ``repeat`` > 1 writes each rendered frame that many times (cheap long logs).
    """
    import cv2

    from uvs_cli.logs.writer import OutputWriter
    from uvs_cli.sim.render import render_rig
    from uvs_cli.vision.target import load_target

    target = load_target(TARGET)
    rng = np.random.default_rng(seed)
    poses = trajectory(n)
    stamps, all_poses = [], []
    path = Path(path)
    with OutputWriter(path, "ros2", compression="zstd") as w:
        k = 0
        for R, t in poses:
            gray = render_rig(target, placements(), A, R, t, size, noise, rng)
            img = cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB) if encoding == "rgb8" else gray
            for _ in range(repeat):
                stamp = STAMP0_NS + int(round(k * 1e9 / rate))
                msg = image_msg(img, stamp, encoding)
                if k in corrupt:
                    msg["data"] = msg["data"][: len(msg["data"]) // 3]
                w.write_message(topic, "sensor_msgs/msg/Image", msg, stamp + 1_000_000)
                if extra_topic:
                    w.write_message("/rig/temperature", "std_msgs/msg/Float64",
                                    {"data": 20.0 + 0.1 * k}, stamp + 2_000_000)
                stamps.append(stamp)
                all_poses.append((R, t))
                k += 1
    return RenderedLog(path, stamps, all_poses, np.asarray(A, float), size)


def write_config(path: Path, target: Path | str = TARGET, **extra) -> Path:
    """A SPEC §5 config for the rendered scene; bounds enclose A_TRUE. ``target`` is written as
    given (a relative one is relative to the config file)."""
    import yaml

    cfg = {
        "target": str(target),
        "desired": "last",
        "bounds": {"a11": [600, 1000], "a22": [600, 1000], "a12_max": 10, "a13_max": 400,
                   "a23_max": 300},
        "gains": {"rotation": {"k11": 1.0, "k22": 1.0, "k33": 1.0, "margin": 1.1},
                  "translation": {"kv": [0.002, 0.002, 1.0]},
                  "adaptation": {"gamma1": 1.0e-13, "gamma2": 1.0e-13, "gamma3": 1.0e-7}},
    }
    cfg.update(extra)
    Path(path).write_text(yaml.safe_dump(cfg, sort_keys=False))
    return Path(path)


FIXTURES = {  # name -> how to (re)make the log when it is ours to make
    "rendered_small": dict(n=12, size=(640, 480), corrupt={5}),
}


def golden_out(name: str) -> Path:
    """Not *.uvs.mcap: .gitignore drops replay outputs, and the golden ones must be committed."""
    return GOLDEN / f"{name}.golden.mcap"


def golden_config(name: str) -> Path:
    return GOLDEN / f"{name}.config.yaml"


def make_golden(name: str, log: Path) -> Path:
    from uvs_cli.config import load_config
    from uvs_cli.pipeline import ReplayOptions, replay

    cfg_path = golden_config(name)
    if not cfg_path.exists():  # relative target: valid wherever the repo is checked out
        write_config(cfg_path, target="../targets/two_face_charuco.yaml")
    out = golden_out(name)
    s = replay(ReplayOptions(log=log, config=load_config(cfg_path), out=out, jobs=2))
    print(f"{out.relative_to(ROOT)}: {s.frames} frames, {s.valid} valid, {s.invalid_by_status}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--render", action="store_true", help="re-render our own fixture logs")
    args = ap.parse_args(argv)
    LOGS.mkdir(parents=True, exist_ok=True)
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for name, kw in FIXTURES.items():
        log = LOGS / f"{name}.mcap"
        if args.render or not log.exists():
            render_log(log, **kw)
            print(f"rendered {log.relative_to(ROOT)}")
        make_golden(name, log)
    approach = LOGS / "approach.mcap"  # the simulator's fixture, when it has landed
    if approach.exists() and (GOLDEN / "approach.config.yaml").exists():
        make_golden("approach", approach)
    return 0


if __name__ == "__main__":
    sys.exit(main())
