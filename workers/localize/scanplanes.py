"""The planes of one LiDAR scan, in the sensor frame.

A spinning multi-beam scan is an image: beam (ring) × azimuth column. :func:`extract_scan_planes`
rebuilds that range image from the points' angles and segments it:

1. **Normals.** Each return's normal is the cross product of the tangents to its neighbours along
   its ring (about 1.2° of azimuth either side) and across the rings (central differences,
   one-sided at gaps).
2. **Regions.** Neighbouring returns join when their normals agree within ``angle_deg`` and each
   lies within ``threshold_m`` (plus 1 % of the range) of the other's local plane. Creases and depth
   jumps break the graph; its connected components (scipy) are the regions.
3. **Planes.** Each region of ``min_points`` returns gets a least-squares plane from its moments;
   it is kept when it spreads in two directions (second standard deviation ≥ ``min_spread_m``) and
   its RMS is within ``threshold_m``. Coplanar regions (normals within ``merge_angle_deg``, offsets
   within ``merge_offset_m``) are merged: a facade cut by a parked car is one plane.

Points that do not fit a ring pattern (a scan from another kind of sensor) go through the map
pipeline's plane extraction instead (workers/planes/), which needs no structure but is slower.
Each plane is oriented so the sensor lies on its positive side (d > 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from schemas.errors import InputError
from tiles.tolerance import tol
from workers.localize.lidar import LidarParams


@dataclass(frozen=True)
class ScanPlaneParams:
    """How a scan is reduced to planes (see the module docstring). Lengths in metres, angles in degrees."""

    threshold_m: float = 0.12
    angle_deg: float = 10.0
    min_points: int = 30
    min_spread_m: float = 0.5
    merge_angle_deg: float = 3.0
    merge_offset_m: float = 0.2
    max_planes: int = 40


@dataclass(frozen=True)
class ScanPlanes:
    """normals (P, 3) unit, offsets (P,) > 0, inliers (P,), centroids (P, 3) and spread (P,) (the
    second standard deviation of the support, m) in the sensor frame, largest first; labels (N,)
    plane of each input point or -1; method: ``rings`` or ``voxels``."""

    normals: np.ndarray
    offsets: np.ndarray
    inliers: np.ndarray
    centroids: np.ndarray
    spread: np.ndarray
    labels: np.ndarray
    method: str

    def __len__(self) -> int:
        return len(self.offsets)


def planes_from_descriptors(normals: ArrayLike, offsets: ArrayLike, inliers: ArrayLike) -> ScanPlanes:
    """Scan planes given only as descriptors [n, d, I] (the API's ``planes``): centroids unknown
    (NaN), oriented so that d > 0."""
    n = np.asarray(normals, float).reshape(-1, 3)
    d = np.asarray(offsets, float).reshape(-1)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    s = np.where(d < 0, -1.0, 1.0)
    k = len(d)
    return ScanPlanes(normals=n * s[:, None], offsets=d * s, inliers=np.asarray(inliers, np.int64).reshape(-1),
                      centroids=np.full((k, 3), np.nan), spread=np.full(k, np.nan), labels=np.zeros(0, np.int64),
                      method="descriptors")


def _ring_grid(xyz: np.ndarray, lidar: LidarParams) -> tuple[np.ndarray, np.ndarray, int] | None:
    """(ring (N,), column (N,), columns) of each point, or None when the angles fit no ring pattern."""
    r = np.linalg.norm(xyz, axis=1)
    el = np.degrees(np.arcsin(np.clip(xyz[:, 2] / np.maximum(r, tol.length), -1, 1)))
    if lidar.beams < 2:
        return None
    step = lidar.fov_deg / (lidar.beams - 1)
    ring_f = (el + lidar.fov_deg / 2) / step
    ring = np.rint(ring_f).astype(np.int64)
    ok = (ring >= 0) & (ring < lidar.beams) & (np.abs(ring_f - ring) < 0.25)
    if ok.mean() < 0.95:
        return None
    cols = int(round(360.0 / lidar.azimuth_step_deg))
    az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0])) % 360.0
    col = np.rint(az / (360.0 / cols)).astype(np.int64) % cols
    ring[~ok] = -1
    return ring, col, cols


def _fit_moments(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per group moments (G, 10) = [count, Σx, Σy, Σz, Σxx, Σxy, Σxz, Σyy, Σyz, Σzz] → (normals (G, 3),
    centroids (G, 3), eigenvalues (G, 3) ascending, i.e. variances along the axes)."""
    cnt = np.maximum(m[:, 0], 1.0)
    c = m[:, 1:4] / cnt[:, None]
    xx, xy, xz, yy, yz, zz = (m[:, 4 + k] / cnt for k in range(6))
    cov = np.stack([np.stack([xx, xy, xz], -1), np.stack([xy, yy, yz], -1), np.stack([xz, yz, zz], -1)], -2)
    cov = cov - np.einsum("gi,gj->gij", c, c)
    vals, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0], c, np.maximum(vals, 0.0), cnt


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot products along the last axis (of length 3), cheaper than ``(a * b).sum(-1)``."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _moments(xyz: np.ndarray, group: np.ndarray, count: int) -> np.ndarray:
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    cols = [np.ones_like(x), x, y, z, x * x, x * y, x * z, y * y, y * z, z * z]
    return np.stack([np.bincount(group, weights=v, minlength=count) for v in cols], axis=1)


