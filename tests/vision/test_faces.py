"""Faces of a textured box tracked by their texture (vision.faces) against the renderer's truth.

The cube (sim.render_box, a different random texture on every face) is seen by a skewed camera
turning 60° around it: the front face turns away until it is too oblique and is dropped, the
right face, too oblique to track in the frame the target is given in, turns into view and is
picked up from the faces already tracked. Every tracked face's corners must stay within 0.5 px
of their true projections."""

import numpy as np
import pytest

from uvs_cli.sim.render_box import Box, face_corners_px, face_to_image, faces_target_dict, noise_textures, \
    render_box, turn_poses
from uvs_cli.vision.faces import FaceTracker
from uvs_cli.vision.faces_view import face_vanishing_point, foreshortening
from uvs_cli.vision.faces_target import parse_faces_target

A = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
N_FRAMES = 31                      # 2° a frame
CORNER_TOL_PX = 0.5


@pytest.fixture(scope="module")
def scene():
    box = Box(textures=noise_textures())
    poses = turn_poses(N_FRAMES, 15.0, 75.0, box=box)
    images = [render_box(box, A, R, t, SIZE, 1.0, np.random.default_rng(100 + k), 2)
              for k, (R, t) in enumerate(poses)]
    target = parse_faces_target("box_faces.yaml", faces_target_dict(box, A, *poses[0]), "0" * 64)
    return box, poses, images, target


@pytest.fixture(scope="module")
def tracked(scene):
    _, _, images, target = scene
    return _run(target, images)


def _run(target, images):
    tr = FaceTracker(target)
    return [tr.update(img) for img in images]


def _errors(box, poses, frames):
    """{face: [(frame, max corner error px)]} over the frames where the face is tracked."""
    out = {}
    for k, (fr, (R, t)) in enumerate(zip(frames, poses)):
        for f in fr.faces:
            if f.H is not None:
                err = np.linalg.norm(f.corners - face_corners_px(box, f.name, A, R, t), axis=1).max()
                out.setdefault(f.name, []).append((k, float(err)))
    return out


def test_turn_tracks_faces_to_half_a_pixel_with_one_leaving_and_one_entering(scene, tracked):
    box, poses, images, target = scene
    frames = tracked
    states = {name: [fr.faces[i] for fr in frames] for i, name in enumerate(target.names)}
    # the top face is tracked throughout
    assert all(f.state == "tracked" for f in states["top"])
    # the front face leaves: tracked at first, then dropped as oblique and not taken back
    front = [f.state for f in states["front"]]
    k_drop = front.index("lost")
    assert k_drop > 5 and all(s == "tracked" for s in front[:k_drop])
    assert all(f.reason == "oblique" for f in states["front"][k_drop:])
    # the right face enters: too oblique in the given frame, picked up, then tracked to the end
    right = states["right"]
    assert right[0].state == "lost" and right[0].reason == "oblique"
    k_pick = [f.state for f in right].index("picked_up")
    assert 0 < k_pick < N_FRAMES // 2
    assert all(f.state == "tracked" for f in right[k_pick + 1:])
    # accuracy on every frame where a face is tracked
    errs = _errors(box, poses, frames)
    worst = {name: max(e for _, e in v) for name, v in errs.items()}
    assert set(worst) == {"top", "front", "right"}
    assert max(worst.values()) <= CORNER_TOL_PX, worst
    # the hysteresis: a face is dropped below the drop threshold, taken above the pick-up one
    assert min(f.foreshortening for f in states["front"][:k_drop]) >= 0.25
    assert right[k_pick].foreshortening >= 0.35


