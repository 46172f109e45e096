"""measure_faces (vision.faces_kind) on exact face homographies of the cube against the true
R̄ = A R A⁻¹ (SPEC §2, §4: each family's vanishing point H·(d, 0)), and the refusal of faces
whose directions all lie in one plane (two parallel faces)."""

from __future__ import annotations

import numpy as np
import pytest

from uvs_cli.sim.render_box import Box, face_to_image, faces_target_dict, turn_poses
from uvs_cli.status import Status
from uvs_cli.vision.estimators import KNOWN_CAMERA, measure, measure_many
from uvs_cli.vision.faces import FacesFrame, FaceTrack, normalized
from uvs_cli.vision.faces_kind import face_corners
from uvs_cli.vision.faces_target import parse_faces_target
from uvs_cli.vision.target_file import PLANAR_DIRECTIONS
from uvs_cli.vision.target_kind import kind_of

A = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
BOX = Box()
CUR, DES = turn_poses(2, 20.0, 40.0, box=BOX)


def _target(faces, families):
    doc = faces_target_dict(BOX, A, *DES, faces=faces)
    doc["vanishing_families"] = [{"face": f, "axis": a} for f, a in families]
    return parse_faces_target("box.yaml", doc, "0" * 64)


def _corners(target, pose):
    tracks = tuple(FaceTrack(s.name, "tracked", "", normalized(face_to_image(BOX, s.name, A, *pose), s))
                   for s in target.faces)
    return face_corners(target, FacesFrame(tracks, (640, 480)))


TWO_FACES = (("top", "front"), [("top", "rows"), ("top", "diag"), ("front", "cols"), ("front", "diag")])


@pytest.mark.parametrize("estimator, tol", [("paper", 1e-9), ("best", 1e-6)])
def test_exact_faces_give_the_true_rbar(estimator, tol):
    target = _target(*TWO_FACES)
    cur, des = _corners(target, CUR), _corners(target, DES)
    vr = measure(target, cur, des, estimator)
    assert vr.status == Status.OK, (vr.status, vr.reason)
    R = CUR[0] @ DES[0].T
    truth = A @ R @ np.linalg.inv(A)
    assert np.abs(vr.rbar - truth).max() < tol
    assert vr.alpha is not None and np.all(vr.alpha > 0)
    # with the camera known (what calibration: causal measures with once Â is determined)
    known = measure_many(target, [cur], des, KNOWN_CAMERA, camera=A)[0]
    assert known.status == Status.OK and np.abs(known.rbar - truth).max() < 1e-6


def test_parallel_faces_are_refused_with_the_planar_message():
    target = _target(("top", "bottom"), [("top", "rows"), ("top", "cols"), ("bottom", "rows"),
                                         ("bottom", "cols")])
    cur, des = _corners(target, CUR), _corners(target, DES)
    vr = measure(target, cur, des)
    assert vr.status == Status.DEGENERATE_VANISHING_POINTS
    words = kind_of(target).explain(cur, vr)
    assert words == f"{PLANAR_DIRECTIONS} (families: top rows, top cols, bottom rows, bottom cols)"


def _twist(spec, deg: float) -> np.ndarray:
    """The face's own coordinates turned ``deg`` about its centre: what a face's track that
    has turned on the face gives (H_cur @ this)."""
    c, a = np.mean(spec.corners_m, axis=0), np.radians(deg)
    T = np.array([[1.0, 0.0, c[0]], [0.0, 1.0, c[1]], [0.0, 0.0, 1.0]])
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return T @ Rz @ np.linalg.inv(T)


def _corners_with_one_turned(target, pose, face: str, deg: float):
    tracks = tuple(FaceTrack(s.name, "tracked", "",
                             normalized(face_to_image(BOX, s.name, A, *pose) @ (_twist(s, deg) if s.name == face
                                                                                 else np.eye(3)), s))
                   for s in target.faces)
    return face_corners(target, FacesFrame(tracks, (640, 480)))


@pytest.mark.parametrize("estimator", ["paper", "best"])
def test_a_face_that_turns_apart_from_the_others_is_refused(estimator):
    """Two faces: the front's track turned 6° on the face from the top's. With four families the DLT
    fits the four vanishing points exactly and every rule passes, but no rigid motion carries
    both faces: refused (bad_fit), the face named. Untilted, the same faces pass (exactly)."""
    target = _target(*TWO_FACES)
    des = _corners(target, DES)
    ok = measure(target, _corners(target, CUR), des, estimator)
    assert ok.status == Status.OK and ok.quality["rigid_transfer_px"] < 1e-6
    vr = measure(target, _corners_with_one_turned(target, CUR, "front", 6.0), des, estimator)
    assert vr.status == Status.BAD_FIT, (vr.status, vr.quality.get("rigid_transfer_px"))
    assert "face front does not move with the others as one rigid object" in vr.reason
    assert vr.quality["rigid_transfer_px"] > 5.0
    # the distance in the words reads as more than what is allowed, however near it is
    said = float(vr.reason.split("up to ")[1].split(" px")[0])
    assert said > 5.0 and abs(said - vr.quality["rigid_transfer_px"]) < 0.1, vr.reason


