"""The tiled (out-of-core) build on the demo city: tiles of 40 m (15 tiles, most buildings cut by a
border) against the single-tile, in-memory build; the chunked LAS reader against the in-memory one;
1 against 2 worker processes."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
from shapely import Polygon

from workers import outline as ol
from workers.democity import CityParams, write_demo_city
from workers.evaluate import match_planes
from workers.ingest import load_cloud as read_in_memory
from workers.ingest import load_las_chunked
from workers.pipeline import BuildParams, build_map, load_planes, save_cloud
from workers.tiled import TileParams, make_grid
from workers.tiled.ingest import ingest_las

pytestmark = pytest.mark.slow

CITY = CityParams(seed=7, points=300_000, sigma_m=0.03, outlier_fraction=0.02)
TILES = TileParams(tile_m=40.0)
# how close a tiled plane must be to its single-tile counterpart
MAX_ANGLE_DEG = 2.0
MAX_OFFSET_M = 0.05
MIN_IOU = 0.7
MAX_INLIER_CHANGE = 0.25


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiled")
    las = root / "city.las"
    write_demo_city(las, CITY)
    truth = json.loads((root / "city.truth.json").read_text())
    return root, las, truth


@pytest.fixture(scope="module")
def builds(city):
    root, las, _ = city
    local = read_in_memory(las)
    out = {}
    for name, tiled, processes in (("memory", False, 2), ("tiled1", True, 1), ("tiled2", True, 2)):
        d = root / name
        if tiled:
            ingest_las(las, d)
        else:
            save_cloud(local, d)
        out[name] = (d, build_map(d, params=BuildParams(sigma_m=0.03, tiled=tiled, processes=processes,
                                                         tile_params=TILES)))
    return out


def _poly(p, origin, u, v) -> Polygon:
    return Polygon(ol.to_plane(np.asarray(p.boundary), origin, u, v),
                   [ol.to_plane(np.asarray(h), origin, u, v) for h in p.holes]).buffer(0)


def _close(a, b) -> tuple[bool, float]:
    """Whether planes ``a`` and ``b`` agree: normals within MAX_ANGLE_DEG, b's centroid of outline within
    MAX_OFFSET_M of a's plane and outlines overlapping with IoU ≥ MIN_IOU (in a's frame); and the IoU."""
    na, nb = np.asarray(a.normal), np.asarray(b.normal)
    if math.degrees(math.acos(min(1.0, abs(float(na @ nb))))) > MAX_ANGLE_DEG:
        return False, 0.0
    centre = np.asarray(b.boundary).mean(axis=0)
    if abs(float(na @ centre) + a.offset) > MAX_OFFSET_M:
        return False, 0.0
    u, v = ol.plane_basis(na)
    origin = -a.offset * na
    pa, pb = _poly(a, origin, u, v), _poly(b, origin, u, v)
    union = pa.union(pb).area
    iou = pa.intersection(pb).area / union if union > 0 else 0.0
    return iou >= MIN_IOU, iou


def test_chunked_reader_equals_the_in_memory_reader(city, tmp_path):
    _, las, _ = city
    a = read_in_memory(las)
    b = load_las_chunked(las, tmp_path / "c", chunk_points=7_777)  # many chunks, one cut mid-way
    assert a.xyz.dtype == b.xyz.dtype == np.float32 and a.xyz.shape == b.xyz.shape
    assert a.xyz.tobytes() == np.asarray(b.xyz).tobytes()
    assert a.rgb.tobytes() == np.asarray(b.rgb).tobytes()
    assert (a.origin, a.bounds_min, a.bounds_max, a.units, a.unit_scale, a.source_format) == \
        (b.origin, b.bounds_min, b.bounds_max, b.units, b.unit_scale, b.source_format)
    assert np.load(tmp_path / "c" / "xyz.npy").tobytes() == a.xyz.tobytes()


def test_the_chunked_ingest_writes_the_cloud_save_cloud_writes(city, builds):
    (mem, _), (tiled, _) = builds["memory"], builds["tiled1"]
    for name in ("xyz.npy", "rgb.npy", "meta.json"):
        assert (mem / "cloud" / name).read_bytes() == (tiled / "cloud" / name).read_bytes(), name


def test_many_buildings_cross_a_border(city, builds):
    _, _, truth = city
    d, _ = builds["tiled1"]
    meta = json.loads((d / "cloud" / "meta.json").read_text())
    grid = make_grid(meta["bounds_min"], meta["bounds_max"], meta["points"], TILES)
    assert grid.tiles >= 12
    crossing = _crossing_walls(truth, meta, grid)
    assert len(crossing) >= 15


@pytest.mark.parametrize(("size", "points", "tiles"), [
    ((300.0, 200.0), 2_000_000, (2, 2)),     # min_tiles: a map of one tile's points spreads over 4
    ((190.0, 126.0), 1_000_000, (2, 2)),
    ((600.0, 400.0), 10_000_000, (3, 2)),    # ceil(10 M / 2 M) = 5 tiles at least
    ((2000.0, 100.0), 8_000_000, (9, 1)),    # a strip: one row of cores of the mean area
    ((50.0, 40.0), 500_000, (1, 1)),         # cores of 30 m at least
    ((1000.0, 1000.0), 400_000_000, (15, 14)),
])
def test_the_grid_cuts_equal_cores_as_square_as_the_bounds_allow(size, points, tiles):
    params = TileParams()
    grid = make_grid((10.0, -5.0, 0.0), (10.0 + size[0], -5.0 + size[1], 30.0), points, params)
    assert (grid.nx, grid.ny) == tiles
    want = max(-(-points // params.tile_points), params.min_tiles)
    fits = (size[0] // params.min_edge_m) * (size[1] // params.min_edge_m)
    assert grid.tiles >= min(want, max(fits, 1))
    assert grid.edge_x == pytest.approx(size[0] / grid.nx) and grid.edge_y == pytest.approx(size[1] / grid.ny)
    assert min(grid.edge_x, grid.edge_y) >= params.min_edge_m or grid.tiles == 1
    # every point of the bounds is in exactly one core: the last row and column reach the far edges
    rng = np.random.default_rng(4)
    x = 10.0 + rng.random(10_000) * size[0]
    y = -5.0 + rng.random(10_000) * size[1]
    ix, iy = grid.cell(x, y)
    for k in range(grid.tiles):
        x_lo, y_lo, x_hi, y_hi = grid.core(k)
        inside = (x >= x_lo) & (x < x_hi) & (y >= y_lo) & (y < y_hi)
        assert np.array_equal(inside, (iy * grid.nx + ix) == k), k
    # equal cores: a uniform lattice of points splits evenly (within one lattice row or column)
    gx, gy = np.meshgrid(10.0 + (np.arange(600) + 0.5) / 600 * size[0], -5.0 + (np.arange(600) + 0.5) / 600 * size[1])
    counts = np.bincount(np.ravel(grid.cell(gx.ravel(), gy.ravel())[1] * grid.nx + grid.cell(gx.ravel(), gy.ravel())[0]),
                         minlength=grid.tiles)
    assert counts.max() <= 1.1 * counts.mean() and counts.min() >= 0.9 * counts.mean()


def _crossing_walls(truth, meta, grid) -> list[dict]:
    """The truth's walls (≥ 4 m²) whose outline crosses a tile border, in the map-local frame."""
    xs = [grid.x0 + i * grid.edge_x for i in range(1, grid.nx)]
    ys = [grid.y0 + j * grid.edge_y for j in range(1, grid.ny)]
    out = []
    for tp in truth["planes"]:
        if tp["kind"] != "wall" or tp["area"] < 4.0:
            continue
        ring = np.asarray(tp["polygon"]) - np.asarray(meta["origin"])
        lo, hi = ring[:, :2].min(axis=0), ring[:, :2].max(axis=0)
        if any(lo[0] + 0.5 < x < hi[0] - 0.5 for x in xs) or any(lo[1] + 0.5 < y < hi[1] - 0.5 for y in ys):
            out.append(tp)
    return out


