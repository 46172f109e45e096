"""The log's camera from a faces target (vision.camera, vision.selfcal) against the renderer's A.

A faces target's corners carry a nominal σ (its lattice points are exact on each face's
homography), so the information of the fit alone cannot say how well Â is known. A face given
with the wrong size makes the views fit no rigid rig and no camera: Â is then off by tens of
pixels. That fit must not be used (its RMS is above FIT_MAX_RMS_PX), and its σ must grow with
the misfit (the χ²/ν factor), where it used to claim a fraction of a pixel."""

import numpy as np
import pytest

from conftest import A_BOX, BOX_SIZE, box_turn

from uvs_cli.sim.render_box import faces_target_dict
from uvs_cli.vision.camera import FIT_MAX_RMS_PX, CameraEstimate, camera_view
from uvs_cli.vision.faces_kind import FacesCornerTracker
from uvs_cli.vision.faces_target import parse_faces_target

A, SIZE = A_BOX, BOX_SIZE


@pytest.fixture(scope="module")
def turn():
    return box_turn(16, 15.0, 45.0)


def _estimate(turn, stretch: float) -> CameraEstimate:
    """The causal estimate over the turn, the front face given ``stretch`` times its width."""
    box, poses, images = turn
    doc = faces_target_dict(box, A, *poses[0], faces=("top", "front"))
    doc["faces"][1]["size"] = [box.side * stretch, box.side]
    target = parse_faces_target("box_faces.yaml", doc, "0" * 64)
    tracker, est = FacesCornerTracker(target), CameraEstimate()
    for img in images:
        est.add(camera_view(target, tracker.update(img)))
    return est


def _params(a: np.ndarray) -> np.ndarray:
    return np.array([a[0, 0], a[1, 1], a[0, 1], a[0, 2], a[1, 2]])


def test_true_faces_give_a_camera_within_its_sigma(turn):
    est = _estimate(turn, 1.0)
    m = est.current
    assert m is not None and m.determined
    assert est.fit.rms_px < 0.1 and est.fit.variance_factor == 1.0
    err = np.abs(_params(m.A) - _params(A))
    assert np.all(err <= 3.0 * m.sigma + 0.5), (err, m.sigma)


@pytest.mark.parametrize("stretch", [1.05, 1.15])
def test_a_face_of_the_wrong_size_gives_no_camera_to_measure_with(turn, stretch):
    est = _estimate(turn, stretch)
    m = est.current
    err = np.abs(_params(m.A) - _params(A))
    assert err.max() > 20.0                      # the fit is far off the camera ...
    assert est.fit.rms_px > FIT_MAX_RMS_PX       # ... and says so by its misfit
    assert not m.determined
    # its σ is the misfit's, not the nominal σ's: within a factor of a few of the error
    # (the error is systematic, so not within its 3σ)
    assert est.fit.variance_factor > 10.0
    assert np.max(err / m.sigma) < 25.0, (err, m.sigma)
    assert m.describe()["rms_px"] == pytest.approx(est.fit.rms_px)
