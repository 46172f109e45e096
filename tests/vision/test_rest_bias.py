"""Tracking costs no accuracy at rest: a carried corner lands where detection puts it.

Near the goal two images of the same pose differ by noise only, and the rotation the replay
reports rests on sub-pixel differences between the current corners and the desired image's. A
corner refined one way when tracked and another way when detected is off by a bias that no
averaging removes: the default replay was 0.038° off at rest where --no-track was 0.010°,
before tracked and detected corners shared one sub-pixel refinement (vision.subpix). Scored
against the rendered truth, with the default replay as it runs (tracking, and the camera
learned from the tracked corners: calibration causal).
"""

from __future__ import annotations

import numpy as np
import pytest

from uvs_cli.sim.render import render_rig
from uvs_cli.vision.detect import detect_corners
from uvs_cli.vision.frontend import TrackingFrontend, starts_segment

from uvs_testing import make_golden

MG = make_golden()
SIZE = (640, 480)
N_FRAMES = 40
REST = 0.2                      # the last 20 % of the frames: the camera at the goal
START = dict(eye=(0.68, 0.08, 0.60), look_at=(0.06, 0.01, 0.09))   # ~6° and 8 cm from the goal


LONG_FRAMES = 120           # the whole-log median's log (below)


def _poses(n_frames: int = N_FRAMES) -> list[tuple[np.ndarray, np.ndarray]]:
    n_rest = int(round(REST * n_frames))
    goal = MG.trajectory(2)[-1]
    return MG.trajectory(n_frames - n_rest, start=START) + [goal] * n_rest


@pytest.fixture(scope="module")
def resting_log(tmp_path_factory):
    """A rendered log approaching the goal, then resting there (noise only between frames);
    desired: its last frame."""
    return _resting_log(tmp_path_factory.mktemp("rest"), N_FRAMES)


def _resting_log(d, n_frames: int):
    from uvs_cli.logs.writer import OutputWriter
    from uvs_cli.vision.target import load_target

    target, rig = load_target(MG.TARGET), MG.placements()
    rng = np.random.default_rng(3)
    poses = _poses(n_frames)
    log = d / "rest.mcap"
    with OutputWriter(log, "ros2", compression="zstd") as w:
        for k, (R, t) in enumerate(poses):
            gray = render_rig(target, rig, MG.A_TRUE, R, t, SIZE, 1.0, rng)
            stamp = MG.STAMP0_NS + int(round(k * 1e9 / 30))
            w.write_message("/camera/image_raw", "sensor_msgs/msg/Image", MG.image_msg(gray, stamp, "mono8"), stamp)
    return log, MG.write_config(d / "rest.yaml"), poses


def _rotation_errors(out, poses) -> tuple[np.ndarray, np.ndarray]:
    """Per frame but the last (the desired image itself): the angle (°) between A⁻¹ R̄ A, projected
    onto SO(3), and the true R_cur_des (NaN where invalid); and the corners carried per frame."""
    from uvs_cli.logs.readback import read_derived

    derived = read_derived(out)
    A, R_d = MG.A_TRUE, poses[-1][0]
    err = []
    for k, st in enumerate(derived["/uvs/state"][:-1]):
        if not st["valid"]:
            err.append(np.nan)
            continue
        U, _, Vt = np.linalg.svd(np.linalg.inv(A) @ np.asarray(st["rbar"]).reshape(3, 3) @ A)
        chord = np.linalg.norm(U @ Vt - poses[k][0] @ R_d.T) / (2 * np.sqrt(2))
        err.append(np.degrees(2 * np.arcsin(min(chord, 1.0))))
    tracked = [float({v["key"]: v["value"] for v in q["values"]}.get("n_tracked", 0))
               for q in derived["/uvs/quality"][:-1]]
    return np.array(err), np.array(tracked)


@pytest.fixture(scope="module")
def replays(resting_log, tmp_path_factory):
    return _replays(resting_log, tmp_path_factory.mktemp("rest_out"))


def _replays(resting_log, d):
    from uvs_cli.config import load_config
    from uvs_cli.replay.run import ReplayOptions, replay

    log, cfg_path, poses = resting_log
    cfg = load_config(cfg_path)
    assert cfg.calibration == "causal"          # the default: the camera learned from the log
    out = {}
    # the default replay as it is (tracking, and Â learned from the same tracked corners),
    # against the same replay detecting every frame
    for name, track in (("default", None), ("no-track", False)):
        path = d / f"{name}.uvs.mcap"
        replay(ReplayOptions(log=log, config=cfg, out=path, jobs=1, force=True, track=track))
        out[name] = _rotation_errors(path, poses)
    return out


