"""CRC-32 (the zlib polynomial MCAP uses) at memory speed.

zlib-ng's crc32 uses carry-less multiplication: ~25 GB/s here against ~4 GB/s for the standard
library's zlib, which is what checking every chunk's CRC would otherwise cost the reader (issue
#3: the reader within 1.2× of bare iteration). Same values as zlib.crc32; the standard library is
the fallback where no zlib-ng wheel exists.
"""

from __future__ import annotations

try:
    from zlib_ng.zlib_ng import crc32
except ImportError:  # pragma: no cover - platforms without a zlib-ng wheel
    from zlib import crc32

__all__ = ["crc32"]
