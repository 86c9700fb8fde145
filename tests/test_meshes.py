"""Planar meshes at three LODs (workers/meshes/): planarity, orientation, simplification bounds,
face budgets, Hausdorff measurement, residual pieces and the storage report."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import ndimage
from scipy.spatial import cKDTree
from shapely import Polygon

from schemas.errors import InputError
from tiles.meshes import mesh_glb
from workers import outline as ol
from workers.democity import CityParams, generate_city
from workers.meshes import (
    LODS,
    MeshParams,
    OutlinePlane,
    face_count,
    outline_polygon,
    plane_frame,
    plane_meshes,
    residual_mesh,
    residual_meshes,
    storage_report,
    truth_planes,
)

EPS = 1e-9


# ----------------------------------------------------------------------------------------------
# inputs


def basis(normal: np.ndarray, flip: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Any orthonormal (u, v) of the plane (independent of the code under test); ``flip`` makes
    u × v = -normal, so rings given counter-clockwise in (u, v) are clockwise seen from the normal."""
    n = normal / np.linalg.norm(normal)
    a = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.8 else np.array([1.0, 0.0, 0.0])
    u = np.cross(a, n)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return (v, u) if flip else (u, v)


def raster_rings(poly: Polygon, cell: float, rng: np.random.Generator, flip: float) -> tuple[np.ndarray, list]:
    """Outer ring and holes (2D) of ``poly`` as a raster boundary tracer sees a noisy support: cells
    whose centre is inside, boundary cells flipped at random, traced along cell edges (staircase)."""
    x0, y0, x1, y1 = poly.bounds
    pad = 3
    nx, ny = int((x1 - x0) / cell) + 2 * pad + 1, int((y1 - y0) / cell) + 2 * pad + 1
    gx = x0 - pad * cell + (np.arange(nx) + 0.5) * cell
    gy = y0 - pad * cell + (np.arange(ny) + 0.5) * cell
    gxx, gyy = np.meshgrid(gx, gy, indexing="ij")
    mask = shapely.contains_xy(poly, gxx, gyy)
    band = ndimage.binary_dilation(mask) & ~ndimage.binary_erosion(mask)
    mask = mask ^ (band & (rng.random(mask.shape) < flip))
    mask[:2] = mask[-2:] = False
    mask[:, :2] = mask[:, -2:] = False
    mask = ol.remove_pinches(mask)
    labels, count = ndimage.label(mask, structure=ndimage.generate_binary_structure(2, 1))
    assert count > 0
    mask = labels == (np.argmax(np.bincount(labels.ravel())[1:]) + 1)
    mask = ol.remove_pinches(mask)
    corner = np.array([x0 - pad * cell, y0 - pad * cell])
    rings = [corner + r * cell for r in ol.trace_rings(mask)]
    areas = [ol.signed_area(r) for r in rings]
    outer = rings[int(np.argmax(areas))]
    return outer, [r for r, a in zip(rings, areas, strict=True) if a < 0]


def raster_plane(plane: OutlinePlane, cell: float, rng: np.random.Generator, flip: float = 0.3) -> OutlinePlane:
    """The plane with its outline replaced by a noisy staircase (see :func:`raster_rings`)."""
    n = plane.normal / np.linalg.norm(plane.normal)
    u, v = basis(n)
    origin = -plane.offset * n
    uv = np.stack([u, v], axis=1)
    poly = Polygon((plane.boundary - origin) @ uv, [(h - origin) @ uv for h in plane.holes])
    outer, holes = raster_rings(poly, cell, rng, flip)
    to3 = lambda r: origin + r @ np.stack([u, v])  # noqa: E731
    return OutlinePlane(id=plane.id, normal=n, offset=plane.offset, boundary=to3(outer), holes=[to3(h) for h in holes])


@lru_cache(maxsize=1)
def city_truth() -> dict:
    return generate_city(CityParams(points=100_000)).truth


def star(rng: np.random.Generator, k: int, radius: float, centre=(0.0, 0.0)) -> np.ndarray:
    angles = np.sort(rng.uniform(0, 2 * np.pi, k))
    r = radius * rng.uniform(0.6, 1.0, k)
    return np.column_stack([centre[0] + r * np.cos(angles), centre[1] + r * np.sin(angles)])


