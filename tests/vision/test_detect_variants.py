"""Detection with other dictionaries and board shapes: AprilTag markers, non-square boards."""

import numpy as np
import yaml

from uvs_cli.sim.render import project_corners, render_rig
from uvs_cli.vision.detect import detect_corners
from uvs_cli.vision.estimators import measure
from uvs_cli.vision.target import load_target

from conftest import A_SKEW


def test_apriltag_non_square_boards(tmp_path, rig, poses):
    doc = {
        "dictionary": "DICT_APRILTAG_36h11",
        "boards": [
            {"name": "A", "squares": [5, 7], "square_length": 0.025, "marker_length": 0.019, "first_marker_id": 3},
            {"name": "B", "squares": [7, 5], "square_length": 0.025, "marker_length": 0.019, "first_marker_id": 40},
        ],
        "coplanar_points": {"board": "A", "corner_ids": [5, 7, 17, 19]},
        "vanishing_families": [{"board": "A", "axis": "rows"}, {"board": "A", "axis": "cols"},
                               {"board": "B", "axis": "rows"}, {"board": "B", "axis": "antidiag"}],  # (B diag runs along the crease)
    }
    p = tmp_path / "april.yaml"
    p.write_text(yaml.safe_dump(doc))
    target = load_target(p)
    assert target.boards[0].n_corners == 24 and target.boards[0].n_markers == 17
    frames = []
    for pose in poses:
        img = render_rig(target, rig, A_SKEW, *pose, (800, 600))
        f = detect_corners(target, img)
        gt = project_corners(target, rig, A_SKEW, *pose)
        for i, b in enumerate(f.boards):
            assert len(b) == target.boards[i].n_corners
            assert np.median(np.linalg.norm(b.xy - gt[i][b.ids], axis=1)) < 0.08
        frames.append(f)
    (Rc, _), (Rd, _) = poses
    rbar_true = A_SKEW @ Rc @ Rd.T @ np.linalg.inv(A_SKEW)
    for est in ("paper", "best"):
        res = measure(target, frames[0], frames[1], est)
        assert res.status == "ok"
        M = np.linalg.inv(A_SKEW) @ res.rbar @ A_SKEW @ (Rc @ Rd.T).T
        assert np.degrees(np.arccos(min(1.0, (np.trace(M) - 1) / 2))) < 0.5


def test_colour_and_16bit_images_are_accepted(target, rig, poses):
    img = render_rig(target, rig, A_SKEW, *poses[0], (640, 480))
    ref = detect_corners(target, img)
    bgr = np.dstack([img] * 3)
    for variant in (bgr, img.astype(np.uint16) * 257):
        f = detect_corners(target, variant)
        for a, b in zip(ref.boards, f.boards):
            np.testing.assert_array_equal(a.ids, b.ids)
            np.testing.assert_allclose(a.xy, b.xy, atol=1e-3)


def test_more_families_than_four(tmp_path, rig, poses):
    """All four axes of both boards: two of them (A antidiag, B diag) run along the crease of
    the reference rig, yet the eight together are well conditioned and R̄ is accurate."""
    from conftest import TARGET
    doc = yaml.safe_load(TARGET.read_text())
    doc["vanishing_families"] = [{"board": b, "axis": a} for b in "AB"
                                 for a in ("rows", "cols", "diag", "antidiag")]
    p = tmp_path / "eight.yaml"
    p.write_text(yaml.safe_dump(doc))
    target = load_target(p)
    rng = np.random.default_rng(2)
    cur, des = (detect_corners(target, render_rig(target, rig, A_SKEW, *pose, (640, 480), 1.0, rng))
                for pose in poses)
    (Rc, _), (Rd, _) = poses
    for est in ("paper", "best"):
        res = measure(target, cur, des, est)
        assert res.status == "ok" and res.vanishing_points.shape == (8, 3)
        M = np.linalg.inv(A_SKEW) @ res.rbar @ A_SKEW @ (Rc @ Rd.T).T
        assert np.degrees(np.arccos(min(1.0, (np.trace(M) - 1) / 2))) < 0.6


def test_detection_runs_in_a_spawned_worker(target, rig, poses):
    """detect_corners is what the pipeline sends to worker processes: target, image and result
    must cross a process boundary unchanged."""
    import multiprocessing as mp
    import pickle

    img = render_rig(target, rig, A_SKEW, *poses[0], (640, 480))
    local = detect_corners(target, img)
    assert pickle.loads(pickle.dumps(target)) == target
    with mp.get_context("spawn").Pool(1) as pool:
        remote = pool.apply(detect_corners, (target, img))
    for a, b in zip(local.boards, remote.boards):
        np.testing.assert_array_equal(a.ids, b.ids)
        np.testing.assert_array_equal(a.xy, b.xy)
