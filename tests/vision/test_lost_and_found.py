"""What is lost comes back: a face covered for six frames is lost while covered and found again
where it truly is once uncovered, and a log played twice (its frames concatenated, so the
camera jumps back to the first pose) recovers every face and every named point in its second
pass, at the true pixels."""

from __future__ import annotations

import numpy as np
import pytest

from uvs_cli.sim.render_box import Box, face_corners_px, faces_target_dict, noise_textures, render_box, turn_poses
from uvs_cli.vision.faces_view import corners_of
from uvs_cli.vision.faces_kind import FacesCornerTracker
from uvs_cli.vision.faces_target import parse_faces_target
from uvs_cli.vision.points import PointTracker

from points_scene import make_scene

A = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
N = 30
BOX = Box(textures=noise_textures())
COVERED = range(10, 16)
# measured: tracked face corners at most 0.10 px from the truth in both passes (0.026 px on the
# frame a face is found again); points at most 0.23 px (the given 'click' error is 1 px)
FACE_TOL_PX = 0.3
POINT_TOL_PX = 0.5


@pytest.fixture(scope="module")
def faces_run():
    poses = turn_poses(N, 20.0, 40.0, box=BOX)
    target = parse_faces_target("box.yaml", faces_target_dict(BOX, A, *poses[0], faces=("top", "front")), "0" * 64)
    fc = face_corners_px(BOX, "front", A, *poses[COVERED[0]])
    disc = (*fc.mean(axis=0), 0.3 * np.linalg.norm(fc[0] - fc[2]))      # over the front face's middle
    images = [render_box(BOX, A, R, t, SIZE, 1.0, np.random.default_rng(100 + k), 2,
                         [disc] if k in COVERED else ()) for k, (R, t) in enumerate(poses)]
    tracker = FacesCornerTracker(target)
    frames = [tracker.update(images[k]) for _ in range(2) for k in range(N)]
    return poses, target, frames


def _face_error(target, poses, fr, i, k) -> float:
    spec = target.faces[i]
    return float(np.linalg.norm(corners_of(fr.homs[i], spec) - face_corners_px(BOX, spec.name, A, *poses[k]),
                                axis=1).max())


def test_a_covered_face_is_lost_then_found_again_when_uncovered(faces_run):
    poses, target, frames = faces_run
    front = target.names.index("front")
    for k in range(N):
        fr = frames[k]
        if k in COVERED:
            assert fr.state[front] == "lost", k
        else:
            assert fr.state[front] != "lost", k
            assert _face_error(target, poses, fr, front, k) < FACE_TOL_PX, k
    assert frames[COVERED[-1] + 1].state[front] == "reacquired"


def test_faces_played_twice_are_all_recovered_in_the_second_pass(faces_run):
    poses, target, frames = faces_run
    second = frames[N:]
    for k, fr in enumerate(second):
        for i in range(len(target.faces)):
            if k in COVERED and target.names[i] == "front":
                continue
            assert fr.homs[i] is not None, (k, target.names[i])
            assert _face_error(target, poses, fr, i, k) < FACE_TOL_PX, (k, target.names[i])


def test_points_played_twice_are_all_recovered_in_the_second_pass(tmp_path):
    n = 16
    scene = make_scene(tmp_path, n)
    target = scene.target()
    images = [scene.render(k, np.random.default_rng(k)) for k in range(n)]
    tracker = PointTracker(target)
    for _ in range(2):
        frames = [tracker.update(img) for img in images]
    for k, c in enumerate(frames):          # the second pass
        b = c.boards[0]
        assert len(b.ids) == target.n_points, (k, [target.names[i] for i in range(target.n_points)
                                                   if i not in set(b.ids.tolist())])
        err = np.linalg.norm(b.xy - scene.truth(k, target.names)[b.ids], axis=1)
        assert err.max() < POINT_TOL_PX, k


def test_a_face_found_again_by_its_look_is_kept_where_the_others_predict_it_wrongly():
    """The front face given 15 % too wide (a face measured roughly): the structure of the faces,
    which puts each face from the others' poses, then predicts it several pixels off. Covered
    for three frames, the face must still be found again by its texture once uncovered (a match
    that correlates with its template to 0.9 or better outweighs a prediction), at the true
    pixels; before, the prediction vetoed every match and the face stayed lost."""
    from uvs_cli.vision.faces import FaceTracker

    poses = turn_poses(24, 15.0, 45.0, box=BOX)
    doc = faces_target_dict(BOX, A, *poses[0], faces=("top", "front"))
    doc["faces"][1]["size"] = [BOX.side * 1.15, BOX.side]
    target = parse_faces_target("box.yaml", doc, "0" * 64)
    tracker = FaceTracker(target)
    states = []
    for k, (R, t) in enumerate(poses):
        c = face_corners_px(BOX, "front", A, R, t)
        cover = [(float(c[:, 0].mean()), float(c[:, 1].mean()), 120.0)] if 10 <= k <= 12 else ()
        fr = tracker.update(render_box(BOX, A, R, t, SIZE, 1.0, np.random.default_rng(100 + k), 2, cover))
        front = fr.faces[1]
        states.append(front.state)
        if front.H is not None and k > 12:
            assert np.abs(front.corners - c).max() < FACE_TOL_PX, (k, front.corners - c)
    assert all(s == "lost" for s in states[10:13]), states
    back = next((k for k in range(13, len(poses)) if states[k] != "lost"), None)
    assert back is not None and back <= 16 and states[back] == "reacquired", states
    assert all(s == "tracked" for s in states[back + 1:]), states
