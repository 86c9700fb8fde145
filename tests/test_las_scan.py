"""The first pass of the chunked LAS reader: raw records scanned without decoding give exactly the
bounds and colour depth a decoded pass gives."""

from __future__ import annotations

from pathlib import Path

import laspy
import numpy as np
import pytest

from tests.conftest import shared_path
from workers.io.las import LasChunks


def _decoded(las: LasChunks, chunk: int) -> tuple[np.ndarray, np.ndarray, int]:
    lo, hi, wide_max = np.full(3, np.inf), np.full(3, -np.inf), 0
    for xyz, wide in las.chunks(chunk):
        lo, hi = np.minimum(lo, xyz.min(axis=0)), np.maximum(hi, xyz.max(axis=0))
        if wide is not None:
            wide_max = max(wide_max, int(wide.max()))
    return lo, hi, wide_max


def _write(path: Path, scales, offsets, point_format: int, n: int, seed: int, colour_max: int) -> None:
    rng = np.random.default_rng(seed)
    header = laspy.LasHeader(point_format=point_format, version="1.2")
    header.scales = np.array(scales, float)
    header.offsets = np.array(offsets, float)
    las = laspy.LasData(header)
    las.X = rng.integers(-2_000_000, 2_000_000, n, dtype=np.int32)
    las.Y = rng.integers(-2_000_000, 2_000_000, n, dtype=np.int32)
    las.Z = rng.integers(-50_000, 50_000, n, dtype=np.int32)
    if point_format in (2, 3):
        for c in ("red", "green", "blue"):
            setattr(las, c, rng.integers(0, colour_max + 1, n).astype(np.uint16))
    las.write(str(path))


@pytest.mark.parametrize("scales,point_format,colour_max", [
    ((0.001, 0.001, 0.01), 3, 65535),
    ((-0.001, 0.0025, -0.01), 2, 255),  # negative scales: the extremes swap ends
    ((0.01, 0.01, 0.01), 1, 0),  # no colour
])
def test_raw_scan_equals_a_decoded_pass(tmp_path, scales, point_format, colour_max):
    path = tmp_path / "a.las"
    _write(path, scales, (431_000.25, 5_200_000.5, -3.0), point_format, 50_001, seed=3, colour_max=colour_max)
    las = LasChunks(path)
    got = las.raw_scan(7_777)
    assert got is not None
    want = _decoded(las, 7_777)
    assert got[0].tobytes() == want[0].tobytes() and got[1].tobytes() == want[1].tobytes()
    assert got[2] == want[2]


def test_raw_scan_of_a_real_file_and_none_for_laz():
    las = LasChunks(shared_path("data/realworld/autzen_trim.las"))
    got = las.raw_scan(100_000)
    assert got is not None
    want = _decoded(las, 100_000)
    assert got[0].tobytes() == want[0].tobytes() and got[1].tobytes() == want[1].tobytes() and got[2] == want[2]
    assert LasChunks(shared_path("data/realworld/ahn3_cropped_1.laz")).raw_scan() is None
