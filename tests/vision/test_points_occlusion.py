"""Self-occlusion on the rendered cube (real renderer): the camera swings until the right face
turns away and back. Its corners and its far bottom vertex (a silhouette corner against the
flat background) must be lost, never reported far from the truth, and found again where the
rigid structure of the other points puts them once the face is back. A second scene has a
plain right face (only its bottom vertex is tracked on it) in front of a smooth, textureless
background ramp."""

from pathlib import Path

import numpy as np
import pytest
import yaml

import uvs_cli.sim.render_box as render_box_module
from uvs_cli.sim.render import look_at
from uvs_cli.sim.render_box import (DEFAULT_TEXTURES, Box, FaceTexture, camera_centre, project_points,
                                    reference_target_dict, render_box)
from uvs_cli.vision.points import PointTracker
from uvs_cli.vision.target import load_target

SIZE = (320, 240)
A = np.array([[400.0, 2.0, 160.0], [0.0, 390.0, 120.0], [0.0, 0.0, 1.0]])
BOX = Box()
N = 60
VERTEX = "right_4_0"      # back-right-bottom vertex: seen only through the right face


def _poses(n: int):
    """Azimuth 34° -> -6° -> 34° about the cube (the right face, +y, is hidden below ~8°)."""
    c = np.array([0, 0, 0.08])
    out = []
    for k in range(n):
        ph = np.radians(34 - 40 * np.sin(np.pi * k / (n - 1)))
        out.append(look_at(c + np.array([0.75 * np.cos(ph), 0.75 * np.sin(ph), 0.47]), c))
    return out


def _face_angle(face: str, R, t) -> float:
    """Elevation (degrees) of the camera over a face's plane, seen from its centre; < 0 hidden."""
    O, U, V = BOX.face_world(face)
    nrm = np.cross(U, V)
    d = camera_centre(R, t) - (O + (U + V) / 2)
    return float(np.degrees(np.arcsin(nrm @ d / np.linalg.norm(nrm) / np.linalg.norm(d))))


_u, _v = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
RAMP = 70 + 120 * (_u / SIZE[0]) ** 1.5 + 40 * np.sin(_v / SIZE[1] * 2.5)   # smooth, no corner


