#!/usr/bin/env python3
"""Regenerate the golden replay fixtures — run explicitly, never from the tests.

    python tools/make_golden.py [approach faults] [--no-variants]

For each shipped fixture log (FIXTURES: the simulator's fixtures/logs/*.mcap and the config each is
replayed with) this writes ``fixtures/golden/<name>.golden.mcap``: the derived /uvs/* channels of
its replay, and beside it ``<name>.golden.yaml``: the tolerances it was checked with (uvs diff's
defaults) and the CPU dispatch variants (tools/dispatch.py) under which a fresh replay matched it
within them. A variant that does not hold makes it exit 1. tests/test_pipeline_golden.py replays
the same log with the same config and compares through ``uvs diff --tolerances <name>.golden.yaml``.
Regenerate only after a deliberate change of the numbers, and say why in the commit message.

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


# fixture log -> the config it is replayed with (both made by the simulator's tools/)
FIXTURES = {
    "approach": ("fixtures/logs/approach.mcap", "fixtures/configs/replay_approach.yaml"),
    "faults": ("fixtures/logs/faults.mcap", "fixtures/configs/faults.yaml"),
}


def golden_out(name: str) -> Path:
    """Not *.uvs.mcap: .gitignore drops replay outputs, and the golden ones must be committed."""
    return GOLDEN / f"{name}.golden.mcap"


def golden_meta(name: str) -> Path:
    """The tolerances and dispatch variants the golden file was checked with."""
    return GOLDEN / f"{name}.golden.yaml"


def replay_under(name: str, variant: str, out: Path) -> None:
    """Replay fixture ``name`` into ``out`` in a fresh process under dispatch ``variant``."""
    import subprocess

    sys.path.insert(0, str(ROOT / "tools"))
    import dispatch

    log, cfg = FIXTURES[name]
    r = subprocess.run([sys.executable, "-m", "uvs_cli", "replay", str(ROOT / log), "-c", str(ROOT / cfg),
                        "-o", str(out)], env=dispatch.environ(variant), capture_output=True, text=True)
    if r.returncode not in (0, 1):
        raise RuntimeError(f"replay of {name} under {variant} failed: {r.stderr.strip()}")


def check_variants(name: str, golden: Path, workdir: Path) -> dict[str, str]:
    """{variant: "held" | the diff report} for every dispatch variant this CPU can force."""
    sys.path.insert(0, str(ROOT / "tools"))
    import dispatch
    from uvs_cli.diff import diff_outputs

    out = {}
    for variant in dispatch.available():
        path = workdir / f"{name}.{variant}.mcap"
        replay_under(name, variant, path)
        res = diff_outputs(golden, path)
        out[variant] = "held" if res.equal else res.message
    return out


def write_meta(name: str, variants: dict[str, str]) -> None:
    import platform

    import cv2
    import yaml

    sys.path.insert(0, str(ROOT / "tools"))
    import dispatch
    from uvs_cli import __version__
    from uvs_cli.diff import DEFAULT_TOLERANCES

    meta = {
        "golden": golden_out(name).name,
        "made_with": {"uvs": __version__, "numpy": np.__version__, "opencv": cv2.__version__,
                      "python": platform.python_version(), "machine": platform.machine()},
        "tolerances": DEFAULT_TOLERANCES,
        "variants": {v: {"env": dispatch.VARIANTS[v], "result": r} for v, r in variants.items()},
    }
    golden_meta(name).write_text(
        "# Written by tools/make_golden.py: the tolerances this golden file was checked with (the\n"
        "# defaults of uvs diff, in each field's units) and the CPU dispatch variants under which a\n"
        "# fresh replay matched it within them. `uvs diff --tolerances` reads the tolerances key.\n"
        + yaml.safe_dump(meta, sort_keys=False, allow_unicode=True))


def derived_only(src: Path, dst: Path) -> None:
    """Copy the /uvs/* channels (with their schemas and channel metadata) of a replay output:
    all that `uvs diff` compares, without a second copy of the fixture's images in git."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile=make_reader(f).get_header().profile, library="uvs tools/make_golden.py")
        f.seek(0)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for sch, ch, m in make_reader(f).iter_messages(log_time_order=False):
            if not ch.topic.startswith("/uvs/"):
                continue
            if ch.id not in channels:
                if sch is not None and sch.id not in schemas:
                    schemas[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
                channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding,
                                                     schemas.get(sch.id, 0) if sch else 0, ch.metadata)
            w.add_message(channels[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()


def replay_fixture(name: str, out: Path, jobs: int = 2):
    """Replay fixture ``name`` into ``out`` exactly as the golden file was made."""
    from uvs_cli.config import load_config
    from uvs_cli.replay.run import ReplayOptions, replay

    log, cfg = FIXTURES[name]
    return replay(ReplayOptions(log=ROOT / log, config=load_config(ROOT / cfg), out=out, jobs=jobs))


def main(argv: list[str] | None = None) -> int:
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", default=list(FIXTURES), help="fixtures to regenerate")
    ap.add_argument("--no-variants", action="store_true",
                    help="skip the replays under the other CPU dispatch variants")
    args = ap.parse_args(argv)
    GOLDEN.mkdir(parents=True, exist_ok=True)
    status = 0
    for name in args.names:
        with tempfile.TemporaryDirectory() as d:
            s = replay_fixture(name, Path(d) / f"{name}.mcap")
            derived_only(s.out, golden_out(name))
            variants = {"default": "held"} if args.no_variants else check_variants(name, golden_out(name), Path(d))
        write_meta(name, variants)
        print(f"{golden_out(name).relative_to(ROOT)}: {s.frames} frames, {s.valid} valid, "
              f"invalid {s.invalid_by_status or '-'}, final |e| {s.final_e_norm}, "
              f"|qv| {s.final_qv_norm}")
        for v, r in variants.items():
            print(f"  {v}: {r}")
            status |= r != "held"
    return status


if __name__ == "__main__":
    sys.exit(main())
