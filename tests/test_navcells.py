"""Navigation cells: invariants on synthetic scenes and on the demo city."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

from schemas.errors import InputError
from workers.navcells import CellParams, box_neighbors, decompose, decompose_grid, locate


def _quad(a, b, c, d) -> np.ndarray:
    return np.array([[a, b, c], [a, c, d]], dtype=np.float64)


def _box(lo, hi) -> np.ndarray:
    """12 triangles of the closed surface of box [lo, hi]."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], dtype=np.float64)
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    return np.concatenate([_quad(*v[list(q)]) for q in quads])


BUILDINGS = [((8.0, 8.0, 0.0), (18.0, 20.0, 12.0)), ((24.0, 6.0, 0.0), (32.0, 14.0, 7.0))]
GROUND = _quad((0, 0, 0), (40, 0, 0), (40, 30, 0), (0, 30, 0))


def scene() -> np.ndarray:
    return np.concatenate([GROUND] + [_box(lo, hi) for lo, hi in BUILDINGS])


PARAMS = CellParams(voxel_m=0.5, clearance_m=0.5, ceiling_m=25.0, ground_window_m=30.0)


@pytest.fixture(scope="module")
def deco():
    return decompose_grid(scene(), None, PARAMS)


def _boxes(cells):
    return np.array([c.min for c in cells]), np.array([c.max for c in cells])


def test_cells_never_overlap(deco):
    lo, hi = _boxes(deco.cells)
    n = len(lo)
    ov = np.ones((n, n), dtype=bool)
    for a in range(3):
        ov &= np.maximum(lo[:, None, a], lo[None, :, a]) < np.minimum(hi[:, None, a], hi[None, :, a]) - 1e-9
    np.fill_diagonal(ov, False)
    assert not ov.any(), np.argwhere(ov)[:5]
    assert ((hi - lo) > 0).all()


def test_cells_keep_the_clearance_from_every_triangle(deco):
    """Dense samples of every triangle stay outside every cell grown by the clearance (minus 1 mm)."""
    tri = scene()
    rng = np.random.default_rng(0)
    u = rng.random((len(tri), 4000, 2))
    flip = u.sum(axis=2) > 1
    u[flip] = 1 - u[flip]
    pts = (tri[:, None, 0] + u[..., :1] * (tri[:, None, 1] - tri[:, None, 0])
           + u[..., 1:] * (tri[:, None, 2] - tri[:, None, 0])).reshape(-1, 3)
    pts = np.concatenate([pts, tri.reshape(-1, 3)])
    lo, hi = _boxes(deco.cells)
    m = PARAMS.clearance_m - 1e-3
    for i in range(0, len(lo), 256):
        inside = ((pts[:, None] > lo[None, i:i + 256] - m) & (pts[:, None] < hi[None, i:i + 256] + m)).all(axis=2)
        assert not inside.any(), f"a triangle point is within the clearance of cell {i + np.argwhere(inside)[0, 1]}"


def _in_building(p: np.ndarray, margin: float) -> np.ndarray:
    out = np.zeros(len(p), dtype=bool)
    for lo, hi in BUILDINGS:
        out |= ((p > np.array(lo) - margin) & (p < np.array(hi) + margin)).all(axis=1)
    return out


def test_cells_cover_the_free_band(deco):
    """Random points of the free band (above the ground, below the ceiling, away from the geometry by
    the clearance plus a voxel) lie in a cell: coverage of at least 99 % of the band's free volume."""
    rng = np.random.default_rng(1)
    m = PARAMS.clearance_m + PARAMS.voxel_m
    p = rng.uniform([m, m, m], [40 - m, 30 - m, PARAMS.ceiling_m - PARAMS.voxel_m], size=(20_000, 3))
    p = p[~_in_building(p, m)]
    lo, hi = _boxes(deco.cells)
    covered = np.zeros(len(p), dtype=bool)
    for i in range(0, len(lo), 256):
        covered |= ((p[:, None] >= lo[None, i:i + 256]) & (p[:, None] <= hi[None, i:i + 256])).all(axis=2).any(axis=1)
    assert covered.mean() >= 0.99, covered.mean()
    # nothing inside a (closed) building is a cell
    inner = rng.uniform(np.array(BUILDINGS[0][0]) + m, np.array(BUILDINGS[0][1]) - m, size=(2000, 3))
    assert all(locate(deco.cells, q) is None for q in inner[:200])