def test_every_plane_matches_the_single_tile_build(builds):
    """Predicate: a one-to-one matching pairs every single-tile plane of 4 m² or more with a tiled
    plane whose normal is within 2°, whose outline's centre lies within 5 cm of its plane, whose outline
    overlaps it with IoU ≥ 0.7 and whose inliers differ by at most 25 %; and every tiled plane of 10 m²
    or more is so paired (of the smaller ones at most 1 % of the planes are not: clutter whose
    small-object verdict the tile's context changed)."""
    mem = _planes(builds["memory"][0])
    tiled = _planes(builds["tiled1"][0])
    pairs = []
    for i, a in enumerate(mem):
        for j, b in enumerate(tiled):
            ok, iou = _close(a, b)
            if ok and abs(a.inliers - b.inliers) <= MAX_INLIER_CHANGE * max(a.inliers, b.inliers):
                pairs.append((iou, i, j))
    pairs.sort(reverse=True)
    used_a, used_b = set(), set()
    for _iou, i, j in pairs:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
    big_a = {i for i, p in enumerate(mem) if p.area >= 4.0}
    big_b = {j for j, p in enumerate(tiled) if p.area >= 10.0}
    assert big_a - used_a == set(), [(mem[i].id, mem[i].area, mem[i].inliers) for i in big_a - used_a]
    assert big_b - used_b == set(), [(tiled[j].id, tiled[j].area, tiled[j].inliers) for j in big_b - used_b]
    small_b = {j for j, p in enumerate(tiled) if 4.0 <= p.area < 10.0}
    assert len(small_b - used_b) <= 0.01 * len(tiled)
    assert len(used_a) >= 0.97 * len(mem)


def test_same_recall_and_precision_against_the_truth(city, builds):
    _, _, truth = city
    scores = {}
    for name in ("memory", "tiled1"):
        d, _ = builds[name]
        meta = json.loads((d / "cloud" / "meta.json").read_text())
        # map-local = absolute - the map's origin
        scores[name] = match_planes(_planes(d), truth, meta["origin"])
    mem, tiled = scores["memory"], scores["tiled1"]
    assert mem["recall"] >= 0.95 and mem["precision"] >= 0.95
    assert abs(tiled["recall"] - mem["recall"]) <= 0.01, (mem["missed"], tiled["missed"])
    assert abs(tiled["precision"] - mem["precision"]) <= 0.01, (mem["false"], tiled["false"])


