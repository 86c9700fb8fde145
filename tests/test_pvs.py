"""Potentially visible sets: exact cases, recall against a dense reference, executor independence."""

from __future__ import annotations

import threading
from pathlib import Path

import dask
import numpy as np
import pytest

from schemas.errors import InputError
from workers.evaluate import recall, reference_hits
from workers.executor import DaskExecutor, LocalExecutor, default_executor
from workers.navcells import Cell, CellParams, decompose
from workers.pvs import (
    PvsParams,
    as_triangles,
    compute_pvs,
    compute_pvs_result,
    dilate,
    in_range,
    triangle_areas,
    update_pvs,
    vertex_incidence,
)


def _quad(a, b, c, d) -> np.ndarray:
    return np.array([[a, b, c], [a, c, d]], dtype=np.float64)


def _cell(i, lo, hi, neighbors=()) -> Cell:
    return Cell(id=i, kind="ground", min=np.array(lo, float), max=np.array(hi, float), neighbors=list(neighbors))


def wall_scene() -> tuple[np.ndarray, dict[str, list[int]]]:
    """A wall at x = 10 (y -20..20, z 0..15), a triangle hidden behind it, one in front of it, one
    beside the cell facing away from nothing (visible), and the ground in front of the wall."""
    parts = {
        "wall": _quad((10, -20, 0), (10, 20, 0), (10, 20, 15), (10, -20, 15)),
        "hidden": np.array([[[14, -1, 2], [14, 1, 2], [14, 0, 4]]], float),
        "front": np.array([[[6, 3, 1], [6, 4, 1], [6, 3.5, 2]]], float),
        "ground": _quad((-5, -20, 0), (10, -20, 0), (10, 20, 0), (-5, 20, 0)),
        "behind_cell": np.array([[[-3, -1, 1], [-3, 1, 1], [-3, 0, 3]]], float),
    }
    tri, ids, n = [], {}, 0
    for name, t in parts.items():
        tri.append(t)
        ids[name] = list(range(n, n + len(t)))
        n += len(t)
    return np.concatenate(tri), ids


def test_pvs_holds_what_is_visible_and_not_what_is_hidden():
    tri, ids = wall_scene()
    cells = [_cell(0, (0, -1, 1), (2, 1, 3))]
    pvs = compute_pvs(cells, tri, PvsParams(seed=1), LocalExecutor(1))[0].tolist()
    for name in ("wall", "front", "ground", "behind_cell"):
        assert set(ids[name]) <= set(pvs), name
    assert not set(ids["hidden"]) & set(pvs)


def test_a_tiny_gap_in_an_occluder_is_found():
    """A wall with a 0.3 m slot: the triangle seen only through the slot is in the PVS."""
    left = _quad((10, -20, 0), (10, -0.15, 0), (10, -0.15, 15), (10, -20, 15))
    right = _quad((10, 0.15, 0), (10, 20, 0), (10, 20, 15), (10, 0.15, 15))
    target = np.array([[[20, -2, 0.5], [20, 2, 0.5], [20, 0, 6]]], float)
    tri = np.concatenate([left, right, target])
    pvs = compute_pvs([_cell(0, (0, -1, 1), (2, 1, 3))], tri, PvsParams(seed=2), LocalExecutor(1))[0]
    assert 4 in pvs.tolist()


def test_one_sided_triangles_seen_from_behind_are_left_out():
    tri = np.array([[[5, -1, 0], [5, 1, 0], [5, 0, 2]]], float)  # normal (v1-v0)x(v2-v0) points to +x
    cells = [_cell(0, (0, -1, 0), (1, 1, 2))]
    assert compute_pvs(cells, tri, PvsParams(), LocalExecutor(1), one_sided=np.array([True]))[0].tolist() == []
    assert compute_pvs(cells, tri, PvsParams(), LocalExecutor(1))[0].tolist() == [0]
    behind = [_cell(0, (8, -1, 0), (9, 1, 2))]
    assert compute_pvs(behind, tri, PvsParams(), LocalExecutor(1), one_sided=np.array([True]))[0].tolist() == [0]


