"""The desired image recognised among a log's frames (replay.tracking.image_key, is_image)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from uvs_cli.replay.tracking import SAMPLE_ROWS, image_key, is_image


def test_only_the_very_image_has_its_key():
    g = np.random.default_rng(3).integers(0, 256, (60, 80), dtype=np.uint8)
    key = image_key(g)
    assert is_image(g.copy(), key)
    assert is_image(np.asfortranarray(g), key)              # the pixels, not their layout
    off_sample = g.copy()
    off_sample[SAMPLE_ROWS + 1, 7] ^= 1                     # a row the sample does not read
    assert not is_image(off_sample, key)
    on_sample = g.copy()
    on_sample[SAMPLE_ROWS, 7] ^= 1
    assert not is_image(on_sample, key)
    assert not is_image(g[:-1], key) and not is_image(g.T.copy(), key)
    tiny = g[:1, :1]                                        # a single pixel: the sample is all of it
    assert is_image(tiny.copy(), image_key(tiny))


def test_segments_start_at_0_10_then_every_20_for_every_way_of_cutting_a_log():
    """The replay's segments (from the MCAP index, and streamed from other logs) and the
    step's segment starts are one schedule: frames 0 and 10, then every 20th; from a log of
    one frame up."""
    from types import SimpleNamespace

    from uvs_cli.replay.frames import segments_of_locs, segments_of_raws
    from uvs_cli.replay.tracking import FIRST_SEGMENT, KEYFRAME_EVERY, starts_segment

    assert (FIRST_SEGMENT, KEYFRAME_EVERY) == (10, 20)
    assert [k for k in range(75) if starts_segment(k)] == [0, 10, 30, 50, 70]
    for n in (1, 9, 10, 11, 29, 30, 31, 75):
        want = [k for k in range(n) if starts_segment(k)]
        segs = list(segments_of_locs(list(range(n))))          # any items stand for the frames
        assert [s.locs[0] for s in segs] == want and sum(len(s.locs) for s in segs) == n
        assert [s.lead_loc for s in segs] == [None] + [k - 1 for k in want[1:]]
        raws = [SimpleNamespace(topic="/cam" if i % 3 else "/other", i=i) for i in range(3 * n)]  # as read
        copied: list = []
        streamed = list(segments_of_raws(iter(raws), "/cam", copied.append))
        assert copied == raws
        frames = [r for r in raws if r.topic == "/cam"]
        firsts = [frames.index(s.raws[0]) for s in streamed]
        assert firsts == [k for k in range(len(frames)) if starts_segment(k)]


def _approach():
    from pathlib import Path

    from uvs_cli.config import load_config

    root = Path(__file__).resolve().parents[2]
    return root / "fixtures/logs/approach.mcap", load_config(root / "fixtures/configs/replay_approach.yaml")


def test_segments_measured_together_give_the_frames_measured_one_segment_at_a_time():
    """frames.run_segments (consecutive segments in one task, their frames measured in one
    call) against run_segment of each: the same corners and measurements to the last bit, on a
    real rendered log, by the estimator and with a known camera."""
    from dataclasses import replace

    from uvs_cli.logs.mcap_index import channel_records, locate
    from uvs_cli.logs.reader import open_log
    from uvs_cli.replay.desired import find_desired
    from uvs_cli.replay.frames import Job, run_segment, run_segments, segments_of_locs
    from uvs_cli.vision.camera import CameraModel

    log, cfg = _approach()
    target = cfg.load_target()
    reader = open_log(log)
    topic = reader.choose_topic(cfg.topic)
    goal = find_desired(reader, topic, target, cfg, log, "best", False)
    summary = reader.mcap_summary()
    locs = locate(log, summary, topic)
    job = Job(str(log), channel_records(summary, {x.channel_id for x in locs}), str(cfg.target), goal.corners,
              "best", cfg.max_track_frames)
    segs = tuple(segments_of_locs(locs))[1:4]            # frames 10-29, 30-49, 50-69
    A = np.array([[800.0, 4.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])
    known = CameraModel(A, np.full(5, 1e-4), 12, 1, True, 0.1)
    for j in (job, replace(job, measure="camera", camera=known)):
        together = run_segments(j, segs, target)
        alone = [run_segment(j, s, target) for s in segs]
        assert len(together) == len(alone) == 3
        for (fa, ca, ka), (fb, cb, kb) in zip(together, alone):
            assert ca == cb and ka == kb and len(fa) == len(fb) == 20
            for a, b in zip(fa, fb):
                assert a.status == b.status and a.camera_version == b.camera_version
                assert a.vision is not None and a.vision.status == b.vision.status == "ok"
                for name in ("rbar", "alpha", "points"):
                    assert np.array_equal(getattr(a.vision, name), getattr(b.vision, name)), name
                assert a.vision.quality == b.vision.quality


def test_tasks_hold_three_segments_but_the_last_few_go_one_by_one():
    from uvs_cli.replay.segments import GROUP_SEGMENTS, TAIL_SEGMENTS, group_size as _group_size

    assert (GROUP_SEGMENTS, TAIL_SEGMENTS) == (3, 2)
    for n, jobs in ((1, 1), (5, 2), (6, 1), (6, 2), (45, 2), (46, 8)):
        i, sizes = 0, []
        while i < n:                        # the tasks as the replay hands them out
            sizes.append(min(_group_size(i, n, jobs), n - i))
            i += sizes[-1]
        tail = min(n, TAIL_SEGMENTS * jobs)
        assert sum(sizes) == n and max(sizes) <= 3 and sizes[-tail:] == [1] * tail
        if n >= TAIL_SEGMENTS * jobs + 3:
            assert sizes[0] == 3


def test_per_frame_replays_are_the_same_bits_for_one_and_two_workers(tmp_path):
    """Measured where they are tracked (calibration per-frame), the approach log's segments go
    to the workers in tasks of three and of two for -j 1 and -j 2: the same output."""
    from dataclasses import replace

    from uvs_cli.logs.readback import read_derived
    from uvs_cli.replay.run import ReplayOptions, replay

    log, cfg = _approach()
    cfg = replace(cfg, calibration="per-frame")
    outs = []
    for jobs in (1, 2):
        replay(ReplayOptions(log=log, config=cfg, out=tmp_path / f"j{jobs}.mcap", jobs=jobs))
        outs.append(read_derived(tmp_path / f"j{jobs}.mcap"))
    for topic in ("/uvs/cmd", "/uvs/state", "/uvs/quality", "/uvs/annotations"):
        assert outs[0][topic] == outs[1][topic], topic


def test_causal_replays_measure_later_segments_together_and_give_the_same_bits(tmp_path, monkeypatch):
    """Under the causal camera estimate a segment is measured after its views went to the
    estimate: the first frame alone, then the rest of its segment (both here); for -j 1 the
    approach log's segments 1-3 go back to the worker as one measuring task (their frames of one
    Â measured in one call), for -j 2 one by one, the last one in two shares, one a worker. The
    same output."""
    import uvs_cli.replay.segments as run_mod
    from uvs_cli.logs.readback import read_derived
    from uvs_cli.replay.frames import measure_segment
    from uvs_cli.replay.run import ReplayOptions, replay

    made = []
    task = run_mod.Task

    def spy(*args, **kwargs):
        made.append(task(*args, **kwargs))
        return made[-1]
    monkeypatch.setattr(run_mod, "Task", spy)
    log, cfg = _approach()
    outs, weights = [], []
    for jobs in (1, 2):
        made.clear()
        replay(ReplayOptions(log=log, config=cfg, out=tmp_path / f"j{jobs}.mcap", jobs=jobs))
        outs.append(read_derived(tmp_path / f"j{jobs}.mcap"))
        weights.append([t.weight for t in made if t.remote is measure_segment])
    assert weights[0][:3] == [1, 1, 3] and 0 not in weights[0], weights
    assert weights[1] == [1] * (len(weights[1]) - 1) + [0], weights     # the last one shared
    for topic in ("/uvs/cmd", "/uvs/state", "/uvs/quality", "/uvs/annotations", "/uvs/camera_info"):
        assert outs[0][topic] == outs[1][topic], topic


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 12), st.booleans()), min_size=1, max_size=5), st.integers(1, 4))
def test_the_last_task_shared_by_the_workers_keeps_every_frame_in_order_with_its_camera(groups, jobs):
    from uvs_cli.replay.segments import SPLIT_MIN_FRAMES, shares as _shares

    joined, frame = [], 0
    for g, (n, with_homs) in enumerate(groups):
        corners = [("corners", frame + k) for k in range(n)]
        joined.append((("camera", g), corners, [("homs", c[1]) for c in corners] if with_homs else None))
        frame += n
    parts = _shares(joined, jobs)

    def flat(gs):
        return [(cam, c, None if h is None else h[k]) for cam, cs, h in gs for k, c in enumerate(cs)]
    assert [x for p in parts for x in flat(p)] == flat(joined)
    assert 1 <= len(parts) <= jobs
    if len(parts) > 1:
        assert all(len(flat(p)) >= SPLIT_MIN_FRAMES for p in parts)
        assert max(len(flat(p)) for p in parts) - min(len(flat(p)) for p in parts) <= 1
    for p in parts:         # no group of a share is empty, and two of them never share a camera in a row
        assert all(cs for _, cs, _ in p) or frame == 0
        assert all(a[0] != b[0] for a, b in zip(p, p[1:]))
