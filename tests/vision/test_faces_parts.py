"""The parts of vision.faces against exact geometry: the template alignment on a warped texture,
the prediction of an unseen face from exact homographies."""

import cv2
import numpy as np
import pytest

from uvs_cli.sim.render import look_at
from uvs_cli.sim.render_box import Box, face_to_image, noise_textures, render_box, visible_faces
from uvs_cli.vision.faces import corners_of, normalized
from uvs_cli.vision.faces_align import align, make_template
from uvs_cli.vision.faces_structure import FaceStructure
from uvs_cli.vision.faces_target import FaceSpec

A = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
BOX = Box(textures=noise_textures())


def _spec(name):
    return FaceSpec(name, ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)), (BOX.side, BOX.side))


def _view(az_deg, el_deg=35.0, dist=0.85):
    c = np.asarray(BOX.center)
    a, e = np.radians(az_deg), np.radians(el_deg)
    return look_at(c + dist * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)]), c)


@pytest.mark.parametrize("offset_px", [0.5, 2.0])
def test_alignment_recovers_the_true_warp_from_an_offset_start(offset_px):
    """Two renders of the cube 4° apart: the top face's warp between them is H1 H0⁻¹ exactly;
    started with every corner up to ``offset_px`` off, the refinement lands within 0.05 px."""
    (R0, t0), (R1, t1) = _view(30.0), _view(34.0)
    g0 = render_box(BOX, A, R0, t0, SIZE, 1.0, np.random.default_rng(1), 2)
    g1 = render_box(BOX, A, R1, t1, SIZE, 1.0, np.random.default_rng(2), 2)
    spec = _spec("top")
    H0, H1 = face_to_image(BOX, "top", A, R0, t0), face_to_image(BOX, "top", A, R1, t1)
    t = make_template(g0, H0, corners_of(H0, spec))
    true_c = corners_of(H1, spec)
    rng = np.random.default_rng(3)
    # a start: frame 0 -> frame 1 pixels through corners up to offset_px off, then from the
    # template's pixels (a crop of frame 0: t.H = shift H0)
    G = cv2.getPerspectiveTransform(corners_of(H0, spec).astype(np.float32),
                                    (true_c + rng.uniform(-offset_px, offset_px, (4, 2))).astype(np.float32))
    al = align(t, g1, G @ H0 @ np.linalg.inv(t.H))
    got = corners_of(al.W @ t.H, spec)
    assert al.converged and al.ncc > 0.99 and al.inliers > 0.9
    assert np.abs(got - true_c).max() < 0.05
    # the start was off by the offset: the test can fail
    assert np.abs(corners_of(G @ H0, spec) - true_c).max() > 0.4 * offset_px


def test_structure_predicts_an_unseen_face_exactly_from_exact_homographies():
    """With the faces' homographies exact (straight from the renderer's geometry), the right
    face, never tracked, is predicted in a view 40° on to a hundredth of a pixel."""
    (R0, t0), (R1, t1) = _view(20.0), _view(60.0)
    names = ("top", "front", "right")
    assert set(names) <= set(visible_faces(BOX, R0, t0))
    given = [normalized(face_to_image(BOX, n, A, R0, t0), _spec(n)) for n in names]
    st = FaceStructure(given, SIZE, [_spec(n) for n in names])
    now = {k: normalized(face_to_image(BOX, names[k], A, R1, t1), _spec(names[k])) for k in (0, 1)}
    for closed_form in (True, False):
        pred = st.predict(now, [2], closed_form=closed_form)[2]
        err = np.abs(corners_of(pred, _spec("right")) - corners_of(face_to_image(BOX, "right", A, R1, t1),
                                                                   _spec("right"))).max()
        assert err < 0.01, (closed_form, err)
