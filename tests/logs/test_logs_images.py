"""Image decoding against independently built pixels (issue #3, item 2)."""

import cv2
import numpy as np
import pytest
from logs_fixtures import COMPRESSED_FORMATS, RAW_ENCODINGS, make_image

from uvs_cli.logs.images import compressed_pixels, raw_pixels


def decode(img):
    if img.compressed:
        return compressed_pixels(img.encoding, img.data)
    return raw_pixels(img.encoding, img.width, img.height, img.step, img.is_bigendian, img.data)


@pytest.mark.parametrize("encoding", RAW_ENCODINGS + COMPRESSED_FORMATS)
def test_decodes_to_the_expected_pixels(encoding):
    img = make_image(encoding)
    out = decode(img)
    assert out.dtype == np.uint8 and out.shape == img.expected.shape
    diff = np.abs(out.astype(int) - img.expected.astype(int)).max()
    assert diff <= img.tol, f"{encoding}: max difference {diff}"


def test_padding_bytes_never_leak_into_the_image():
    img = make_image("mono8", pad=5)
    assert not (decode(img) == 0xAB).all(axis=0).any()


def test_big_endian_is_honoured():
    le = make_image("mono16", seed=3)
    be = make_image("mono16_be", seed=3)
    assert le.data != be.data
    np.testing.assert_array_equal(decode(le), decode(be))


def test_bayer_pattern_mapping_at_the_samples():
    # random mosaic: a correct demosaic keeps each site's own sample in its own channel
    rng = np.random.default_rng(5)
    h, w = 8, 10
    mosaic = rng.integers(0, 256, (h, w), dtype=np.uint8)
    chan = {"b": 0, "g": 1, "r": 2}
    for pattern in ("rggb", "bggr", "gbrg", "grbg"):
        out = raw_pixels(f"bayer_{pattern}8", w, h, w, False, mosaic.tobytes())
        for k, c in enumerate(pattern):
            r0, c0 = k // 2, k % 2
            np.testing.assert_array_equal(out[r0 + 2 : h - 2 : 2, c0 + 2 : w - 2 : 2, chan[c]],
                                          mosaic[r0 + 2 : h - 2 : 2, c0 + 2 : w - 2 : 2], err_msg=pattern)


def test_16bit_stretch_is_the_documented_map():
    x = np.array([[0, 1000], [2000, 4095]], np.uint16)
    out = raw_pixels("mono16", 2, 2, 4, False, x.astype("<u2").tobytes())
    np.testing.assert_array_equal(out, [[0, 62], [125, 255]])  # round(x*255/4095)
    flat = raw_pixels("16UC1", 2, 2, 4, False, np.full((2, 2), 77, "<u2").tobytes())
    assert (flat == 0).all()


@pytest.mark.parametrize("encoding, width, height, step, data, words", [
    ("mono8", 4, 4, 4, bytes(10), "16 needed"),
    ("rgb8", 4, 2, 8, bytes(24), "step 8 < width"),
    ("xyz42", 4, 2, 4, bytes(8), "unsupported encoding 'xyz42'"),
    ("uyvy", 3, 2, 6, bytes(12), "even width"),
    ("mono8", 0, 2, 0, b"", "image size 0x2"),
])
def test_bad_raw_images_say_why(encoding, width, height, step, data, words):
    with pytest.raises(ValueError, match=words):
        raw_pixels(encoding, width, height, step, False, data)


@pytest.mark.parametrize("fmt, data, words", [
    ("16UC1; compressedDepth png", cv2.imencode(".png", np.zeros((4, 4), np.uint16))[1].tobytes(), "compressedDepth"),
    ("jpeg", b"\xff\xd8 not really a jpeg", "does not decode"),
    ("png", b"", "empty"),
])
def test_bad_compressed_images_say_why(fmt, data, words):
    with pytest.raises(ValueError, match=words):
        compressed_pixels(fmt, data)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(w=st.integers(1, 9), h=st.integers(1, 7), pad=st.integers(0, 5), seed=st.integers(0, 2**16),
       encoding=st.sampled_from(["mono8", "bgr8", "rgb8", "bgra8", "mono16", "mono16_be"]),
       short_last_row=st.booleans())
def test_any_size_and_row_padding(w, h, pad, seed, encoding, short_last_row):
    img = make_image(encoding, w=w, h=h, pad=pad, seed=seed)
    data = img.data[: len(img.data) - pad] if short_last_row else img.data  # last row may be unpadded
    out = raw_pixels(img.encoding, img.width, img.height, img.step, img.is_bigendian, data)
    np.testing.assert_array_equal(out, img.expected)
