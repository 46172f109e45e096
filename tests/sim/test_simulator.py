"""uvs simulate: pose bookkeeping, what each channel holds, determinism (short runs, real files)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
import sympy as sp

from uvs_cli.config import load_config
from uvs_cli.geometry.se3 import integrate_pose
from uvs_cli.logs.readback import read_derived
from uvs_cli.sim.render import look_at, render_rig
from uvs_cli.sim.scenario import (
    WorldPose,
    hamilton_quaternion,
    pose_errors,
    pose_of_current_in_desired,
    relative_pose,
    world_pose_from_relative,
)
from uvs_cli.sim.simulator import (
    DESIRED_TOPIC,
    INTRINSICS_TOPIC,
    read_camera_poses,
    rotation_from_hamilton,
    run_simulation,
    setup_from_config,
)

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "fixtures" / "configs" / "approach.yaml"


def _rot(axis, angle) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * angle)[0]


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIG)


@pytest.fixture(scope="module")
def short_log(cfg, tmp_path_factory):
    """0.4 s at 10 Hz (5 frames) of the approach scene, raw mono8 images, noise-free."""
    setup = dataclasses.replace(setup_from_config(cfg), duration=0.4, noise=0.0)
    out = tmp_path_factory.mktemp("sim") / "short.mcap"
    summary = run_simulation(setup, cfg, out, seed=3)
    return setup, out, summary


# ------------------------------------------------------------------------------ pose algebra


def test_relative_pose_maps_desired_coordinates_to_current():
    """SPEC §1: X = R X* + x_f for any world point, from the two cameras' world poses."""
    rng = np.random.default_rng(0)
    cur = WorldPose(_rot(rng.normal(size=3), 0.7), rng.normal(size=3))
    des = WorldPose(_rot(rng.normal(size=3), 0.4), rng.normal(size=3))
    R, x_f = relative_pose(cur, des)
    Xw = rng.normal(size=(10, 3))
    X_cur = Xw @ cur.R_cam_world.T + cur.t_cam_world
    X_des = Xw @ des.R_cam_world.T + des.t_cam_world
    np.testing.assert_allclose(X_des @ R.T + x_f, X_cur, atol=1e-12)
    back = world_pose_from_relative(R, x_f, des)
    np.testing.assert_allclose(back.R_cam_world, cur.R_cam_world, atol=1e-12)
    np.testing.assert_allclose(back.t_cam_world, cur.t_cam_world, atol=1e-12)


