"""JPEG frames whose data libjpeg finds damaged (logs.libjpeg): refused in words, with nothing
on stderr; an intact JPEG, or one with a camera's few padding bytes before its end, decodes to
the very pixels OpenCV gives."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from uvs_cli.logs.images import compressed_pixels, read_image_file
from uvs_cli.logs.libjpeg import EOI_PADDING_MAX, damage, imdecode_jpeg


def _jpeg(seed: int = 0) -> bytes:
    img = (np.random.default_rng(seed).random((120, 160)) * 255).astype(np.uint8)
    return cv2.imencode(".jpg", cv2.GaussianBlur(img, (5, 5), 1.0))[1].tobytes()


def _flipped(jpg: bytes) -> bytes:
    """One byte of the entropy-coded data changed half-way: libjpeg decodes garbage from there."""
    b = bytearray(jpg)
    b[len(b) // 2] ^= 0x55
    return bytes(b)


def _cut(jpg: bytes) -> bytes:
    """The data cut short at 60 % and closed with the end-of-image marker: grey from there."""
    return jpg[:len(jpg) * 6 // 10] + b"\xff\xd9"


def _padded(jpg: bytes, n: int) -> bytes:
    return jpg[:-2] + b"\x00" * n + jpg[-2:]


def test_intact_and_padded_jpegs_decode_to_opencvs_pixels_quietly(capfd):
    jpg = _jpeg()
    plain = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_GRAYSCALE)
    for data in (jpg, _padded(jpg, 1), _padded(jpg, EOI_PADDING_MAX)):
        np.testing.assert_array_equal(compressed_pixels("jpeg", data, gray=True), plain)
    assert capfd.readouterr().err == ""


def test_a_damaged_jpeg_is_refused_naming_what_libjpeg_says_and_stderr_stays_clean(capfd, tmp_path):
    jpg = _jpeg()
    for bad in (_flipped(jpg), _cut(jpg), _padded(jpg, 64)):
        # OpenCV alone returns an image and prints libjpeg's line on stderr, with no name
        assert cv2.imdecode(np.frombuffer(bad, np.uint8), cv2.IMREAD_GRAYSCALE) is not None
        assert "Corrupt JPEG data" in capfd.readouterr().err
        with pytest.raises(ValueError, match=r"^JPEG data is damaged \(libjpeg: Corrupt JPEG data: "):
            compressed_pixels("jpeg", bad, gray=True)
        path = tmp_path / "bad.jpg"
        path.write_bytes(bad)
        with pytest.raises(ValueError, match="JPEG data is damaged"):
            read_image_file(path)
        assert capfd.readouterr().err == ""


def test_what_others_write_to_stderr_meanwhile_is_kept(capfd):
    """A write to file descriptor 2 that is not libjpeg's, landing while stderr points at the
    capture file, reaches stderr after the decode, byte for byte (a progress line's \\r kept)."""
    import uvs_cli.logs.libjpeg as lj

    real = cv2.imdecode

    def noisy(buf, flags):
        os.write(2, b"\rprogress 3/9")
        os.write(2, b"\nsomeone else's line\n")
        return real(buf, flags)

    lj.cv2.imdecode = noisy
    try:
        img, said = imdecode_jpeg(np.frombuffer(_flipped(_jpeg()), np.uint8), cv2.IMREAD_GRAYSCALE)
    finally:
        lj.cv2.imdecode = real
    assert img is not None and len(said) == 1 and damage(said).startswith("Corrupt JPEG data")
    assert capfd.readouterr().err == "\rprogress 3/9\nsomeone else's line\n"


def test_damage_reads_libjpegs_words():
    assert damage([]) == ""
    assert damage(["Corrupt JPEG data: 2 extraneous bytes before marker 0xd9"]) == ""
    assert damage(["Warning: unknown JFIF revision number 0.00"]) == ""
    assert damage(["Corrupt JPEG data: 9 extraneous bytes before marker 0xd9"]).startswith("Corrupt")
    assert damage(["Corrupt JPEG data: 2 extraneous bytes before marker 0xd3"]).startswith("Corrupt")  # an RST
    assert damage(["Premature end of JPEG file"]) == "Premature end of JPEG file"
    assert damage(["Corrupt JPEG data: premature end of data segment"]).endswith("data segment")