def test_vanishing_points_of_a_face_are_its_homography_columns(scene):
    box, poses, images, target = scene
    frames = _run(target, images[:3])
    R, t = poses[2]
    for i, f in enumerate(frames[2].faces):
        if f.H is None:
            continue
        spec = target.faces[i]
        H_true = face_to_image(box, f.name, A, R, t)
        for axis in ("rows", "cols", "diag", "antidiag"):
            v = face_vanishing_point(spec, f.H, axis)
            v_true = face_vanishing_point(spec, H_true, axis)      # = A R (metric d, 0)
            # as 3-D directions in the camera (true A to score): the same, with the same sign
            d, d_true = np.linalg.solve(A, v), np.linalg.solve(A, v_true)
            cos = d @ d_true / np.linalg.norm(d) / np.linalg.norm(d_true)
            assert np.degrees(np.arccos(min(cos, 1.0))) < 0.2, (f.name, axis, cos)


def test_faces_lost_together_are_found_again_by_descriptors(scene):
    box, poses, images, target = scene
    k_blank = 8
    seq = list(images[:12])
    seq[k_blank] = np.full_like(seq[k_blank], 128)        # the camera blinded for one frame
    frames = _run(target, seq)
    assert all(f.state == "lost" for f in frames[k_blank].faces if f.name != "right")
    again = frames[k_blank + 1]
    R, t = poses[k_blank + 1]
    for name in ("top", "front"):
        f = again.faces[target.names.index(name)]
        assert f.state == "reacquired", (name, f.state, f.reason)
        assert np.linalg.norm(f.corners - face_corners_px(box, name, A, R, t), axis=1).max() <= CORNER_TOL_PX


def test_foreshortening_is_one_frontal_and_falls_with_tilt():
    from uvs_cli.vision.faces_target import FaceSpec
    spec = FaceSpec("f", ((0, 0), (1, 0), (1, 1), (0, 1)), (0.2, 0.2))
    K = np.diag([800.0, 800.0, 1.0])
    K[:2, 2] = 320, 240
    values = []
    for deg in (0, 30, 60, 80):
        a = np.radians(deg)
        R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        t = np.array([-0.1, -0.1, 1.0]) - R @ np.array([0.1, 0.1, 0])     # centre on the axis
        t = np.array([0, 0, 1.0]) - R @ np.array([0.1, 0.1, 0.0])
        values.append(foreshortening(K @ np.column_stack([R[:, 0], R[:, 1], t]), spec))
    assert values[0] == pytest.approx(1.0)
    assert np.all(np.diff(values) < 0)
    assert values[2] == pytest.approx(0.5, abs=0.02) and values[3] == pytest.approx(np.cos(np.radians(80)), abs=0.02)


def _rot_error_deg(rbar, R_true):
    U, _, Vt = np.linalg.svd(np.linalg.inv(A) @ rbar @ A)
    R = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return float(np.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1))))


def test_faces_as_boards_give_rbar(scene, tracked):
    """The faces tracked in both frames, fed to the pinhole estimator as boards, give R̄ =
    A R A⁻¹ of the true rotation; the paper's DLT of their vanishing points too, coarser."""
    from uvs_cli.vision.faces_measure import faces_paper, faces_pinhole
    from uvs_cli.vision.faces_target import FaceFamily
    from dataclasses import replace as dc_replace
    box, poses, images, target = scene
    # directions with no three coplanar: top x and x+y, front z and y+z
    tgt = dc_replace(target, families=(FaceFamily(0, "rows"), FaceFamily(0, "diag"), FaceFamily(1, "cols"),
                                       FaceFamily(1, "diag")))
    R0 = poses[0][0]
    for k in (10, 20):
        R_true = poses[k][0] @ R0.T
        assert _rot_error_deg(np.eye(3) * 1.0, R_true) > 15.0
        fit = faces_pinhole(tgt, tracked[k], tracked[0])
        assert fit is not None and fit.determined and fit.converged
        assert _rot_error_deg(fit.rbar, R_true) < 0.1
        assert np.allclose(fit.A, A, rtol=0.02, atol=2.0)
        assert _rot_error_deg(faces_paper(tgt, tracked[k], tracked[0]), R_true) < 0.3
    # the default families of the target (rows and cols of each face) repeat a direction
    # (top cols and front rows are both y): the DLT of them is refused, not guessed
    assert faces_paper(target, tracked[10], tracked[0]) is None