def extract_scan_planes(points: np.ndarray, params: ScanPlaneParams = ScanPlaneParams(),
                        lidar: LidarParams = LidarParams()) -> ScanPlanes:
    """Planes of one scan (N, 3) in the sensor frame (see the module docstring)."""
    xyz = np.asarray(points, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError("a scan is an (N, 3) array of points", code="invalid_points_shape")
    if not np.isfinite(xyz).all():
        raise InputError("the scan has non-finite coordinates", code="non_finite_points")
    empty = ScanPlanes(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0),
                       np.full(len(xyz), -1, np.int64), "rings")
    if len(xyz) < params.min_points:
        return empty
    grid = _ring_grid(xyz, lidar)
    if grid is None:
        return _voxel_planes(xyz, params)
    ring, col, cols = grid
    beams = lidar.beams
    index = np.full((beams, cols), -1, dtype=np.int64)
    ok = ring >= 0
    index[ring[ok], col[ok]] = np.flatnonzero(ok)
    valid = index >= 0
    p = np.zeros((beams, cols, 3))
    p[valid] = xyz[index[valid]]

    def shifted(a: np.ndarray, db: int, dc: int, fill) -> np.ndarray:
        out = np.full_like(a, fill)
        src = np.roll(a, -dc, axis=1)  # azimuth wraps around
        if db > 0:
            out[:-db] = src[db:]
        elif db < 0:
            out[-db:] = src[:db]
        else:
            out = src
        return out

    # tangents: central differences where both neighbours exist, else one-sided
    def tangent(db: int, dc: int) -> tuple[np.ndarray, np.ndarray]:
        pf, vf = shifted(p, db, dc, 0.0), shifted(valid, db, dc, False)
        pb, vb = shifted(p, -db, -dc, 0.0), shifted(valid, -db, -dc, False)
        t = np.where((vf & vb)[..., None], pf - pb, np.where(vf[..., None], pf - p, p - pb))
        return t, valid & (vf | vb)

    # along the ring the neighbours are close (0.2° is 3.5 cm at 10 m): a baseline of about 1.2° keeps
    # the range noise from swamping the tangent
    k_col = max(1, int(round(1.2 / lidar.azimuth_step_deg)))
    th, ok_h = tangent(0, k_col)
    tv, ok_v = tangent(1, 0)
    n = np.cross(th, tv)
    norm = np.sqrt(_dot3(n, n))
    has_n = ok_h & ok_v & (norm > tol.length)
    n = n / np.maximum(norm, tol.zero)[..., None]
    rng_m = np.sqrt(_dot3(p, p))
    cos_a = math.cos(math.radians(params.angle_deg))
    edges = []
    flat = np.arange(beams * cols).reshape(beams, cols)
    for db, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        q, nq, hq = shifted(p, db, dc, 0.0), shifted(n, db, dc, 0.0), shifted(has_n, db, dc, False)
        fq = shifted(flat, db, dc, -1)
        slack_m = params.threshold_m + 0.01 * rng_m
        d = q - p
        e = (has_n & hq & (np.abs(_dot3(n, nq)) >= cos_a)
             & (np.abs(_dot3(n, d)) <= slack_m) & (np.abs(_dot3(nq, d)) <= slack_m))
        edges.append(np.stack([flat[e], fq[e]], axis=1))
    ed = np.concatenate(edges)
    g = sparse.coo_matrix((np.ones(len(ed)), (ed[:, 0], ed[:, 1])), shape=(beams * cols, beams * cols))
    _, comp = connected_components(g, directed=False)
    comp = comp.reshape(beams, cols)
    sizes = np.bincount(comp[has_n], minlength=comp.max() + 1)
    big = np.flatnonzero(sizes >= params.min_points)
    if not len(big):
        return empty
    remap = np.full(comp.max() + 1, -1)
    remap[big] = np.arange(len(big))
    lab = np.where(has_n, remap[comp], -1)
    sel = lab >= 0
    pts, grp = p[sel], lab[sel]
    pid = index[sel]
    mom = _moments(pts, grp, len(big))
    planes = _planes_from_groups(pts, grp, mom, params)
    labels = np.full(len(xyz), -1, np.int64)
    if planes is None:
        return empty
    normals, offsets, inl, cent, spread, plane_of_group = planes
    labels[pid] = plane_of_group[grp]
    return ScanPlanes(normals, offsets, inl, cent, spread, labels, "rings")


