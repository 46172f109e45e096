"""A kind: points target through the whole pipeline (`replay`) on a rendered cube log, against
the render's ground truth: same output channels as ChArUco, the pre-pass for desired: last and
for points given at a later frame, and the tracked points and family lines in /uvs/annotations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from uvs_cli.config import load_config
from uvs_cli.errors import UvsError
from uvs_cli.logs.readback import read_derived
from uvs_cli.replay.run import ReplayOptions, replay
from uvs_cli.sim.render_box import reference_target_dict, write_box_log

from points_scene import A, BOX, SIZE, poses, rot_error_deg
from uvs_testing import make_golden

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "fixtures" / "targets" / "box_points.yaml"
N = 16


def _config(d: Path, target: Path, **extra) -> Path:
    bounds = {"a11": [300, 500], "a22": [300, 500], "a12_max": 10, "a13_max": 250, "a23_max": 200}
    return make_golden().write_config(d / "config.yaml", target, bounds=bounds, **extra)


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("points_replay") / "cube.mcap"
    write_box_log(p, poses(N), A, SIZE, noise=1.0, seed=0)
    return p


def _state_metadata(out: Path) -> dict:
    with open(out, "rb") as f:
        chans = make_reader(f).get_summary().channels
    return next(dict(c.metadata) for c in chans.values() if c.topic == "/uvs/state")


def test_replay_of_a_points_target_matches_the_ground_truth(log, tmp_path):
    cfg = load_config(_config(tmp_path, FIXTURE))
    s = replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "out.mcap", jobs=2))
    assert s.frames == N and s.valid == N, s.invalid_by_status
    der = read_derived(s.out)
    states = der["/uvs/state"]
    assert len(states) == len(der["/uvs/cmd"]) == len(der["/uvs/annotations"]) == N
    ps = poses(N)
    R_des = ps[-1][0]
    for k, st in enumerate(states):
        rbar = np.array(st["rbar"]).reshape(3, 3)
        assert rot_error_deg(rbar, ps[k][0] @ R_des.T) < 2.0, k
        assert len(st["vanishing_points"]) == 3 * 5
    # desired: last is the tracker's own last frame, so the error vanishes there
    np.testing.assert_allclose(states[-1]["e"], 0.0, atol=1e-9)
    np.testing.assert_allclose(states[-1]["qv"], 0.0, atol=1e-6)
    assert _state_metadata(s.out)["estimator"] == "plane_parallax"
    ann = der["/uvs/annotations"][0]
    assert len(ann["circles"]) >= 34 + 8          # every tracked point, O_1..O_4 and their goals
    assert any(len(p["points"]) >= 2 * 10 for p in ann["points"])   # the family lines


def test_points_given_at_a_later_frame_and_desired_first(log, tmp_path):
    doc = reference_target_dict(BOX, A, *poses(N)[6], click_error_px=1.0,
                                rng=np.random.default_rng(3), frame=6 / 30)
    target = tmp_path / "later.yaml"
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    cfg = load_config(_config(tmp_path, target, desired="first"))
    s = replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "out.mcap", jobs=1, track=False))
    assert s.valid == N, s.invalid_by_status
    # --no-track changes nothing for a points target, and the summary says so
    assert any(w.startswith("--no-track: a points target") for w in s.warnings), s.warnings
    states = read_derived(s.out)["/uvs/state"]
    np.testing.assert_allclose(states[0]["e"], 0.0, atol=1e-9)
    ps = poses(N)
    assert rot_error_deg(np.array(states[-1]["rbar"]).reshape(3, 3), ps[-1][0] @ ps[0][0].T) < 2.0


def test_a_desired_image_file_needs_a_charuco_target(log, tmp_path):
    import cv2
    img = tmp_path / "des.png"
    cv2.imwrite(str(img), np.full((SIZE[1], SIZE[0]), 128, np.uint8))
    cfg = load_config(_config(tmp_path, FIXTURE, desired=str(img)))
    with pytest.raises(UvsError, match="points target"):
        replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "out.mcap", jobs=1))


def test_replay_with_a_coplanar_point_hidden_for_ten_frames(tmp_path):
    from uvs_cli.sim.render_box import project_points
    from uvs_cli.vision.target import load_target

    target = load_target(FIXTURE)
    o1 = target.names[target.o_points[0]]
    ps = poses(N)
    hide = range(3, 13)
    occ = {k: [(*project_points(BOX, [o1], A, *ps[k])[0], 7.0)] for k in hide}
    log = tmp_path / "occluded.mcap"
    write_box_log(log, ps, A, SIZE, noise=1.0, seed=0, occluders=occ)
    cfg = load_config(_config(tmp_path, FIXTURE))
    s = replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "out.mcap", jobs=2))
    states = read_derived(s.out)["/uvs/state"]
    for k, st in enumerate(states):
        if k in hide:
            assert not st["valid"] and st["status"].startswith("lost_"), (k, st["status"])
        else:
            assert st["valid"] and st["status"] == "ok", (k, st["status"])
            assert rot_error_deg(np.array(st["rbar"]).reshape(3, 3), ps[k][0] @ ps[-1][0].T) < 2.0
    assert s.invalid_by_status == {states[3]["status"]: 10}


def test_a_frame_of_another_size_is_a_bad_image_not_a_lost_point(tmp_path):
    """One frame of a points log at another resolution (another camera's): the desired pre-pass
    leaves it out as the replay does (bad_image there), instead of tracking the points into it
    and refusing the log for a point that found no corner. desired: last, the points given in
    the first frame."""
    import cv2

    from uvs_cli.logs.writer import OutputWriter
    from uvs_cli.sim.render_box import render_box

    odd = 7
    path = tmp_path / "odd.mcap"
    with OutputWriter(path, "ros2", compression="zstd") as w:
        for k, (R, t) in enumerate(poses(N)):
            img = render_box(BOX, A, R, t, SIZE, 1.0, np.random.default_rng(k), 3, ())
            if k == odd:
                img = cv2.resize(img, (SIZE[0] // 2, SIZE[1] // 2))
            stamp = 1_700_000_000_000_000_000 + int(round(k * 1e9 / 30.0))
            sec, nsec = divmod(stamp, 1_000_000_000)
            w.write_message("/camera/image_raw", "sensor_msgs/msg/Image",
                            {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "camera"},
                             "height": img.shape[0], "width": img.shape[1], "encoding": "mono8",
                             "is_bigendian": 0, "step": img.shape[1], "data": img.reshape(-1)}, stamp)
    cfg = load_config(_config(tmp_path, FIXTURE))
    s = replay(ReplayOptions(log=path, config=cfg, out=tmp_path / "out.mcap", jobs=1))
    assert s.frames == N and s.valid == N - 1, s.invalid_by_status
    states = read_derived(s.out)["/uvs/state"]
    assert states[odd]["status"] == "bad_image" and all(st["valid"] for k, st in enumerate(states) if k != odd)
