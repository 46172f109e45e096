"""uvs_cli.logs.crc: the fast CRC-32 must be zlib's CRC-32 (MCAP's chunk and summary CRCs)."""

import zlib

from hypothesis import given, strategies as st

from uvs_cli.logs.crc import crc32


@given(st.binary(max_size=20_000))
def test_crc32_equals_zlib(data):
    assert crc32(data) == zlib.crc32(data)


def test_crc32_of_large_buffer_and_memoryview():
    data = bytes(range(256)) * 40_000  # 10 MB: the SIMD path, not the small-input tail
    assert crc32(data) == zlib.crc32(data)
    assert crc32(memoryview(data)[7:]) == zlib.crc32(data[7:])