def _planes_from_groups(pts: np.ndarray, grp: np.ndarray, mom: np.ndarray, params: ScanPlaneParams):
    nrm, cen, var, _cnt = _fit_moments(mom)
    good = (np.sqrt(var[:, 0]) <= params.threshold_m) & (np.sqrt(var[:, 1]) >= params.min_spread_m)
    off = -(nrm * cen).sum(1)
    # merge coplanar groups, largest first
    order = np.argsort(-mom[:, 0])
    cluster = np.full(len(mom), -1)
    reps: list[int] = []
    cos_m = math.cos(math.radians(params.merge_angle_deg))
    for gi in order:
        if not good[gi]:
            continue
        for ci, r in enumerate(reps):
            dot = float(nrm[gi] @ nrm[r])
            if abs(dot) >= cos_m and abs(off[gi] - math.copysign(1.0, dot) * off[r]) <= params.merge_offset_m:
                cluster[gi] = ci
                break
        else:
            cluster[gi] = len(reps)
            reps.append(int(gi))
    if not reps:
        return None
    keep = cluster >= 0
    cm = np.zeros((len(reps), mom.shape[1]))
    np.add.at(cm, cluster[keep], mom[keep])
    nrm2, cen2, var2, cnt2 = _fit_moments(cm)
    off2 = -(nrm2 * cen2).sum(1)
    s = np.where(off2 < 0, -1.0, 1.0)
    nrm2, off2 = nrm2 * s[:, None], off2 * s
    # points of each cluster within the threshold of its final plane
    pc = cluster[grp]
    inside = pc >= 0
    for _ in range(2):  # refit to the points within the threshold (crease points leave), then count
        dist = np.abs((pts[inside] * nrm2[pc[inside]]).sum(1) + off2[pc[inside]])
        near = dist <= params.threshold_m
        m_in = _moments(pts[inside][near], pc[inside][near], len(reps))
        fit = m_in[:, 0] >= 3
        n3, c3, v3, _ = _fit_moments(m_in[fit])
        n3 = n3 * np.where((n3 * nrm2[fit]).sum(1) < 0, -1.0, 1.0)[:, None]
        nrm2[fit], var2[fit], off2[fit] = n3, v3, -(n3 * c3).sum(1)
        cen2[fit] = c3
    dist = np.abs((pts[inside] * nrm2[pc[inside]]).sum(1) + off2[pc[inside]])
    inl = np.bincount(pc[inside][dist <= params.threshold_m], minlength=len(reps)).astype(np.int64)
    ok = (inl >= params.min_points) & (np.sqrt(var2[:, 0]) <= params.threshold_m)
    rank = np.argsort(-inl[ok], kind="stable")[: params.max_planes]
    idx = np.flatnonzero(ok)[rank]
    plane_of_cluster = np.full(len(reps) + 1, -1)
    plane_of_cluster[idx] = np.arange(len(idx))
    plane_of_group = np.where(cluster >= 0, plane_of_cluster[cluster], -1)
    return nrm2[idx], off2[idx], inl[idx], cen2[idx], np.sqrt(var2[idx, 1]), plane_of_group


def _voxel_planes(xyz: np.ndarray, params: ScanPlaneParams) -> ScanPlanes:
    """Scans without a ring pattern: the map pipeline's extraction (workers/planes/)."""
    from workers.planes import PlaneParams, extract_planes

    ps = extract_planes(xyz, PlaneParams(threshold_m=params.threshold_m, min_points=params.min_points,
                                         min_object_m2=0.0, min_area_m2=0.5))
    grp = ps.labels.astype(np.int64)
    sel = grp >= 0
    if not sel.any():
        return ScanPlanes(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0),
                          np.full(len(xyz), -1, np.int64), "voxels")
    mom = _moments(xyz[sel], grp[sel], len(ps.planes))
    out = _planes_from_groups(xyz[sel], grp[sel], mom, params)
    labels = np.full(len(xyz), -1, np.int64)
    if out is None:
        return ScanPlanes(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0),
                          labels, "voxels")
    normals, offsets, inl, cent, spread, plane_of_group = out
    labels[np.flatnonzero(sel)] = plane_of_group[grp[sel]]
    return ScanPlanes(normals, offsets, inl, cent, spread, labels, "voxels")
