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
