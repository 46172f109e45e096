"""The logs bench_replay.py and its companions time and score: two ChArUco rigs rendered at
800×600 through a bench approach (tools/make_golden.py's trajectory, with A_BENCH), as 90-frame
rgb8 and JPEG logs and a 900-frame JPEG log, each made once in bench/out with its config."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
RESULTS = ROOT / "bench" / "results" / "replay.md"
N_FRAMES, N_LONG, SIZE = 90, 900, (800, 600)
A_BENCH = np.array([[1000.0, 4.0, 410.0], [0.0, 975.0, 295.0], [0.0, 0.0, 1.0]])  # SPEC A × 1.25
RIGS = {"two-face 6×6 DICT_5X5_100": ("rig", ROOT / "fixtures" / "targets" / "two_face_charuco.yaml"),
        "two-board 7×5 DICT_4X4_50": ("rig7x5", ROOT / "bench" / "targets" / "two_board_7x5.yaml")}
RGB_TOPIC, JPEG_TOPIC = "/camera/image_raw", "/camera/image_raw/compressed"


def tools():
    sys.path.insert(0, str(ROOT / "tools"))
    import make_golden  # noqa: E402

    return make_golden



def config_for(stem: str, target: Path) -> Path:
    mg = tools()
    path = OUT / f"{stem}_bench.yaml"
    if not path.exists():
        OUT.mkdir(parents=True, exist_ok=True)
        mg.write_config(path, target=target.resolve(),
                        bounds={"a11": [700, 1300], "a22": [700, 1300], "a12_max": 10,
                                "a13_max": 500, "a23_max": 400})
    return path


def make_log(path: Path, target_path: Path, n: int, jpeg: bool, poses: list | None = None) -> None:
    """Render ``n`` frames of the bench approach of the rig in ``target_path`` (once; ``poses``:
    another scene's camera poses instead)."""
    if path.exists():
        return
    import cv2

    from uvs_cli.logs.messages import header_dict
    from uvs_cli.logs.writer import OutputWriter
    from uvs_cli.sim.render import render_rig
    from uvs_cli.vision.target import load_target

    mg = tools()
    OUT.mkdir(parents=True, exist_ok=True)
    target = load_target(target_path)
    rng = np.random.default_rng(1)
    tmp = path.with_suffix(".part")
    with OutputWriter(tmp, "ros2", compression="none") as w:
        for k, (R, t) in enumerate(mg.trajectory(n) if poses is None else poses):
            gray = render_rig(target, mg.placements(), A_BENCH, R, t, SIZE, 1.0, rng)
            stamp = mg.STAMP0_NS + int(round(k * 1e9 / 30))
            if jpeg:
                ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
                w.write_message(JPEG_TOPIC, "sensor_msgs/msg/CompressedImage",
                                {"header": header_dict(stamp, "camera"), "format": "jpeg", "data": jpg.tobytes()},
                                stamp)
            else:
                w.write_message(RGB_TOPIC, "sensor_msgs/msg/Image",
                                mg.image_msg(cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB), stamp, "rgb8"), stamp)
    tmp.rename(path)


def logs() -> list[dict]:
    """Every bench log: {rig, kind (short/long), encoding, path, config, topic}."""
    out = []
    for rig, (stem, target) in RIGS.items():
        cfg = config_for(stem, target)
        for kind, n, jpeg in (("short", N_FRAMES, False), ("short", N_FRAMES, True), ("long", N_LONG, True)):
            enc = "jpeg" if jpeg else "rgb8"
            path = OUT / f"{stem}_{n}_{enc}.mcap"
            make_log(path, target, n, jpeg)
            out.append({"rig": rig, "kind": kind, "encoding": enc, "path": path, "config": cfg, "frames": n,
                        "topic": JPEG_TOPIC if jpeg else RGB_TOPIC})
    return out
