"""A kind: dots target through `uvs replay`: dark dots at the grid points of three faces of a
cube, seen by a moving camera (each dot drawn as a disc at the true projection of its centre,
so its centroid is exact), against the true rotation."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from uvs_cli.config import load_config
from uvs_cli.errors import TargetError
from uvs_cli.logs.readback import read_derived
from uvs_cli.logs.writer import OutputWriter
from uvs_cli.replay.run import ReplayOptions, replay
from uvs_cli.sim.render_box import Box, orbit_poses, project_points, reference_target_dict
from uvs_cli.vision.target import DotsTarget, load_target
from uvs_cli.vision.target_kind import kind_of
from uvs_testing import make_golden, rotation_error_deg

MG = make_golden()

A = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
N = 20
BOX = Box()
SS = 8
# measured: at most 0.053° (median 0.020°) over the 20 frames (plane_parallax); about 4x that
ROT_TOL_DEG = 0.2


def _render(uv: np.ndarray, rng: np.random.Generator, radius: float = 4.0) -> np.ndarray:
    w, h = SIZE
    canvas = np.full((h * SS, w * SS), 210, np.uint8)
    for u, v in uv:
        c = (int(round((SS * u + (SS - 1) / 2) * 256)), int(round((SS * v + (SS - 1) / 2) * 256)))
        cv2.circle(canvas, c, int(round(SS * radius * 256)), 40, -1, cv2.LINE_AA, 8)
    img = cv2.resize(canvas, SIZE, interpolation=cv2.INTER_AREA).astype(np.float64)
    img += rng.normal(0, 1.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("dots_replay")
    poses = orbit_poses(N, sweep_deg=12, rise=0.05, approach=0.1)
    doc = reference_target_dict(BOX, A, *poses[0], click_error_px=1.0, rng=np.random.default_rng(5))
    doc["kind"] = "dots"
    names = list(doc["points"])
    log = d / "dots.mcap"
    with OutputWriter(log, "ros2", compression="zstd") as w:
        for k, (R, t) in enumerate(poses):
            img = _render(project_points(BOX, names, A, R, t), np.random.default_rng(k))
            stamp = 1_700_000_000_000_000_000 + int(round(k * 1e9 / 30))
            w.write_message("/camera/image_raw", "sensor_msgs/msg/Image", MG.image_msg(img, stamp, "mono8"), stamp)
    target = d / "dots.yaml"
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    return d, log, target, poses


def _config(d: Path, target: Path) -> Path:
    return MG.write_config(d / "config.yaml", target, bounds={"a11": [700, 900], "a22": [700, 900], "a12_max": 10, "a13_max": 400, "a23_max": 300})


def rot_error_deg(rbar: np.ndarray, R_true: np.ndarray) -> float:
    return rotation_error_deg(rbar, R_true, A)


def test_dots_target_loads_as_named_points(scene):
    _, _, target, _ = scene
    t = load_target(target)
    assert isinstance(t, DotsTarget) and t.polarity == "dark"
    kind = kind_of(t)
    assert kind.name == "dots" and kind.named_points and not kind.detected and not kind.metric_plane


@pytest.mark.parametrize("edit, key", [({"polarity": "grey"}, "polarity"), ({"frame": -1}, "frame"),
                                       ({"dots": 1}, "dots")])
def test_dots_file_errors_name_the_key(scene, tmp_path, edit, key):
    _, _, target, _ = scene
    doc = {**yaml.safe_load(target.read_text()), **edit}
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(TargetError, match=f"^{p}: {key}: "):
        load_target(p)


def test_replay_of_a_dots_target_matches_the_true_rotation(scene):
    d, log, target, poses = scene
    s = replay(ReplayOptions(log=log, config=load_config(_config(d, target)), out=d / "out.mcap", jobs=1))
    assert s.frames == N and s.valid == N, s.invalid_by_status
    states = read_derived(s.out)["/uvs/state"]
    R_des = poses[-1][0]
    err = [rot_error_deg(np.array(st["rbar"]).reshape(3, 3), poses[k][0] @ R_des.T) for k, st in enumerate(states)]
    assert max(err) < ROT_TOL_DEG, np.round(err, 3)
    assert rot_error_deg(np.eye(3), poses[0][0] @ R_des.T) > 5.0      # a real rotation to measure
    # the validity rules believe a dot's centroid to DotsTarget.sigma_prior_px (0.1 px), not a
    # clicked point's 0.5 px, and every frame of the render passes them at that
    qs = [{v["key"]: v["value"] for v in q["values"]} for q in read_derived(s.out)["/uvs/quality"]]
    used = [float(q["sigma_used_px"]) for q in qs if "sigma_used_px" in q]
    assert used and all(abs(u - 0.1) < 1e-12 for u in used), used      # the render's σ̂ is below 0.1