def test_kinds_follow_the_bands(deco):
    kinds = {c.kind for c in deco.cells}
    assert kinds == {"ground", "aerial"}
    for c in deco.cells:
        if c.kind == "ground":
            assert c.min[2] >= PARAMS.clearance_m - 1e-9
            assert c.max[2] <= PARAMS.ground_height_m + PARAMS.voxel_m + 1e-9
        assert c.max[2] <= PARAMS.ceiling_m + PARAMS.voxel_m + 1e-9
    # the street between the buildings at 1.5 m is a ground cell, the air over the tall roof aerial
    street = locate(deco.cells, np.array([21.0, 15.0, 1.5]))
    assert street is not None and deco.cells[street].kind == "ground"
    roof = locate(deco.cells, np.array([13.0, 14.0, 15.0]))
    assert roof is not None and deco.cells[roof].kind == "aerial"


def test_neighbour_graph_is_symmetric_and_exactly_the_shared_faces(deco):
    lo, hi = _boxes(deco.cells)
    n = len(lo)
    shared = np.zeros((n, n), dtype=bool)
    for a in range(3):
        o = [x for x in range(3) if x != a]
        touch = np.isclose(hi[:, None, a], lo[None, :, a]) | np.isclose(lo[:, None, a], hi[None, :, a])
        area = np.ones((n, n), dtype=bool)
        for ax in o:
            area &= np.minimum(hi[:, None, ax], hi[None, :, ax]) - np.maximum(lo[:, None, ax], lo[None, :, ax]) > 1e-9
        shared |= touch & area
    np.fill_diagonal(shared, False)
    graph = np.zeros((n, n), dtype=bool)
    for c in deco.cells:
        assert c.neighbors == sorted(set(c.neighbors)) and c.id not in c.neighbors
        graph[c.id, c.neighbors] = True
    assert (graph == graph.T).all()
    assert (graph == shared).all(), (np.argwhere(graph != shared)[:5])


def test_box_neighbors_matches_brute_force():
    rng = np.random.default_rng(2)
    # a random partition of a 12x10x6 grid into boxes by recursive cuts
    boxes = [(np.array([0, 0, 0]), np.array([12, 10, 6]))]
    for _ in range(40):
        i = int(rng.integers(len(boxes)))
        lo, hi = boxes[i]
        a = int(rng.integers(3))
        if hi[a] - lo[a] < 2:
            continue
        cut = int(rng.integers(lo[a] + 1, hi[a]))
        h1, l2 = hi.copy(), lo.copy()
        h1[a] = cut
        l2[a] = cut
        boxes[i] = (lo, h1)
        boxes.append((l2, hi))
    lo = np.array([b[0] for b in boxes])
    hi = np.array([b[1] for b in boxes])
    got = box_neighbors(lo, hi)
    for i in range(len(lo)):
        want = []
        for j in range(len(lo)):
            if i == j:
                continue
            for a in range(3):
                o = [x for x in range(3) if x != a]
                if (hi[i, a] == lo[j, a] or lo[i, a] == hi[j, a]) and all(
                        min(hi[i, x], hi[j, x]) > max(lo[i, x], lo[j, x]) for x in o):
                    want.append(j)
                    break
        assert got[i] == want


def test_locate_finds_the_cell_of_points_inside_it(deco):
    rng = np.random.default_rng(3)
    for c in rng.choice(deco.cells, 60, replace=False):
        p = c.min + rng.random(3) * (c.max - c.min)
        assert locate(deco.cells, p) == c.id
    assert locate(deco.cells, np.array([13.0, 14.0, 6.0])) is None  # inside a building
    assert locate(deco.cells, np.array([np.nan, 0, 0])) is None


def test_decomposition_is_deterministic():
    a = decompose(scene(), None, PARAMS)
    b = decompose(scene()[::-1].copy(), None, PARAMS)
    assert [(c.kind, c.min.tolist(), c.max.tolist(), c.neighbors) for c in a] == \
           [(c.kind, c.min.tolist(), c.max.tolist(), c.neighbors) for c in b]


