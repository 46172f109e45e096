"""The desired image recognised among a log's frames (replay.tracking.image_key, is_image)."""

from __future__ import annotations

import numpy as np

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
