"""The district generator (workers/democity/district.py) and the village it must leave unchanged."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from schemas.errors import InputError
from workers.democity.district import DistrictParams, generate_district, make_district_layout


def _digest(city) -> str:
    h = hashlib.sha256()
    for a in (city.xyz, city.rgb, city.labels):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(json.dumps(city.truth, sort_keys=True).encode())
    return h.hexdigest()


#: numpy's AVX-512 kernels of sin, cos and the like round some results differently in the last bit
#: from its AVX2 ones: the digests below were taken with AVX2 dispatch, so they are checked with it
_AVX2_ONLY = {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"} if platform.machine() in ("x86_64", "AMD64") else {}


def test_the_village_is_byte_identical_to_before_the_district():
    """The village's points, colours, labels and truth, hashed before the shared sampling was split out
    (in a process whose numpy dispatches AVX2 kernels at most, as on the machine that took them)."""
    code = ("import json; from tests.test_stream_strategies import _digest; "
            "from workers.democity import CityParams, generate_city; "
            "print(json.dumps([_digest(generate_city(CityParams(points=100_000))), "
            "_digest(generate_city(CityParams(points=200_000, seed=3, size_m=(300.0, 150.0), rotation_deg=20)))]))")
    root = Path(__file__).resolve().parent.parent
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env={**os.environ, **_AVX2_ONLY},
                         capture_output=True, text=True, check=True, timeout=600)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [
        "35063cbc851801fa50d9263adfb778e864b4604e6cd46ed19888464769f110bf",
        "542861ea2b23fa11da06994b44c1933194d19a422199ae6725ba6647d18624af"]


def test_a_district_tiles_blocks_on_one_level_ground_deterministically():
    params = DistrictParams(points=400_000, size_m=(400.0, 250.0))
    a, b = generate_district(params), generate_district(params)
    assert _digest(a) == _digest(b)
    assert _digest(generate_district(DistrictParams(points=400_000, size_m=(400.0, 250.0), seed=8))) != _digest(a)
    layout = make_district_layout(params)
    assert params.blocks() == (2, 2)
    # every block is a village of its own random stream, moved to its place
    mains = sorted((s.rect.bbox(), s.id) for s in layout.streets if s.kind == "main")
    assert [sid for _, sid in mains] == ["0-0-main", "0-1-main", "1-0-main", "1-1-main"]
    for (x0, y0, x1, y1), sid in mains:
        i, j = (int(v) for v in sid.split("-")[:2])
        assert (x0, x1) == pytest.approx((200.0 * i, 200.0 * (i + 1)))
        assert 125.0 * j < y0 < y1 < 125.0 * (j + 1)
    assert layout.streets[0].kind == "main" and len({s.id for s in layout.streets}) == len(layout.streets)
    # buildings stand on the level ground inside the site, numbered in order, none overlapping another
    assert [bd.id for bd in layout.buildings] == list(range(len(layout.buildings))) and len(layout.buildings) > 40
    boxes = np.array([bd.rect.bbox() for bd in layout.buildings])
    assert (boxes[:, :2] >= 0).all() and (boxes[:, 2] <= 400).all() and (boxes[:, 3] <= 250).all()
    overlap = ((boxes[:, None, 0] < boxes[None, :, 2]) & (boxes[None, :, 0] < boxes[:, None, 2])
               & (boxes[:, None, 1] < boxes[None, :, 3]) & (boxes[None, :, 1] < boxes[:, None, 3]))
    assert overlap.sum() == len(boxes)  # each box overlaps itself only
    assert all(bd.base_z == 0.0 for bd in layout.buildings) and all(v.z0 == 0.0 for v in layout.vehicles)
    assert all(t.z0 == 0.0 and t.crown_centre[2] > t.trunk_h * 0.5 for t in layout.trees)
    # the cloud: the requested count, every plane point on its truth plane within the noise
    assert len(a.xyz) == params.points
    assert a.truth["size_m"] == [400.0, 250.0] and len(a.truth["buildings"]) == len(layout.buildings)
    for plane in a.truth["planes"][:200]:
        on = a.xyz[a.labels == plane["id"]]
        assert len(on) == plane["points"]
        if len(on):
            assert np.abs(on @ np.asarray(plane["normal"]) + plane["offset"]).max() < 6 * params.sigma_m + 1e-6


@pytest.mark.parametrize("bad", [dict(points=10), dict(size_m=(100.0, 1000.0)), dict(block_m=(50.0, 125.0)),
                                 dict(seed=-1), dict(sigma_m=2.0)])
def test_district_parameters_out_of_range_are_refused(bad):
    with pytest.raises(InputError):
        generate_district(DistrictParams(**{"points": 200_000, "size_m": (400.0, 250.0), **bad}))
