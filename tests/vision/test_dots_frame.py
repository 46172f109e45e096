"""A kind: dots target given in a later frame than the first (``frame: last``), as a user clicks
dots that come into view only part-way through a log: the dots are followed back to the
desired frame and the replay measures against the true rotation. Rendered dark dots at the
grid points of three faces of a cube (each drawn as a disc at the true projection of its
centre, so its centroid is exact); in the early frames the right face's dots are not drawn."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from uvs_cli.config import load_config
from uvs_cli.logs.readback import read_derived
from uvs_cli.logs.writer import OutputWriter
from uvs_cli.replay.run import ReplayOptions, replay
from uvs_cli.sim.render_box import Box, orbit_poses, project_points, reference_target_dict
from uvs_cli.vision.dots_track import DotsCornerTracker, DotsSeed
from uvs_cli.vision.points_prepass import prepare_dots
from uvs_cli.vision.target import DotsTarget, load_target
from uvs_testing import make_golden, rotation_error_deg

MG = make_golden()

A = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
N = 16
HIDDEN = 5                  # the right face's dots are not drawn in frames 0..HIDDEN-1
BOX = Box()
ROT_TOL_DEG = 0.2           # as tests/replay/test_dots_replay.py (the same scene, given in frame 0)
BOUNDS = {"a11": [700, 900], "a22": [700, 900], "a12_max": 10, "a13_max": 400, "a23_max": 300}


def _render(uv: np.ndarray, rng: np.random.Generator, radius: float = 4.0) -> np.ndarray:
    import cv2
    ss = 8
    w, h = SIZE
    canvas = np.full((h * ss, w * ss), 210, np.uint8)
    for u, v in uv:
        if not np.isfinite(u):
            continue
        c = (int(round((ss * u + (ss - 1) / 2) * 256)), int(round((ss * v + (ss - 1) / 2) * 256)))
        cv2.circle(canvas, c, int(round(ss * radius * 256)), 40, -1, cv2.LINE_AA, 8)
    img = cv2.resize(canvas, SIZE, interpolation=cv2.INTER_AREA).astype(np.float64)
    img += rng.normal(0, 1.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _log(path, poses, names, hide: set[str]):
    frames = []
    with OutputWriter(path, "ros2", compression="zstd") as w:
        for k, (R, t) in enumerate(poses):
            uv = project_points(BOX, names, A, R, t)
            if k < HIDDEN:
                uv[[i for i, n in enumerate(names) if n in hide]] = np.nan
            img = _render(uv, np.random.default_rng(k))
            frames.append(img)
            stamp = 1_700_000_000_000_000_000 + int(round(k * 1e9 / 30))
            w.write_message("/camera/image_raw", "sensor_msgs/msg/Image", MG.image_msg(img, stamp, "mono8"), stamp)
    return frames


@pytest.fixture(scope="module", params=["all in view", "right face later"])
def scene(request, tmp_path_factory):
    d = tmp_path_factory.mktemp("dots_frame")
    poses = orbit_poses(N, sweep_deg=12, rise=0.05, approach=0.1)
    doc = reference_target_dict(BOX, A, *poses[-1], click_error_px=1.0, rng=np.random.default_rng(5),
                                frame="last")
    doc["kind"] = "dots"
    names = list(doc["points"])
    hide = {n for n in names if n.startswith("right")} if request.param != "all in view" else set()
    frames = _log(d / "dots.mcap", poses, names, hide)
    target = d / "dots.yaml"
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    return d, target, poses, frames, names, hide


def _replay(d, target, desired: str):
    cfg = MG.write_config(d / f"config_{desired}.yaml", target, bounds=BOUNDS, desired=desired)
    s = replay(ReplayOptions(log=d / "dots.mcap", config=load_config(cfg), out=d / f"out_{desired}.mcap", jobs=1))
    return s, read_derived(s.out)["/uvs/state"]


def test_dots_given_in_the_last_frame_are_followed_back_to_each_frame(scene):
    """The pre-pass's dots of every frame (followed back from the last) within 0.1 px of the
    true centres wherever a dot is drawn, and lost where it is not."""
    d, target, poses, frames, names, hide = scene
    t = load_target(target)
    assert isinstance(t, DotsTarget) and t.frame == "last"
    seeded, des = prepare_dots(t, ((k / 30, g) for k, g in enumerate(frames)), "first")
    assert isinstance(seeded.start, DotsSeed) and len(seeded.start.before) == 0   # desired = first
    seeded, des = prepare_dots(t, ((k / 30, g) for k, g in enumerate(frames)), "last")
    assert len(seeded.start.before) == N - 1
    tracker = DotsCornerTracker(seeded)
    hidden = np.array([n in hide for n in names])
    for k, g in enumerate(frames):
        xy = tracker.update(g).positions(t.n_points)
        true = project_points(BOX, names, A, *poses[k])
        seen = ~hidden if k < HIDDEN else np.ones(len(names), bool)
        assert np.isfinite(xy[seen]).all(), k
        assert np.max(np.linalg.norm(xy[seen] - true[seen], axis=1)) < 0.1, k
        assert not np.isfinite(xy[~seen]).any(), k


@pytest.mark.parametrize("desired", ["last", "first"])
def test_replay_of_dots_given_in_the_last_frame_matches_the_true_rotation(scene, desired):
    d, target, poses, frames, names, hide = scene
    s, states = _replay(d, target, desired)
    R_des = poses[-1 if desired == "last" else 0][0]
    # every frame with all the dots in view is valid; with the right face's dots out of view
    # the top and front faces still give four families
    assert s.frames == N and s.valid == N, s.invalid_by_status
    err = [rotation_error_deg(np.array(st["rbar"]).reshape(3, 3), poses[k][0] @ R_des.T, A)
           for k, st in enumerate(states)]
    assert max(err) < ROT_TOL_DEG, np.round(err, 3)
    assert rotation_error_deg(np.eye(3), poses[-1][0] @ poses[0][0].T, A) > 5.0   # a real rotation