class _Plane:
    """A stored plane (schemas/planes.py) with array fields."""

    def __init__(self, p):
        self.id = p.id
        self.normal = np.asarray(p.normal)
        self.offset = float(p.offset)
        self.area = p.area
        self.inliers = p.inliers
        self.boundary = np.asarray(p.boundary)
        self.holes = [np.asarray(h) for h in p.holes]


def _planes(d: Path) -> list[_Plane]:
    return [_Plane(p) for p in load_planes(d).planes]


def test_every_wall_crossing_a_border_is_one_feature(city, builds):
    """Each true wall (≥ 4 m²) cut by a tile border is matched by a tiled plane, and no second tiled
    plane lies on it (normal within 5°, outline centre within 15 cm of its plane, overlapping it)."""
    _, _, truth = city
    d, _ = builds["tiled1"]
    meta = json.loads((d / "cloud" / "meta.json").read_text())
    grid = make_grid(meta["bounds_min"], meta["bounds_max"], meta["points"], TILES)
    origin = np.asarray(meta["origin"])
    planes = _planes(d)
    walls = _crossing_walls(truth, meta, grid)
    m = match_planes(planes, {"planes": walls}, origin)
    assert m["recall"] == 1.0, m["missed"]
    for tp in walls:
        ring = np.asarray(tp["polygon"]) - origin
        n = np.asarray(tp["normal"], dtype=float)
        centre = ring.mean(axis=0)
        u, v = ol.plane_basis(n)
        t_poly = Polygon(ol.to_plane(ring, centre, u, v))
        on_it = []
        for p in planes:
            if abs(float(p.normal @ n)) < math.cos(math.radians(5.0)):
                continue
            if abs(float(n @ (p.boundary.mean(axis=0) - centre))) > 0.15:
                continue
            if Polygon(ol.to_plane(p.boundary, centre, u, v)).buffer(0).intersection(t_poly).area > 0.5:
                on_it.append(p.id)
        assert len(on_it) == 1, (tp["id"], on_it)


def test_one_and_two_processes_give_the_same_bytes(builds):
    a, b = builds["tiled1"][0], builds["tiled2"][0]
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert files_a == files_b
    assert any(str(f).startswith("tiles/points/content/b") for f in files_a)
    for f in files_a:
        assert hashlib.sha256((a / f).read_bytes()).digest() == hashlib.sha256((b / f).read_bytes()).digest(), f


def test_the_point_tileset_holds_every_point_once(builds):
    d, result = builds["tiled1"]
    doc = json.loads((d / "tiles" / "points" / "tileset.json").read_text())
    assert doc["root"]["refine"] == "ADD" and "content" not in doc["root"]
    uris = []

    def walk(tile, parent_box):
        box = np.asarray(tile["boundingVolume"]["box"])
        if parent_box is not None:  # every child box inside its parent's
            lo, hi = box[:3] - box[[3, 7, 11]], box[:3] + box[[3, 7, 11]]
            plo, phi = parent_box[:3] - parent_box[[3, 7, 11]], parent_box[:3] + parent_box[[3, 7, 11]]
            assert (lo >= plo - 1e-9).all() and (hi <= phi + 1e-9).all()
        if "content" in tile:
            uris.append(tile["content"]["uri"])
        for c in tile.get("children", []):
            walk(c, box)

    walk(doc["root"], None)
    assert len(uris) == len(set(uris)) and all((d / "tiles" / "points" / u).is_file() for u in uris)
    n = json.loads((d / "cloud" / "meta.json").read_text())["points"]
    assert result.points == n
    assert len(doc["root"]["children"]) == make_grid(*_bounds(d), n, TILES).tiles


def _bounds(d: Path):
    meta = json.loads((d / "cloud" / "meta.json").read_text())
    return meta["bounds_min"], meta["bounds_max"]


def test_labels_agree_with_the_planes(builds):
    d, result = builds["tiled1"]
    labels = np.load(d / "planes" / "labels.npy")
    planes = load_planes(d).planes
    counts = np.bincount(labels[labels >= 0], minlength=len(planes))
    assert [p.inliers for p in planes] == counts.tolist()
    assert result.points_on_planes == int((labels >= 0).sum())
    assert [p.id for p in planes] == list(range(len(planes)))
    assert all(a.inliers >= b.inliers for a, b in zip(planes, planes[1:], strict=False))


def test_the_tiled_tileset_is_valid_3d_tiles(builds):
    from tests.conftest import shared_path
    from tiles.validate import validate_glb, validate_tileset

    d, _ = builds["tiled1"]
    assert validate_tileset(d / "tiles" / "tileset.json", shared_path("spec/3d-tiles-1.1-schema")) == []
    glbs = sorted((d / "tiles" / "points" / "content").rglob("*.glb"))[:40]
    results = validate_glb(glbs)
    assert len(results) == len(glbs) and all(v["errors"] == 0 for v in results.values()), results