def test_pose_of_current_in_desired_is_camera_centre_and_orientation():
    """(Rᵀ, -Rᵀ x_f): the current camera centre in F* coordinates, identity at the goal."""
    rng = np.random.default_rng(1)
    cur = WorldPose(_rot(rng.normal(size=3), 0.3), rng.normal(size=3))
    des = WorldPose(_rot(rng.normal(size=3), 0.5), rng.normal(size=3))
    R, x_f = relative_pose(cur, des)
    R_dc, c = pose_of_current_in_desired(R, x_f)
    centre_world = -cur.R_cam_world.T @ cur.t_cam_world
    np.testing.assert_allclose(c, des.R_cam_world @ centre_world + des.t_cam_world, atol=1e-12)
    # axes of F expressed in F*: R_des_world R_cur_worldᵀ
    np.testing.assert_allclose(R_dc, des.R_cam_world @ cur.R_cam_world.T, atol=1e-12)
    R0, c0 = pose_of_current_in_desired(*relative_pose(des, des))
    np.testing.assert_allclose(R0, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(c0, 0.0, atol=1e-15)


def test_hamilton_quaternion_against_sympy():
    """ROS quaternion (x,y,z,w) of R: the symbolic Hamilton rotation of it gives R back."""
    x, y, z, w = sp.symbols("x y z w", real=True)
    Rq = sp.Matrix([[1 - 2 * (y**2 + z**2), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x**2 + z**2), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x**2 + y**2)]])
    f = sp.lambdify((x, y, z, w), Rq, "numpy")
    rng = np.random.default_rng(2)
    for angle in (1e-9, 0.3, 2.0, np.pi - 1e-7, np.pi):
        R = _rot(rng.normal(size=3), angle)
        q = hamilton_quaternion(R)
        assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        np.testing.assert_allclose(np.array(f(*q), float), R, atol=1e-12)
        np.testing.assert_allclose(rotation_from_hamilton(q), R, atol=1e-12)
    # a rotation of +90° about z is (0, 0, sin 45°, cos 45°)
    np.testing.assert_allclose(hamilton_quaternion(_rot([0, 0, 1], np.pi / 2)),
                               [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-15)


# ------------------------------------------------------------------------------ the log


def test_channels_and_ground_truth(cfg, short_log):
    setup, out, summary = short_log
    d = read_derived(out)
    assert summary.frames == 5 and len(d["/uvs/cmd"]) == 5 and len(d["/uvs/state"]) == 5
    assert len(d["/uvs/annotations"]) == 5 and len(d["/sim/camera_pose"]) == 5
    assert len(d[INTRINSICS_TOPIC]) == 1 and len(d[DESIRED_TOPIC]) == 1
    # /sim/intrinsics is the true A of the config (the controller never sees it)
    np.testing.assert_array_equal(np.reshape(d[INTRINSICS_TOPIC][0]["k"], (3, 3)),
                                  cfg.simulation.camera.intrinsics)
    # frame 0 of /sim/camera_pose is the configured start seen from the configured desired pose,
    # recomputed here from eye/look_at alone
    Rs, ts = look_at(cfg.simulation.start.eye, cfg.simulation.start.look_at)
    Rd, td = look_at(cfg.simulation.desired.eye, cfg.simulation.desired.look_at)
    stamps, R_dc, c = read_camera_poses(out)
    np.testing.assert_allclose(R_dc[0], Rd @ Rs.T, atol=1e-12)
    np.testing.assert_allclose(c[0], Rd @ cfg.simulation.start.eye + td, atol=1e-12)
    assert np.all(np.diff(stamps) == 100_000_000)


def test_pose_follows_the_commands(short_log):
    """pose(k+1) = exact SE(3) step of pose(k) under /uvs/cmd(k) for 1/rate."""
    setup, out, _ = short_log
    d = read_derived(out)
    _, R_dc, c = read_camera_poses(out)
    for k in range(len(c) - 1):
        R = R_dc[k].T
        x_f = -R @ c[k]
        tw = d["/uvs/cmd"][k]["twist"]
        v = np.array([tw["linear"][a] for a in "xyz"])
        w = np.array([tw["angular"][a] for a in "xyz"])
        R1, x1 = integrate_pose(R, x_f, v, w, 1.0 / setup.rate)
        np.testing.assert_allclose(R1.T, R_dc[k + 1], atol=1e-9)
        np.testing.assert_allclose(-R1.T @ x1, c[k + 1], atol=1e-9)
    # the loop moves the camera toward the goal
    first = pose_errors(R_dc[0].T, -R_dc[0].T @ c[0])
    last = pose_errors(R_dc[-1].T, -R_dc[-1].T @ c[-1])
    assert last[0] < first[0] and last[1] < first[1]


def test_images_are_renders_at_the_true_pose(short_log):
    """Noise-free: each recorded image is render_rig at the /sim/camera_pose of its frame, the
    desired image the render at the desired pose."""
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    setup, out, _ = short_log
    ts = get_typestore(Stores.ROS2_HUMBLE)
    _, R_dc, c = read_camera_poses(out)
    images = {}
    with open(out, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=True):
            if schema.name == "sensor_msgs/msg/Image":
                m = ts.deserialize_cdr(msg.data, schema.name)
                images.setdefault(channel.topic, []).append(np.asarray(m.data).reshape(m.height, m.width))
    cam = [t for t in images if t != DESIRED_TOPIC]
    assert len(cam) == 1 and len(images[cam[0]]) == 5

    def render(pose: WorldPose) -> np.ndarray:
        return render_rig(setup.target, setup.placements, setup.A, pose.R_cam_world,
                          pose.t_cam_world, setup.size, 0.0, None)

    np.testing.assert_array_equal(images[DESIRED_TOPIC][0], render(setup.desired))
    for k in (0, 4):
        R = R_dc[k].T
        pose = world_pose_from_relative(R, -R @ c[k], setup.desired)
        np.testing.assert_array_equal(images[cam[0]][k], render(pose))


def test_deterministic_for_a_seed(cfg, tmp_path):
    """Same seed: identical file bytes; another seed: other noise, so other images."""
    setup = dataclasses.replace(setup_from_config(cfg), duration=0.1)
    a, b, other = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    run_simulation(setup, cfg, a, seed=7, compressed=True)
    run_simulation(setup, cfg, b, seed=7, compressed=True)
    run_simulation(setup, cfg, other, seed=8, compressed=True)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != other.read_bytes()


def test_bad_format_is_a_config_error(cfg, tmp_path):
    from uvs_cli.errors import UvsError

    with pytest.raises(UvsError, match="unknown format"):
        run_simulation(setup_from_config(cfg), cfg, tmp_path / "x.mcap", fmt="avi")
    assert not (tmp_path / "x.mcap").exists()


def test_every_format_holds_the_same_run(cfg, tmp_path):
    """--format mcap | rosbag1 | rosbag2: the same frames (pixels, stamps), readable by open_log."""
    from uvs_cli.logs.reader import open_log

    setup = dataclasses.replace(setup_from_config(cfg), duration=0.2)
    paths = {"mcap": tmp_path / "s.mcap", "rosbag1": tmp_path / "s.bag", "rosbag2": tmp_path / "s_ros2"}
    for fmt, p in paths.items():
        run_simulation(setup, cfg, p, fmt=fmt, seed=5, compressed=True)
    ref = None
    for fmt, p in paths.items():
        log = open_log(p)
        assert log.family == ("ros1" if fmt == "rosbag1" else "ros2")
        frames = [(f.stamp_ns, f.image) for f in log.iter_frames(cfg.topic)]
        assert len(frames) == 3 and all(im is not None for _, im in frames)
        if ref is None:
            ref = frames
        else:
            assert [s for s, _ in frames] == [s for s, _ in ref]
            for (_, a), (_, b) in zip(frames, ref):
                np.testing.assert_array_equal(a, b)
