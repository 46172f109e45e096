"""Vanishing points from point pairs and the points-target measurement against exact geometry:
projections of the cube's corners (no rendering), so every estimate must be exact."""

import numpy as np
import pytest
import yaml

from uvs_cli.sim.render import look_at
from uvs_cli.sim.render_box import point_depths, points_world, project_points, reference_target_dict
from uvs_cli.vision.detect import BoardCorners
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.points import PointCorners
from uvs_cli.vision.target import load_target
from uvs_cli.vision.vanishing import vanishing_point_from_pairs

from points_scene import A, BOX, poses


def _corners(xy):
    n = len(xy)
    return PointCorners((BoardCorners(np.arange(n), np.asarray(xy, float), np.ones(n, bool)),),
                        (320, 240), (), ("",) * n)


@pytest.fixture(scope="module")
def target(tmp_path_factory):
    p = tmp_path_factory.mktemp("vp") / "box.yaml"
    p.write_text(yaml.safe_dump(reference_target_dict(BOX, A, *poses(2)[0]), sort_keys=False))
    return load_target(p)


def test_family_vanishing_point_is_the_image_of_its_direction_with_its_sign(target):
    R, t = poses(2)[1]
    xy = project_points(BOX, list(target.names), A, R, t)
    X = points_world(BOX, list(target.names))
    for fam in target.families:
        a, b = fam[0]
        d = R @ (X[b] - X[a])                     # the family's 3-D direction, camera frame
        v_true = A @ d
        fit = vanishing_point_from_pairs(xy, list(fam))
        cos = fit.vp @ v_true / np.linalg.norm(v_true)
        assert cos == pytest.approx(1.0, abs=1e-10)      # same point, same sign
        for line in fit.lines:                            # every line passes through it
            assert abs(line @ fit.vp) < 1e-9


def test_a_family_parallel_in_the_image_has_its_vanishing_point_at_infinity():
    xy = np.array([[10.0, 10.0], [110.0, 10.0], [20.0, 50.0], [120.0, 50.0], [0.0, 90.0], [60.0, 90.0]])
    fit = vanishing_point_from_pairs(xy, [(0, 1), (2, 3), (4, 5)])
    assert abs(fit.vp[2]) < 1e-12 and abs(abs(fit.vp[0]) - 1.0) < 1e-12
    assert fit.vp[0] > 0                      # pairs run towards +u
    assert vanishing_point_from_pairs(xy, [(0, 1)]) is None
    # pairs all on one line: no common point is defined
    assert vanishing_point_from_pairs(np.array([[0.0, 0], [1, 0], [2, 0], [3, 0]]), [(0, 1), (2, 3)]) is None


@pytest.mark.parametrize("estimator", ["paper", "best"])
def test_exact_points_give_the_true_rbar_and_depth_ratios(target, estimator):
    names = list(target.names)
    (R_d, t_d), (R, t) = poses(12)[0], poses(12)[-1]
    des = _corners(project_points(BOX, names, A, R_d, t_d))
    cur = _corners(project_points(BOX, names, A, R, t))
    vr = measure(target, cur, des, estimator)
    assert vr.ok and vr.estimator == ("paper" if estimator == "paper" else "plane_parallax")
    rbar_true = A @ (R @ R_d.T) @ np.linalg.inv(A)
    np.testing.assert_allclose(vr.rbar, rbar_true, atol=1e-8 * np.abs(rbar_true).max())
    o = list(target.o_points)
    z, z_des = point_depths(BOX, names, R, t)[o], point_depths(BOX, names, R_d, t_d)[o]
    np.testing.assert_allclose(vr.alpha, z_des / z, rtol=1e-9)
    np.testing.assert_allclose(vr.points, cur.positions(len(names))[o])


def test_plane_parallax_is_exact_under_pure_rotation(target):
    """x_f = 0: there is no parallax and no epipole; R̄ = G then, and the estimate must not break."""
    names = list(target.names)
    eye = np.array([0.62, 0.42, 0.55])
    R_d, t_d = look_at(eye, [0.0, 0.0, 0.08])
    R, t = look_at(eye, [0.03, -0.02, 0.10])
    vr = measure(target, _corners(project_points(BOX, names, A, R, t)),
                 _corners(project_points(BOX, names, A, R_d, t_d)), "best")
    rbar_true = A @ (R @ R_d.T) @ np.linalg.inv(A)
    np.testing.assert_allclose(vr.rbar, rbar_true, atol=1e-7 * np.abs(rbar_true).max())
    o = list(target.o_points)
    z, z_des = point_depths(BOX, names, R, t)[o], point_depths(BOX, names, R_d, t_d)[o]
    np.testing.assert_allclose(vr.alpha, z_des / z, rtol=1e-7)   # rotation alone changes depth


def test_unknown_estimator_is_refused(target):
    c = _corners(target.points)
    with pytest.raises(ValueError, match="unknown estimator"):
        measure(target, c, c, "magic")


def _lose(xy, lost: dict[int, str]):
    """PointCorners of ``xy`` with the points in ``lost`` missing for the given reasons."""
    n = len(xy)
    keep = np.array([i not in lost for i in range(n)])
    ids = np.flatnonzero(keep)
    return PointCorners((BoardCorners(ids, np.asarray(xy, float)[keep], np.ones(len(ids), bool)),),
                        (320, 240), (), tuple(lost.get(i, "") for i in range(n)))


def test_a_family_short_of_two_lines_drops_out_and_fewer_than_four_is_invalid(target):
    names = list(target.names)
    (R_d, t_d), (R, t) = poses(12)[0], poses(12)[-1]
    des = _corners(project_points(BOX, names, A, R_d, t_d))
    xy = project_points(BOX, names, A, R, t)
    right = [i for i, n in enumerate(names) if n.startswith("right_")]
    # the right face gone: its one family has no line left, the other four carry on
    vr = measure(target, _lose(xy, {i: "out_of_image" for i in right}), des, "best")
    fam_right = [k for k, f in enumerate(target.families) if all(names[a].startswith("right_") for a, _ in f)]
    assert vr.ok and fam_right and np.all(vr.vanishing_points[fam_right[0]] == 0)
    rbar_true = A @ (R @ R_d.T) @ np.linalg.inv(A)
    np.testing.assert_allclose(vr.rbar, rbar_true, atol=1e-8 * np.abs(rbar_true).max())
    # the front face gone too: two families left, the frame is invalid and says why
    front = [i for i, n in enumerate(names) if n.startswith("front_")]
    lost = {i: "out_of_image" for i in right} | {i: "forward_backward" for i in front}
    vr = measure(target, _lose(xy, lost), des, "best")
    assert not vr.ok and vr.status == "lost_forward_backward" and vr.rbar is None
    # O_1 lost: invalid whatever else is seen, with O_1's reason
    vr = measure(target, _lose(xy, {target.o_points[0]: "appearance"}), des, "best")
    assert vr.status == "lost_appearance" and vr.points is None