def test_face_sliding_out_of_the_image_is_dropped_and_an_occluded_face_holds(scene):
    """The camera pans so that the box slides off the image's left edge: every face is tracked
    to 0.5 px while at least half of it is in view, then dropped as out_of_image. A disc over
    part of the top face for a few frames (a hand) neither loses nor moves it."""
    from uvs_cli.sim.render import look_at
    box, _, _, _ = scene
    c = np.asarray(box.center)
    a, e = np.radians(30.0), np.radians(35.0)
    eye = c + 0.85 * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    R0, _ = look_at(eye, c)
    poses = [look_at(eye, c + R0[0] * 0.02 * k) for k in range(22)]
    images = []
    for k, (R, t) in enumerate(poses):
        top = face_corners_px(box, "top", A, R, t).mean(axis=0)
        disc = [(top[0] + 10, top[1], 22.0)] if 4 <= k <= 7 else []
        images.append(render_box(box, A, R, t, SIZE, 1.0, np.random.default_rng(300 + k), 2, disc))
    target = parse_faces_target("box_faces.yaml", faces_target_dict(box, A, *poses[0]), "0" * 64)
    frames = _run(target, images)
    top = [fr.faces[0] for fr in frames]
    assert all(f.H is not None for f in top[:9])                      # through the occlusion
    for name in ("top", "front"):
        i = target.names.index(name)
        states = [fr.faces[i] for fr in frames]
        k_out = [f.state for f in states].index("lost")
        assert states[k_out].reason == "out_of_image", (name, states[k_out].reason)
        R, t = poses[k_out - 1]
        inside = _inside_fraction(face_corners_px(box, name, A, R, t))
        assert 0.4 <= inside <= 0.6, (name, inside)              # dropped at half out
    errs = _errors(box, poses, frames)
    assert max(max(e for _, e in v) for v in errs.values()) <= CORNER_TOL_PX


def _inside_fraction(c):
    import cv2
    w, h = SIZE
    area = abs(cv2.contourArea(c.astype(np.float32)))
    clipped, _ = cv2.intersectConvexConvex(c.astype(np.float32), np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32))
    return clipped / area


_TRACK_SCRIPT = """
import sys, numpy as np, yaml
from uvs_cli.vision.faces import FaceTracker
from uvs_cli.vision.faces_target import parse_faces_target
d = np.load(sys.argv[1])
target = parse_faces_target("t", yaml.safe_load(open(sys.argv[2]).read()), "0")
tr = FaceTracker(target)
states, corners = [], []
for img in d["images"]:
    fr = tr.update(img)
    states.append([f.state + "/" + f.reason for f in fr.faces])
    corners.append([np.full((4, 2), np.nan) if f.corners is None else f.corners for f in fr.faces])
np.savez(sys.argv[3], states=np.array(states), corners=np.array(corners))
"""


@pytest.mark.slow
def test_tracking_is_the_same_under_two_dispatch_variants(scene, tmp_path):
    """OpenBLAS's SSE3 kernels and OpenCV without SSE4/AVX: every face's state and reason the
    same on every frame, the corners the same to far below any tolerance (last bits only)."""
    import subprocess
    import sys
    import yaml
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    sys.path.insert(0, str(root))
    from tools.dispatch import environ
    box, poses, images, _ = scene
    np.savez(tmp_path / "in.npz", images=np.array(images[:20]))
    (tmp_path / "t.yaml").write_text(yaml.safe_dump(faces_target_dict(box, A, *poses[0])))
    outs = []
    for variant in ("openblas-prescott", "opencv-no-sse4"):
        out = tmp_path / f"{variant}.npz"
        subprocess.run([sys.executable, "-c", _TRACK_SCRIPT, str(tmp_path / "in.npz"), str(tmp_path / "t.yaml"),
                        str(out)], check=True, env=environ(variant), cwd=root)
        outs.append(np.load(out))
    a, b = outs
    assert (a["states"] == b["states"]).all()
    assert np.array_equal(np.isnan(a["corners"]), np.isnan(b["corners"]))
    assert np.nanmax(np.abs(a["corners"] - b["corners"])) < 1e-5


