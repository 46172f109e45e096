"""Long sequences, small targets and points leaving the image (rendered cube, real renderer)."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from uvs_cli.sim.render import look_at
from uvs_cli.sim.render_box import Box, camera_centre, orbit_poses, project_points, reference_target_dict, render_box
from uvs_cli.vision.points import BORDER_PX, PointTracker
from uvs_cli.vision.target import load_target

SIZE = (320, 240)
A = np.array([[400.0, 2.0, 160.0], [0.0, 390.0, 120.0], [0.0, 0.0, 1.0]])
BOX = Box()
# the cube's own vertices: L-corners against the background or another face, where LK drifts
VERTICES = ["top_0_0", "top_5_0", "top_5_5", "front_0_0", "front_4_0", "right_4_0"]


def _target(tmp: Path, pose, vertices=(), click=1.0):
    d = reference_target_dict(BOX, A, *pose, click_error_px=click, rng=np.random.default_rng(7))
    for n in vertices:
        u, v = project_points(BOX, [n], A, *pose)[0]
        d["points"][n] = [float(u), float(v)]
    p = tmp / "box.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return load_target(p)


def _track(target, poses, size=SIZE, a=A):
    tracker, out = PointTracker(target), []
    for k, pose in enumerate(poses):
        c = tracker.update(render_box(BOX, a, *pose, size, 1.0, np.random.default_rng(k), supersample=3))
        out.append((c, project_points(BOX, list(target.names), a, *pose)))
    return out


@pytest.mark.slow  # a long tracked sequence (6 s); CI runs it
def test_no_drift_over_a_long_sequence(tmp_path):
    """200 frames out and back along a 30° orbit: the error of every point (vertices included)
    stays bounded and does not grow: the last frames are as good as the first."""
    half = orbit_poses(100, sweep_deg=30, rise=0.08, approach=0.15)
    poses = half + half[::-1]
    target = _target(tmp_path, poses[0], [v for v in VERTICES if v != "right_4_0"])
    frames = _track(target, poses)
    err = np.array([np.linalg.norm(c.positions(target.n_points) - truth, axis=1) for c, truth in frames])
    assert np.isfinite(err).mean() > 0.98
    e = err[np.isfinite(err)]
    first, last = np.nanmedian(err[:20]), np.nanmedian(err[-20:])
    print(f"200 frames: median {np.median(e):.3f} px, p99 {np.percentile(e, 99):.3f}, max {e.max():.3f}; "
          f"median first 20 {first:.3f}, last 20 {last:.3f}")
    assert np.median(e) < 0.3 and e.max() < 2.0
    assert last < first + 0.1


def test_a_target_80px_wide(tmp_path):
    """The cube ~1.4 m away: 80 px across, its checker corners 7-15 px apart."""
    poses = orbit_poses(30, start=(0.99, 0.67, 0.88), sweep_deg=10, rise=0.05, approach=0.0)
    outline = ["top_0_0", "top_5_0", "top_0_5", "top_5_5", "front_0_0", "front_4_0", "right_0_0", "right_4_0"]
    truth0 = project_points(BOX, outline, A, *poses[0])
    width = truth0[:, 0].max() - truth0[:, 0].min()
    assert 70 < width < 95, width
    target = _target(tmp_path, poses[0], click=0.5)
    frames = _track(target, poses)
    err = np.array([np.linalg.norm(c.positions(target.n_points) - truth, axis=1) for c, truth in frames])
    e = err[np.isfinite(err)]
    print(f"80 px target: {np.isfinite(err).mean():.0%} of point-frames tracked, median {np.median(e):.3f} px, "
          f"max {e.max():.3f}")
    assert np.isfinite(err).mean() > 0.9
    assert np.median(e) < 0.3 and e.max() < 2.0


def test_a_point_leaving_the_image_is_lost_then_redetected_when_back(tmp_path):
    R0, t0 = orbit_poses(1, sweep_deg=0)[0]
    eye, right = camera_centre(R0, t0), R0[0]
    look = np.array([0, 0, 0.08])
    shift = [0.012 * min(k, 40 - k) for k in range(41)]      # pan right and back
    poses = [look_at(eye + right * s, look + right * s) for s in shift]
    target = _target(tmp_path, (R0, t0))
    frames = _track(target, poses)
    outside = np.array([truth[:, 0] < BORDER_PX - 0.5 for _, truth in frames])
    gone = np.flatnonzero(outside.any(axis=0))
    assert len(gone)
    for i in gone:
        ks = np.flatnonzero(outside[:, i])
        for k in ks:
            c, _ = frames[k]
            assert c.state[i] == "lost" and c.lost[i] == "out_of_image", (target.names[i], k)
        back = [k for k in range(ks[-1] + 1, len(frames)) if frames[k][1][i, 0] > 25]
        assert back
        c, truth = frames[back[0] + 2]
        assert c.state[i] != "lost", target.names[i]
        assert np.linalg.norm(c.positions(target.n_points)[i] - truth[i]) < 0.5
        assert any(frames[k][0].state[i] == "redetected" for k in range(ks[-1], back[0] + 3))