def test_points_block_the_air_like_triangles():
    """A dense point column (a tree trunk) keeps cells at the clearance, isolated points do not."""
    rng = np.random.default_rng(4)
    trunk = np.column_stack([rng.normal(20, 0.1, 3000), rng.normal(15, 0.1, 3000), rng.uniform(0, 8, 3000)])
    stray = np.array([[5.0, 25.0, 10.0]])
    cells = decompose(GROUND, np.concatenate([trunk, stray]), PARAMS)
    lo, hi = _boxes(cells)
    m = PARAMS.clearance_m - 1e-3
    inside = ((trunk[:, None] > lo[None] - m) & (trunk[:, None] < hi[None] + m)).all(axis=2)
    assert not inside.any()
    assert locate(cells, stray[0]) is not None


@pytest.mark.parametrize("bad", [dict(voxel_m=0.0), dict(clearance_m=-1.0), dict(ceiling_m=1.0),
                                 dict(max_ground_cell_m=(0.1, 6.0, 3.0))])
def test_invalid_parameters_are_refused(bad):
    with pytest.raises(InputError) as e:
        decompose(scene(), None, CellParams(**bad))
    assert e.value.code == "invalid_cell_params"


def test_no_geometry_is_refused():
    with pytest.raises(InputError) as e:
        decompose(None, None)
    assert e.value.code == "no_geometry"


def test_demo_city_cells(small_city_nav_input):
    tri, xyz = small_city_nav_input
    cells = decompose(tri, xyz, CellParams(voxel_m=1.0, clearance_m=1.0))
    kinds = {k: sum(c.kind == k for c in cells) for k in ("ground", "aerial")}
    assert kinds["ground"] >= 20 and kinds["aerial"] >= 50, kinds
    graph = {c.id: set(c.neighbors) for c in cells}
    assert all(i in graph[j] for i in graph for j in graph[i])
    # one connected navigable space: every cell reaches cell 0 through neighbours
    seen, todo = {0}, [0]
    while todo:
        for j in graph[todo.pop()]:
            if j not in seen:
                seen.add(j)
                todo.append(j)
    assert len(seen) == len(cells)


@pytest.mark.parametrize("density,dz", [(8.0, 0.0), (12.0, 0.25), pytest.param(12.0, 0.5, marks=pytest.mark.slow),
                                        pytest.param(60.0, 0.75, marks=pytest.mark.slow)])
def test_the_ground_band_holds_the_street(density, dz):
    """On generated villages (3 cm noise, default parameters, the cloud shifted by dz against the
    lattice), at least 95 % of free street points between clearance + 0.25 m and ground_height_m
    above the true ground lie in ``ground`` cells. Free: at least clearance + 2 voxels (horizontally)
    from every non-ground surface, the voxel quantisation on both sides of a wall."""
    from tests.data_gen import free_street_points, village

    p = CellParams()
    xyz, city = village(density)
    cells = decompose(None, xyz + [0.0, 0.0, dz], p)
    q, h = free_street_points(city, 4000, low_m=p.clearance_m + 0.25, high_m=p.ground_height_m,
                              away_m=p.clearance_m + 2 * p.voxel_m)
    assert len(q) > 1000
    lo, hi = _boxes(cells)
    ground = np.array([c.kind == "ground" for c in cells])
    q = q + [0.0, 0.0, dz]
    inside = np.zeros(len(q), dtype=bool)
    for i in range(0, len(lo), 512):
        m = ((q[:, None] >= lo[None, i:i + 512]) & (q[:, None] < hi[None, i:i + 512])).all(axis=2)
        inside |= (m & ground[None, i:i + 512]).any(axis=1)
    assert inside.mean() >= 0.95, (inside.mean(), [float(inside[(h >= a) & (h < a + 0.5)].mean())
                                                   for a in (1.25, 1.75, 2.25, 2.75)])
    # the ground cells still keep the clearance from every counted point (voxels of >= 3 points)
    lo_g, hi_g = lo[ground], hi[ground]
    vox = np.floor((xyz + [0, 0, dz]) / p.voxel_m).astype(np.int64)
    _, inv, cnt = np.unique(vox, axis=0, return_inverse=True, return_counts=True)
    dense = (xyz + [0, 0, dz])[cnt[inv.ravel()] >= p.min_points_per_voxel]
    near = dense[dense[:, 2] < dense[:, 2].min() + 6.0]
    near = near[np.random.default_rng(5).choice(len(near), min(len(near), 20_000), replace=False)]
    m = p.clearance_m - 1e-3
    for i in range(0, len(lo_g), 64):
        bad = ((near[:, None] > lo_g[None, i:i + 64] - m) & (near[:, None] < hi_g[None, i:i + 64] + m)).all(axis=2)
        assert not bad.any(), "a sampled counted point is within the clearance of a ground cell"


