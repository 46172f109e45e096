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
