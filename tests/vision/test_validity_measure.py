"""Frames that today's estimators would call ok but that no rigid motion explains are refused by
the SPEC §2 rules on the way out of measure(), with the failing rule as status (exact projections
of a constructed points target: no noise, so only the rule can refuse)."""

import numpy as np
import pytest
import yaml

from uvs_cli.sim.render import look_at
from uvs_cli.vision.detect import BoardCorners
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.points import PointCorners
from uvs_cli.vision.target import load_target

A = np.array([[600.0, 2.0, 320.0], [0.0, 590.0, 240.0], [0.0, 0.0, 1.0]])
DIRS = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 1.0], [1.0, -2.0, 1.5]])


def _world():
    """Four coplanar points on z = 0, then two 3-D segments for each direction (points of their
    own, so one family can be relabelled without touching the others)."""
    rng = np.random.default_rng(5)
    pts = [[-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0], [0.0, -0.05, 0]]
    fams = []
    for d in DIRS:
        d = d / np.linalg.norm(d)
        fam = []
        for _ in range(2):
            x = rng.uniform(-0.12, 0.12, 3)
            fam.append((len(pts), len(pts) + 1))
            pts += [list(x), list(x + 0.25 * d)]
        fams.append(fam)
    return np.array(pts), fams


def _project(X, R, t):
    p = (A @ (R @ X.T + t[:, None])).T
    return p[:, :2] / p[:, 2:3]


POSE_D = look_at([0.5, 0.2, 0.6], [0.0, 0.0, 0.0])
POSE_C = look_at([0.55, -0.05, 0.55], [0.02, 0.01, 0.0])


@pytest.fixture(scope="module")
def target(tmp_path_factory):
    X, fams = _world()
    names = [f"p{i}" for i in range(len(X))]
    xy = _project(X, *POSE_D)
    doc = {"kind": "points", "frame": "first",
           "points": {n: [float(u), float(v)] for n, (u, v) in zip(names, xy)},
           "coplanar_points": names[:5],
           "vanishing_families": [[[names[a], names[b]] for a, b in f] for f in fams]}
    p = tmp_path_factory.mktemp("valid") / "t.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return load_target(p)


def _corners(xy):
    n = len(xy)
    return PointCorners((BoardCorners(np.arange(n), np.asarray(xy, float), np.ones(n, bool)),),
                        (640, 480), (), ("",) * n)


@pytest.mark.parametrize("estimator", ["paper", "best"])
def test_a_true_motion_is_ok(target, estimator):
    X, _ = _world()
    vr = measure(target, _corners(_project(X, *POSE_C)), _corners(_project(X, *POSE_D)), estimator)
    assert vr.ok, (vr.status, vr.reason)
    assert vr.quality["eigen_defect"] < 1e-9 and vr.quality["orientation_min_cos"] > 0.99


def test_rbar_with_real_eigenvalues_is_refused(target):
    """The desired image warped by M with eigenvalues (1.35, 1, 0.74): every line agrees with
    R̄ = M, α > 0, and M passes the characteristic-polynomial test; it is no rotation."""
    X, _ = _world()
    xy_d = _project(X, *POSE_D)
    S = A @ look_at([1.0, 2.0, 3.0], [0.0, 0.0, 0.0])[0]
    M = S @ np.diag([1.35, 1.0, 0.74]) @ np.linalg.inv(S)
    p = np.c_[xy_d, np.ones(len(xy_d))] @ M.T
    vr = measure(target, _corners(p[:, :2] / p[:, 2:3]), _corners(xy_d), "paper")
    assert vr.status == "not_a_rotation" and vr.alpha is None
    assert "rotation" in vr.reason and vr.quality["eigen_defect"] > 0.2


@pytest.mark.parametrize("estimator", ["paper", "best"])
def test_a_family_labelled_backwards_is_refused(target, estimator):
    """Family 3's pairs swapped end for end in the current image: the same lines, so the DLT
    (blind to signs) gives the same R̄, which now sends that vanishing point to its opposite."""
    X, fams = _world()
    xy = _project(X, *POSE_C)
    for a, b in fams[2]:
        xy[[a, b]] = xy[[b, a]]
    vr = measure(target, _corners(xy), _corners(_project(X, *POSE_D)), estimator)
    assert not vr.ok
    if estimator == "paper":
        assert vr.status == "flipped_vanishing_point" and "family 3 (p" in vr.reason