def test_a_face_that_turns_apart_is_left_out_when_the_others_suffice():
    """Three faces (top, front, right; O_1..O_4 on top): the right face's track turned
    6° on the face. R̄ is measured again without it, from top and front: the true R̄, and the quality
    record names the face left out."""
    families = [("top", "rows"), ("top", "diag"), ("front", "cols"), ("front", "diag"), ("right", "diag")]
    target = _target(("top", "front", "right"), families)
    vr = measure(target, _corners_with_one_turned(target, CUR, "right", 6.0), _corners(target, DES), "paper")
    assert vr.status == Status.OK, (vr.status, vr.reason)
    assert vr.quality["rigid_dropped_face"] == 3.0          # right, index 2, + 1
    assert vr.quality["rigid_transfer_all_px"] > 5.0 and vr.quality["rigid_transfer_px"] < 1e-6
    truth = A @ CUR[0] @ DES[0].T @ np.linalg.inv(A)
    assert np.abs(vr.rbar - truth).max() < 1e-9
    # the coplanar face itself, which gives α and O_1..O_4, is never the one left out
    vr = measure(target, _corners_with_one_turned(target, CUR, "top", 6.0), _corners(target, DES), "paper")
    assert vr.status == Status.BAD_FIT and "face top" in vr.reason


def test_a_frame_the_fit_leaves_to_the_rigid_fit_is_labelled_rigid():
    """Measured with a camera matrix that is not the camera's (fx 30 % off), the faces' pose fit
    does not hold, and the faces' homographies as one rigid body (``rigid``, which needs no A)
    measure the frame: the true R̄, and its quality record names ``rigid``, the estimator whose
    R̄ it carries, not the camera's fit."""
    from uvs_cli.vision.estimators import estimator_used
    target = _target(*TWO_FACES)
    wrong = A @ np.diag([1.3, 1.0, 1.0])
    vr = measure_many(target, [_corners(target, CUR)], _corners(target, DES), KNOWN_CAMERA, camera=wrong)[0]
    assert vr.status == Status.OK and vr.quality.get("pinhole_rejected") == 1.0
    assert vr.quality.get("rigid_fallback") == 1.0 and "dlt_fallback" not in vr.quality
    truth = A @ CUR[0] @ DES[0].T @ np.linalg.inv(A)
    assert np.abs(vr.rbar - truth).max() < 1e-6, np.abs(vr.rbar - truth).max()
    assert estimator_used(vr.estimator, vr.quality) == "rigid"
    fit = measure_many(target, [_corners(target, CUR)], _corners(target, DES), KNOWN_CAMERA, camera=A)[0]
    assert estimator_used(fit.estimator, fit.quality) == KNOWN_CAMERA


def test_a_face_lost_where_the_frame_has_too_few_families_is_named():
    """Two faces, the front one not tracked (lost as oblique): the measurement has only the top's
    two families, and the words say which face is missing and why before what that leaves."""
    target = _target(*TWO_FACES)
    des = _corners(target, DES)
    tracks = tuple(FaceTrack(s.name, "tracked", "", normalized(face_to_image(BOX, s.name, A, *CUR), s))
                   if s.name == "top" else FaceTrack(s.name, "lost", "oblique", None) for s in target.faces)
    cur = face_corners(target, FacesFrame(tracks, (640, 480)))
    vr = measure(target, cur, des)
    assert vr.status == Status.NO_TARGET
    words = kind_of(target).explain(cur, vr)
    assert words.startswith("face front: lost (oblique); 2 of the families are on faces tracked in both images"), words


def _noisy_corners(target, pose, rng, sigma):
    """The faces with each image corner moved by N(0, σ²) px (a tracker's error), H through them."""
    from uvs_cli.geometry.homography import dlt
    from uvs_cli.vision.faces import corners_of

    tracks = []
    for s in target.faces:
        c = corners_of(normalized(face_to_image(BOX, s.name, A, *pose), s), s) + rng.normal(0, sigma, (4, 2))
        H = dlt(np.column_stack([s.corners_m, np.ones(4)]), np.column_stack([c, np.ones(4)]))
        tracks.append(FaceTrack(s.name, "tracked", "", normalized(H, s)))
    return face_corners(target, FacesFrame(tuple(tracks), (640, 480)))


def test_frames_whose_two_views_leave_a_undetermined_are_measured_by_the_faces_rigid_fit():
    """Two faces tracked to 1 px, the camera turning 2° in 10 frames: where the two views leave
    A undetermined, the pose fit is not used; the DLT of the faces' vanishing points was too
    coarse there (2 of 10 frames refused by the rigidity check, others 1.0-1.9° off). The faces'
    homographies as one rigid body measure those frames instead: every frame valid, each within
    1.5° of the truth (the pose fit's own frames within 0.6°)."""
    from uvs_cli.vision.estimators import estimator_used
    target = _target(*TWO_FACES)
    poses = turn_poses(11, 30.0, 32.0, box=BOX)
    rng = np.random.default_rng(0)
    des = _noisy_corners(target, poses[0], rng, 0.0)
    used = []
    for pose in poses[1:]:
        vr = measure(target, _noisy_corners(target, pose, rng, 1.0), des, "best")
        assert vr.status == Status.OK, (vr.status, vr.reason)
        X = np.linalg.inv(A) @ vr.rbar @ A
        U, _, Vt = np.linalg.svd(X)
        R = (U @ Vt).T @ (pose[0] @ poses[0][0].T)
        err = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
        name = estimator_used(vr.estimator, vr.quality)
        used.append(name)
        assert err < (1.5 if name == "rigid" else 0.6), (name, err)
    assert "rigid" in used and "paper" not in used, used