def test_update_finds_what_a_removed_occluder_hid_and_new_triangles_and_keeps_the_rest():
    """The wall scene's cell, its PVS updated after the wall is pulled down and two triangles are added:
    the triangle the wall hid is found through where the wall was; the new triangle in view is found;
    the new one behind the cell's own blocker is not; everything the cell saw before and still exists
    stays. Removing only the small triangle in front of the wall reveals nothing (the wall still hides
    what is behind it), and a cell with nothing new keeps exactly its set."""
    tri, ids = wall_scene()
    cell = _cell(0, (0, -1, 1), (2, 1, 3))
    before = compute_pvs([cell], tri, PvsParams(seed=1), LocalExecutor(1))[0]
    assert not set(ids["hidden"]) & set(before.tolist())
    keep = np.setdiff1d(np.arange(len(tri)), ids["wall"])
    new_id = {int(o): i for i, o in enumerate(keep)}
    seen = np.array([[[4, -2, 1], [4, -1, 1], [4, -1.5, 2.5]]], float)  # in front of the cell
    blocked = np.array([[[-4, -0.2, 1.8], [-4, 0.2, 1.8], [-4, 0, 2.2]]], float)  # behind "behind_cell"
    after = np.concatenate([tri[keep], seen, blocked])
    known = np.array(sorted(new_id[int(t)] for t in before if int(t) in new_id), np.int32)
    targets = np.array([len(keep), len(keep) + 1])
    hidden = new_id[ids["hidden"][0]]
    res = update_pvs([cell], after, [known], targets, tri[ids["wall"]], [np.array([0, 1])], PvsParams(seed=1),
                     LocalExecutor(1))
    got = set(res.pvs[0].tolist())
    assert set(known.tolist()) <= got
    assert hidden in got and len(keep) in got and len(keep) + 1 not in got
    assert res.rays[0] > 0
    # only the small front triangle removed: the wall still hides the hidden one
    keep2 = np.setdiff1d(np.arange(len(tri)), ids["front"])
    id2 = {int(o): i for i, o in enumerate(keep2)}
    known2 = np.array(sorted(id2[int(t)] for t in before if int(t) in id2), np.int32)
    res2 = update_pvs([cell], tri[keep2], [known2], np.zeros(0, np.int64), tri[ids["front"]], [np.array([0])],
                      PvsParams(seed=1), LocalExecutor(1))
    assert set(res2.pvs[0].tolist()) == set(known2.tolist())
    res3 = update_pvs([cell], tri, [before], np.zeros(0, np.int64), np.zeros((0, 3, 3)), [np.zeros(0, np.int64)],
                      PvsParams(seed=1), LocalExecutor(1))
    assert np.array_equal(res3.pvs[0], before)
    with pytest.raises(InputError):
        update_pvs([cell], tri, [], np.zeros(0, np.int64), np.zeros((0, 3, 3)), [], PvsParams(), LocalExecutor(1))


@pytest.fixture(scope="module")
def city_cells(small_city_nav_input):
    tri, xyz = small_city_nav_input
    cells = decompose(tri, xyz, CellParams(voxel_m=1.0, clearance_m=1.0))
    rng = np.random.default_rng(11)
    seeds = rng.choice(len(cells), 3, replace=False)
    pick = sorted({int(s) for s in seeds} | {j for s in seeds for j in cells[int(s)].neighbors})
    return tri, [cells[i] for i in pick], [int(s) for s in seeds]