def test_a_face_hidden_for_a_moment_is_found_again_where_the_others_put_it(scene):
    """The front face covered (plain grey) for two frames: it is lost, and found again where the
    top face predicts it (no descriptors needed), to 0.5 px."""
    from dataclasses import replace as dc_replace
    from uvs_cli.sim.render_box import FaceTexture
    box, poses, _, target = scene
    covered = dc_replace(box, textures=tuple((f, FaceTexture(1, 150, 150) if f == "front" else tex)
                                             for f, tex in box.textures))
    images = [render_box(covered if k in (4, 5) else box, A, R, t, SIZE, 1.0, np.random.default_rng(500 + k), 2)
              for k, (R, t) in enumerate(poses[:10])]
    frames = _run(target, images)
    i = target.names.index("front")
    states = [fr.faces[i].state for fr in frames]
    assert states[:4] == ["tracked"] * 4 and states[4] == "lost"
    k_back = states.index("reacquired")
    assert k_back in (6, 7) and all(s == "tracked" for s in states[k_back + 1:])
    assert frames[0].faces[0].state == "tracked" and all(fr.faces[0].H is not None for fr in frames)
    errs = _errors(box, poses[:10], frames)
    assert max(e for _, e in errs["front"]) <= CORNER_TOL_PX


def test_a_third_of_a_face_covered_keeps_it_tracked(scene):
    """A disc over about a third of the top face for four frames (a hand): the covered samples
    weigh nothing in the refinement and in its verdict, so the face stays tracked to 0.5 px
    (with the residuals weighed alike and judged over every sample it was lost)."""
    import cv2
    box, poses, _, target = scene
    images, covered = [], []
    for k, (R, t) in enumerate(poses[:10]):
        top = face_corners_px(box, "top", A, R, t)
        r = 45.0
        covered.append(np.pi * r * r / abs(cv2.contourArea(top.astype(np.float32))))
        disc = [(*top.mean(axis=0), r)] if 3 <= k <= 6 else []
        images.append(render_box(box, A, R, t, SIZE, 1.0, np.random.default_rng(700 + k), 2, disc))
    assert 0.25 < min(covered) and max(covered) < 0.4
    frames = _run(target, images)
    assert all(fr.faces[0].state == "tracked" for fr in frames)
    assert max(e for _, e in _errors(box, poses[:10], frames)["top"]) <= CORNER_TOL_PX


def test_target_given_in_the_last_frame(scene):
    """The target given in the last frame of the turn (frame: last): tracked back to the first
    frame, then forwards, every face within 0.5 px; the desired faces are the last frame's."""
    from uvs_cli.vision.faces_prepass import prepare_faces
    box, poses, images, _ = scene
    doc = faces_target_dict(box, A, *poses[-1], frame="last")
    target = parse_faces_target("box_faces.yaml", doc, "0" * 64)
    timed = [(k / 30.0, img) for k, img in enumerate(images)]
    start, desired = prepare_faces(target, timed, "last")
    R, t = poses[-1]
    for name in ("top", "right"):
        f = desired.faces[target.names.index(name)]
        assert f.H is not None
        assert np.linalg.norm(f.corners - face_corners_px(box, name, A, R, t), axis=1).max() <= CORNER_TOL_PX
    frames = _seeded(target, start, images)
    # the front face (too oblique in the given frame) is picked up on the way back and so
    # tracked in the first frames; the right one is tracked from the given frame back until
    # it turns too oblique
    assert frames[0].faces[target.names.index("front")].H is not None
    assert frames[-1].faces[target.names.index("right")].H is not None
    errs = _errors(box, poses, frames)
    assert max(max(e for _, e in v) for v in errs.values()) <= CORNER_TOL_PX, errs