def random_plane(seed: int, k: int, radius: float, cell: float, hole: bool, theta: float, phi: float,
                 offset: float, flip_basis: bool) -> tuple[OutlinePlane, np.ndarray, float]:
    """A noisy raster outline of a random star polygon (with a hole) on a random plane; also the unit
    normal and offset it lies on."""
    rng = np.random.default_rng(seed)
    n = np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)])
    u, v = basis(n, flip_basis)
    shell = star(rng, k, radius)
    holes = [star(rng, max(3, k // 2), 0.25 * radius)] if hole else []
    outer, rings = raster_rings(Polygon(shell, holes), cell, rng, 0.3)
    shift = rng.uniform(-50, 50, 2)
    origin = -offset * n + shift[0] * u + shift[1] * v
    to3 = lambda r: origin + r @ np.stack([u, v])  # noqa: E731
    return OutlinePlane(id=seed, normal=n, offset=offset, boundary=to3(outer), holes=[to3(h) for h in rings]), n, offset


# ----------------------------------------------------------------------------------------------
# checks


def polygon_2d(vertices: np.ndarray, faces: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    uv = vertices @ np.stack([u, v], axis=1)
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    signed = 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    return uv, signed


def check_mesh(m, n: np.ndarray, d: float, cover: bool = True) -> float:
    """Planarity, orientation, no degenerate or folded triangle and (``cover``) no two triangles
    overlapping. Returns the mesh area."""
    v, f = m.vertices, m.faces
    assert f.dtype == np.int32 and f.min() >= 0 and f.max() < len(v)
    assert np.abs(v @ n + d).max() < 1e-6
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area = np.linalg.norm(cross, axis=1)
    assert area.min() > 1e-10  # no zero-area face
    assert ((cross @ n) / area).min() > 0.999  # face normal = plane normal
    u, w = basis(n)
    uv, signed = polygon_2d(v, f, u, w)
    assert signed.min() > 0  # counter-clockwise seen from the normal: nothing folded over
    if not cover:
        return float(signed.sum())
    tris = shapely.polygons(uv[f])
    union = shapely.union_all(tris)
    # the triangles tile their union without overlap: their areas add up to the union's area
    assert abs(union.area - signed.sum()) <= 1e-9 * max(1.0, signed.sum())
    return float(signed.sum())


def ring_lengths(plane_2d: list[Polygon]) -> list[float]:
    return [r.length for p in plane_2d for r in [p.exterior, *p.interiors]]


def fine_polygons(plane: OutlinePlane) -> list[Polygon]:
    n, origin, u, v = plane_frame(plane.normal, plane.offset, plane.boundary)
    to2 = lambda a: np.column_stack([(a - origin) @ u, (a - origin) @ v])  # noqa: E731
    return outline_polygon(to2(plane.boundary), [to2(h) for h in plane.holes])


def check_lods(plane: OutlinePlane, lods: dict, n: np.ndarray, d: float, params: MeshParams,
               cover: bool = True) -> None:
    assert set(lods) == set(LODS)
    faces = [len(lods[lod].faces) for lod in LODS]
    assert faces[2] <= faces[1] <= faces[0]  # simplification never adds faces
    polys = fine_polygons(plane)
    assert faces[0] == face_count(polys)  # no Steiner points
    areas = {lod: check_mesh(lods[lod], n, d, cover) for lod in LODS}
    assert abs(areas["fine"] - sum(p.area for p in polys)) <= 1e-9 * areas["fine"]
    lengths = ring_lengths(polys)
    nominal = {"medium": params.medium_tol_m, "coarse": params.coarse_tol_m}
    for lod in ("medium", "coarse"):
        m = lods[lod]
        t = m.tolerance_m
        assert 0 <= t <= nominal[lod] * params.max_tol_factor + EPS
        assert m.hausdorff_m <= t + EPS
        assert m.outline_error_m <= t + EPS
        # every point of the symmetric difference is within t of the fine outline
        bound = sum(2 * t * length + math.pi * t * t for length in lengths)
        assert abs(areas[lod] - areas["fine"]) <= bound
    assert lods["fine"].hausdorff_m == 0.0 and lods["fine"].outline_error_m == 0.0


# ----------------------------------------------------------------------------------------------
# tests


@settings(max_examples=50, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    k=st.integers(5, 14),
    radius=st.floats(2.0, 9.0),
    cell=st.floats(0.05, 0.3),
    hole=st.booleans(),
    theta=st.floats(0.0, math.pi),
    phi=st.floats(0.0, 2 * math.pi),
    offset=st.floats(-5000.0, 5000.0),
    flip_basis=st.booleans(),
)
def test_lods_keep_the_plane_and_bound_the_error(seed, k, radius, cell, hole, theta, phi, offset, flip_basis):
    plane, n, d = random_plane(seed, k, radius, cell, hole, theta, phi, offset, flip_basis)
    params = MeshParams()
    lods = plane_meshes([plane], params)[plane.id]
    check_lods(plane, lods, n, d, params)
    lo, hi = params.medium_faces
    fine_faces = len(lods["fine"].faces)
    assert min(lo, fine_faces) <= len(lods["medium"].faces) <= hi
    assert len(lods["coarse"].faces) <= params.coarse_max_faces


def brute_distance(points: np.ndarray, v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Exact 3D distance of (P,3) points to a triangle mesh: the projection when it falls inside a
    triangle, else the nearest edge point."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    out = np.full(len(points), np.inf)
    for s in range(0, len(points), 2000):
        p = points[s:s + 2000, None, :]
        h = np.einsum("ptk,tk->pt", p - a, normal)
        q = p - h[..., None] * normal
        inside = np.ones(h.shape, bool)
        for x, y in ((a, b), (b, c), (c, a)):
            inside &= np.einsum("ptk,tk->pt", np.cross(y - x, q - x), normal) >= 0
        best = np.where(inside, np.abs(h), np.inf)
        for x, y in ((a, b), (b, c), (c, a)):
            e = y - x
            t = np.clip(np.einsum("ptk,tk->pt", p - x, e) / np.einsum("tk,tk->t", e, e), 0, 1)
            best = np.minimum(best, np.linalg.norm(p - (x + t[..., None] * e), axis=2))
        out[s:s + 2000] = best.min(axis=1)
    return out


def surface_samples(v: np.ndarray, f: np.ndarray, h: float) -> np.ndarray:
    """Points on every triangle on a barycentric grid of spacing at most ``h``."""
    pts = [v]
    for tri in v[f]:
        k = max(1, math.ceil(max(np.linalg.norm(tri[1] - tri[0]), np.linalg.norm(tri[2] - tri[0]),
                                 np.linalg.norm(tri[2] - tri[1])) / h))
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        sel = i + j <= k
        w1, w2 = i[sel] / k, j[sel] / k
        pts.append(tri[0] + w1[:, None] * (tri[1] - tri[0]) + w2[:, None] * (tri[2] - tri[0]))
    return np.concatenate(pts)


def sampled_sup(samples: np.ndarray, other: np.ndarray, v: np.ndarray, f: np.ndarray, h: float) -> float:
    """max over ``samples`` of the exact distance to the mesh (v, f), whose own surface samples are
    ``other`` (spacing h): the nearest sample bounds the distance within h, so only samples whose
    nearest-sample distance is within 2h of the largest need the exact brute force."""
    approx, _ = cKDTree(other).query(samples)
    cand = samples[approx >= approx.max() - 2 * h]
    return float(brute_distance(cand, v, f).max())


@pytest.mark.parametrize("seed", [3, 17, 40])
def test_hausdorff_matches_a_brute_force_3d_measurement(seed):
    plane, n, d = random_plane(seed, 8, 2.5, 0.08, seed % 2 == 1, 1.1, 0.4 + seed, 120.0, False)
    lods = plane_meshes([plane])[plane.id]
    fine = lods["fine"]
    h = 0.01
    sa = surface_samples(fine.vertices, fine.faces, h)
    for lod in ("medium", "coarse"):
        m = lods[lod]
        sb = surface_samples(m.vertices, m.faces, h)
        brute = max(sampled_sup(sa, sb, m.vertices, m.faces, h), sampled_sup(sb, sa, fine.vertices, fine.faces, h))
        step = max(0.005, 0.25 * m.tolerance_m)
        assert brute > 0.0
        # both sample their supremum: the grid misses at most h, the boundary samples step / 2
        assert m.hausdorff_m <= brute + h + 1e-9
        assert brute <= m.hausdorff_m + step / 2 + 1e-9


def test_known_distances_spike_and_dropped_hole():
    n, d = np.array([0.0, 0.0, 1.0]), -3.0
    z = 3.0
    spike = OutlinePlane(id=1, normal=n, offset=d,
                         boundary=np.array([[0, 0, z], [10, 0, z], [10, 4, z], [5, 4.07, z], [0, 4, z]]), holes=[])
    hole = [np.array([[4, 4, z], [4, 4.6, z], [4.6, 4.6, z], [4.6, 4, z]])]
    square = OutlinePlane(id=2, normal=n, offset=d,
                          boundary=np.array([[0, 0, z], [10, 0, z], [10, 10, z], [0, 10, z]]), holes=hole)
    params = MeshParams(medium_tol_m=0.1, coarse_tol_m=0.4, medium_faces=(1, 250))
    out = plane_meshes([spike, square], params)
    med = out[1]["medium"]
    assert len(out[1]["fine"].faces) == 3 and len(med.faces) == 2
    assert med.hausdorff_m == pytest.approx(0.07, abs=1e-9)
    assert med.outline_error_m == pytest.approx(0.07, abs=1e-9)
    # the 0.6 m square hole has an inscribed radius of 0.3 m: kept at 0.1 m, dropped at 0.4 m
    assert len(out[2]["fine"].faces) == 8 and len(out[2]["medium"].faces) == 8
    assert out[2]["medium"].hausdorff_m == 0.0
    coarse = out[2]["coarse"]
    assert len(coarse.faces) == 2
    assert coarse.hausdorff_m == pytest.approx(0.3, abs=0.006)  # the hole's centre, 0.3 m from the ring
    assert coarse.outline_error_m == 0.0  # the outer ring is unchanged; the hole is gone, not moved
    for lods in out.values():
        check_lods(spike if lods is out[1] else square, lods, n, d, params)


def test_truth_planes_mesh_exactly():
    truth = city_truth()
    planes = truth_planes(truth)
    out = plane_meshes(planes)
    assert set(out) == {p.id for p in planes}
    for p, t in zip(planes, truth["planes"], strict=True):
        n = p.normal / np.linalg.norm(p.normal)
        area = check_mesh(out[p.id]["fine"], n, p.offset)
        assert area == pytest.approx(t["area"], rel=1e-9)
        check_lods(p, out[p.id], n, p.offset, MeshParams())
        if not p.holes:  # convex or nearly: nothing to simplify at 0.1 m
            assert len(out[p.id]["medium"].faces) == len(out[p.id]["fine"].faces)


@lru_cache(maxsize=1)
def building_rasters() -> list[OutlinePlane]:
    """Noisy 0.1 m staircase outlines of the demo city's walls and roofs of at least 20 m²."""
    truth = city_truth()
    rng = np.random.default_rng(5)
    kinds = {t["id"]: t["kind"] for t in truth["planes"]}
    return [raster_plane(p, 0.1, rng) for p in truth_planes(truth) if kinds[p.id] != "ground" and p.area >= 20.0]


@lru_cache(maxsize=1)
def building_meshes() -> dict:
    return plane_meshes(building_rasters(), MeshParams())


def test_demo_city_raster_outlines_meet_the_face_budgets():
    planes = building_rasters()
    assert len(planes) >= 60
    params = MeshParams()
    out = building_meshes()
    for p in planes:
        lods = out[p.id]
        check_lods(p, lods, p.normal, p.offset, params, cover=False)  # overlaps: see the property test
        assert len(lods["fine"].faces) >= 150  # a noisy staircase: hundreds of vertices
        assert 50 <= len(lods["medium"].faces) <= 250
        assert len(lods["coarse"].faces) < 50
    # the medium tolerance did not have to move for most walls and roofs
    assert np.mean([out[p.id]["medium"].tolerance_m == params.medium_tol_m for p in planes]) >= 0.8


def test_demo_city_ground_keeps_its_building_holes():
    truth = city_truth()
    ground = next(p for p in truth_planes(truth) if p.id == next(t["id"] for t in truth["planes"] if t["kind"] == "ground"))
    noisy = raster_plane(ground, 0.4, np.random.default_rng(2))
    params = MeshParams()
    lods = plane_meshes([noisy], params)[noisy.id]
    check_lods(noisy, lods, noisy.normal, noisy.offset, params)
    footprints = [h for h in ground.holes if Polygon(h[:, :2]).area > 40.0]  # buildings, not vehicles
    for lod in LODS:
        v, f = lods[lod].vertices, lods[lod].faces
        covered = shapely.union_all(shapely.polygons(v[f][:, :, :2]))
        for h in footprints:  # the building footprints stay holes at every LOD
            hp = Polygon(h[:, :2])
            assert covered.intersection(hp).area < 0.2 * hp.area


def test_invalid_and_degenerate_outlines():
    n, d = np.array([0.0, 0.0, 1.0]), 0.0
    bowtie = OutlinePlane(id=1, normal=n, offset=d, boundary=np.array([[0, 0, 0], [4, 4, 0], [4, 0, 0], [0, 4, 0.0]]),
                          holes=[])
    line = OutlinePlane(id=2, normal=n, offset=d, boundary=np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), holes=[])
    nan = OutlinePlane(id=3, normal=n, offset=d, boundary=np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0.0]]), holes=[])
    closed = OutlinePlane(id=4, normal=2 * n, offset=-2.0,  # not unit: normalised with its offset
                          boundary=np.array([[0, 0, 1], [1, 0, 1], [1, 0, 1], [1, 1, 1], [0.5, 1, 1], [0, 1, 1], [0, 0, 1.0]]),
                          holes=[])
    out = plane_meshes([bowtie, line, nan, closed])
    assert set(out) == {1, 4}
    fine = out[1]["fine"]
    assert len(fine.faces) == 2  # the bow-tie becomes two triangles meeting at (2, 2)
    check_mesh(fine, n, d)
    assert check_mesh(out[4]["fine"], n, -1.0) == pytest.approx(1.0)
    assert len(out[4]["fine"].faces) == 2  # repeated, closing and collinear vertices removed
    with pytest.raises(InputError) as e:
        plane_meshes([bowtie, bowtie])
    assert e.value.code == "duplicate_plane_ids"
    with pytest.raises(InputError) as e:
        plane_meshes([bowtie], MeshParams(medium_tol_m=1.0, coarse_tol_m=0.5))
    assert e.value.code == "invalid_mesh_params"
    with pytest.raises(InputError):
        plane_meshes([OutlinePlane(id=5, normal=np.zeros(3), offset=0.0, boundary=bowtie.boundary, holes=[])])


def test_threads_do_not_change_the_result():
    planes = building_rasters()[:30]
    one, two = plane_meshes(planes, workers=1), building_meshes()
    for p in planes:
        for lod in LODS:
            a, b = one[p.id][lod], two[p.id][lod]
            assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
            assert (a.hausdorff_m, a.outline_error_m, a.tolerance_m) == (b.hausdorff_m, b.outline_error_m, b.tolerance_m)


# ----------------------------------------------------------------------------------------------
# residual


@lru_cache(maxsize=1)
def city_residual():
    city = generate_city(CityParams(points=300_000))
    xyz = city.xyz - np.asarray(city.truth["frame_origin"])
    sel = city.labels < 0
    return city, xyz[sel], city.labels[sel], residual_meshes(xyz[sel])


def closed_outward(v: np.ndarray, f: np.ndarray) -> float:
    """Checks every edge is shared by exactly two faces in opposite directions; returns the volume."""
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    fwd = {tuple(e) for e in edges.tolist()}
    assert len(fwd) == len(edges)
    assert all((b, a) in fwd for a, b in fwd)
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


def test_residual_pieces_are_nested_closed_convex_bodies():
    city, xyz, labels, res = city_residual()
    clutter, outliers = int((labels == -1).sum()), int((labels == -2).sum())
    assert res.points == len(xyz) == clutter + outliers
    assert res.meshed_points + res.dropped_points == res.points
    assert res.meshed_points >= 0.85 * clutter  # trees and vehicles are kept ...
    assert res.dropped_points >= 0.9 * outliers  # ... isolated outliers are not
    assert len(res.pieces) >= len(city.truth["clutter"])
    for i, piece in enumerate(res.pieces):
        faces = [len(piece[lod].faces) for lod in LODS]
        assert faces[2] <= faces[1] <= faces[0]
        vols = []
        for lod in LODS:
            m = piece[lod]
            assert m.feature == -1 - i and m.lod == lod
            vols.append(closed_outward(m.vertices, m.faces))
        assert 0 < vols[0] <= vols[1] + 1e-9 and vols[1] <= vols[2] + 1e-9
        fine = piece["fine"]
        for lod in ("medium", "coarse"):
            m = piece[lod]
            # every fine vertex inside the coarser body: it encloses the finer one
            a, b, c = (m.vertices[m.faces[:, i]] for i in range(3))
            nrm = np.cross(b - a, c - a)
            side = np.einsum("tk,ptk->pt", nrm, fine.vertices[:, None, :] - a) / np.linalg.norm(nrm, axis=1)
            assert side.max() <= 1e-6
            # exact Hausdorff of nested convex bodies: the farthest coarse vertex from the fine surface
            brute = brute_distance(m.vertices, fine.vertices, fine.faces)
            inside = (np.einsum("tk,ptk->pt", np.cross(fine.vertices[fine.faces[:, 1]] - fine.vertices[fine.faces[:, 0]],
                                                       fine.vertices[fine.faces[:, 2]] - fine.vertices[fine.faces[:, 0]]),
                                m.vertices[:, None, :] - fine.vertices[fine.faces[:, 0]]) <= 1e-9).all(axis=1)
            assert m.hausdorff_m == pytest.approx(float(np.where(inside, 0.0, brute).max()), abs=1e-9)


def test_residual_covers_every_clutter_object():
    city, _, _, res = city_residual()
    origin = np.asarray(city.truth["frame_origin"])
    boxes = [(p["coarse"].vertices.min(axis=0), p["coarse"].vertices.max(axis=0)) for p in res.pieces]
    for obj in city.truth["clutter"]:
        c = np.asarray(obj["centre"]) - origin
        assert any(np.all(lo - 0.5 <= c) and np.all(c <= hi + 0.5) for lo, hi in boxes), obj["kind"]
    merged = residual_mesh(city_residual()[1], lod="medium")
    assert merged is not None and merged.feature == -1
    assert len(merged.faces) == sum(len(p["medium"].faces) for p in res.pieces)
    assert residual_mesh(np.zeros((0, 3))) is None
    with pytest.raises(InputError):
        residual_mesh(np.zeros((0, 3)), lod="ultra")


def test_storage_report_counts_and_sizes():
    truth = city_truth()
    out = plane_meshes(truth_planes(truth))
    _, _, _, res = city_residual()
    rep = storage_report(100_000, 1_500_000, out, res)
    assert rep["cloud"] == {"points": 100_000, "bytes": 1_500_000}
    for lod in LODS:
        row = rep["lods"][lod]
        items = [m[lod] for m in out.values()] + [p[lod] for p in res.pieces]
        assert row["features"] == len(out)
        assert row["faces"] == sum(len(m.faces) for m in items)
        assert row["vertices"] == sum(len(m.vertices) for m in items)
        assert row["residual_faces"] == sum(len(p[lod].faces) for p in res.pieces)
        assert row["bytes"] == len(mesh_glb(items))
        assert row["planar_bytes"] == len(mesh_glb([m[lod] for m in out.values()]))
        assert row["reduction"] == pytest.approx(1_500_000 / row["bytes"], rel=1e-2)
    assert rep["lods"]["coarse"]["faces"] <= rep["lods"]["medium"]["faces"] <= rep["lods"]["fine"]["faces"]
    assert rep["residual"]["points"] == res.points


def test_sparse_clutter_gets_coarser_voxels():
    rng = np.random.default_rng(4)
    # three "crowns" sampled at about 1 point per m² (a sparse aerial survey) and uniform outliers
    crowns = []
    for c in ((10.0, 10.0, 8.0), (40.0, 15.0, 7.0), (25.0, 40.0, 9.0)):
        d = rng.normal(size=(120, 3))
        crowns.append(np.asarray(c) + 3.0 * d / np.linalg.norm(d, axis=1, keepdims=True))
    outliers = rng.uniform([0, 0, 0], [60, 60, 20], (150, 3))
    pts = np.concatenate(crowns + [outliers])
    res = residual_meshes(pts)
    assert res.meshed_points >= 0.9 * 360
    assert res.dropped_points >= 0.8 * 150
    fixed = residual_meshes(pts, MeshParams(residual_max_voxel_m=1.0))  # no adaptation: the crowns vanish
    assert fixed.meshed_points < 0.5 * 360


@pytest.mark.parametrize("failing", ["medium", "coarse"])
def test_a_level_whose_simplified_outline_cannot_be_triangulated_takes_the_finer_outline(monkeypatch, failing):
    """A simplification that brings the outline's rings into contact (a vertex on another ring's edge:
    triangulate raises InputError ``invalid_outline``) leaves its level with the next finer level's
    outline, so the feature still has all three LODs; the other levels are what they are without it."""
    import workers.meshes.planar as planar

    n, d = np.array([0.0, 0.0, 1.0]), -3.0
    z = 3.0
    square = OutlinePlane(id=2, normal=n, offset=d, boundary=np.array([[0, 0, z], [10, 0, z], [10, 10, z], [0, 10, z]]),
                          holes=[np.array([[4, 4, z], [4, 4.6, z], [4.6, 4.6, z], [4.6, 4, z]])])
    params = MeshParams(medium_tol_m=0.1, coarse_tol_m=0.4, medium_faces=(1, 250))
    clean = planar.feature_meshes(square, params)
    assert len(clean["medium"].faces) == 8 and len(clean["coarse"].faces) == 2  # the hole dropped at coarse
    real = planar.triangulate
    calls: list[int] = []

    def flaky(polys):
        calls.append(len(polys))
        if len(calls) == (2 if failing == "medium" else 3):
            raise InputError("the outline has a vertex on another ring's edge", code="invalid_outline")
        return real(polys)

    monkeypatch.setattr(planar, "triangulate", flaky)
    out = planar.feature_meshes(square, params)
    finer = {"medium": out["fine"], "coarse": out["medium"]}[failing]
    assert np.array_equal(out[failing].vertices, finer.vertices) and np.array_equal(out[failing].faces, finer.faces)
    for lod in LODS:
        if lod != failing and not (failing == "medium" and lod == "coarse"):
            assert np.array_equal(out[lod].faces, clean[lod].faces)
    assert out[failing].hausdorff_m == 0.0 if failing == "medium" else out[failing].hausdorff_m == clean["medium"].hausdorff_m


def test_same_pieces_pairs_a_resurveyed_piece_with_its_base_piece_one_to_one():
    """same_pieces: a piece sampled again (its hull's extents within the tolerance of the base's) is
    that base piece; one moved by 1.5 m is not; two fresh pieces never share a base piece, the closer
    one takes it."""
    from workers.meshes.residual import same_pieces, support

    rng = np.random.default_rng(11)

    def blob(centre, n=200, half=(2.0, 1.5, 1.0)):
        return np.asarray(centre) + rng.uniform(-1, 1, (n, 3)) * np.asarray(half)

    base = [blob((0, 0, 1)), blob((10, 0, 1)), blob((20, 0, 1))]
    fresh = [blob((0.1, 0, 1)), blob((11.5, 0, 1)), blob((20, 0.05, 1)), blob((20.3, 0, 1))]
    got = same_pieces(base, fresh, within_m=1.0)
    assert got == {0: 0, 2: 2}
    d = [np.abs(support(base[i]) - support(fresh[j])).max() for j, i in got.items()]
    assert max(d) <= 1.0
    assert np.abs(support(base[2]) - support(fresh[3])).max() <= 1.0  # close enough, but the closer took it
    assert same_pieces(base, fresh, within_m=0.0) == {} and same_pieces([], fresh, 1.0) == {}
    # the support of a box is its extent along each direction
    box = np.array([[x, y, z] for x in (0, 2) for y in (0, 3) for z in (0, 1)], float)
    h = support(box)
    assert h.shape == (26,) and np.allclose(h[:3], [2, 3, 1]) and np.allclose(h[13:16], [0, 0, 0])
