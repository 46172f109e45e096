"""The desired points of a kind: points target are tracked from the frame the points were given
in to the desired frame, forwards or backwards, on rendered cube logs against the render's
ground truth: points clicked in the last frame serve desired: last although most of them are out
of view in the first frames, and desired: first (tracked backwards) where they stay in view; a
point that cannot be followed back to the desired frame is refused in one line naming it."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from uvs_cli.config import load_config
from uvs_cli.errors import UvsError
from uvs_cli.logs.reader import open_log
from uvs_cli.logs.readback import read_derived
from uvs_cli.replay.run import ReplayOptions, replay
from uvs_cli.sim.render import look_at
from uvs_cli.sim.render_box import project_points, reference_target_dict, write_box_log
from uvs_cli.vision.detect import to_gray
from uvs_cli.vision.points_prepass import prepare_points, timed_grays
from uvs_cli.vision.target import load_target

from points_scene import A, BOX, SIZE, poses as in_view_poses, rot_error_deg

N, RATE = 16, 30.0
AWAY = 0.45
FIRST_IN_VIEW = 9        # pan_poses(N, AWAY): every point in view from this frame on
TOPIC = "/camera/image_raw"


def pan_poses(n: int, away: float = 0.2) -> list:
    """The camera turns towards the cube while orbiting it: in the first frames the cube is off
    to the right of the 320x240 image (``away`` 0.2: right_3_2 and right_3_3 outside it; 0.45:
    31 of the 34 points, every point in view from frame 9 on)."""
    c = np.array([0.0, 0.0, 0.08])
    e0 = np.array([0.62, 0.42, 0.55]) - c
    out = []
    for k in range(n):
        s = 0.5 - 0.5 * np.cos(np.pi * k / (n - 1))
        a = np.radians(10.0) * s
        Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        out.append(look_at(c + Rz @ e0 * (1 - 0.08 * s), c + np.array([0.5, -1.0, 0.0]) * away * (1 - s)))
    return out


def _inside(uv: np.ndarray) -> np.ndarray:
    return (uv[:, 0] >= 7) & (uv[:, 1] >= 7) & (uv[:, 0] <= SIZE[0] - 8) & (uv[:, 1] <= SIZE[1] - 8)


def _target(d: Path, pose, seed: int) -> Path:
    """Points clicked in the last frame (up to 1 px off their corners), ``frame: last``."""
    doc = reference_target_dict(BOX, A, *pose, click_error_px=1.0, rng=np.random.default_rng(seed),
                                frame="last")
    p = d / "clicked_last.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def _config(d: Path, target: Path, desired: str) -> Path:
    cfg = {"target": str(target), "desired": desired,
           "bounds": {"a11": [300, 500], "a22": [300, 500], "a12_max": 10, "a13_max": 250, "a23_max": 200},
           "gains": {"rotation": {"k11": 1.0, "k22": 1.0, "k33": 1.0, "margin": 1.1},
                     "translation": {"kv": [0.002, 0.002, 1.0]},
                     "adaptation": {"gamma1": 1.0e-13, "gamma2": 1.0e-13, "gamma3": 1.0e-7}}}
    p = d / f"config_{desired}.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


def _log(d: Path, name: str, ps: list) -> Path:
    p = d / f"{name}.mcap"
    write_box_log(p, ps, A, SIZE, noise=1.0, seed=0, rate=RATE)
    return p


@pytest.fixture(scope="module")
def pan(tmp_path_factory):
    """31 of the 34 points, O_1..O_4 among them, out of view in the first frame."""
    d = tmp_path_factory.mktemp("clicked_pan")
    ps = pan_poses(N, AWAY)
    return _log(d, "pan", ps), ps, _target(d, ps[-1], 5)


@pytest.fixture(scope="module")
def in_view(tmp_path_factory):
    d = tmp_path_factory.mktemp("clicked_in_view")
    ps = in_view_poses(N)
    return _log(d, "cube", ps), ps, _target(d, ps[-1], 6)


def _refusal(log: Path, d: Path, name: str, doc: dict) -> str:
    """The one-line refusal of a replay of ``log`` with the target ``doc`` (written to
    ``d/name``), desired last."""
    target = d / name
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    cfg = load_config(_config(d, target, "last"))
    with pytest.raises(UvsError) as ex:
        replay(ReplayOptions(log=log, config=cfg, out=d / "out.mcap", jobs=1))
    return str(ex.value)


def _desired_points(log: Path, target_path: Path, kind: str) -> np.ndarray:
    target = load_target(target_path)
    reader = open_log(log)
    try:
        _, des = prepare_points(target, timed_grays(reader.iter_all(TOPIC), to_gray), kind)
    finally:
        reader.close()
    return des.positions(target.n_points)


def test_the_scene_has_points_out_of_view_in_the_first_frames_only(pan):
    _, ps, target_path = pan
    target = load_target(target_path)
    names = list(target.names)
    out0 = [n for n, i in zip(names, _inside(project_points(BOX, names, A, *ps[0]))) if not i]
    assert len(out0) == 31 and {names[i] for i in target.o_points} <= set(out0), out0
    assert not _inside(project_points(BOX, names, A, *ps[FIRST_IN_VIEW - 1])).all()
    assert all(_inside(project_points(BOX, names, A, *ps[k])).all() for k in range(FIRST_IN_VIEW, N))


def test_clicked_in_the_last_frame_desired_last(pan, tmp_path):
    log, ps, target_path = pan
    target = load_target(target_path)
    truth = project_points(BOX, list(target.names), A, *ps[-1])
    err = np.linalg.norm(_desired_points(log, target_path, "last") - truth, axis=1)
    assert np.all(err < 0.5), (err.max(), target.names[int(np.argmax(err))])

    cfg = load_config(_config(tmp_path, target_path, "last"))
    s = replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "out.mcap", jobs=2))
    assert s.frames == N
    states = read_derived(s.out)["/uvs/state"]
    last = states[-1]
    assert last["valid"], last["status"]
    # the replay's tracker reaches the desired frame's points exactly: no error there
    np.testing.assert_allclose(last["e"], 0.0, atol=1e-9)
    o_truth = truth[list(target.o_points)]
    assert np.abs(np.array(last["points"]).reshape(4, 2) - o_truth).max() < 0.5
    # and tracks the rest of the log from them: every frame with all points in view is measured
    for k in range(FIRST_IN_VIEW, N):
        st = states[k]
        assert st["valid"], (k, st["status"])
        assert rot_error_deg(np.array(st["rbar"]).reshape(3, 3), ps[k][0] @ ps[-1][0].T) < 2.0, k


def test_clicked_in_the_last_frame_desired_first(in_view, tmp_path):
    log, ps, target_path = in_view
    target = load_target(target_path)
    truth0 = project_points(BOX, list(target.names), A, *ps[0])
    err = np.linalg.norm(_desired_points(log, target_path, "first") - truth0, axis=1)
    assert np.all(err < 0.5), (err.max(), target.names[int(np.argmax(err))])

    cfg = load_config(_config(tmp_path, target_path, "first"))
    s = replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "out.mcap", jobs=1))
    assert s.valid == N, s.invalid_by_status
    states = read_derived(s.out)["/uvs/state"]
    np.testing.assert_allclose(states[0]["e"], 0.0, atol=1e-9)
    for k in (N // 2, N - 1):
        assert rot_error_deg(np.array(states[k]["rbar"]).reshape(3, 3), ps[k][0] @ ps[0][0].T) < 2.0, k


def test_a_point_that_cannot_be_followed_back_is_refused_in_one_line(pan, tmp_path):
    log, ps, target_path = pan
    cfg = load_config(_config(tmp_path, target_path, "first"))
    with pytest.raises(UvsError) as ex:
        replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "out.mcap", jobs=1))
    msg = str(ex.value)
    assert "\n" not in msg
    m = re.match(rf"{re.escape(str(log))}: clicked_last\.yaml: point '(\w+)' cannot be followed from the "
                 r"frame it is given in \(the last frame, 0\.500 s\) to the desired frame \(the first frame, "
                 r"0\.000 s\): lost at (\d+\.\d+) s \((\w+)\); also lost: ", msg)
    assert m, msg
    assert msg.endswith(": take the desired image where they are in view (desired: <seconds>), or give "
                        "the points in a frame nearer it (frame:)"), msg
    # the point named is one the desired frame needs (O_1..O_4), truly out of view there, and
    # lost on the way at a frame of the log
    target = load_target(target_path)
    name, t_lost = m.group(1), float(m.group(2))
    assert name in {target.names[i] for i in target.o_points}, msg
    assert not _inside(project_points(BOX, [name], A, *ps[0])).all()
    assert 0 < t_lost < (N - 1) / RATE and abs(t_lost * RATE - round(t_lost * RATE)) < 0.05, msg
    assert not (tmp_path / "out.mcap").exists()


def test_points_lost_on_the_way_that_the_others_do_without_are_only_missing(tmp_path):
    """Only right_3_2 and right_3_3 leave the view going back: the desired first frame measures
    without them."""
    ps = pan_poses(N, 0.2)
    log, target_path = _log(tmp_path, "pan_small", ps), _target(tmp_path, ps[-1], 5)
    target = load_target(target_path)
    des = _desired_points(log, target_path, "first")
    gone = [n for n, q in zip(target.names, des) if not np.isfinite(q).all()]
    assert gone == ["right_3_2", "right_3_3"]
    err = np.linalg.norm(des - project_points(BOX, list(target.names), A, *ps[0]), axis=1)
    assert np.nanmax(err) < 0.5


@pytest.mark.parametrize("keep", [0.55, 0.97])
def test_points_given_in_the_last_frame_of_a_file_cut_short_are_named_as_the_cause(pan, tmp_path, keep):
    """frame: last names the recording's last frame; in a file cut short its last frame is
    another. Where the points cannot be followed from there the refusal says so (instead of a
    point lost between 'the last frame' and 'the last frame'); where they can, the run warns."""
    from uvs_testing import rechunk

    log, _, target_path = pan
    small = tmp_path / "small_chunks.mcap"
    rechunk(log, small, 60_000)
    blob = small.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(blob[: int(len(blob) * keep)])
    cfg = load_config(_config(tmp_path, target_path, "last"))
    try:
        s = replay(ReplayOptions(log=cut, config=cfg, out=tmp_path / "out.mcap", jobs=1))
    except UvsError as ex:
        msg = str(ex)
        assert msg.startswith(f"{cut}: clicked_last.yaml: its points are given in the last frame (frame: "
                              "last), but this file is cut short"), msg
        assert keep < 0.9 and not (tmp_path / "out.mcap").exists()
    else:
        assert keep > 0.9 and any("clicked_last.yaml: its points are given in the last frame" in w
                                  for w in s.warnings), s.warnings


def test_a_desired_image_refused_for_a_tracked_target_names_the_target_file(pan, tmp_path):
    """The points and families of a tracked target are the user's own: where its desired image
    cannot be measured (here every point on the top face, so every direction in one plane, but
    only four of them declared coplanar, which the loader cannot see through), the refusal names
    the target file as well as the log."""
    from uvs_cli.sim.render_box import face_grid, point_name

    log, ps, _ = pan
    n = BOX.texture("top").cells
    names = face_grid("top", n)
    uv = project_points(BOX, names, A, *ps[-1])
    P = point_name
    fams = [[[P("top", 1, j), P("top", n - 1, j)] for j in (1, 2, 3)],
            [[P("top", i, 1), P("top", i, n - 1)] for i in (1, 2, 3)],
            [[P("top", 1, 1), P("top", n - 1, n - 1)], [P("top", 1, 2), P("top", n - 2, n - 1)]],
            [[P("top", 1, n - 1), P("top", n - 1, 1)], [P("top", 1, n - 2), P("top", n - 2, 1)]]]
    doc = {"kind": "points", "frame": "last",
           "points": {k: [float(u), float(v)] for k, (u, v) in zip(names, uv)},
           "coplanar_points": [P("top", 1, 1), P("top", n - 1, 1), P("top", n - 1, n - 1), P("top", 1, n - 1)],
           "vanishing_families": fams}
    msg = _refusal(log, tmp_path, "plate.yaml", doc)
    assert msg.startswith(f"{log}: desired image (") and " with plate.yaml: " in msg, msg
    assert "degenerate_vanishing_points" in msg or "one plane" in msg, msg


def test_a_point_given_off_the_image_is_named_as_the_pixel_to_fix(in_view, tmp_path):
    """A point's pixel outside the image in the frame it is given in, which is also the desired
    frame: the refusal names the pixel given, not the desired frame's choice."""
    log, _, target_path = in_view
    doc = yaml.safe_load(target_path.read_text())
    name = doc["coplanar_points"][0]              # one the desired frame needs
    doc["points"][name] = [330.0, float(doc["points"][name][1])]   # just right of the 320 px image
    msg = _refusal(log, tmp_path, "off_image.yaml", doc)
    assert "\n" not in msg and f"point {name!r} is lost in the very frame it is given in" in msg, msg
    assert msg.endswith("check its pixel in the target's points (inside the image, on the corner or dot itself)")
    assert "desired: <seconds>" not in msg and not (tmp_path / "out.mcap").exists()
