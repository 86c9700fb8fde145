"""Plane extraction's stages 1-6 (see workers/planes/__init__.py): voxels and their local planes,
regions grown over planar voxels, plane hypotheses (RANSAC where a region is not one plane), merging,
growing each plane over the voxel graph with exclusive assignment of points, and splitting every
plane into connected, refitted and outlined supports."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix, identity
from scipy.sparse.csgraph import connected_components

from schemas.errors import InputError
from workers import outline as ol
from workers import voxels
from workers.planes.fit import (
    concat_ranges,
    fit_moments,
    orient_planes,
    point_moments,
    rms_to_planes,
    sorted_unique,
    sum_moments,
    unique_inverse,
)
from workers.planes.model import Piece, PlaneParams

_MAX_GROWTH = 500  # growth steps (voxel rings) at most


# ----------------------------------------------------------------------------------------------
# 1. voxels


@dataclass
class Voxels:
    size: float
    order: np.ndarray  # (N,) point indices sorted by voxel
    start: np.ndarray  # (V,) first position in ``order``
    count: np.ndarray  # (V,)
    of_point: np.ndarray  # (N,) voxel of each point
    moments: np.ndarray  # (V, 10) own points
    centroid: np.ndarray  # (V, 3)
    normal: np.ndarray  # (V, 3)
    planar: np.ndarray  # (V,) bool
    nbr_ptr: np.ndarray  # (V + 1,) CSR of the 26-neighbourhood
    nbr: np.ndarray
    adj: csr_matrix  # (V, V) the same as a sparse matrix


def voxel_size(xyz: np.ndarray, params: PlaneParams) -> float:
    """A voxel edge giving about ``voxel_points`` points per 3×3×3 neighbourhood of a surface voxel and
    at most about ``max_voxels`` surface voxels, from the number of occupied 1 m cells (each holds
    about 1 m² of surface)."""
    if params.voxel_m is not None:
        return float(params.voxel_m)
    occupied = _occupied_cells(xyz, 1.0)  # about the surface area in m²
    density = xyz.shape[0] / max(occupied, 1)  # points per m² of surface, roughly
    lo, hi = params.voxel_range_m
    edge = max(math.sqrt(params.voxel_points / (9.0 * density)), math.sqrt(occupied / params.max_voxels))
    return float(min(max(edge, lo), hi))


def _occupied_cells(xyz: np.ndarray, cell: float) -> int:
    """How many cubic cells of edge ``cell`` hold a surface, from (N, 3) non-negative points: cells with
    at least a tenth of the points of the cell a typical point is in (isolated outliers do not count)."""
    ijk = (xyz / cell).astype(np.int64)
    dims = np.array([ijk[:, k].max() for k in range(3)]) + 1
    if int(np.prod(dims)) <= 20_000_000:
        flat = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
        counts = np.bincount(flat)
        typical = float(np.median(counts[flat[:: max(1, flat.size // 200_000)]]))
    else:
        _, inverse, counts = unique_inverse(voxels.pack(ijk))
        typical = float(np.median(counts[inverse[:: max(1, inverse.size // 200_000)]]))
    return int(np.count_nonzero(counts >= max(1.0, 0.1 * typical)))


def voxelise(xyz: np.ndarray, size: float, params: PlaneParams) -> Voxels:
    """Voxels of edge ``size`` of the (N, 3) non-negative points, their moments, local planes and
    26-neighbourhood."""
    n_pts = xyz.shape[0]
    ijk_pt = (xyz / size).astype(np.int64) + 1  # one empty layer below: neighbour keys never wrap
    dims = np.array([ijk_pt[:, k].max() for k in range(3)]) + 2
    if int(dims.max()) >= (1 << 21):
        raise InputError(
            "the cloud is too large for its voxel size; crop it or raise voxel_m",
            code="cloud_extent_too_large", details={"voxel_m": size, "cells": int(dims.max())},
        )
    dense = int(np.prod(dims)) < (1 << 31)  # linear keys fit int32: a faster sort
    stride = (int(dims[1] * dims[2]), int(dims[2])) if dense else (1 << 42, 1 << 21)
    key = ijk_pt[:, 0] * stride[0] + ijk_pt[:, 1] * stride[1] + ijk_pt[:, 2]
    del ijk_pt
    order = np.argsort(key.astype(np.int32) if dense else key, kind="stable")
    sk = key[order]
    del key
    first = np.flatnonzero(np.concatenate([[True], sk[1:] != sk[:-1]]))
    count = np.diff(np.concatenate([first, [n_pts]]))
    vkeys = sk[first]
    del sk
    n_vox = first.size
    of_point = np.zeros(n_pts, dtype=np.int64)
    of_point[order] = np.repeat(np.arange(n_vox), count)
    moments = point_moments(xyz, of_point, n_vox)
    # 26-neighbourhood as CSR (both directions)
    a_list, b_list = [], []
    for di, dj, dk in voxels.HALF_NEIGHBOURS:
        nk = vkeys + (di * stride[0] + dj * stride[1] + dk)
        pos = np.searchsorted(vkeys, nk)
        pos = np.minimum(pos, n_vox - 1)
        hit = vkeys[pos] == nk
        a_list.append(np.flatnonzero(hit))
        b_list.append(pos[hit])
    a = np.concatenate(a_list + b_list)
    b = np.concatenate(b_list + a_list)
    adj = coo_matrix((np.ones(a.size), (a, b)), shape=(n_vox, n_vox)).tocsr()
    adj.sort_indices()
    nbr_ptr, nbr = adj.indptr.astype(np.int64), adj.indices.astype(np.int64)
    # the local plane of each voxel is fitted to its 3x3x3 neighbourhood: enough points even where a
    # surface straddles a voxel face or the cloud is sparse
    hood = moments + adj @ moments
    normal, _, centroid, eig = fit_moments(hood)
    thr = params.threshold
    planar = (hood[:, 0] >= 8) & (eig[:, 0] <= (0.5 * thr) ** 2) & (eig[:, 1] >= (size / 4.0) ** 2)
    return Voxels(size, order, first, count, of_point, moments, centroid, normal, planar, nbr_ptr, nbr, adj)


def _neighbours(vox: Voxels, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """26-neighbours of voxels ``ids`` (K,): (owner position in ids, neighbour voxel) arrays."""
    deg = vox.nbr_ptr[ids + 1] - vox.nbr_ptr[ids]
    pos = concat_ranges(vox.nbr_ptr[ids], deg)
    return np.repeat(np.arange(ids.size), deg), vox.nbr[pos]


# ----------------------------------------------------------------------------------------------
# 2-4. regions, hypotheses, merging


def find_regions(vox: Voxels, params: PlaneParams) -> tuple[np.ndarray, int]:
    """Region label (V,) of planar voxels (-1 for the others) and the region count."""
    cos_a = math.cos(math.radians(params.angle_deg))
    tol = params.threshold + 0.5 * vox.size * math.sin(math.radians(params.angle_deg))
    a = np.repeat(np.arange(vox.count.size), np.diff(vox.nbr_ptr))
    b = vox.nbr
    keep = (a < b) & vox.planar[a] & vox.planar[b]
    a, b = a[keep], b[keep]
    na, nb = vox.normal[a], vox.normal[b]
    d = vox.centroid[b] - vox.centroid[a]
    ok = (np.abs((na * nb).sum(1)) >= cos_a) & (np.abs((na * d).sum(1)) <= tol) & (np.abs((nb * d).sum(1)) <= tol)
    a, b = a[ok], b[ok]
    n_vox = vox.count.size
    graph = coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(n_vox, n_vox))
    _, comp = connected_components(graph, directed=False)
    comp = np.where(vox.planar, comp, -1)
    # renumber the planar components densely
    uniq, dense, _ = unique_inverse(comp[vox.planar])
    label = np.full(n_vox, -1, dtype=np.int64)
    label[vox.planar] = dense
    return label, uniq.size


def _ransac_split(vox: Voxels, ids: np.ndarray, params: PlaneParams, rng: np.random.Generator) -> list[np.ndarray]:
    """Planes of one incoherent region by RANSAC over its oriented voxel centroids: voxel id arrays."""
    thr = params.threshold
    cos_a = math.cos(math.radians(params.angle_deg))
    c, nrm, w = vox.centroid[ids], vox.normal[ids], vox.count[ids].astype(np.float64)
    remaining = np.ones(ids.size, dtype=bool)
    out: list[np.ndarray] = []
    while True:
        idx = np.flatnonzero(remaining)
        if idx.size < 2 or w[idx].sum() < params.min_points:
            break
        k = min(params.ransac_samples, idx.size)
        seeds = rng.choice(idx, size=k, replace=False, p=w[idx] / w[idx].sum())
        hn = nrm[seeds]
        hd = -(hn * c[seeds]).sum(1)
        dist = np.abs(c[idx] @ hn.T + hd)
        agree = np.abs(nrm[idx] @ hn.T) >= cos_a
        score = (w[idx, None] * ((dist <= thr) & agree)).sum(0)
        best = int(np.argmax(score))
        n_best, d_best = hn[best], hd[best]
        inl = idx[(dist[:, best] <= thr) & agree[:, best]]
        for _ in range(2):  # least-squares refinement from the inlier voxels' moments
            n_ls, d_ls, _, _ = fit_moments(vox.moments[ids[inl]].sum(axis=0, keepdims=True))
            n_best, d_best = n_ls[0], d_ls[0]
            ok = (np.abs(c[idx] @ n_best + d_best) <= thr) & (np.abs(nrm[idx] @ n_best) >= cos_a)
            if not ok.any():
                break
            inl = idx[ok]
        if w[inl].sum() < params.min_points:
            break
        out.append(ids[inl])
        remaining[inl] = False
    return out


def plane_hypotheses(vox: Voxels, region: np.ndarray, n_regions: int, params: PlaneParams) -> tuple[np.ndarray, int]:
    """Hypothesis label (V,) per voxel (-1 for none) and the hypothesis count."""
    thr = params.threshold
    cos_a = math.cos(math.radians(params.angle_deg))
    planar = np.flatnonzero(region >= 0)
    reg = region[planar]
    rm = sum_moments(vox.moments[planar], reg, n_regions)
    rn, rd, _, _ = fit_moments(rm)
    n_vox_region = np.bincount(reg, minlength=n_regions)
    big = (rm[:, 0] >= params.min_points / 4) & (n_vox_region >= 2)
    dist = np.abs((vox.centroid[planar] * rn[reg]).sum(1) + rd[reg])
    agree = np.abs((vox.normal[planar] * rn[reg]).sum(1)) >= cos_a
    good_w = np.bincount(reg, weights=vox.count[planar] * ((dist <= thr) & agree), minlength=n_regions)
    coherent = good_w >= 0.9 * rm[:, 0]
    hyp = np.full(vox.count.size, -1, dtype=np.int64)
    ids_coherent = np.flatnonzero(big & coherent)
    remap = np.full(n_regions, -1, dtype=np.int64)
    remap[ids_coherent] = np.arange(ids_coherent.size)
    hyp[planar] = remap[reg]
    n_hyp = ids_coherent.size
    rng = np.random.default_rng(params.seed)
    split = np.flatnonzero(big & ~coherent)
    if split.size:
        order = np.argsort(reg, kind="stable")
        bounds = np.searchsorted(reg[order], np.stack([split, split + 1]))
        for r, (lo, hi) in zip(split, bounds.T, strict=True):
            del r
            for piece in _ransac_split(vox, planar[order[lo:hi]], params, rng):
                hyp[piece] = n_hyp
                n_hyp += 1
    return hyp, n_hyp


def _merge_groups(moments: np.ndarray, params: PlaneParams) -> tuple[np.ndarray, int]:
    """Cluster id (H,) of each moment row (H, 10) after merging the groups that lie on one infinite plane,
    and the cluster count.

    Greedy by decreasing support: a group joins the cluster whose current plane is within
    ``merge_angle_deg`` of its own and fits its points within half the threshold (RMS); otherwise it
    starts a cluster. Only the larger side's plane is trusted: a small group's plane extrapolates badly.
    """
    n_h = moments.shape[0]
    hn, hd, _, _ = fit_moments(moments)
    cos_m = math.cos(math.radians(params.merge_angle_deg))
    tol = 0.5 * params.threshold
    order = np.argsort(-moments[:, 0], kind="stable")
    cluster = np.full(n_h, -1, dtype=np.int64)
    cm = np.zeros((n_h, 10))
    cn = np.zeros((n_h, 3))
    cd = np.zeros(n_h)
    n_cl = 0
    for h in order:
        j = -1
        if n_cl:
            dot = cn[:n_cl] @ hn[h]
            cand = np.flatnonzero(np.abs(dot) >= cos_m)
            if cand.size:
                to_c = rms_to_planes(np.repeat(moments[h][None], cand.size, 0), cn[cand], cd[cand])
                ok = np.flatnonzero(to_c <= tol)
                if ok.size:
                    j = int(cand[ok[np.argmin(to_c[ok])]])
        if j < 0:
            j = n_cl
            n_cl += 1
            cm[j] = moments[h]
        else:
            cm[j] += moments[h]
        cluster[h] = j
        n_new, d_new, _, _ = fit_moments(cm[j][None])
        cn[j], cd[j] = n_new[0], d_new[0]
    return cluster, n_cl


def merge_hypotheses(vox: Voxels, hyp: np.ndarray, n_hyp: int, params: PlaneParams) -> tuple[np.ndarray, int]:
    """Cluster label (V,) per voxel after merging the hypotheses of one infinite plane, and the count."""
    sel = np.flatnonzero(hyp >= 0)
    cluster, n_cl = _merge_groups(sum_moments(vox.moments[sel], hyp[sel], n_hyp), params)
    out = np.full(vox.count.size, -1, dtype=np.int64)
    out[sel] = cluster[hyp[sel]]
    return out, n_cl


# ----------------------------------------------------------------------------------------------
# 5. growing and exclusive assignment


def _candidates(xyz: np.ndarray, vox: Voxels, keys: np.ndarray, cn: np.ndarray, cd: np.ndarray, thr: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points of the (plane, voxel) pairs ``keys`` (K,) = plane · V + voxel within ``thr`` of their plane:
    (pt, cl, dist) arrays, and the number of such points per pair (K,). ``xyz`` (N, 3) is in voxel
    order and ``pt`` are positions in it."""
    n_vox = vox.count.size
    cl_k, v_k = keys // n_vox, keys % n_vox
    pt = concat_ranges(vox.start[v_k], vox.count[v_k])
    pair = np.repeat(np.arange(keys.size), vox.count[v_k])
    cl = cl_k[pair]
    dist = (xyz[pt, 0] * cn[cl, 0] + xyz[pt, 1] * cn[cl, 1] + xyz[pt, 2] * cn[cl, 2]) + cd[cl]
    inl = np.abs(dist) <= thr
    hits = np.bincount(pair[inl], minlength=keys.size)
    return pt[inl], cl[inl], dist[inl], hits


