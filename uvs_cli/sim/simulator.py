"""`uvs simulate`: closed-loop synthetic logs with ground truth (SPEC §5 `simulation:`, §6).

Each step renders the rig from the current *true* camera pose with the *true* A, runs the very
per-frame computation of `uvs replay` on the image (detection, tracking, measurement, Controller),
writes image, commands and ground truth, and moves the camera on SE(3) by the exponential map
under the commanded (v_c, ω_c) for 1/rate seconds.

The true A is used only to render and is written once, to ``/sim/intrinsics``; nothing on the
controller path reads it (guarded by tests/sim/test_simulator_replay.py).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from uvs_cli.errors import ConfigError
from uvs_cli.geometry.se3 import integrate_pose
from uvs_cli.sim.scenario import (
    WorldPose,
    hamilton_quaternion,
    pose_errors,
    pose_of_current_in_desired,
    relative_pose,
    world_pose_from_relative,
)

__all__ = ["SimSetup", "Faults", "SimSummary", "simulate", "run_simulation", "setup_from_config",
           "rig_visible", "read_camera_poses", "rotation_from_hamilton"]

IMAGE_TOPIC = "/camera/image_raw"
COMPRESSED_TOPIC = "/camera/image_raw/compressed"
POSE_TOPIC = "/sim/camera_pose"
INTRINSICS_TOPIC = "/sim/intrinsics"
DESIRED_TOPIC = "/sim/desired_image"
CAMERA_INFO_NAME = "camera_info"
COMPRESSED_SUFFIX = "/compressed"
FRAME_ID = "camera"
# a fixed, plausible epoch so logs are byte-reproducible (2023-11-14T22:13:20Z)
T0_NS = 1_700_000_000 * 1_000_000_000


@dataclass(frozen=True)
class Faults:
    """Injected faults (times in seconds from the first frame).

    gaps: frames with t in [t0, t1) are never recorded and the camera holds still (a robot's
    command watchdog), so the next frame arrives after a gap > max_gap.
    blur: frames with t in [t0, t1) are Gaussian-blurred with the given sigma (pixels).
    corrupt: frames nearest these times are written with undecodable image bytes.
    """

    gaps: tuple[tuple[float, float], ...] = ()
    blur: tuple[tuple[float, float, float], ...] = ()
    corrupt: tuple[float, ...] = ()


@dataclass(frozen=True)
class SimSetup:
    """Everything the simulator needs besides the controller configuration."""

    target: Any                       # vision.target.Target
    placements: dict                  # board name -> render.BoardPlacement
    A: np.ndarray                     # true intrinsics (never shown to the controller)
    size: tuple[int, int]             # (w, h)
    noise: float                      # std of additive image noise, grey levels
    start: WorldPose
    desired: WorldPose
    rate: float                       # Hz
    duration: float                   # s
    faults: Faults = field(default_factory=Faults)
    image_format: str = "png"         # compressed images: png (lossless) or jpeg
    jpeg_quality: int = 90


@dataclass
class SimSummary:
    out: Path
    format: str
    seed: int
    frames: int
    valid: int
    final_rotation_error_deg: float
    final_translation_error_m: float
    final_e_norm: float | None
    final_qv_norm: float | None
    seconds: float
    topic: str = ""              # the image topic written
    camera_info_topic: str = ""  # its CameraInfo beside it ("" when not written)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        return d


# ---------------------------------------------------------------------------- configuration


def _get(obj: Any, key: str, default: Any = None) -> Any:
    return default if obj is None else getattr(obj, key, default)


def _camera_pose(spec: Any) -> WorldPose:
    """SPEC §5 camera from eye and look_at (z toward look_at, x = unit(z × up), up = +z)."""
    from uvs_cli.sim.render import look_at

    R, t = look_at(np.asarray(spec.eye, float), np.asarray(spec.look_at, float))
    return WorldPose(np.asarray(R, float), np.asarray(t, float))


def setup_from_config(config: Any) -> SimSetup:
    """SimSetup from a loaded Config's ``simulation`` section (SPEC §5), validated by uvs_cli.config.

    Faults and the jpeg encoding are not config keys: tools/make_fixtures.py sets them with
    ``dataclasses.replace`` on the result.
    """
    from uvs_cli.sim.render import BoardPlacement

    sim = config.require_simulation()
    target = config.load_target()  # also checks that every board has a placement
    placements = {
        b.name: BoardPlacement(*(tuple(np.asarray(getattr(sim.rig[b.name], k), float).tolist())
                                 for k in ("center", "x_axis", "y_axis")))
        for b in target.boards
    }
    return SimSetup(
        target=target,
        placements=placements,
        A=np.asarray(sim.camera.intrinsics, float),
        size=(int(sim.camera.size[0]), int(sim.camera.size[1])),
        noise=float(sim.camera.noise),
        start=_camera_pose(sim.start),
        desired=_camera_pose(sim.desired),
        rate=float(sim.rate),
        duration=float(sim.duration),
    )


# ---------------------------------------------------------------------------- messages


def _header(stamp_ns: int) -> dict:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": FRAME_ID}


def _image_msg(gray: np.ndarray, stamp_ns: int) -> dict:
    h, w = gray.shape
    return {"header": _header(stamp_ns), "height": h, "width": w, "encoding": "mono8",
            "is_bigendian": 0, "step": w, "data": np.ascontiguousarray(gray).tobytes()}


def _encode(gray: np.ndarray, image_format: str, jpeg_quality: int = 90) -> bytes:
    ext, params = (".png", [cv2.IMWRITE_PNG_COMPRESSION, 9]) if image_format == "png" else (
        ".jpg", [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    ok, buf = cv2.imencode(ext, gray, params)
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 gray image
        raise RuntimeError("image encoding failed")
    return buf.tobytes()


def _compressed_msg(data: bytes, image_format: str, stamp_ns: int) -> dict:
    return {"header": _header(stamp_ns), "format": image_format, "data": data}


def _pose_msg(R_cur_des: np.ndarray, x_f: np.ndarray, stamp_ns: int) -> dict:
    R_des_cur, c = pose_of_current_in_desired(R_cur_des, x_f)
    q = hamilton_quaternion(R_des_cur)
    return {"header": {**_header(stamp_ns), "frame_id": "desired_camera"},
            "pose": {"position": {"x": float(c[0]), "y": float(c[1]), "z": float(c[2])},
                     "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]),
                                     "w": float(q[3])}}}


def _intrinsics_msg(A: np.ndarray, size: tuple[int, int], stamp_ns: int) -> dict:
    w, h = size
    P = np.hstack([A, np.zeros((3, 1))])
    return {"header": _header(stamp_ns), "height": h, "width": w, "distortion_model": "plumb_bob",
            "d": [0.0] * 5, "k": [float(x) for x in A.reshape(-1)],
            "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], "p": [float(x) for x in P.reshape(-1)],
            "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def image_topic_for(topic: str, compressed: bool) -> str:
    """The image topic named by what it holds (image_transport's convention): raw images never on
    a ``.../compressed`` topic, compressed ones always on one. ``topic`` is the config's."""
    base = topic[: -len(COMPRESSED_SUFFIX)] if topic.endswith(COMPRESSED_SUFFIX) else topic
    return base + COMPRESSED_SUFFIX if compressed else base


def camera_info_topic(image_topic: str) -> str:
    """``<namespace>/camera_info`` beside ``<namespace>/image_raw[/compressed]``, as a camera
    driver publishes it (``/camera/image_raw/compressed`` -> ``/camera/camera_info``)."""
    base = image_topic_for(image_topic, False)
    namespace = base.rsplit("/", 1)[0]
    return f"{namespace}/{CAMERA_INFO_NAME}"


# ---------------------------------------------------------------------------- the loop


def _frame_times(setup: SimSetup) -> list[tuple[int, int]]:
    """(k, stamp_ns) of every simulated step; stamps are exact integers in ns."""
    n = int(round(setup.duration * setup.rate)) + 1
    return [(k, T0_NS + int(round(k * 1e9 / setup.rate))) for k in range(n)]


def _in(t: float, spans) -> bool:
    return any(s[0] <= t < s[1] for s in spans)


def _render(setup: SimSetup, pose: WorldPose, rng: np.random.Generator) -> np.ndarray:
    from uvs_cli.sim.render import render_rig

    return render_rig(setup.target, setup.placements, setup.A, pose.R_cam_world, pose.t_cam_world,
                      setup.size, setup.noise, rng)


def run_simulation(
    setup: SimSetup,
    config: Any,
    out: Path,
    fmt: str = "mcap",
    seed: int = 0,
    compressed: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
    force: bool = False,
    camera_info: bool = True,
) -> SimSummary:
    """The closed loop; ``config`` is the loaded Config (controller gains, estimator, ...).

    ``camera_info``: also write the true K on ``<namespace>/camera_info`` beside every image (a
    camera driver's CameraInfo); the controller never reads it, ``uvs init`` turns it into bounds.

    Per frame k (t_k = k / rate): render at the true pose, write the image, run the replay's
    step on the written message, write /sim/camera_pose, then integrate (v_c, ω_c) over 1/rate.
    """
    from uvs_cli.logs.outputs import output_log, refuse_existing
    from uvs_cli.logs.writer import OutputWriter
    from uvs_cli.sim.servo import ServoLoop, raw_message

    if fmt not in ("mcap", "rosbag1", "rosbag2"):
        raise ConfigError(f"{out}: unknown format {fmt!r} (mcap, rosbag1 or rosbag2)")
    t_start = time.perf_counter()
    out = Path(out)
    rng = np.random.default_rng(seed)
    family = "ros1" if fmt == "rosbag1" else "ros2"
    faults = setup.faults
    times = _frame_times(setup)
    corrupt_k = {int(round(tc * setup.rate)) for tc in faults.corrupt}
    if compressed:
        topic, type_name = COMPRESSED_TOPIC, "sensor_msgs/msg/CompressedImage"
    else:
        topic, type_name = IMAGE_TOPIC, "sensor_msgs/msg/Image"
    # the config's topic, when it names one, so that `uvs replay` with the same config finds it;
    # with /compressed added or removed so that the name says what the topic holds
    topic = image_topic_for(str(_get(config, "topic", None) or topic), compressed)
    info_topic = camera_info_topic(topic)

    def image_msg(gray: np.ndarray, stamp_ns: int, corrupt: bool = False) -> dict:
        if not compressed:
            return _image_msg(gray, stamp_ns)
        data = _encode(gray, setup.image_format, setup.jpeg_quality)
        if corrupt:  # a damaged transfer: garbled header and a truncated body
            data = bytes(b ^ 0x5A for b in data[:64]) + data[64: len(data) // 2]
        return _compressed_msg(data, setup.image_format, stamp_ns)

    R_cur_des, x_f = relative_pose(setup.start, setup.desired)
    frames = valid = 0
    last = None
    errors = pose_errors(R_cur_des, x_f)
    estimator = str(_get(config, "estimator", "best"))
    metadata = {"estimator": estimator, "config_sha256": _get(config, "sha256", ""),
                "target_sha256": getattr(setup.target, "sha256", ""), "desired": DESIRED_TOPIC,
                "topic": topic, "simulated": f"seed={seed}"}
    refuse_existing(out, fmt, force)
    with output_log(out, fmt, force) as (mcap_path, _):
        with OutputWriter(mcap_path, family, shown_as=out) as w:
            loop = ServoLoop(config, setup.target, w, estimator, metadata)
            t0_ns = times[0][1]
            w.write_message(INTRINSICS_TOPIC, "sensor_msgs/msg/CameraInfo",
                            _intrinsics_msg(setup.A, setup.size, t0_ns), t0_ns)
            des_msg = image_msg(_render(setup, setup.desired, rng), t0_ns)
            w.write_message(DESIRED_TOPIC, type_name, des_msg, t0_ns)
            loop.set_desired(raw_message(w, DESIRED_TOPIC, type_name, des_msg, t0_ns))
            for k, stamp_ns in times:
                t = (stamp_ns - t0_ns) * 1e-9
                pose = world_pose_from_relative(R_cur_des, x_f, setup.desired)
                gray = _render(setup, pose, rng)
                if _in(t, faults.gaps):
                    continue  # not recorded; the robot's watchdog holds the camera still
                for t_a, t_b, sigma in faults.blur:
                    if t_a <= t < t_b:
                        gray = cv2.GaussianBlur(gray, (0, 0), sigma)
                msg = image_msg(gray, stamp_ns, corrupt=k in corrupt_k)
                w.write_message(topic, type_name, msg, stamp_ns)
                if camera_info:  # one per image, as a driver does; only `uvs init` reads it
                    w.write_message(info_topic, "sensor_msgs/msg/CameraInfo",
                                    _intrinsics_msg(setup.A, setup.size, stamp_ns), stamp_ns)
                w.write_message(POSE_TOPIC, "geometry_msgs/msg/PoseStamped",
                                _pose_msg(R_cur_des, x_f, stamp_ns), stamp_ns)
                res, _ = loop.step(raw_message(w, topic, type_name, msg, stamp_ns, frames))
                frames += 1
                valid += int(res.valid)
                last = res
                errors = pose_errors(R_cur_des, x_f)
                R_cur_des, x_f = integrate_pose(R_cur_des, x_f, np.asarray(res.v_c, float),
                                                np.asarray(res.omega_c, float), 1.0 / setup.rate)
                if on_progress:
                    on_progress(k + 1, len(times))
    return SimSummary(
        out=out, format=fmt, seed=seed, frames=frames, valid=valid,
        final_rotation_error_deg=errors[0], final_translation_error_m=errors[1],
        final_e_norm=float(np.linalg.norm(last.e)) if last is not None and last.valid else None,
        final_qv_norm=float(np.linalg.norm(last.qv)) if last is not None and last.valid else None,
        seconds=time.perf_counter() - t_start,
        topic=topic, camera_info_topic=info_topic if camera_info else "",
    )


def simulate(config: Any, out: Path, fmt: str = "mcap", seed: int = 0, compressed: bool = False,
             on_progress: Callable[[int, int], None] | None = None, force: bool = False) -> SimSummary:
    """`uvs simulate -c CONFIG -o LOG [--format] [--seed] [--compressed]` (SPEC §6).

    ``on_progress(done, total)`` after every simulated frame (for the CLI's progress bar)."""
    return run_simulation(setup_from_config(config), config, Path(out), fmt, seed, compressed, on_progress,
                          force=force)


# ---------------------------------------------------------------------------- ground truth helpers


def rig_visible(setup: SimSetup, pose: WorldPose, margin: float = 20.0) -> bool:
    """Every chessboard corner of every board in front of the camera and ``margin`` px inside."""
    from uvs_cli.sim.render import project_corners

    uv = np.vstack(project_corners(setup.target, setup.placements, setup.A,
                                   pose.R_cam_world, pose.t_cam_world))
    w, h = setup.size
    return bool(np.all(np.isfinite(uv)) and uv[:, 0].min() > margin and uv[:, 0].max() < w - margin
                and uv[:, 1].min() > margin and uv[:, 1].max() < h - margin)


def read_camera_poses(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps_ns (n,), R_des_cur (n,3,3), c (n,3)) of /sim/camera_pose in a simulated log."""
    from uvs_cli.logs.readback import read_derived

    msgs = read_derived(Path(path))[POSE_TOPIC]
    stamps = np.array([m["header"]["stamp"]["sec"] * 1_000_000_000 + m["header"]["stamp"]["nanosec"]
                       for m in msgs], dtype=np.int64)
    c = np.array([[m["pose"]["position"][k] for k in "xyz"] for m in msgs], float)
    q = np.array([[m["pose"]["orientation"][k] for k in "xyzw"] for m in msgs], float)
    return stamps, np.array([rotation_from_hamilton(x) for x in q]), c


def rotation_from_hamilton(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a ROS (x, y, z, w) unit quaternion."""
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
