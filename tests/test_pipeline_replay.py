"""End-to-end `replay` on a rendered log, checked against the ground truth of the render.

The log: 12 frames of the SPEC §5 rig at 640×480 through A with skew (a12 = 4), the camera moving
on a straight line to the desired pose (the last frame, `desired: last`); frame 5 is a truncated
Image message; a std_msgs/Float64 channel is interleaved so the byte-for-byte copy covers more
than the image channel.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from mcap.reader import make_reader

from uvs_cli.config import load_config
from uvs_cli.diff import diff_outputs
from uvs_cli.errors import UvsError
from uvs_cli.logs.readback import read_derived
from uvs_cli.replay.run import ReplayOptions, default_out_path, replay
from uvs_cli.replay.summary import convergence_time

from uvs_testing import make_golden, run_spec_check

CORRUPT = 5
N_FRAMES = 12


MG = make_golden()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    rendered = MG.render_log(d / "scene.mcap", n=N_FRAMES, corrupt={CORRUPT})
    # each frame measured on its own (calibration: per-frame): the plain loop below is that
    # path; the camera learned from the log is checked against a ServoStep loop and across -j
    # in tests/replay (test_step.py, test_calibration.py)
    cfg = load_config(MG.write_config(d / "config.yaml", calibration="per-frame"))
    progress = []
    summary = replay(ReplayOptions(log=rendered.path, config=cfg, jobs=2),
                     on_progress=lambda k, n: progress.append((k, n)))
    return rendered, cfg, summary, read_derived(summary.out), progress


def _stamp(msg) -> int:
    s = msg["header"]["stamp"]
    return int(s["sec"]) * 1_000_000_000 + int(s["nanosec"])


def _truth(rendered, k):
    """(R̄ = A R A⁻¹, α_i = z*_i/z_i, A q_v) of frame k against the last (desired) frame."""
    from uvs_cli.geometry.quaternion import quaternion_from_rotation
    from uvs_cli.sim.render import corner_depths
    from uvs_cli.vision.target import load_target

    target = load_target(MG.TARGET)
    b, ids = target.coplanar.board_index, list(target.coplanar.corner_ids)
    (R_k, t_k), (R_d, t_d) = rendered.poses[k], rendered.poses[-1]
    R_cur_des = R_k @ R_d.T
    A = rendered.A
    z = corner_depths(target, MG.placements(), b, R_k, t_k)[ids]
    z_des = corner_depths(target, MG.placements(), b, R_d, t_d)[ids]
    _, qv = quaternion_from_rotation(R_cur_des)
    return A @ R_cur_des @ np.linalg.inv(A), z_des / z, A @ qv, R_cur_des


def test_one_state_cmd_annotation_per_frame_stamped_like_the_image(run):
    rendered, _, summary, der, progress = run
    assert summary.frames == N_FRAMES
    assert progress[-1] == (N_FRAMES, N_FRAMES) and len(progress) == N_FRAMES
    for topic in ("/uvs/state", "/uvs/cmd"):
        assert [_stamp(m) for m in der[topic]] == rendered.stamps_ns
    ann = der["/uvs/annotations"]
    assert len(ann) == N_FRAMES
    for k, a in enumerate(ann):
        t = a["circles"][0]["timestamp"] if a["circles"] else a["texts"][0]["timestamp"]
        # json foxglove.ImageAnnotations spells it nsec, foxglove_msgs (ROS families) nanosec
        assert t["sec"] * 1_000_000_000 + t.get("nsec", t.get("nanosec")) == rendered.stamps_ns[k]
    # a valid frame shows every corner, the four points and their desired positions, fitted lines
    good = ann[0]
    big = [c for c in good["circles"] if c["diameter"] > 5]
    np.testing.assert_allclose([[c["position"]["x"], c["position"]["y"]] for c in big[4:]],
                               np.reshape(der["/uvs/state"][0]["points"], (4, 2)), atol=1e-4)
    assert len(good["circles"]) - len(big) >= 40  # the corners of both boards
    assert any(p["type"] == 4 and len(p["points"]) >= 8 for p in good["points"])


def test_rbar_alpha_and_qv_sign_match_the_render(run):
    rendered, _, _, der, _ = run
    checked = 0
    for k, s in enumerate(der["/uvs/state"]):
        if k == CORRUPT:
            continue
        assert s["valid"], (k, s["status"])
        rbar_true, alpha_true, Aqv, R = _truth(rendered, k)
        rbar = np.asarray(s["rbar"]).reshape(3, 3)
        A = rendered.A
        # compare in the Euclidean frame: A⁻¹ R̄ A must be the true rotation (within vision noise)
        R_est = np.linalg.inv(A) @ rbar @ A
        assert np.linalg.norm(R_est - R) < 0.02, (k, R_est, R)
        np.testing.assert_allclose(s["alpha"], alpha_true, rtol=0.01)
        qv = np.asarray(s["qv"])
        if np.linalg.norm(Aqv) > 1e-2:  # (23): q̄_v = γ A q_v, γ > 0 — sign as well as direction
            assert qv @ Aqv / (np.linalg.norm(qv) * np.linalg.norm(Aqv)) > 0.99, k
        checked += 1
    assert checked == N_FRAMES - 1
    last = der["/uvs/state"][-1]  # desired = last frame: zero error there
    assert np.linalg.norm(last["e"]) < 1e-9 and np.linalg.norm(last["qv"]) < 1e-9


def _gains_31(b, k11=1.0, k22=1.0, k33=1.0, margin=1.1):
    """(31) written out from SPEC §3, independently of control.gains."""
    k1 = k11 + 2
    k21 = margin * 0.25 * k1**2 * b["a12_max"] ** 2 / (b["a11"][0] * b["a22"][0])
    k2 = k21 + k22 + 1
    k31 = margin * 0.25 * k1**2 / b["a11"][0] * (b["a12_max"] * b["a23_max"] / b["a22"][0] + b["a13_max"]) ** 2
    k32 = margin * 0.25 * k2**2 * b["a23_max"] ** 2 / b["a22"][0]
    return np.array([k1, k2, k31 + k32 + k33])


def test_commands_follow_30_and_40(run):
    import yaml

    rendered, cfg, _, der, _ = run
    raw_cfg = yaml.safe_load(cfg.path.read_text())
    K = _gains_31(raw_cfg["bounds"])
    kv = np.asarray(raw_cfg["gains"]["translation"]["kv"], float)
    for s, c in zip(der["/uvs/state"], der["/uvs/cmd"]):
        w = np.array([c["twist"]["angular"][a] for a in "xyz"])
        v = np.array([c["twist"]["linear"][a] for a in "xyz"])
        if not s["valid"]:
            assert not w.any() and not v.any()
            continue
        np.testing.assert_allclose(w, -K * np.asarray(s["qv"]), rtol=1e-12, atol=1e-15)  # (30)
    s0, c0 = der["/uvs/state"][0], der["/uvs/cmd"][0]
    v0 = np.array([c0["twist"]["linear"][a] for a in "xyz"])
    assert not np.any(s0["phi1"]) and not np.any(s0["phi2"]) and not np.any(s0["phi3"])
    np.testing.assert_allclose(v0, kv * np.asarray(s0["e"]) / s0["alpha"][0], rtol=1e-12)  # (40), φ̂ = 0
    # e (26)-(27) of O_1 against the rendered ground truth
    from uvs_cli.sim.render import project_corners
    from uvs_cli.vision.target import load_target

    target = load_target(MG.TARGET)
    b, i1 = target.coplanar.board_index, target.coplanar.corner_ids[0]
    (R0, t0), (Rd, td) = rendered.poses[0], rendered.poses[-1]
    p0 = project_corners(target, MG.placements(), rendered.A, R0, t0)[b][i1]
    pd = project_corners(target, MG.placements(), rendered.A, Rd, td)[b][i1]
    _, alpha_true, _, _ = _truth(rendered, 0)
    np.testing.assert_allclose(s0["e"][:2], p0 - pd, atol=0.3)
    np.testing.assert_allclose(s0["e"][2], -np.log(alpha_true[0]), atol=0.01)


def test_corrupt_image_is_bad_image_and_the_run_carries_on(run):
    _, _, summary, der, _ = run
    states = der["/uvs/state"]
    bad = states[CORRUPT]
    assert bad["valid"] is False and bad["status"] == "bad_image"
    for f in ("phi1", "phi2", "phi3"):  # φ̂ unchanged over the invalid frame
        np.testing.assert_array_equal(bad[f], states[CORRUPT - 1][f])
    assert all(s["valid"] for s in states[CORRUPT + 1:])
    assert summary.invalid_by_status == {"bad_image": 1}
    assert summary.valid == N_FRAMES - 1
    # the last frame is the desired image itself: trivially at the goal, so it is named and
    # left out of the final ‖e‖ (which is the frame before it's)
    assert summary.desired_frame == N_FRAMES - 1
    assert any("trivially" in w for w in summary.warnings)
    assert summary.final_e_norm == pytest.approx(np.linalg.norm(states[-2]["e"]), rel=1e-12)
    assert summary.final_e_norm > 1e-6
    assert summary.valid_fraction == pytest.approx((N_FRAMES - 1) / N_FRAMES)
    assert summary.min_valid_ok and summary.verdict == "ok"
    quality = der["/uvs/quality"]
    assert len(quality) == len(states)
    assert quality[CORRUPT]["level"] == 2 and quality[CORRUPT]["message"].startswith("bad_image")
    assert quality[-1]["level"] == 1 and "trivially" in quality[-1]["message"]
    assert quality[0]["level"] == 0 and quality[0]["name"] == "uvs"
    keys = {kv["key"] for kv in quality[0]["values"]}
    assert {"n_corners", "eigen_defect", "vp_conditioning", "line_residual_px", "failed_check"} <= keys
    # each frame names the estimator whose R̄ it carries: pinhole (best), or rigid where the
    # views left A undetermined (the frames near the goal, the desired image itself)
    used = [({kv["key"]: kv["value"] for kv in q["values"]}) for q in quality]
    ran = [(u["estimator"], "pinhole_rejected" in u) for u, st in zip(used, states) if st["valid"]]
    assert all(e == ("rigid" if rejected else "pinhole") for e, rejected in ran)
    assert ran[0] == ("pinhole", False) and ran[-1] == ("rigid", True)


def _messages(path, skip_derived):
    with open(path, "rb") as f:
        out = []
        for sch, ch, m in make_reader(f).iter_messages(log_time_order=True):
            if skip_derived and ch.topic.startswith("/uvs/"):
                continue
            out.append((ch.topic, ch.message_encoding, tuple(sorted(ch.metadata.items())),
                        sch.name if sch else "", sch.data if sch else b"", m.log_time,
                        m.publish_time, m.sequence, hashlib.sha256(m.data).hexdigest()))
        return out


def test_every_input_message_is_in_out_byte_for_byte(run):
    rendered, _, summary, _, _ = run
    src = _messages(rendered.path, False)
    assert len(src) == 2 * N_FRAMES
    assert _messages(summary.out, True) == src
    r = run_spec_check(summary.out, rendered.path)
    assert r.returncode == 0, r.stdout + r.stderr


def test_state_channel_says_how_it_was_made(run):
    _, cfg, _, _, _ = run
    with open(run[2].out, "rb") as f:
        summ = make_reader(f).get_summary()
    meta = next(c.metadata for c in summ.channels.values() if c.topic == "/uvs/state")
    from uvs_cli.vision.estimators import resolve_estimator

    assert meta["estimator"] == resolve_estimator(cfg.estimator)  # what "best" ran
    assert meta["config_sha256"] == hashlib.sha256(cfg.path.read_bytes()).hexdigest()
    assert meta["target_sha256"] == hashlib.sha256(MG.TARGET.read_bytes()).hexdigest()
    assert "uvs_version" in meta
    assert meta["calibration"] == cfg.calibration    # no --calibration given: the config's


def test_replay_twice_gives_equal_derived_channels_whatever_the_jobs(run, tmp_path):
    rendered, cfg, summary, _, _ = run
    again = replay(ReplayOptions(log=rendered.path, config=cfg, out=tmp_path / "again.mcap", jobs=1))
    res = diff_outputs(summary.out, again.out, rtol=0.0, atol=0.0)
    assert res.equal, res.message


def test_default_out_and_refusals(run, tmp_path):
    rendered, cfg, summary, _, _ = run
    assert summary.out == rendered.path.with_name("scene.uvs.mcap") == default_out_path(rendered.path)
    bag = tmp_path / "bag2"
    bag.mkdir()
    assert default_out_path(bag) == tmp_path / "bag2.uvs.mcap"
    before = rendered.path.read_bytes()
    with pytest.raises(UvsError, match="input"):
        replay(ReplayOptions(log=rendered.path, config=cfg, out=rendered.path))
    assert rendered.path.read_bytes() == before  # never modify an input
    with pytest.raises(UvsError, match="inside"):
        replay(ReplayOptions(log=bag, config=cfg, out=bag / "x.mcap"))
    assert not (bag / "x.mcap").exists()


def test_convergence_time_is_when_errors_stay_below_thresholds():
    t = np.arange(8) * 0.5
    valid = np.array([1, 1, 1, 1, 0, 1, 1, 1], bool)
    e = np.array([9, 0.5, 3, 0.5, np.nan, 0.4, 0.3, 0.2])
    q = np.full(8, 1e-4)
    assert convergence_time(t, valid, e, q, 1.0, 1e-3) == 1.5  # dips at 0.5 s, stays from 1.5 s
    assert convergence_time(t, valid, e, q, 0.1, 1e-3) is None
    q[-1] = 1.0
    assert convergence_time(t, valid, e, q, 1.0, 1e-3) is None


def _check_against_plain_loop(rendered, cfg, der, track: bool) -> None:
    """The replay's output must be exactly that of one in-order loop: decode → corners → measure
    → filter → control. Corners: with ``track``, a TrackingFrontend started afresh at each
    segment start (starts_segment) (and a fresh detection on the desired image itself), and each such
    segment's frames measured together (measure_many, which equals measure frame by frame to
    rounding: tests/vision/test_vision_measure.py); without, detection of every frame with the
    Tracker's fill-in, and measure."""
    from uvs_cli.control.controller import Controller, Measurement
    from uvs_cli.logs.reader import open_log
    from uvs_cli.vision.detect import to_gray
    from uvs_cli.vision.detect import detect_corners
    from uvs_cli.vision.estimators import measure, measure_many
    from uvs_cli.vision.rbar_filter import filter_for
    from uvs_cli.vision.frontend import TrackingFrontend, segment_starts, starts_segment
    from uvs_cli.vision.track import Tracker

    target = cfg.load_target()
    frames = list(open_log(rendered.path).iter_frames("/camera/image_raw"))
    des_gray = to_gray(frames[-1].image)
    des = detect_corners(target, des_gray)
    tracker, filt = Tracker(target, cfg.max_track_frames), filter_for(cfg.estimator)
    ctrl = Controller(cfg.controller_config())
    fe = None
    corners: dict[int, object] = {}
    for k, fr in enumerate(frames):
        if starts_segment(k):
            fe = TrackingFrontend(target, cfg.max_track_frames)
        if fr.image is not None:
            gray = to_gray(fr.image)
            if track:
                corners[k] = fe.update(gray, detect=np.array_equal(gray, des_gray))
            else:
                corners[k] = tracker.update(gray, detect_corners(target, gray))
    vision: dict[int, object] = {}
    if track:
        starts = segment_starts(len(frames)) + [len(frames)]
        for k0, k1 in zip(starts[:-1], starts[1:]):
            seg = [k for k in range(k0, k1) if k in corners]
            vision.update(zip(seg, measure_many(target, [corners[k] for k in seg], des, cfg.estimator)))
    else:
        vision = {k: measure(target, c, des, estimator=cfg.estimator) for k, c in corners.items()}
    for k, fr in enumerate(frames):
        t = fr.stamp_ns * 1e-9
        if fr.image is None:
            out = ctrl.step(None, t, fr.status)
        else:
            vr = vision[k]
            vr = filt.update(vr, t) if filt is not None else vr
            meas = Measurement(vr.rbar, vr.alpha, vr.points, vr.points_des) if vr.status == "ok" else None
            out = ctrl.step(meas, t, vr.status)
        s, c = der["/uvs/state"][k], der["/uvs/cmd"][k]
        assert s["status"] == out.status
        for name, val in (("e", out.e), ("qv", out.qv), ("phi1", out.phi1), ("phi3", out.phi3)):
            np.testing.assert_array_equal(s[name], val if out.valid or name.startswith("phi") else 0 * val)
        np.testing.assert_array_equal([c["twist"]["linear"][a] for a in "xyz"], out.v)
        np.testing.assert_array_equal([c["twist"]["angular"][a] for a in "xyz"], out.omega)