REST_MARGIN_DEG = 0.01      # tracked within this of --no-track on the resting frames
MEAN_MARGIN = 1.01          # the whole log's mean error, tracked, at most this × --no-track's
MEDIAN_MARGIN = 1.05        # ... and its median


def _split(replays, n_frames: int = N_FRAMES):
    n_rest = int(round(REST * n_frames))
    rest = slice(n_frames - n_rest, n_frames - 1)      # resting frames but the desired one
    (trk, n_tracked), (det, _) = replays["default"], replays["no-track"]
    assert np.all(np.isfinite(trk)) and np.all(np.isfinite(det))
    # the default replay really tracks there (but at a segment's start, where it detects)
    starts = np.array([starts_segment(k) for k in range(n_frames)])
    assert np.all((n_tracked > 0)[rest] | starts[rest]), n_tracked
    return trk, det, rest


# two replays of a rendered resting scene: CI's slow set (bench_replay's accuracy table scores it too)
@pytest.mark.slow
def test_default_replay_at_rest_is_as_accurate_as_no_track(replays):
    trk, det, rest = _split(replays)
    rest_trk, rest_det = np.median(trk[rest]), np.median(det[rest])
    assert abs(rest_trk - rest_det) <= REST_MARGIN_DEG, (rest_trk, rest_det, trk[rest], det[rest])
    assert np.all(trk[rest] <= det[rest] + REST_MARGIN_DEG), (trk[rest], det[rest])    # and frame by frame
    # over the whole log, the mean: tracked corners land within 0.002 px RMS of detection's in
    # the same image while the camera moves, and that moves single frames both ways
    assert np.mean(trk) <= MEAN_MARGIN * np.mean(det), (np.mean(trk), np.mean(det))


@pytest.mark.slow  # a log three times as long, rendered and replayed twice (~30 s)
def test_default_replay_whole_log_median_within_5_percent_of_no_track(tmp_path):
    """The whole log's median, tracked, at most 5 % above --no-track's, on a log of
    LONG_FRAMES frames of the same approach and rest. Tracked and detected corners are equally
    close to the truth (0.0376 against 0.0377 px RMS) and differ by 0.0016 px RMS while the
    camera moves, so single frames move both ways: on the 40-frame log above the median of 39
    frames moves by about ±5 % with them (+5.4 % on this render, +6.0, +5.1, -4.9, -1.6 % on
    seeds 4-7, the means within 0.4 %). Over 119 frames it is -2.5 % on this render and +1.3,
    -0.9, +0.0, -7.7 % on seeds 4-7 (means -1.4 to -3.3 %)."""
    log = _resting_log(tmp_path, LONG_FRAMES)
    trk, det, rest = _split(_replays(log, tmp_path), LONG_FRAMES)
    assert np.median(trk) <= MEDIAN_MARGIN * np.median(det), (np.median(trk), np.median(det))
    assert abs(np.median(trk[rest]) - np.median(det[rest])) <= REST_MARGIN_DEG


def test_tracked_corners_at_rest_are_where_detection_puts_them(target, rig):
    """The same pose rendered with fresh noise: every carried corner within 0.005 px of what
    detection gives in the same image, and their mean offset over the frames (the bias) within
    0.003 px, where detection's own frame-to-frame noise is ~0.004 px RMS (a carried corner
    refined its own way was up to 0.06 px off, in the same direction in every frame)."""
    rng = np.random.default_rng(11)
    R, t = MG.trajectory(2)[-1]
    fe = TrackingFrontend(target)
    diffs = []
    for k in range(6):
        gray = render_rig(target, rig, MG.A_TRUE, R, t, SIZE, 1.0, rng)
        got, det = fe.update(gray), detect_corners(target, gray)
        assert [list(b.ids) for b in got.boards] == [list(d.ids) for d in det.boards]
        assert all(b.tracked.all() == (k > 0) for b in got.boards)
        if k:
            diffs.append(np.vstack([b.xy - d.xy for b, d in zip(got.boards, det.boards)]))
    assert fe.counts.tracked == 5
    diffs = np.array(diffs)
    assert np.abs(diffs).max() < 0.005, np.abs(diffs).max()
    assert np.abs(diffs.mean(axis=0)).max() < 0.003, np.abs(diffs.mean(axis=0)).max()