def test_pvs_recall_against_a_dense_reference(city_cells):
    """Cells of the demo city: the PVS holds the triangles hit by 30x its own rays cast from inside
    the cell in all directions, by ray share and by triangle, without inflating the visible area."""
    tri, cells, seeds = city_cells
    with LocalExecutor(2) as ex:
        res = compute_pvs_result(cells, tri, PvsParams(), ex)
    areas = triangle_areas(as_triangles(tri))
    for p, d in zip(res.pvs, res.dilated, strict=True):
        assert np.isin(d, p).all()
        assert areas[d].sum() <= 0.3 * areas[np.setdiff1d(p, d)].sum() + 1e-6  # the dilation's budget
    pos = {c.id: i for i, c in enumerate(cells)}
    for s in seeds:
        i = pos[s]
        hits = reference_hits(cells[i].min, cells[i].max, tri, n_rays=int(30 * res.rays[i]), seed=s)
        r = recall(res.pvs[i], hits, areas)
        assert r["ray_recall"] >= 0.9995, r
        assert r["triangle_recall"] >= 0.99, r
        assert r["overestimate"] <= 1.5, r
        assert r["pvs"] >= 0.5 * r["visible"]


def test_coherence_candidates_are_the_neighbours_fresh_ids_the_cell_lacks():
    """The coherence pass's candidates through a scratch mask equal ``setdiff1d`` of the neighbours'
    fresh ids and the cell's set, cell for cell (sorted, unique, int32), on seeded random sets with
    overlaps, duplicates across neighbours, empty neighbours and cells without neighbours."""
    from workers.pvs import _candidates

    rng = np.random.default_rng(11)
    n_tri, n = 3000, 60
    pvs = [np.unique(rng.integers(0, n_tri, rng.integers(0, 900))).astype(np.int32) for _ in range(n)]
    fresh = [p[rng.random(len(p)) < 0.5] if i % 7 else np.zeros(0, np.int32) for i, p in enumerate(pvs)]
    nbrs = [sorted(set(rng.integers(0, n, rng.integers(0, 8)).tolist()) - {i}) for i in range(n)]
    got = _candidates(fresh, pvs, nbrs, n_tri)
    assert sum(len(g) for g in got) > 1000
    for i in range(n):
        near = [fresh[j] for j in nbrs[i] if len(fresh[j])]
        want = np.setdiff1d(np.concatenate(near), pvs[i]) if near else np.zeros(0, np.int32)
        assert got[i].dtype == np.int32 and np.array_equal(got[i], want), i


def test_dilation_adds_the_smallest_vertex_neighbours_within_its_area_budget():
    """A strip of unit squares (2 triangles of 0.5 m² each) and a big triangle sharing a vertex:
    dilating triangle 0 adds vertex neighbours only, smallest first, never beyond the budget."""
    strip = np.concatenate([_quad((x, 0, 0), (x + 1, 0, 0), (x + 1, 1, 0), (x, 1, 0)) for x in range(4)])
    big = np.array([[[4, 0, 0], [14, 0, 0], [4, 10, 0]]], float)  # shares (4, 0, 0) with the last square
    far = np.array([[[20, 0, 0], [21, 0, 0], [20, 1, 0]]], float)
    tri = np.concatenate([strip, big, far])
    vinc, areas = vertex_incidence(tri), triangle_areas(tri)
    # triangle 0 = (0,0)-(1,0)-(1,1) shares vertices with 1 and 3 (its square's other half and the
    # next square's), and with 2 at (1,0); all are 0.5 m²
    assert dilate(np.array([0]), vinc, areas, 0.0).tolist() == [0]
    assert dilate(np.array([0]), vinc, areas, 1.0).tolist() == [0, 1]  # one 0.5 m² fits in 0.5 m²
    assert dilate(np.array([0]), vinc, areas, 2.0).tolist() == [0, 1, 2]
    assert dilate(np.array([0]), vinc, areas, 10.0).tolist() == [0, 1, 2, 3]
    assert dilate(np.array([0]), vinc, areas, 2.0, allowed=np.arange(len(tri)) != 1).tolist() == [0, 2, 3]
    last = np.array([6, 7])  # the last square; its ring: triangles 4, 5 (0.5 m² each) and the 50 m² big one
    grown = dilate(last, vinc, areas, 1.0).tolist()  # 1 m² budget: the two small ones, not the big one
    assert set(grown) == {4, 5, 6, 7}
    assert 8 in dilate(last, vinc, areas, 100.0).tolist() and 9 not in dilate(last, vinc, areas, 100.0).tolist()