def grow_planes(xyz: np.ndarray, vox: Voxels, cl_vox: np.ndarray, n_cl: int, params: PlaneParams
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Inliers of every plane: (pt, cl, dist) arrays (one entry per point), the planes' normals
    (C, 3) and offsets (C,), and C (clusters merged after the refit are renumbered).
    ``xyz`` (N, 3) holds the points in voxel order (``vox.order``): the gathers stay local; the
    returned ``pt`` are indices of the original points.

    Region growing over voxels: a plane starts from its hypothesis voxels and two rings around them;
    every voxel where at least half the points lie within the threshold passes the growth on to its
    26 neighbours, until no new voxel does. Planar voxels whose own normal disagrees with the plane
    are never examined. The points within the threshold of all examined voxels are the candidates.
    """
    thr = params.threshold
    cos_2a = math.cos(math.radians(min(2.0 * params.angle_deg, 60.0)))
    n_vox = vox.count.size
    base = np.flatnonzero(cl_vox >= 0)
    cn, cd, _, _ = fit_moments(sum_moments(vox.moments[base], cl_vox[base], n_cl))

    claimed = np.full(n_vox, -1, dtype=np.int64)  # the plane a voxel passes growth on for
    claimed[base] = cl_vox[base]

    def allowed(keys: np.ndarray) -> np.ndarray:
        v, c = keys % n_vox, keys // n_vox
        ok = (claimed[v] < 0) | (claimed[v] == c)
        return keys[ok & (~vox.planar[v] | (np.abs((vox.normal[v] * cn[c]).sum(1)) >= cos_2a))]

    def claim(keys: np.ndarray, hits: np.ndarray) -> np.ndarray:
        """Unclaimed voxels where at least half the points fit go to the plane fitting most of them."""
        v = keys % n_vox
        ok = (hits * 2 >= vox.count[v]) & (claimed[v] < 0)
        k, h = keys[ok], hits[ok]
        o = np.lexsort((k // n_vox, -h, k % n_vox))
        k = k[o]
        first = np.concatenate([[True], (k[1:] % n_vox) != (k[:-1] % n_vox)]) if k.size else np.zeros(0, bool)
        won = k[first]
        claimed[won % n_vox] = won // n_vox
        return won

    member = csr_matrix((np.ones(base.size, dtype=np.float32), (cl_vox[base], base)), shape=(n_cl, n_vox))
    step = vox.adj.astype(np.float32) + identity(n_vox, dtype=np.float32, format="csr")
    rings = (member @ step @ step).tocoo()
    keys = allowed(np.sort(rings.row.astype(np.int64) * n_vox + rings.col))
    visited = [keys]
    pt, cl, dist, hits = _candidates(xyz, vox, keys, cn, cd, thr)
    found = [(pt, cl, dist)]
    frontier = claim(keys, hits)
    for _ in range(_MAX_GROWTH):
        if frontier.size == 0:
            break
        owner, nb = _neighbours(vox, frontier % n_vox)
        new = sorted_unique((frontier // n_vox)[owner] * n_vox + nb)
        for seen in visited:
            pos = np.minimum(np.searchsorted(seen, new), seen.size - 1)
            new = new[seen[pos] != new]
        new = allowed(new)
        if new.size == 0:
            break
        visited.append(new)
        pt, cl, dist, hits = _candidates(xyz, vox, new, cn, cd, thr)
        found.append((pt, cl, dist))
        frontier = claim(new, hits)
    pt = np.concatenate([f[0] for f in found])
    cl = np.concatenate([f[1] for f in found])
    dist = np.concatenate([f[2] for f in found])

    def dist_of(pt_: np.ndarray, cl_: np.ndarray) -> np.ndarray:
        return (xyz[pt_, 0] * cn[cl_, 0] + xyz[pt_, 1] * cn[cl_, 1] + xyz[pt_, 2] * cn[cl_, 2]) + cd[cl_]

    # least-squares refit on the inliers, then test them again
    m = point_moments(xyz[pt], cl, n_cl)
    has = m[:, 0] >= 3
    rn, rd, _, _ = fit_moments(m)
    cn[has], cd[has] = rn[has], rd[has]
    dist = dist_of(pt, cl)
    inl = np.abs(dist) <= thr
    pt, cl, dist = pt[inl], cl[inl], dist[inl]
    # planes fitted to their points are accurate enough to merge the pieces the voxel hypotheses
    # left apart (thin strips of voxels give poor normals)
    merged, n_new = _merge_groups(m, params)
    if n_new < n_cl:
        cl = merged[cl]
        n_cl = n_new
        twice = np.flatnonzero(np.bincount(pt, minlength=xyz.shape[0])[pt] > 1)
        if twice.size:  # one pair per point and merged plane
            key = pt[twice] * n_cl + cl[twice]
            o = np.argsort(key, kind="stable")
            dup = np.zeros(pt.size, dtype=bool)
            dup[twice[o[1:][key[o][1:] == key[o][:-1]]]] = True
            pt, cl = pt[~dup], cl[~dup]
        cn, cd, _, _ = fit_moments(sum_moments(m, merged, n_cl))
        dist = dist_of(pt, cl)
        inl = np.abs(dist) <= thr
        pt, cl, dist = pt[inl], cl[inl], dist[inl]
    # exclusive assignment: a point claimed by several planes goes to the nearest
    claims = np.bincount(pt, minlength=xyz.shape[0])
    multi = claims[pt] > 1
    keep = ~multi
    sub = np.flatnonzero(multi)
    if sub.size:
        o = np.lexsort((cl[sub], np.abs(dist[sub]), pt[sub]))
        sp = pt[sub][o]
        first = np.concatenate([[True], sp[1:] != sp[:-1]])
        keep[sub[o[first]]] = True
    return vox.order[pt[keep]], cl[keep], dist[keep], cn, cd, n_cl


# ----------------------------------------------------------------------------------------------
# 6. splitting into connected supports, final fit and outline


def _cell_for(uv: np.ndarray, n_pts: int, coarse: float, params: PlaneParams) -> float:
    """Raster cell for a support: 1.5 × the point spacing, at most split_gap/2 unless the points are sparser."""
    lo, hi = ol.bounds(uv)
    i = ((uv[:, 0] - lo[0]) / coarse).astype(np.int64)
    j = ((uv[:, 1] - lo[1]) / coarse).astype(np.int64)
    occ = np.zeros((int((hi[0] - lo[0]) / coarse) + 1, int((hi[1] - lo[1]) / coarse) + 1), dtype=bool)
    occ[i, j] = True
    occupied = int(np.count_nonzero(occ))
    density = n_pts / (occupied * coarse * coarse)
    spacing = 1.0 / math.sqrt(density)
    cell = 1.5 * spacing
    cap = params.split_gap_m / 2.0
    if cell > cap:
        cell = max(cap, 1.1 * spacing)
    extent = hi - lo
    cells = (extent[0] / cell + 5) * (extent[1] / cell + 5)
    if cells > 6e6:  # keep the raster small on huge supports
        cell *= math.sqrt(cells / 6e6)
    return float(cell)


def split_supports(xyz: np.ndarray, pts: np.ndarray, normal: np.ndarray, offset: float, coarse: float,
           params: PlaneParams) -> tuple[list[np.ndarray], float]:
    """The 8-connected supports (sorted point index arrays) of one plane's inliers ``pts`` (M,, sorted)
    in its 2D frame, and the raster cell they were found at."""
    u, v = ol.plane_basis(normal)
    uv = ol.to_plane(xyz[pts], -offset * normal, u, v)
    cell = _cell_for(uv, pts.size, coarse, params)
    grid = ol.grid_for(uv, cell, pad=2)
    i, j = ol.cell_index(uv, grid)
    lab, count = ol.label_components(ol.occupancy(i, j, grid.shape))
    pl = lab[i, j]
    sizes = np.bincount(pl, minlength=count + 1)
    sizes[0] = 0
    keep = np.flatnonzero(sizes >= params.min_points)
    if keep.size == 0:
        return [], 0.0
    if keep.size == 1:
        return [pts[pl == keep[0]]], cell
    order = np.argsort(pl, kind="stable")
    bounds = np.searchsorted(pl[order], np.stack([keep, keep + 1]))
    return [pts[order[lo:hi]] for lo, hi in bounds.T], cell


def finish_support(xyz: np.ndarray, idx: np.ndarray, cell: float, params: PlaneParams) -> Piece | None:
    """Refit one connected support (sorted point indices ``idx`` (M,)), keep its inliers, outline it;
    None when too small."""
    thr = params.threshold
    p = xyz[idx]
    normals, offsets, _, _ = fit_moments(point_moments(p, None, 1))
    n, d = normals[0], float(offsets[0])
    dist = p @ n + d
    ok = np.abs(dist) <= thr
    if ok.sum() < params.min_points:
        return None
    idx, dist, p = idx[ok], dist[ok], p[ok]
    n_o, d_o = orient_planes(n, np.array([d]))
    n, d = n_o[0], float(d_o[0])
    u, v = ol.plane_basis(n)
    origin = -d * n
    uv = ol.to_plane(p, origin, u, v)
    outlines = ol.support_outline(uv, cell, close_cells=1, max_hole_area=max(params.min_area_m2, 4 * cell * cell))
    if not outlines or outlines[0].area < params.min_area_m2:
        return None
    best = outlines[0]
    rms = float(np.sqrt(np.mean(dist * dist)))
    boundary = ol.to_space(best.outer, origin, u, v)
    holes = [ol.to_space(h, origin, u, v) for h in best.holes]
    return Piece(idx=idx, normal=n, offset=d, rms=rms, area=best.area, boundary=boundary, holes=holes)