def _seeded(target, seed, images):
    """Each image's faces as the replay's tracker gives them with the pre-pass's seed, as
    FacesFrames (corners from each face's homography)."""
    from dataclasses import replace as _replace

    from uvs_cli.vision.faces import FacesFrame, FaceTrack
    from uvs_cli.vision.faces_view import corners_of
    from uvs_cli.vision.faces_kind import FacesCornerTracker
    tr = FacesCornerTracker(_replace(target, start=seed))
    out = []
    for img in images:
        fc = tr.update(img)
        out.append(FacesFrame(tuple(FaceTrack(s.name, st, why, H, None if H is None else corners_of(H, s))
                                    for s, H, st, why in zip(target.faces, fc.homs, fc.state, fc.lost)), fc.size))
    return out


def test_frames_before_the_given_one_get_the_faces_followed_back_from_it(scene):
    """frame: last: every frame before the given one gets the faces a tracker run backwards from
    the given frame gives it (not a second track forwards from the first frame), the given
    frame its faces exactly; and a log played twice gets the same faces in both passes."""
    from uvs_cli.vision.faces_prepass import prepare_faces
    box, poses, images, _ = scene
    target = parse_faces_target("box_faces.yaml", faces_target_dict(box, A, *poses[-1], frame="last"), "0" * 64)
    timed = [(k / 30.0, img) for k, img in enumerate(images)]
    seed, _ = prepare_faces(target, timed, "last")
    back = FaceTracker(target)
    followed = [back.update(img) for img in reversed(images)][::-1]
    twice = _seeded(target, seed, images + images)
    for k, (a, b, c) in enumerate(zip(followed, twice[:len(images)], twice[len(images):])):
        for fa, fb, fc in zip(a.faces, b.faces, c.faces):
            assert fa.state == fb.state == fc.state or k == len(images) - 1, (k, fa, fb)
            if fa.H is not None:
                assert np.array_equal(fa.corners, fb.corners) and np.array_equal(fb.corners, fc.corners), k
    given = _given_corners(target)
    for f in twice[-1].faces:
        if f.ok:
            assert np.abs(f.corners - given[f.name]).max() < 1e-6


def test_a_face_the_forward_pass_would_have_to_find_again_is_kept(scene):
    """frame: last, desired: first, with a grey card in front of the camera for six frames
    early in the log: going back from the given frame the faces are tracked without a break
    down to the card. Every frame between the card and the given frame has every face the
    given frame has tracked, within 0.5 px; a forward pass from the first frame would have
    lost them all at the card and had to find them again."""
    from uvs_cli.vision.faces_prepass import prepare_faces
    box, poses, images, _ = scene
    target = parse_faces_target("box_faces.yaml", faces_target_dict(box, A, *poses[-1], frame="last"), "0" * 64)
    card = np.full_like(images[0], 128)
    cut = 8
    seq = images[:cut] + [card] * 6 + images[cut:]
    truth = poses[:cut] + [None] * 6 + poses[cut:]
    seed, desired = prepare_faces(target, [(k / 30.0, img) for k, img in enumerate(seq)], "first")
    frames = _seeded(target, seed, seq)
    for k in range(cut + 6, len(seq)):
        assert frames[k].faces[target.names.index("top")].ok, k
    errs = _errors(box, [p for p in truth if p is not None],
                   [fr for fr, p in zip(frames, truth) if p is not None])
    assert max(max(e for _, e in v) for v in errs.values()) <= CORNER_TOL_PX, errs
    # the desired frame (the first) is the seed's: the faces followed back past the card
    for fd, ff in zip(desired.faces, frames[0].faces):
        assert fd.ok == ff.ok and (fd.H is None or np.array_equal(fd.corners, ff.corners))