def test_executors_give_identical_results(city_cells):
    tri, cells, _ = city_cells
    params = PvsParams(uniform_rays=512, initial_rays=1, adaptive_rays=2, adaptive_rounds=2, neighbor_rays=4,
                       coherence_passes=1, chunk_cells=3, seed=3)
    cells = cells[:8]
    one = compute_pvs(cells, tri, params, LocalExecutor(1))
    with LocalExecutor(2) as ex:
        two = compute_pvs(cells, tri, params, ex)
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        dask = compute_pvs(cells, tri, params, DaskExecutor(client=client))
    assert all(len(p) for p in one)
    for a, b, c in zip(one, two, dask, strict=True):
        assert a.tolist() == b.tolist() == c.tolist()


def test_sampling_the_units_in_range_alone_casts_the_same_rays(city_cells):
    """With a range a cell samples the view of the units in range (``Scene.view``): the same rays, the
    same PVS as sampling the whole scene with the far units switched off (first pass and coherence)."""
    from workers.pvs import _sample_cell, scene_for

    tri, cells, _ = city_cells
    params = PvsParams(uniform_rays=256, initial_rays=1, adaptive_rays=2, adaptive_rounds=3, range_m=15.0, seed=2)
    sc = scene_for(as_triangles(tri), None, params.sample_edge_m, params.adjacency_m)
    for i, c in enumerate(cells[:10]):
        lo, hi = np.asarray(c.min) - params.guard_m, np.asarray(c.max) + params.guard_m
        wide = _sample_cell(sc, lo, hi, params, np.random.default_rng([2, i]), None, None, narrow=False)
        view = _sample_cell(sc, lo, hi, params, np.random.default_rng([2, i]), None, None, narrow=True)
        assert wide[1] == view[1] and wide[0].tolist() == view[0].tolist() and len(view[0])
        cand = np.arange(0, len(sc.tri), 5)
        known = view[0][::2]
        wide = _sample_cell(sc, lo, hi, params, np.random.default_rng([3, i]), cand, known, narrow=False)
        view = _sample_cell(sc, lo, hi, params, np.random.default_rng([3, i]), cand, known, narrow=True)
        assert wide[1] == view[1] and wide[0].tolist() == view[0].tolist()


def _feature_counts(shared: np.ndarray, tri: np.ndarray, pvs: list, lo: np.ndarray, hi: np.ndarray) -> list:
    """A ``finish`` for the test below: per cell its box and how many PVS triangles each feature has."""
    return [(lo[i].tolist(), hi[i].tolist(), np.bincount(shared[p], minlength=shared.max() + 1).tolist())
            for i, p in enumerate(pvs)]


def test_the_first_pass_dilates_and_finishes_where_it_samples(city_cells):
    """Without coherence passes the tasks that sample also dilate and run ``finish``: the sets equal a
    run without dilation dilated afterwards, and ``finish`` sees each cell's final set and own box
    (chunked by 3 cells, with a coherence pass that finds nothing new the same holds via separate maps)."""
    tri, cells, _ = city_cells
    cells = cells[:8]
    t = as_triangles(tri)
    feature = np.arange(len(t)) % 7
    params = PvsParams(uniform_rays=512, initial_rays=1, adaptive_rays=2, adaptive_rounds=2, chunk_cells=3, seed=3,
                       range_m=20.0)
    with LocalExecutor(2) as ex:
        fused = compute_pvs_result(cells, tri, params, ex, finish=_feature_counts, finish_shared=feature)
        plain = compute_pvs_result(cells, tri, PvsParams(**{**params.__dict__, "dilate_budget": 0.0}), ex)
        passes = compute_pvs_result(cells, tri, PvsParams(**{**params.__dict__, "coherence_passes": 1, "neighbor_rays": 0}),
                                    ex, finish=_feature_counts, finish_shared=feature)
    vinc, areas = vertex_incidence(t), triangle_areas(t)
    assert fused.finish_s > 0 and fused.finished is not None and passes.finished is not None
    for i, c in enumerate(cells):
        lo, hi = np.asarray(c.min) - params.guard_m, np.asarray(c.max) + params.guard_m
        allowed = in_range(t.min(axis=1), t.max(axis=1), lo, hi, params.range_m)
        want = dilate(plain.pvs[i], vinc, areas, params.dilate_budget, allowed)
        assert fused.pvs[i].tolist() == want.tolist() == passes.pvs[i].tolist()
        assert fused.dilated[i].tolist() == np.setdiff1d(want, plain.pvs[i]).tolist()
        counts = np.bincount(feature[want], minlength=feature.max() + 1).tolist()
        assert fused.finished[i] == passes.finished[i] == (np.asarray(c.min).tolist(), np.asarray(c.max).tolist(), counts)
    assert fused.found_by_pass == plain.found_by_pass


