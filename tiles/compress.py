"""HTTP content codings of tile bytes: gzip always, zstd and brotli when their packages are installed.

Every encoder is deterministic (gzip without a timestamp), so a precomputed ``.gz`` beside a file is
byte-identical to what the server would make on the fly, and its size is what a client receives.
"""

from __future__ import annotations

import gzip
from collections.abc import Callable

GZIP_LEVEL = 6
ZSTD_LEVEL = 10
BROTLI_QUALITY = 9


def gzip_bytes(data: bytes) -> bytes:
    """``Content-Encoding: gzip`` of ``data`` (level :data:`GZIP_LEVEL`, mtime 0: deterministic)."""
    return gzip.compress(data, compresslevel=GZIP_LEVEL, mtime=0)


def _zstd() -> Callable[[bytes], bytes] | None:
    try:
        import zstandard
    except ImportError:
        return None

    def encode(data: bytes) -> bytes:
        return zstandard.ZstdCompressor(level=ZSTD_LEVEL, write_content_size=True).compress(data)

    return encode


def _brotli() -> Callable[[bytes], bytes] | None:
    try:
        import brotli
    except ImportError:
        return None

    def encode(data: bytes) -> bytes:
        return brotli.compress(data, quality=BROTLI_QUALITY)

    return encode


def encoders() -> dict[str, Callable[[bytes], bytes]]:
    """Content coding name → encoder, in the server's order of preference (smallest output first)."""
    found: dict[str, Callable[[bytes], bytes]] = {}
    for name, make in (("br", _brotli), ("zstd", _zstd)):
        enc = make()
        if enc is not None:
            found[name] = enc
    found["gzip"] = gzip_bytes
    return found


#: the codings available in this installation (``identity`` is always possible besides these)
ENCODERS: dict[str, Callable[[bytes], bytes]] = encoders()


def decode(data: bytes, encoding: str) -> bytes:
    """Inverse of the encoders (for tests and tools): ``identity``, ``gzip``, ``zstd``, ``br``."""
    if encoding == "identity":
        return data
    if encoding == "gzip":
        return gzip.decompress(data)
    if encoding == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data)
    if encoding == "br":
        import brotli

        return brotli.decompress(data)
    raise ValueError(f"unknown content coding {encoding!r}")
