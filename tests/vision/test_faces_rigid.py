"""The faces as one rigid body (vision.faces_rigid, vision.faces) against the renderer's truth.

A face's texture pins its corners unevenly (vision.faces_align.corner_information says how
well); fusing the faces tracked in a frame into one camera motion, under the camera their
given corners determine, carries each face's well-pinned directions to the others. A body
that does not fit (a face given the wrong size) must be left, not trusted."""

import cv2
import numpy as np
import pytest
from conftest import A_BOX, BOX_SIZE, box_turn

from uvs_cli.sim.render_box import face_corners_px, faces_target_dict, render_box
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.faces import RIGID_OFF_SHARE, FaceTracker
from uvs_cli.vision.faces_align import align, corner_information, make_template
from uvs_cli.vision.faces_kind import FacesCornerTracker
from uvs_cli.vision.faces_rigid import RigidFaces, plausible_camera
from uvs_cli.vision.faces_target import parse_faces_target
from uvs_cli.vision.faces_view import corners_of, given_homography

A, SIZE = A_BOX, BOX_SIZE
FACES = ("top", "front", "right")


def _target(box, pose, stretch: float = 1.0, faces=FACES):
    doc = faces_target_dict(box, A, *pose, faces=faces)
    doc["faces"][1]["size"] = [box.side * stretch, box.side]
    doc["vanishing_families"] = [{"face": f, "axis": a} for f in faces for a in ("rows", "cols", "diag")]
    return parse_faces_target("box_faces.yaml", doc, "0" * 64)


@pytest.fixture(scope="module")
def turn():
    """16 views turning 15° round a noise-textured box, all three faces in view throughout."""
    return box_turn(16, 45.0, 60.0)


def _rotation_error_deg(rbar: np.ndarray, R_true: np.ndarray) -> float:
    U, _, Vt = np.linalg.svd(np.linalg.inv(A) @ rbar @ A)
    c = (np.trace((U @ Vt).T @ R_true) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _rbar_errors(turn, target) -> list[float]:
    box, poses, images = turn
    tracker = FacesCornerTracker(target)
    corners = [tracker.update(img) for img in images]
    out = []
    for k in range(1, len(images)):
        vr = measure(target, corners[k], corners[0])
        assert vr.ok, (k, vr.status, vr.reason)
        out.append(_rotation_error_deg(vr.rbar, poses[k][0] @ poses[0][0].T))
    return out


def test_the_given_corners_of_three_faces_determine_the_camera(turn):
    box, poses, _ = turn
    target = _target(box, poses[0])
    given = [given_homography(s) for s in target.faces]
    body = RigidFaces.from_given(list(target.faces), given, [0, 1, 2], SIZE)
    assert body is not None
    # the corners are given to 0.001 px: A follows to well under a pixel
    assert np.max(np.abs(body.A - A)) < 0.5, body.A
    assert RigidFaces.from_given(list(target.faces), given, [0, 1], SIZE) is None


def test_the_motion_jacobian_is_exact(turn):
    box, poses, _ = turn
    target = _target(box, poses[0])
    body = RigidFaces.from_given(list(target.faces), [given_homography(s) for s in target.faces], [0, 1, 2], SIZE)
    rng = np.random.default_rng(3)
    R, t = cv2.Rodrigues(rng.normal(0, 0.2, 3))[0], rng.normal(0, 0.02, 3)
    for k in range(3):
        x, J = body.project(k, R, t)
        num = np.zeros_like(J)
        for j in range(6):       # central differences, R ← exp([ω]×) R
            d = np.zeros(6)
            d[j] = 1e-6
            plus = body.project(k, cv2.Rodrigues(d[:3])[0] @ R, t + d[3:])[0]
            minus = body.project(k, cv2.Rodrigues(-d[:3])[0] @ R, t - d[3:])[0]
            num[:, j] = (plus - minus) / 2e-6
        assert np.allclose(J, num, rtol=1e-4, atol=1e-3), (k, np.abs(J - num).max())


def test_corner_information_predicts_the_scatter_of_an_alignment(turn):
    """30 renders of one view with fresh pixel noise: the corners' σ that the information gives
    is that of the aligned corners to within a factor of about two (it is taken from the
    residuals, which hold the renderer's interpolation as well as the noise: conservative)."""
    box, poses, images = turn
    target = _target(box, poses[0])
    spec = target.faces[1]
    H0 = given_homography(spec)
    tpl = make_template(images[0], H0, corners_of(H0, spec))
    truth = face_corners_px(box, spec.name, A, *poses[3])
    Ht = cv2.findHomography(spec.corners_m, truth)[0]
    corners, infos = [], []
    for s in range(30):
        img = render_box(box, A, *poses[3], SIZE, 1.0, np.random.default_rng(1000 + s), 2)
        al = align(tpl, img, Ht @ np.linalg.inv(tpl.H))
        corners.append(corners_of(al.W @ tpl.H, spec).ravel())
        infos.append(corner_information(tpl, img, al.W))
    empirical = np.std(corners, axis=0)
    predicted = np.sqrt(np.diag(np.linalg.inv(np.mean(infos, axis=0))))
    ratio = predicted / empirical
    assert np.all((ratio > 0.7) & (ratio < 3.0)), ratio


def test_the_faces_fused_into_one_body_are_nearer_the_truth(turn):
    box, poses, images = turn
    target = _target(box, poses[0])
    tracker = FaceTracker(target)
    worst = 0.0
    for k, img in enumerate(images):
        frame = tracker.update(img)
        for ft in frame.faces:
            assert ft.ok, (k, ft.name, ft.reason)
            assert ft.rigid == (k > 0), (k, ft.name)        # the given frame itself is exact
            truth = face_corners_px(box, ft.name, A, *poses[k])
            worst = max(worst, float(np.max(np.linalg.norm(ft.corners - truth, axis=1))))
    # each face on its own: 0.03-0.10 px on this turn; the body: a few hundredths
    assert worst < 0.05, worst
    errors = _rbar_errors(turn, target)
    assert np.median(errors) < 0.012 and max(errors) < 0.03, errors


def test_a_face_given_the_wrong_size_leaves_the_body(turn):
    """The front face given 15 % too wide: the body's camera, from the given corners, is off,
    the faces' own tracks leave it in proportion to the motion, by more than RIGID_OFF_SHARE,
    and they are measured on their own: R̄ 0.22° off (median; 0.6° at most), where fused
    throughout it would be 1.3° off (1.9° at most)."""
    box, poses, images = turn
    target = _target(box, poses[0], stretch=1.15)
    tracker = FaceTracker(target)
    frames = [tracker.update(img) for img in images]
    assert all(f.rigid_misfit > RIGID_OFF_SHARE for f in frames[1:])
    assert not any(ft.rigid for f in frames for ft in f.faces)
    errors = _rbar_errors(turn, target)
    assert np.median(errors) < 0.4 and max(errors) < 1.0, errors


def test_an_a_no_camera_has_is_not_used():
    good = np.array([[600.0, 1.0, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])
    assert plausible_camera(good, SIZE)
    # rbt/sequence's roughly clicked cube: the principal point off the image, a large skew
    assert not plausible_camera(np.array([[594.1, -153.0, 691.4], [0.0, 830.6, 469.7], [0, 0, 1.0]]), SIZE)
    assert not plausible_camera(np.array([[600.0, 0.0, 320.0], [0.0, 1500.0, 240.0], [0, 0, 1.0]]), SIZE)