def _scaled(shared: tuple[int, int], item: int) -> int:
    return shared[0] * item + shared[1]


class _PlainMapper:
    """An executor of the original protocol: ``map(fn, items)`` only."""

    def map(self, fn, items):
        return [fn(x) for x in items]


def test_every_executor_takes_a_shared_input_and_reports_progress():
    from distributed import Client, LocalCluster

    from workers.executor import map_items

    want = [3 * x + 1 for x in range(7)]
    with LocalExecutor(2) as two, LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                               dashboard_address=None) as cluster, Client(cluster) as client, \
            DaskExecutor(cluster.scheduler_address) as by_address:
        for ex in (LocalExecutor(1), two, _PlainMapper(), DaskExecutor(client=client), by_address):
            seen: list[float] = []
            got: list[tuple[int, int, int]] = []
            here = threading.get_ident()
            out = map_items(ex, _scaled, list(range(7)), shared=(3, 1), progress=seen.append,
                            each=lambda i, v, got=got: got.append((i, v, threading.get_ident())))
            assert out == want, ex
            assert seen == sorted(seen) and seen[-1] == 1.0, (ex, seen)
            # each result once, with its index, in the caller's thread
            assert sorted(got) == [(i, w, here) for i, w in enumerate(want)], (ex, got)
            if not isinstance(ex, _PlainMapper):
                assert len(seen) == 7, (ex, seen)
        assert two.map(abs, [-1, 2]) == [1, 2]  # the original protocol still holds
        # a client of its own fetches results from the workers, unless Dask's configuration says not to
        assert by_address.client.direct_to_workers is True
        with dask.config.set({"distributed.client.direct-to-workers": False}), \
                DaskExecutor(cluster.scheduler_address) as own:
            assert own.client.direct_to_workers is False
            assert map_items(own, _scaled, list(range(7)), shared=(3, 1)) == want


_LOADS: list[int] = []  # in a pool process: one entry per unpickling of a _Counted


def _counted(n: int) -> _Counted:
    _LOADS.append(n)
    return _Counted(n)


class _Counted:
    """A shared input that counts, in the process reading it, how often it was unpickled."""

    def __init__(self, n: int):
        self.n = n

    def __reduce__(self):
        return _counted, (self.n,)


def _loads_here(shared: _Counted, item: int) -> tuple[int, int, int]:
    import os

    return os.getpid(), len(_LOADS), shared.n * item


