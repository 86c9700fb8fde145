"""Vantage points on the session's built demo city: the inverse PVS misses no seeing cell."""

from __future__ import annotations

import numpy as np
import pytest

from workers.navmap import load_nav
from workers.visibility import Visibility, cell_samples


@pytest.fixture(scope="module")
def vis(nav_city_data):
    data_dir, map_id = nav_city_data
    nav = load_nav(data_dir / "maps" / map_id)
    return Visibility.of_nav(nav), nav


def _points(vis, nav, seed):
    """Seeded query points: in free space (inside random cells, 1.5 m to 40 m up) and on triangles."""
    rng = np.random.default_rng(seed)
    free = []
    for c in rng.choice(len(nav.cells), 4, replace=False):
        cell = nav.cells[int(c)]
        free.append(cell.min + rng.random(3) * (cell.max - cell.min))
    t = nav.tri[rng.choice(len(nav.tri), 3, replace=False)].astype(np.float64)
    u = rng.dirichlet([1, 1, 1], 3)
    on = np.einsum("ki,kij->kj", u, t)
    return np.array(free), on


@pytest.mark.slow
def test_point_visibility_equals_the_brute_force_scan(vis):
    """From every cell's 27 samples (3 x 3 x 3 lattice at 10/50/90 % of each extent) the exact ray
    test finds exactly the cells the candidate search returns: none missed, none extra; each
    returned cell's sight line also holds cast from the point back to the sample (points in air)."""
    v, nav = vis
    free, on = _points(v, nav, seed=3)
    for kind, pts in (("free", free), ("surface", on)):
        for p in pts:
            got = v.point(p)
            brute = v.brute_force(p)
            assert [s.cell for s in got] == [s.cell for s in brute], (kind, p)
            assert len(got) > 0
            for s in got:
                assert s.distance_m > 0 and s.l_value > 0 and 1 <= s.samples <= 27
            if kind == "free":
                # independent check from the other end: p -> the nearest seeing sample is unobstructed
                for s in got[:50]:
                    smp = cell_samples(v.lo[s.cell], v.hi[s.cell])[0]
                    d = np.linalg.norm(smp - p, axis=1)
                    k = int(np.argmin(np.where(np.isclose(d, s.distance_m), d, np.inf)))
                    dirs = ((smp[k] - p) / d[k])[None]
                    t, _ = v._cast(p[None], dirs)
                    assert t[0] >= d[k] - 1e-3, (p, s)


@pytest.mark.slow
def test_who_can_see_a_cell(vis):
    v, nav = vis
    rng = np.random.default_rng(8)
    for c in rng.choice(len(nav.cells), 2, replace=False):
        c = int(c)
        seen = v.cell(c)
        ids = {s.cell for s in seen}
        assert c not in ids
        # every neighbour shares a face with it: it sees it
        assert set(nav.cells[c].neighbors) <= ids
        centre = 0.5 * (v.lo[c] + v.hi[c])
        assert {s.cell for s in v.brute_force(centre)} - {c} <= ids