def test_a_lattice_with_no_free_voxel_gives_no_boxes_and_an_indoor_scan_builds_aerial_cells(tmp_path):
    """The office scan has no ground band under its ceiling (its free space is all aerial): the ground
    lattice is empty, gives no boxes, and the navigation build still succeeds with aerial cells only."""
    from tests.conftest import shared_path
    from workers.ingest import load_cloud
    from workers.navcells import greedy_boxes
    from workers.pipeline import BuildParams, build_map, build_nav_stage, save_cloud

    lo, hi, lab = greedy_boxes(np.zeros((4, 5, 6), np.int8), {1: (2, 2, 2)})
    assert lo.shape == hi.shape == (0, 3) and lab.shape == (0,)
    save_cloud(load_cloud(shared_path("data/realworld/office1.pcd")), tmp_path)
    build_map(tmp_path, params=BuildParams())
    report = build_nav_stage(tmp_path, params=BuildParams())
    assert report["cells"] > 0 and report["kinds"] == {"ground": 0, "aerial": report["cells"]}


def _same_cells(a, b) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.kind, x.neighbors) == (y.kind, y.neighbors)
        assert np.array_equal(x.min, y.min) and np.array_equal(x.max, y.max)


def test_a_decomposition_from_earlier_marks_is_the_full_one(small_city_nav_input):
    """A local change (a building added, points moved away, triangles dropped) decomposed from the
    earlier map's marks and the XY boxes of what changed gives the cells and marks of decomposing the
    changed map from scratch; marks of another lattice (the map grown beyond its bounds) are not used."""
    from workers.navcells import Marks

    tri, xyz = small_city_nav_input
    params = CellParams(voxel_m=1.0, clearance_m=1.0)
    base = decompose_grid(tri, xyz, params)
    assert base.marks is not None and base.marks.surf.any() and base.marks.surf_f.any()
    rng = np.random.default_rng(5)
    new_box = _box((40.0, 30.0, 0.0), (47.0, 38.0, 9.0))
    cut = (tri[:, :, 0].min(axis=1) > 60) & (tri[:, :, 0].max(axis=1) < 70) & (tri[:, :, 1].max(axis=1) < 40)
    assert cut.sum() > 10
    gone = (xyz[:, 0] > 10) & (xyz[:, 0] < 20) & (xyz[:, 1] > 50) & (xyz[:, 1] < 62)
    assert gone.sum() > 100
    moved = xyz[gone] + np.array([2.5, 0, 0])  # within the map's bounds: the same lattice
    extra = rng.uniform([12, 52, 0], [18, 60, 6], size=(400, 3))
    tri2 = np.concatenate([tri[~cut], new_box])
    xyz2 = np.concatenate([xyz[~gone], moved, extra])
    boxes = np.array([[40.0, 30.0, 47.0, 38.0],
                      [*tri[cut][:, :, :2].reshape(-1, 2).min(axis=0), *tri[cut][:, :, :2].reshape(-1, 2).max(axis=0)],
                      [10.0, 50.0, 22.5, 62.0]])
    full = decompose_grid(tri2, xyz2, params)
    assert full.marks.key == base.marks.key  # the same lattice: the marks are reused below
    # through a file, as an update reads the base's marks
    path = Path(tempfile.mkdtemp()) / "marks.npz"
    base.marks.save(path)
    again = decompose_grid(tri2, xyz2, params, reuse=(Marks.load(path), boxes))
    _same_cells(again.cells, full.cells)
    assert np.array_equal(again.marks.surf, full.marks.surf) and np.array_equal(again.marks.surf_f, full.marks.surf_f)
    assert not np.array_equal(full.marks.surf, base.marks.surf)
    # boxes that miss the change give other marks: the reuse is real
    wrong = decompose_grid(tri2, xyz2, params, reuse=(base.marks, boxes[:1]))
    assert not np.array_equal(wrong.marks.surf, full.marks.surf)
    # a map grown beyond its bounds has another lattice: every column is marked again
    tall = np.concatenate([tri2, _box((5.0, 5.0, 0.0), (8.0, 8.0, 80.0))])
    _same_cells(decompose_grid(tall, xyz2, params, reuse=(base.marks, boxes[:1])).cells,
                decompose_grid(tall, xyz2, params).cells)