def test_a_local_pool_reads_a_shared_input_once_per_process(tmp_path, monkeypatch):
    """The shared input of a local map is pickled once, into a file each pool process reads once (not
    once per item); the file is gone when the map returns, and a second map reads its own input. A
    file a killed process left behind is removed by the next map."""
    import os
    import subprocess
    import sys
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    # a file left by a process killed mid-map goes with the next map; a live process's stays
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    orphan = tmp_path / f"navtiles-shared-{int(gone.stdout)}-dead-x.pkl"
    alive = tmp_path / f"navtiles-shared-{os.getppid()}-live-x.pkl"
    orphan.write_bytes(b"x")
    alive.write_bytes(b"x")
    with LocalExecutor(2) as ex:
        got = ex.map(_loads_here, list(range(40)), shared=_Counted(3))
        assert not orphan.exists() and alive.exists()
        alive.unlink()
        assert [v for _p, _n, v in got] == [3 * x for x in range(40)]
        assert all(n == 1 for _p, n, _v in got), got
        assert list(tmp_path.iterdir()) == []
        again = ex.map(_loads_here, list(range(40)), shared=_Counted(5), progress=lambda f: None)
        assert [v for _p, _n, v in again] == [5 * x for x in range(40)]
        assert all(n <= 2 for _p, n, _v in again) and list(tmp_path.iterdir()) == []


def _pid(_item: int) -> tuple[int, bool]:
    import os
    import sys

    return os.getpid(), "workers.tiled.planes" in sys.modules


def test_warm_up_starts_the_pool_with_its_imports_before_the_first_map():
    import os

    from workers.executor import warm_up

    with LocalExecutor(2) as ex:
        warm_up(ex, ["workers.tiled.planes"])
        pool = ex._pool
        assert pool is not None and len(pool._processes) == 2  # started, not waited for
        started = set(pool._processes)
        got = ex.map(_pid, list(range(6)))
        assert {p for p, _ in got} <= started and all(loaded for _, loaded in got)
        assert os.getpid() not in started
    warm_up(LocalExecutor(1), ["workers.tiled.planes"])  # in-process: nothing to start
    warm_up(_PlainMapper(), ["workers.tiled.planes"])


def _mmapped_by_4mb(_item: int = 0) -> int:
    """Bytes glibc maps with mmap (mallinfo2's hblkhd) for a 4 MiB allocation held during the call."""
    import ctypes

    class Info(ctypes.Structure):
        _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                    "fsmblks", "uordblks", "fordblks", "keepcost")]

    libc = ctypes.CDLL("libc.so.6")
    libc.mallinfo2.restype = Info
    before = libc.mallinfo2().hblkhd
    block = np.ones(4 << 20, np.uint8)
    after = libc.mallinfo2().hblkhd
    del block
    return int(after - before)


def test_dask_tasks_get_the_heap_back_that_a_nannys_trim_threshold_takes():
    """A Dask nanny starts its worker with MALLOC_TRIM_THRESHOLD_ set, which turns glibc's dynamic mmap
    threshold off: a 4 MiB array is then mmapped (and page-faulted in) on every allocation. The first
    navtiles task in the worker restores heap allocation up to 32 MiB."""
    import subprocess
    import sys

    from distributed import Client, LocalCluster

    def tuned(**env: str) -> str:
        code = "from workers.executor import tune_allocator; print(tune_allocator(), tune_allocator())"
        return subprocess.run([sys.executable, "-c", code], env={"PATH": "/usr/bin:/bin", **env}, check=True,
                              capture_output=True, text=True, cwd=Path(__file__).resolve().parent.parent).stdout.strip()

    assert tuned() == "False False"  # glibc's own dynamic thresholds: nothing to do
    assert tuned(MALLOC_TRIM_THRESHOLD_="65536") == "True True"
    assert tuned(MALLOC_TRIM_THRESHOLD_="65536", MALLOC_MMAP_THRESHOLD_="1048576") == "False False"  # chosen: kept
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        env = client.run(lambda: __import__("os").environ.get("MALLOC_TRIM_THRESHOLD_"))
        assert list(env.values()) == ["65536"], env  # what the nanny gave the worker
        assert client.submit(_mmapped_by_4mb, pure=False).result() >= 4 << 20  # untuned: mapped
        ex = DaskExecutor(client=client)
        assert ex.map(_mmapped_by_4mb, [0, 1]) == [0, 0]  # through navtiles' tasks: from the heap
        assert client.submit(_mmapped_by_4mb, pure=False).result() == 0  # and for the rest of the process


