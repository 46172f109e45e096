"""The pre-pass of a points target (vision.points_prepass.prepare_points): points given at a later frame
are tracked back to the first; the desired positions are exactly what the replay's tracker
reaches at the desired frame."""

import numpy as np
import pytest

from uvs_cli.vision.points_prepass import prepare_points
from uvs_cli.vision.track import Tracker

from points_scene import make_scene

N, RATE, GIVEN = 12, 30.0, 5


@pytest.fixture(scope="module")
def scene_frames(tmp_path_factory):
    scene = make_scene(tmp_path_factory.mktemp("pre"), N, frame_index=GIVEN, frame=GIVEN / RATE)
    frames = [(k / RATE, scene.render(k, np.random.default_rng(k))) for k in range(N)]
    return scene, frames


def _forward(target, frames):
    tr = Tracker(target)
    return [tr.update(g, None) for _, g in frames]


def test_points_given_at_a_later_frame_are_tracked_back_to_the_first(scene_frames):
    scene, frames = scene_frames
    target = scene.target()
    assert target.frame == pytest.approx(GIVEN / RATE)
    seeded, des = prepare_points(target, iter(frames), "last")
    fwd = _forward(seeded, frames)
    for k in (0, GIVEN, N - 1):
        err = np.linalg.norm(fwd[k].positions(target.n_points) - scene.truth(k, target.names), axis=1)
        assert np.all(err < 0.5), (k, err.max())
    # desired: last is the forward tracker's own last frame, bit for bit
    np.testing.assert_array_equal(des.positions(target.n_points), fwd[-1].positions(target.n_points))


def test_desired_at_seconds_and_first(scene_frames):
    scene, frames = scene_frames
    target = scene.target()
    seeded, des = prepare_points(target, iter(frames), "time", 0.2)
    fwd = _forward(seeded, frames)
    np.testing.assert_array_equal(des.positions(target.n_points), fwd[6].positions(target.n_points))
    seeded0, des0 = prepare_points(target, iter(frames), "first")
    np.testing.assert_array_equal(des0.positions(target.n_points), _forward(seeded0, frames)[0].positions(target.n_points))
    # each desired frame's points are tracked there from the given frame: near the truth
    for k, d in ((6, des), (0, des0)):
        err = np.linalg.norm(d.positions(target.n_points) - scene.truth(k, target.names), axis=1)
        assert np.all(err < 0.5), (k, err.max())


def test_a_log_too_short_for_the_given_or_desired_frame_is_an_error(scene_frames):
    scene, frames = scene_frames
    target = scene.target()
    with pytest.raises(ValueError, match="no frame at"):
        prepare_points(target, iter(frames[:GIVEN]), "first")
    with pytest.raises(ValueError, match="desired"):
        prepare_points(target, iter(frames), "time", 5.0)