def test_parallel_replay_equals_the_plain_sequential_loop(run):
    """Segments tracked in workers and in the main process, in any order: the same numbers as
    the plain loop, frame for frame."""
    rendered, cfg, _, der, _ = run
    _check_against_plain_loop(rendered, cfg, der, track=True)


def test_replay_without_tracking_equals_the_detect_every_frame_loop(run, tmp_path):
    """--no-track: workers detect and measure speculatively, the main process fills in; exactly
    the detect-every-frame loop."""
    rendered, cfg, _, _, _ = run
    summary = replay(ReplayOptions(log=rendered.path, config=cfg, jobs=2, out=tmp_path / "off.mcap",
                                   track=False))
    _check_against_plain_loop(rendered, cfg, read_derived(summary.out), track=False)


@pytest.mark.parametrize("how", ["image", "seconds"])
def test_desired_as_image_file_or_seconds_picks_the_same_desired(run, tmp_path, how):
    """`desired: <image file>` (the last frame saved losslessly) and `desired: <seconds>` (the
    last frame's log time) must give exactly the run of `desired: last`."""
    import cv2

    from uvs_cli.logs.reader import open_log

    rendered, _, summary, _, _ = run
    if how == "image":
        last = list(open_log(rendered.path).iter_frames("/camera/image_raw"))[-1]
        cv2.imwrite(str(tmp_path / "desired.png"), last.image)
        desired = "desired.png"  # relative to the config file
    else:
        desired = (N_FRAMES - 1) / 30.0 - 0.005  # first frame at or after: the last one
    cfg = load_config(MG.write_config(tmp_path / "config.yaml", desired=desired, calibration="per-frame"))
    s = replay(ReplayOptions(log=rendered.path, config=cfg, out=tmp_path / "o.mcap", jobs=2))
    res = diff_outputs(summary.out, s.out, rtol=0.0, atol=0.0)
    assert res.equal, res.message


def test_desired_without_the_target_is_bad_input(run, tmp_path):
    import cv2

    rendered, _, _, _, _ = run
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((480, 640), 128, np.uint8))
    cfg = load_config(MG.write_config(tmp_path / "config.yaml", desired="blank.png"))
    with pytest.raises(UvsError, match="desired"):
        replay(ReplayOptions(log=rendered.path, config=cfg, out=tmp_path / "o.mcap", jobs=1))
    assert not (tmp_path / "o.mcap").exists()


def test_a_desired_image_of_another_size_is_refused_when_the_first_frame_is_damaged(tmp_path):
    """The size check against the log's frames reads past a first frame that does not decode
    (here truncated): a desired image of another size is refused at once (exit 2, no OUT), not
    after every frame was refused as bad_image."""
    import cv2

    log = MG.render_log(tmp_path / "scene.mcap", n=4, corrupt={0}).path
    cv2.imwrite(str(tmp_path / "small.png"), np.full((240, 320), 128, np.uint8))
    cfg = load_config(MG.write_config(tmp_path / "config.yaml", desired="small.png"))
    with pytest.raises(UvsError, match="320×240 px.*640×480 px"):
        replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "o.mcap", jobs=1))
    assert not (tmp_path / "o.mcap").exists()