def test_default_executor_follows_the_dask_variable(monkeypatch):
    monkeypatch.delenv("NAVTILES_DASK_SCHEDULER", raising=False)
    assert isinstance(default_executor(), LocalExecutor)
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, processes=False, dashboard_address=None) as cluster:
        monkeypatch.setenv("NAVTILES_DASK_SCHEDULER", cluster.scheduler_address)
        with default_executor() as ex:
            assert isinstance(ex, DaskExecutor)
            assert ex.map(abs, [-1, -2, 3]) == [1, 2, 3]


def test_reference_sees_nothing_through_a_closed_box():
    tri = np.concatenate([_quad(*q) for q in (
        ((0, 0, 0), (4, 0, 0), (4, 4, 0), (0, 4, 0)), ((0, 0, 4), (4, 0, 4), (4, 4, 4), (0, 4, 4)),
        ((0, 0, 0), (4, 0, 0), (4, 0, 4), (0, 0, 4)), ((0, 4, 0), (4, 4, 0), (4, 4, 4), (0, 4, 4)),
        ((0, 0, 0), (0, 4, 0), (0, 4, 4), (0, 0, 4)), ((4, 0, 0), (4, 4, 0), (4, 4, 4), (4, 0, 4)))])
    outside = np.array([[[10, 0, 0], [10, 1, 0], [10, 0, 1]]], float)
    tri = np.concatenate([tri, outside])
    cells = [_cell(0, (1, 1, 1), (3, 3, 3))]
    pvs = compute_pvs(cells, tri, PvsParams(guard_m=0.1), LocalExecutor(1))[0].tolist()
    assert pvs == list(range(12))
    hits = reference_hits(np.array([1, 1, 1.0]), np.array([3, 3, 3.0]), tri, 20_000)
    assert hits[12] == 0 and hits[:12].sum() == 20_000


def test_invalid_parameters_are_refused():
    tri, _ = wall_scene()
    with pytest.raises(InputError) as e:
        compute_pvs([_cell(0, (0, 0, 0), (1, 1, 1))], tri, PvsParams(uniform_rays=-1), LocalExecutor(1))
    assert e.value.code == "invalid_pvs_params"
    with pytest.raises(InputError) as e:
        compute_pvs([_cell(0, (1, 1, 1), (0, 0, 0))], tri, PvsParams(), LocalExecutor(1))
    assert e.value.code == "invalid_cells"


def test_in_range_keeps_every_triangle_with_a_point_in_range():
    """Random boxes and triangles: a triangle with a point (of 200 sampled on it) within the range of
    the box is kept; one whose bounding box is farther than the range is not."""
    rng = np.random.default_rng(5)
    missed = flagged_far = 0
    for _ in range(20):
        lo = rng.uniform(-5, 5, 3)
        hi = lo + rng.uniform(0.5, 6, 3)
        tri = rng.uniform(-40, 40, (300, 1, 3)) + rng.uniform(-4, 4, (300, 3, 3))
        r = float(rng.uniform(5, 30))
        got = in_range(tri.min(axis=1), tri.max(axis=1), lo, hi, r)
        a, b = rng.random((2, 200, 1))
        flip = a + b > 1
        a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
        pts = tri[:, None, 0] + a[None] * (tri[:, None, 1] - tri[:, None, 0]) + b[None] * (tri[:, None, 2] - tri[:, None, 0])
        dist = np.linalg.norm(pts - np.clip(pts, lo, hi), axis=2).min(axis=1)
        gap = np.linalg.norm(np.maximum(np.maximum(tri.min(axis=1) - hi, lo - tri.max(axis=1)), 0), axis=1)
        missed += int((~got & (dist <= r)).sum())
        flagged_far += int((got & (gap > r)).sum())
        assert got.any() and not got.all()
    assert missed == 0 and flagged_far == 0