def _on_ramp(box: Box, R, t, rng) -> np.ndarray:
    """The cube in front of RAMP: rendered on black and on white (no noise) to get each pixel's
    coverage exactly, composited, then sensor noise σ = 1."""
    old = render_box_module.BACKGROUND
    try:
        render_box_module.BACKGROUND = 0
        a = render_box(box, A, R, t, SIZE, 0.0, None, 3).astype(float)
        render_box_module.BACKGROUND = 255
        b = render_box(box, A, R, t, SIZE, 0.0, None, 3).astype(float)
    finally:
        render_box_module.BACKGROUND = old
    img = a + (b - a) / 255.0 * RAMP + rng.normal(0, 1.0, a.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _plain_right(tmp: Path):
    """Right face one flat grey, none of its points tracked but its bottom vertex."""
    box = Box(textures=tuple({**DEFAULT_TEXTURES, "right": FaceTexture(2, 60, 60)}.items()))
    poses = _poses(N)
    d = reference_target_dict(box, A, *poses[0])
    d["points"] = {k: v for k, v in d["points"].items() if not k.startswith("right")}
    d["vanishing_families"] = [f for f in d["vanishing_families"] if not f[0][0].startswith("right")]
    name = "right_2_0"
    u, v = project_points(box, [name], A, *poses[0])[0]
    d["points"][name] = [float(u), float(v)]
    p = tmp / "plain.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    target = load_target(p)
    tracker, out = PointTracker(target), []
    for k, pose in enumerate(poses):
        c = tracker.update(_on_ramp(box, *pose, np.random.default_rng(k)))
        out.append((c, project_points(box, list(target.names), A, *pose), _face_angle("right", *pose)))
    return target, out, target.names.index(name)


@pytest.fixture(scope="module")
def swing(tmp_path_factory):
    poses = _poses(N)
    d = reference_target_dict(BOX, A, *poses[0])
    u, v = project_points(BOX, [VERTEX], A, *poses[0])[0]
    d["points"][VERTEX] = [float(u), float(v)]
    p = Path(tmp_path_factory.mktemp("swing")) / "box.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    target = load_target(p)
    tracker, out = PointTracker(target), []
    for k, pose in enumerate(poses):
        c = tracker.update(render_box(BOX, A, *pose, SIZE, 1.0, np.random.default_rng(k), supersample=3))
        out.append((c, project_points(BOX, list(target.names), A, *pose), _face_angle("right", *pose)))
    return target, out


def _right(target) -> list[int]:
    return [i for i, n in enumerate(target.names) if n.startswith("right_")]


def test_a_point_reported_tracked_is_never_far_off(swing):
    """Near grazing, LK slides the vertex along the silhouette (5.6 px off while 'tracked',
    before the structure check); it must be lost before it is that far off."""
    target, frames = swing
    worst = 0.0
    for c, truth, _ in frames:
        pos = c.positions(target.n_points)
        seen = np.isfinite(pos).all(axis=1)
        err = np.linalg.norm(pos[seen] - truth[seen], axis=1)
        worst = max(worst, float(err.max()))
    print(f"largest error of a point reported tracked: {worst:.2f} px")
    assert worst < 4.0


def test_points_of_a_hidden_face_are_lost(swing):
    target, frames = swing
    right = _right(target)
    for k, (c, _, ang) in enumerate(frames):
        if ang < 0:
            assert all(c.state[i] == "lost" and c.lost[i] for i in right), k
        if ang > 18:
            assert all(c.state[i] != "lost" for i in range(target.n_points)), k


def test_points_are_found_again_where_the_structure_puts_them(swing):
    """Once the face is back (elevation > 15°) every point is tracked again, on its corner; on
    the way back each was 'redetected' once (the annotations show that)."""
    target, frames = swing
    back = [k for k, (_, _, ang) in enumerate(frames) if k > N // 2 and ang > 15]
    assert back
    for k in back:
        c, truth, _ = frames[k]
        err = np.linalg.norm(c.positions(target.n_points) - truth, axis=1)
        assert np.all(np.isfinite(err)), (k, [target.names[i] for i in np.flatnonzero(~np.isfinite(err))])
        inner = [i for i in _right(target) if target.names[i] != VERTEX]
        # the vertex is a silhouette corner, blunt near grazing: sharp again by the last frames
        assert err[inner].max() < 0.5 and err[target.names.index(VERTEX)] < 2.5, (k, err.max())
    assert all(np.linalg.norm(c.positions(target.n_points)[target.names.index(VERTEX)]
                              - truth[target.names.index(VERTEX)]) < 1.0 for c, truth, _ in frames[-3:])
    states = [c.state for c, _, _ in frames[N // 2:]]
    for i in _right(target):
        assert any(s[i] == "redetected" for s in states), target.names[i]


def test_textureless_background_vertex_is_lost_while_hidden_and_found_again(tmp_path):
    target, frames, i = _plain_right(tmp_path)
    hidden = [k for k, (_, _, ang) in enumerate(frames) if ang < 0]
    assert hidden
    for k, (c, truth, ang) in enumerate(frames):
        if ang < 0:
            assert c.state[i] == "lost" and c.lost[i], k
        pos = c.positions(target.n_points)
        seen = np.isfinite(pos).all(axis=1)
        assert np.linalg.norm(pos[seen] - truth[seen], axis=1).max() < 4.0, k
    for c, truth, ang in frames[hidden[-1]:]:
        if ang > 12:
            # a blunt silhouette corner on a plain face: found again to within a pixel
            assert c.state[i] != "lost" and np.linalg.norm(c.positions(target.n_points)[i] - truth[i]) < 1.0