def test_a_face_lost_before_the_desired_frame_says_from_when(scene, tracked):
    """desired: last with the target given in the first frame: for a face lost on the way (the
    front face, which turns out of view) the desired frame carries the time from which it has
    stayed lost, the first frame of its last lost run, so a refused desired image says where
    to look."""
    from uvs_cli.vision.faces_prepass import prepare_faces
    _, _, images, target = scene
    timed = [(k / 30.0, img) for k, img in enumerate(images)]
    _, desired = prepare_faces(target, timed, "last")
    front = target.names.index("front")
    lost = [fr.faces[front].state == "lost" for fr in tracked]
    assert lost[-1] and not lost[0]
    k = len(lost) - next(i for i, x in enumerate(reversed(lost)) if not x)
    assert desired.lost_since[front] == pytest.approx(k / 30.0)
    assert all(t is None for f, t in zip(desired.faces, desired.lost_since) if f.ok)
    # the faces themselves are the tracker's, reasons included: the replay knows the frame again
    assert desired.faces[front].reason == tracked[-1].faces[front].reason


def _given_corners(target):
    return {s.name: np.asarray(s.corners_px, float) for s in target.faces}


def test_the_given_frame_seen_again_puts_its_faces_back_where_they_were_given(scene):
    """The frame the corners were given in, seen again after frames that lose every face (a
    grey card in front of the camera): the faces taken there are where they were given, exactly,
    not wherever a search would find them."""
    _, _, images, target = scene
    card = np.full_like(images[0], 128)
    tr = FaceTracker(target)
    first = tr.update(images[0])
    taken = [k for k, f in enumerate(first.faces) if f.ok]
    assert taken
    assert all(not f.ok for f in tr.update(card).faces)
    tr.update(card)
    again = tr.update(images[0])
    given = _given_corners(target)
    for k in taken:
        f = again.faces[k]
        assert f.ok, f
        assert np.abs(f.corners - given[f.name]).max() < 1e-6


def test_desired_last_on_the_frame_the_target_was_given_in(scene):
    """frame: last, desired: last, with every face lost on the way back (grey frames before
    the given one): the desired faces are the given ones, not the lost ones of the forward pass."""
    from uvs_cli.vision.faces_prepass import prepare_faces
    box, poses, images, _ = scene
    target = parse_faces_target("box_faces.yaml", faces_target_dict(box, A, *poses[0], frame="last"), "0" * 64)
    card = np.full_like(images[0], 128)
    timed = [(0.0, card), (1 / 30, card), (2 / 30, images[0])]
    _, desired = prepare_faces(target, timed, "last")
    given = _given_corners(target)
    ok = [f for f in desired.faces if f.ok]
    assert len(ok) >= 2
    for f in ok:
        assert np.abs(f.corners - given[f.name]).max() < 1e-6


def test_a_face_given_at_a_slant_it_can_be_kept_at_is_tracked_from_its_given_frame():
    """A face whose given view is too oblique to pick up a predicted face (foreshortening 0.31,
    below PICKUP's 0.35) but not to keep one (DROP's 0.25): its corners are given there, so
    it is tracked from that frame, and does not wait for a prediction, which needs a camera
    (with clicks too rough to give one, as on ViSP's mbt/cube, it waited for good)."""
    from uvs_cli.sim.render_box import Box, face_corners_px, faces_target_dict, noise_textures, render_box, turn_poses
    from uvs_cli.vision.faces_target import parse_faces_target
    from uvs_cli.vision.faces_view import given_homography

    A = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
    box = Box(textures=noise_textures())
    poses = turn_poses(8, 30.0, 40.0, box=box)
    target = parse_faces_target("b.yaml", faces_target_dict(box, A, *poses[0], faces=("top", "right")), "0" * 64)
    assert 0.25 < foreshortening(given_homography(target.faces[1]), target.faces[1]) < 0.35
    tracker = FaceTracker(target)
    for k, (R, t) in enumerate(poses):
        right = tracker.update(render_box(box, A, R, t, (640, 480), 1.0, np.random.default_rng(k), 2)).faces[1]
        assert right.ok and right.state == "tracked", (k, right.state, right.reason)
        assert np.max(np.linalg.norm(right.corners - face_corners_px(box, "right", A, R, t), axis=1)) < 0.5
