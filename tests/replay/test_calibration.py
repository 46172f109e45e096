"""The camera estimate in the step (replay.calibration): causal (frame k measured with the Â of
the desired image and frames ≤ k), the same for any number of workers, and the modes."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from uvs_cli import ServoStep
from uvs_cli.config import load_config
from uvs_cli.logs.readback import read_derived
from uvs_cli.logs.reader import open_log
from uvs_cli.replay.calibration import StepCamera, bounds_violations
from uvs_cli.replay.run import ReplayOptions, replay
from uvs_cli.vision.camera import CameraModel

ROOT = Path(__file__).resolve().parents[2]
LOG = ROOT / "fixtures/logs/approach.mcap"
CONFIG = ROOT / "fixtures/configs/replay_approach.yaml"


def _quality(msg: dict) -> dict[str, str]:
    return {v["key"]: v["value"] for v in msg["values"]}


def _frames(cfg, n: int | None = None):
    reader = open_log(LOG)
    desired = next(reader.iter_frames(cfg.desired.topic)).image
    frames = list(reader.iter_frames(cfg.topic))
    return desired, frames if n is None else frames[:n]


def test_one_and_two_workers_give_identical_outputs_with_the_causal_camera(tmp_path):
    cfg = load_config(CONFIG)
    assert cfg.calibration == "causal"          # the default
    outs = []
    for jobs in (1, 2):
        out = tmp_path / f"j{jobs}.mcap"
        summary = replay(ReplayOptions(log=LOG, config=cfg, out=out, jobs=jobs))
        assert summary.outside_bounds == ""       # the rendered camera is inside the bounds
        assert not any("bounds" in w for w in summary.warnings)
        outs.append(read_derived(out))
    a, b = outs
    for topic in ("/uvs/cmd", "/uvs/state", "/uvs/quality"):
        assert a[topic] == b[topic], topic       # exactly: the camera part runs in one process
    assert a["/uvs/camera_info"] == b["/uvs/camera_info"]
    # /uvs/camera_info: one message per fit of Â, K = Â row-major, P = [Â | 0], the image's size
    infos = a["/uvs/camera_info"]
    assert 1 <= len(infos) < len(a["/uvs/state"])
    last = _quality(a["/uvs/quality"][-1])
    K = np.asarray(infos[-1]["k"]).reshape(3, 3)
    assert np.allclose([K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]],
                       [float(last[f"camera_{n}"]) for n in ("fx", "fy", "skew", "cx", "cy")], rtol=1e-5)
    assert np.array_equal(np.asarray(infos[-1]["p"]).reshape(3, 4), np.hstack([K, np.zeros((3, 1))]))
    assert (infos[-1]["width"], infos[-1]["height"]) == (640, 480) and list(infos[-1]["d"]) == []
    # the renderer's camera (tools/make_golden.py A_TRUE), to a few px
    assert np.allclose(K, [[800, 4, 330], [0, 780, 235], [0, 0, 1]], atol=3)
    used = [_quality(q).get("camera_used") for q in a["/uvs/quality"]]
    assert used.count("1") > 0.9 * len(used)     # Â determined early in this log, then used
    assert {_quality(q)["estimator"] for q in a["/uvs/quality"] if _quality(q).get("camera_used") == "1"} \
        == {"known_camera"}


def test_a_settled_camera_measures_where_it_tracks_with_the_same_numbers(tmp_path, monkeypatch):
    """Once the causal Â has settled (here on purpose early in the log), the segments after it
    are measured in the worker that tracks them, with that Â and without their camera views:
    the very outputs of sending each back to be measured once the estimate has reached it."""
    import uvs_cli.vision.camera as camera

    import uvs_cli.vision.frontend as frontend

    monkeypatch.setattr(camera, "SETTLED_SIGMA", 8.5e-4)    # crossed at frame 11 of this log
    # segments of 10 frames: enough of them after frame 11 that several are handed out only
    # once the estimate has settled (the first few are handed out at once, to fill the pool)
    monkeypatch.setattr(frontend, "KEYFRAME_EVERY", 10)
    # and a short queue of segments ahead of the estimate, so that those are not all handed out
    # before it settles
    import uvs_cli.replay.segments as segments

    monkeypatch.setattr(segments, "PER_WORKER_LOCATED", 2)
    cfg = load_config(CONFIG)
    runs, handed = {}, []
    settled = StepCamera.settled

    def recorded(self):
        m = settled(self)
        handed.append(m is not None)
        return m

    monkeypatch.setattr(StepCamera, "settled", recorded)
    for how in ("where tracked", "sent back"):
        if how == "sent back":
            monkeypatch.setattr(StepCamera, "settled", lambda self: None)
        out = tmp_path / f"{how.replace(' ', '_')}.mcap"
        replay(ReplayOptions(log=LOG, config=cfg, out=out, jobs=2))
        runs[how] = read_derived(out)
    a, b = runs["where tracked"], runs["sent back"]
    assert 3 <= sum(handed) < len(handed)          # later segments were measured where tracked
    for topic in ("/uvs/cmd", "/uvs/state", "/uvs/quality", "/uvs/camera_info"):
        assert a[topic] == b[topic], topic
    infos = a["/uvs/camera_info"]
    assert 2 <= len(infos) <= 4                     # fits up to frame 11, none after
    versions = {_quality(q).get("camera_fx") for q in a["/uvs/quality"][20:]}
    assert len(versions) == 1                       # one Â for the rest of the log


def test_frame_k_uses_only_the_desired_image_and_frames_up_to_k():
    """Cut the log after frame k: frames ≤ k give the very same results (nothing later leaks
    into them), and the Â they were measured with is the estimate of those frames alone."""
    cfg = load_config(CONFIG)
    desired, frames = _frames(cfg)
    k = 12

    def run(fs):
        step = ServoStep(cfg, desired, track=False)
        return step, [step.frame(fr.image, fr.stamp_ns, fr.frame_id, fr.reason) for fr in fs]

    step_all, full = run(frames)
    step_cut, cut = run(frames[:k])
    for a, b in zip(full[:k], cut):
        assert np.array_equal(a.rbar, b.rbar) and np.array_equal(a.v_c, b.v_c)
        assert a.quality == b.quality
    # the whole log refitted Â more often than its first k frames: later frames do change Â
    assert len(step_all.camera.estimate.refits) > len(step_cut.camera.estimate.refits)
    assert step_cut.camera.estimate.views.__len__() == k + 1      # the desired image + k frames


def test_per_frame_is_the_estimator_alone():
    cfg = replace(load_config(CONFIG), calibration="per-frame")
    desired, frames = _frames(cfg, 5)
    step = ServoStep(cfg, desired, track=False)
    ref = ServoStep(cfg, desired, track=False, calibration="causal")
    for fr in frames:
        r = step.frame(fr.image, fr.stamp_ns, fr.frame_id)
        ref.frame(fr.image, fr.stamp_ns, fr.frame_id)
        q = {v["key"]: v["value"] for v in r.quality["values"]}
        assert r.camera is None                  # no /uvs/camera_info
        assert "camera_used" not in q and q["estimator"] != "known_camera"
    assert step.camera.model is None and ref.camera.model is not None


def test_an_undetermined_camera_falls_back_to_the_per_frame_measurement_and_says_so():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class V:
        quality: dict

    cam = StepCamera.__new__(StepCamera)
    cam.target, cam.desired, cam.mode, cam.points = None, None, "whole-log", False
    cam.estimate = None
    cam.fixed = CameraModel(np.diag([800.0, 800.0, 1.0]), np.full(5, np.inf), 2, 1, True, 0.1)
    vr = cam.measure(None, lambda: V({"n_corners": 50.0}))
    assert vr.quality["camera_used"] == 0.0 and vr.quality["camera_undetermined"] == 1.0
    assert vr.quality["n_corners"] == 50.0 and vr.quality["camera_fx"] == 800.0


@pytest.mark.parametrize("A, sigma, bad", [
    (np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]]), np.full(5, 0.5), []),
    (np.array([[1500.0, 0, 320], [0, 800, 240], [0, 0, 1]]), np.full(5, 0.5), ["fx"]),
    # inside, but the 3σ box is not: the bounds do not hold for sure
    (np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]]), np.array([0.5, 0.5, 0.5, 0.5, 40.0]), ["cy"]),
    (np.array([[800.0, -30, -400], [0, 800, 240], [0, 0, 1]]), np.full(5, 0.5), ["skew", "cx"]),
])
def test_bounds_violations_name_the_parameters_outside(A, sigma, bad):
    from uvs_cli.config import Bounds
    bounds = Bounds(a11=(600.0, 1000.0), a22=(600.0, 1000.0), a12_max=10.0, a13_max=350.0, a23_max=250.0)
    model = CameraModel(A, sigma, 10, 1, True, 0.1)
    assert [name for name, _, _ in bounds_violations(model, bounds)] == bad


def test_the_bounds_words_say_whether_the_estimate_or_only_its_box_leaves_them():
    from uvs_cli.config import Bounds
    from uvs_cli.replay.calibration import bounds_words
    bounds = Bounds(a11=(600.0, 1000.0), a22=(600.0, 1000.0), a12_max=10.0, a13_max=350.0, a23_max=250.0)
    A = np.array([[1500.0, 0.2, 320], [0, 800, 240], [0, 0, 1]])
    words = bounds_words(CameraModel(A, np.array([0.5, 0.5, 4.0, 0.5, 0.5]), 10, 1, True, 0.1), bounds)
    assert words == "fx = 1500 outside a11 in [600, 1000]; skew = 0.2 ± 12 (3σ) reaches outside |a12| <= 10"
    assert bounds_words(CameraModel(A * [[0.5], [1], [1]] + [[0, 0, 160], [0, 0, 0], [0, 0, 0]],
                                    np.full(5, 0.5), 10, 1, True, 0.1), bounds) == ""