def test_visibility_range_keeps_exactly_the_triangles_in_range_of_an_unlimited_pvs(city_cells):
    """With uniform rays only (no targeted rays, adaptive rounds or dilation) every ray is the same with
    and without a range, so a PVS with a range is exactly the unlimited PVS within range; with the full
    sampling every PVS triangle is in range and the range only drops far triangles."""
    tri, cells, _ = city_cells
    t = as_triangles(tri)
    tlo, thi = t.min(axis=1), t.max(axis=1)
    rays_only = PvsParams(uniform_rays=2048, initial_rays=0, adaptive_rounds=0, dilate_budget=0.0, seed=4)
    full = PvsParams(seed=4)
    r = 12.0
    with LocalExecutor(2) as ex:
        far = compute_pvs(cells, tri, rays_only, ex)
        near = compute_pvs(cells, tri, PvsParams(**{**rays_only.__dict__, "range_m": r}), ex)
        far_full = compute_pvs_result(cells, tri, full, ex)
        near_full = compute_pvs_result(cells, tri, PvsParams(**{**full.__dict__, "range_m": r}), ex)
    dropped = held = wanted = 0
    for c, a, b, fa, nb in zip(cells, far, near, far_full.pvs, near_full.pvs, strict=True):
        keep = in_range(tlo, thi, np.asarray(c.min) - rays_only.guard_m, np.asarray(c.max) + rays_only.guard_m, r)
        assert np.array_equal(b, a[keep[a]])
        assert keep[nb].all()
        # what is in range is still found, within the sampling's noise (two seeds: 97.7 % at worst)
        assert len(np.intersect1d(nb, fa)) >= 0.95 * keep[fa].sum()
        held += len(np.intersect1d(nb, fa))
        wanted += int(keep[fa].sum())
        dropped += int((~keep[fa]).sum())
    assert held >= 0.98 * wanted
    assert dropped > 0  # the city's cells see farther than 12 m
    assert (near_full.rays <= far_full.rays).all()


def _segment_meets_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Slab test: does the segment a-b meet the box [lo, hi]?"""
    d = b - a
    t0, t1 = 0.0, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-12:
            if a[k] < lo[k] or a[k] > hi[k]:
                return False
            continue
        u, v = (lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]
        t0, t1 = max(t0, min(u, v)), min(t1, max(u, v))
        if t0 > t1:
            return False
    return True


def test_in_shadow_flags_every_point_some_segment_from_the_box_reaches_through_the_hole():
    """in_shadow against brute force: for random boxes, holes and points, every point that a segment from
    a sampled point of the box to it meets the hole on the way is flagged (the test is conservative), and
    almost every point no sampled segment reaches that way is not (it is tight enough to matter)."""
    from workers.pvs import in_shadow

    rng = np.random.default_rng(3)
    missed = flagged_free = free = 0
    for _ in range(20):
        lo = rng.uniform(-5, 0, 3)
        hi = lo + rng.uniform(0.5, 3, 3)
        hlo = rng.uniform(2, 8, (1, 3))
        hhi = hlo + rng.uniform(0.2, 3, (1, 3))
        pts = rng.uniform(-10, 20, (300, 3))
        got = in_shadow(lo, hi, hlo, hhi, pts, np.zeros(len(pts)))
        starts = lo + rng.random((200, 3)) * (hi - lo)
        for q, g in zip(pts, got, strict=True):
            reached = any(_segment_meets_box(s, q, hlo[0], hhi[0]) for s in starts)
            missed += reached and not g
            free += not reached
            flagged_free += (not reached) and g
    assert missed == 0 and 20 * 300 - free > 50  # measured: 117 points reached, none missed
    assert flagged_free < 0.02 * free, (flagged_free, free)  # measured: 9 of 5,883
    mask = np.zeros(300, bool)
    assert not in_shadow(np.zeros(3), np.ones(3), np.array([[2.0, 2, 2]]), np.array([[3.0, 3, 3]]),
                         rng.uniform(-10, 20, (300, 3)), np.zeros(300), mask).any()
