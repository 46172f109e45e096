"""`ServoStep` driven by a plain Python loop over a log's images gives `uvs replay`'s /uvs/cmd and
/uvs/state, frame by frame and bit for bit (SPEC §8): the replay is that loop, run in parallel."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uvs_cli import FrameResult, ServoStep, UvsError
from uvs_cli.config import load_config
from uvs_cli.logs.readback import read_derived
from uvs_cli.logs.reader import open_log
from uvs_cli.replay.run import ReplayOptions, replay

ROOT = Path(__file__).resolve().parents[2]
CASES = {
    "approach": ("fixtures/logs/approach.mcap", "fixtures/configs/replay_approach.yaml"),
    # blurred frames (tracking carries the corners), a gap > max_gap, one corrupt jpeg
    "faults": ("fixtures/logs/faults.mcap", "fixtures/configs/faults.yaml"),
}


def _loop(log: Path, cfg, track: bool) -> list[FrameResult]:
    """The loop a user writes: the desired image, then every image of the topic, in order."""
    reader = open_log(log)
    desired = next(reader.iter_frames(cfg.desired.topic)).image
    step = ServoStep(cfg, desired, track=track)
    return [step.frame(fr.image, fr.stamp_ns, fr.frame_id, fr.reason)
            for fr in reader.iter_frames(cfg.topic)]


def _vec(d: dict) -> list[float]:
    return [d["x"], d["y"], d["z"]]


def _same(a, b, rtol: float) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.array_equal(a, b) if rtol == 0 else np.allclose(a, b, rtol=rtol, atol=1e-12)


# Frame by frame (--no-track) the replay measures each frame alone, as the loop does; in
# segments it measures a segment's frames together (measure_many), and a lone frame takes the
# same batched pinhole path (test_batched_and_lone_measurements_are_equal): equal bit for bit.
# frame by frame (--no-track), and the faults log tracked: CI's slow set; the default run has
# the approach log tracked (the faults log's invalid frames are in its golden test)
@pytest.mark.parametrize("case, track, rtol", [pytest.param("approach", False, 0.0, marks=pytest.mark.slow),
                                               pytest.param("faults", False, 0.0, marks=pytest.mark.slow),
                                               ("approach", True, 0.0),
                                               pytest.param("faults", True, 0.0, marks=pytest.mark.slow)])
def test_a_plain_loop_gives_the_replays_commands_and_states(case, track, rtol, tmp_path):
    log, config = (ROOT / p for p in CASES[case])
    cfg = load_config(config)
    out = tmp_path / "out.mcap"
    replay(ReplayOptions(log=log, config=cfg, out=out, jobs=2, track=track))
    derived = read_derived(out)
    cmds, states = derived["/uvs/cmd"], derived["/uvs/state"]
    results = _loop(log, cfg, track)
    assert len(results) == len(cmds) == len(states) > 50
    for k, (r, cmd, st) in enumerate(zip(results, cmds, states)):
        assert _same(_vec(cmd["twist"]["linear"]), r.v_c, rtol), k
        assert _same(_vec(cmd["twist"]["angular"]), r.omega_c, rtol), k
        assert (st["valid"], st["status"]) == (r.valid, r.status), k
        for name in ("phi1", "phi2", "phi3", "vanishing_points"):
            assert _same(st[name], getattr(r, name), rtol), (k, name)
        if r.valid:
            assert _same(st["e"], r.e, rtol) and _same(st["q0"], r.q0, rtol), k
            assert _same(st["qv"], r.qv, rtol), k
            assert _same(st["rbar"], r.rbar.reshape(9), rtol), k
            assert _same(st["alpha"], r.alpha, rtol), k
    # not vacuous: the loop servoed, and the faults log has invalid frames
    assert sum(r.valid for r in results) > 0.5 * len(results)
    assert max(np.linalg.norm(r.omega_c) for r in results) > 0
    if case == "faults":
        assert any(not r.valid for r in results)


def test_batched_and_lone_measurements_are_equal():
    """Why the segmented comparison above needs no tolerance: measure_many of a segment and
    measure of one frame give the same R̄ to the last bit; a batch's results do not depend on
    which frames go with it."""
    from uvs_cli.vision.estimators import measure, measure_many

    log, config = (ROOT / p for p in CASES["approach"])
    cfg = load_config(config)
    reader = open_log(log)
    step = ServoStep(cfg, next(reader.iter_frames(cfg.desired.topic)).image)
    frames = [step.input_of(fr.image, fr.stamp_ns).corners for _, fr in zip(range(4), reader.iter_frames(cfg.topic))]
    many = measure_many(step.target, frames, step.desired, step.estimator)
    pair = measure_many(step.target, [frames[0], frames[0]], step.desired, step.estimator)
    lone = measure(step.target, frames[0], step.desired, step.estimator)
    assert np.array_equal(many[0].rbar, pair[0].rbar)
    assert np.array_equal(lone.rbar, many[0].rbar)


def test_a_frame_result_is_frozen_and_says_what_the_channels_carry():
    log, config = (ROOT / p for p in CASES["approach"])
    cfg = load_config(config)
    reader = open_log(log)
    desired = next(reader.iter_frames(cfg.desired.topic)).image
    step = ServoStep(cfg, desired)
    fr = next(reader.iter_frames(cfg.topic))
    r = step.frame(fr.image, fr.stamp_ns)
    assert r.valid and r.status == "ok" and r.v_c.shape == r.omega_c.shape == (3,)
    assert r.quality["level"] == 0 and {"key": "valid", "value": "true"} in r.quality["values"]
    assert r.corners is not None and r.corners.n_corners > 0
    with pytest.raises(AttributeError):
        r.valid = False  # type: ignore[misc]
    # its arrays too: a loop that clips the command in place gets an error, not a changed record
    for name in ("v_c", "omega_c", "rbar", "alpha", "e", "qv", "points", "phi1", "phi2", "phi3", "vanishing_points"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(r, name)[...] = 0.0
    v = np.clip(r.v_c, -0.01, 0.01)          # a copy to change is what a loop works on
    v[0] = 5.0
    nxt = step.frame(fr.image, fr.stamp_ns + 33_333_333)   # the controller's own state is not the record's
    assert nxt.valid and np.all(np.isfinite(nxt.phi1)) and r.v_c[0] != 5.0
    bad = step.frame(None, fr.stamp_ns + 100_000_000, reason="cannot decode")
    assert not bad.valid and bad.status == "bad_image" and not bad.v_c.any()


def test_a_desired_image_without_the_target_is_refused():
    cfg = load_config(ROOT / CASES["approach"][1])
    with pytest.raises(UvsError, match="desired image"):
        ServoStep(cfg, np.full((480, 640), 128, np.uint8))


def test_a_gap_and_a_frame_out_of_time_order_say_why_the_update_was_skipped():
    """A live loop's stamps: a frame 0.2 s before the one before it, and one 2 s after it, are
    valid (a command) with status gap, and their reason (and quality message) says which."""
    log, config = (ROOT / p for p in CASES["approach"])
    cfg = load_config(config)
    frames = list(open_log(log).iter_frames(cfg.topic))[:8]
    step = ServoStep(cfg, frames[-1].image)
    t0 = frames[0].stamp_ns
    stamps = [t0 + k * 100_000_000 for k in range(5)] + [t0 + 200_000_000, t0 + 2_200_000_000,
                                                         t0 + 2_300_000_000]
    out = [step.frame(fr.image, s) for fr, s in zip(frames, stamps)]
    assert [r.status for r in out] == ["ok"] * 5 + ["gap", "gap", "ok"]
    assert all(r.valid for r in out) and all(r.reason == "" for r in out if r.status == "ok")
    back, late = out[5], out[6]
    assert "0.2 s before the previous frame" in back.reason and "out of time order" in back.reason
    # only the frame stamped before the latest is late: its image is older than one used already
    assert [r.late for r in out] == [False] * 5 + [True, False, False]
    # Δt counts from the latest frame (0.4 s), not from the late one before it
    assert "1.8 s after the previous frame" in late.reason and "max_gap" in late.reason
    assert back.quality["message"] == f"gap: {back.reason}"
    np.testing.assert_array_equal(back.phi1, out[4].phi1)          # φ̂ held
    assert np.linalg.norm(back.v_c) > 0                            # the command is still given
    # the run's summary counts the two apart
    from uvs_cli.replay.summary import Trace, summarize

    tr = Trace()
    for r in out:
        tr.add(r)
    warnings: list[str] = []
    summarize(Path("out.mcap"), tr, cfg, 1.0, warnings)
    assert any(w.startswith("1 frame(s) stamped before the frame stored before them") for w in warnings)
    # and says when: the late frame is stamped 2.2 s after the first
    assert any(w.startswith("1 frame(s) more than max_gap after the previous frame (at 2.2 s after the first frame)")
               for w in warnings), warnings


def test_a_few_nanoseconds_back_is_out_of_time_order_with_stamps_of_today():
    """Stamps in ns since 1970 (a live camera's): in seconds a float resolves only 0.24 µs there,
    and a frame 10 ns before the one before it read as Δt = 0 ("ok"). It is a gap, as any frame
    stamped before the previous one; a frame with the previous one's stamp gets its command and
    (Δt = 0) leaves φ̂ as it was."""
    log, config = (ROOT / p for p in CASES["approach"])
    cfg = load_config(config)
    frames = list(open_log(log).iter_frames(cfg.topic))[:5]
    step = ServoStep(cfg, frames[-1].image)
    t0 = 1_766_620_800_123_456_789                  # 2025-12-25, in ns
    stamps = [t0, t0 + 33_000_000, t0 + 32_999_990, t0 + 66_000_000, t0 + 66_000_000]
    out = [step.frame(fr.image, s) for fr, s in zip(frames, stamps)]
    assert [r.status for r in out] == ["ok", "ok", "gap", "ok", "ok"]
    assert "1e-08 s before the previous frame" in out[2].reason
    np.testing.assert_array_equal(out[4].phi1, out[3].phi1)
    assert np.linalg.norm(out[4].v_c) > 0


def test_a_late_frame_does_not_move_the_time_reference_back():
    """A live queue delivers a frame late (stamped 50 ms, after one stamped 100 ms): it is a gap,
    and the next frame (110 ms) integrates φ̂ over the 10 ms since the latest frame, exactly as
    without the late frame, not over 60 ms from the late one."""
    import dataclasses

    log, config = (ROOT / p for p in CASES["approach"])
    cfg = dataclasses.replace(load_config(config), calibration="per-frame")
    frames = list(open_log(log).iter_frames(cfg.topic))[:6]
    t0 = 1_766_620_800_000_000_000

    def run(stamps_images):
        step = ServoStep(cfg, frames[-1].image, track=False)
        return [step.frame(img, s) for s, img in stamps_images]

    ms = 1_000_000
    with_late = run([(t0, frames[0].image), (t0 + 100 * ms, frames[1].image), (t0 + 50 * ms, frames[1].image),
                     (t0 + 110 * ms, frames[2].image)])
    without = run([(t0, frames[0].image), (t0 + 100 * ms, frames[1].image), (t0 + 110 * ms, frames[2].image)])
    assert [r.status for r in with_late] == ["ok", "ok", "gap", "ok"]
    for k in ("phi1", "phi2", "phi3"):
        np.testing.assert_array_equal(getattr(with_late[3], k), getattr(without[2], k))
    assert not np.array_equal(with_late[3].phi3, with_late[1].phi3)     # it did update


def test_stamps_in_whole_seconds_are_refused_as_such():
    """int(time.time()) for a stamp: frames 1 "ns" apart, which no camera gives and under which
    φ̂ would hardly move; the second frame says so (the first cannot tell)."""
    log, config = (ROOT / p for p in CASES["approach"])
    cfg = load_config(config)
    frames = list(open_log(log).iter_frames(cfg.topic))[:3]
    step = ServoStep(cfg, frames[-1].image)
    assert step.frame(frames[0].image, 1_766_620_800).status == "ok"
    with pytest.raises(UvsError, match=r"1 ns after the previous frame.*are these seconds"):
        step.frame(frames[1].image, 1_766_620_801)
    assert step.frame(frames[1].image, 1_766_620_800 + 33_000_000).valid     # ns: fine


def test_the_api_names_what_it_cannot_take(tmp_path):
    """What a script passes by mistake gets a UvsError naming it, not a traceback from deep
    inside (an OpenCV assertion, an IndexError): a desired image that is no image, a frame that
    is no image array, whole-log calibration (it needs the whole log), options out of range."""
    import cv2

    log, config = (ROOT / p for p in CASES["approach"])
    cfg = load_config(config)
    frames = list(open_log(log).iter_frames(cfg.topic))[:2]
    for bad, words in ((None, "expected a numpy image array"), ("missing.png", "cannot be read"),
                       (np.zeros(5), r"shape \(5,\)"), (np.zeros((0, 0), np.uint8), "empty"),
                       (frames[-1].image.astype(np.float64), r"float pixels must be in 0\.\.1"),
                       (frames[-1].image.astype(np.int32), "uint8 or uint16")):
        with pytest.raises(UvsError, match=words):
            ServoStep(cfg, bad)
    assert ServoStep(str(config), frames[-1].image).frame(frames[0].image, frames[0].stamp_ns).valid  # a path
    with pytest.raises(UvsError, match="whole-log"):
        ServoStep(cfg, frames[-1].image, calibration="whole-log")
    png = tmp_path / "goal.png"
    cv2.imwrite(str(png), frames[-1].image)
    step = ServoStep(cfg, png)                                   # a path is read as the replay reads it
    for bad, words in (([[0, 1]], "got list"), (np.zeros(5), "shape"), (np.zeros((4, 4), object), "dtype"),
                       (frames[0].image.astype(np.float32), "float pixels"),
                       (frames[0].image.astype(np.int64), "uint8 or uint16, got dtype int64"),
                       (frames[0].image.astype(np.int16), "got dtype int16"),
                       (frames[0].image.astype(np.uint32), "got dtype uint32")):
        with pytest.raises(UvsError, match=words):
            step.frame(bad, frames[0].stamp_ns)
    for stamp in (None, "x"):
        with pytest.raises(UvsError, match="stamp_ns"):
            step.frame(frames[0].image, stamp)
    with pytest.raises(UvsError, match=r"stamp_ns: -5 is negative"):
        step.frame(frames[0].image, -5)
    with pytest.raises(UvsError, match="are these seconds"):     # time.time() instead of time.time_ns()
        step.frame(frames[0].image, frames[0].stamp_ns * 1e-9 + 0.25)
    assert step.frame(frames[0].image, float(frames[0].stamp_ns)).valid   # a whole float is nanoseconds
    empty = step.frame(np.zeros((0, 0), np.uint8), frames[0].stamp_ns)
    assert empty.status == "bad_image" and empty.reason == "the image is empty (0x0 px)"
    none = step.frame(None, frames[0].stamp_ns)
    assert none.status == "bad_image" and "None" in none.reason
    nan = frames[0].image.astype(np.float32) / 255.0
    nan[10, 20] = np.nan                                          # a driver's bad frame: its status
    bad = step.frame(nan, frames[0].stamp_ns)
    assert bad.status == "bad_image" and bad.reason == "the image has 1 NaN or inf pixel(s)" and not bad.valid
    nan[10, 20] = np.inf                                          # inf alike: a status, not a UvsError
    assert step.frame(nan, frames[0].stamp_ns).reason == "the image has 1 NaN or inf pixel(s)"
    assert step.frame(np.full_like(nan, np.nan), frames[0].stamp_ns).status == "bad_image"   # no warning
    with pytest.raises(UvsError, match="desired image: 1 NaN or inf pixel"):
        ServoStep(cfg, nan)
    with pytest.raises(UvsError, match=r"h×w×3 \(BGR\) or h×w×4 \(BGRA\)"):
        step.frame(np.zeros((4, 4, 2), np.uint8), frames[0].stamp_ns)
    assert step.frame(frames[0].image, frames[0].stamp_ns + 33_000_000).valid   # and it goes on
    for kw, words in ((dict(min_valid=1.5), "min_valid"), (dict(jobs=-1), "jobs")):
        with pytest.raises(UvsError, match=words):
            ReplayOptions(log=log, config=cfg, **kw)


def test_an_estimator_that_measured_no_frame_is_said(tmp_path, short_logs):
    """Under calibration: causal every frame of the approach log is measured with Â: an
    --estimator given then measures nothing, and the summary says so (and how to use it)."""
    log, cfg = short_logs(), load_config(ROOT / CASES["approach"][1])
    said = replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "a.mcap", estimator="paper", jobs=0))
    assert any(w.startswith("estimator paper measured none of the frames") and "per-frame" in w
               for w in said.warnings), said.warnings
    used = replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "b.mcap", estimator="paper", jobs=0,
                                calibration="per-frame"))
    assert not any("measured none of the frames" in w for w in used.warnings)


def test_one_frame_that_lost_a_board_does_not_cost_its_segment_that_board(tmp_path):
    """One JPEG of the approach bag damaged by a flipped byte (it decodes to half an image, one
    board lost): that frame alone is invalid. The board was carried as lost to the segment's end:
    ten frames of no_target from one bad image."""
    blob = bytearray((ROOT / "fixtures" / "logs" / "approach.bag").read_bytes())
    blob[2_499_798] ^= 0xFF                                   # inside the 80th image's JPEG data
    bag = tmp_path / "damaged.bag"
    bag.write_bytes(bytes(blob))
    cfg = load_config(ROOT / "fixtures" / "configs" / "replay_approach.yaml")
    summary = replay(ReplayOptions(log=bag, config=cfg, out=tmp_path / "out.mcap", jobs=1))
    assert summary.frames == 101 and summary.invalid_by_status == {"no_target": 1}, summary.invalid_by_status
