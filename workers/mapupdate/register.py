"""Registering a re-survey to the map: planes first, then ICP on the part of the scan that did not change.

1. **Planes.** The scan's planes (workers.planes.extract_planes) are matched to the map's by the
   localiser's consistent matcher (workers.localize.match.consistent_match): pose hypotheses from pairs
   of planes with distinct normals, scored by the planes they explain, refined by least squares
   (workers.localize.pose). The scan is expressed relative to a virtual sensor high above its centre
   (the matcher orients planes by the side the sensor is on); the prior is the identity with
   :attr:`RegisterParams.prior_sigma_m` and :attr:`RegisterParams.prior_rotation_deg` of doubt.
2. **The unchanged part.** After the coarse pose, a scan point belongs to the unchanged part when the
   map has a planar point within :attr:`RegisterParams.near_m` of it and the point lies within
   :attr:`RegisterParams.plane_m` of that map point's plane. A moved wall (1 m away), a new building,
   a new roof facet are farther than that from every map plane and are left out; what is left is the
   geometry scan and map share.
3. **ICP.** Open3D's point-to-plane ICP of that part against the map's planar points, whose normals are
   their planes' normals (exact, not estimated), with a shrinking correspondence distance
   (:attr:`RegisterParams.icp_distances_m`): a trimmed ICP, the last pass only pairs points within
   a few σ of the map.

The result maps scan points (map-local frame) onto the map: ``p_map = M · p_scan``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from workers.base import Progress, no_progress
from workers.localize.match import MapPlanes, MatchParams, Prior, consistent_match
from workers.localize.scanplanes import ScanPlanes
from workers.planes import PlaneParams, PlaneSet, extract_planes


@dataclass(frozen=True)
class RegisterParams:
    """How a scan is registered (lengths in metres, angles in degrees).

    prior_sigma_m / prior_rotation_deg: how far off the survey may be (1σ) before registration.
    sensor_height_m: height of the virtual sensor above the scan's top, for orienting planes.
    near_m / plane_m: a scan point is in the unchanged part when a map planar point is within
        ``near_m`` and the point is within ``plane_m`` of that point's plane (after the coarse pose).
    icp_distances_m: the correspondence distances of the ICP passes, largest first (trimming).
    icp_iterations: iterations per pass. voxel_m: the map's planar points and the scan's unchanged
        part are thinned to one point per voxel of this edge for ICP (0: no thinning); max_points:
        the unchanged part is then thinned evenly (every k-th point) to at most this many.
    min_planes: fewest plane correspondences the coarse step needs; with fewer, ICP starts from
        the identity.
    """

    prior_sigma_m: float = 2.0
    prior_rotation_deg: float = 2.0
    sensor_height_m: float = 60.0
    near_m: float = 1.0
    plane_m: float = 0.3
    icp_distances_m: tuple[float, ...] = (0.5, 0.25, 0.12)
    icp_iterations: int = 20
    voxel_m: float = 0.5
    max_points: int = 30_000
    min_planes: int = 3


@dataclass(frozen=True)
class Registration:
    """matrix (4, 4) float64: scan points in the map-local frame -> onto the map; residual_m: RMS
    point-to-plane distance of the unchanged part after ICP; planes_matched: plane correspondences of
    the coarse step; points_used: points of the unchanged part ICP ran on."""

    matrix: np.ndarray
    residual_m: float
    planes_matched: int
    points_used: int

    def to_json(self) -> dict:
        return {"transform": [[float(v) for v in row] for row in np.asarray(self.matrix)],
                "residual_m": float(self.residual_m), "planes_matched": int(self.planes_matched),
                "points_used": int(self.points_used)}

    def apply(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 3) points moved onto the map, float64."""
        m = np.asarray(self.matrix, dtype=np.float64)
        return np.asarray(xyz, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]

    @property
    def yaw_deg(self) -> float:
        return math.degrees(math.atan2(float(self.matrix[1, 0]), float(self.matrix[0, 0])))


def _scan_planes(planes: PlaneSet, xyz: np.ndarray, sensor: np.ndarray) -> ScanPlanes:
    """The scan's planes relative to ``sensor`` (sensor frame = map-local axes, origin at ``sensor``),
    oriented so the sensor is on their positive side."""
    ps = planes.planes
    n = np.array([p.normal for p in ps], float).reshape(-1, 3)
    d = np.array([p.offset for p in ps], float) + n @ sensor
    s = np.where(d < 0, -1.0, 1.0)
    cen = np.array([np.asarray(xyz[p.point_indices], float).mean(axis=0) for p in ps]).reshape(-1, 3) - sensor
    spread = np.array([np.sqrt(max(np.linalg.eigvalsh(np.cov(np.asarray(xyz[p.point_indices], float).T))[1], 0.0))
                       for p in ps])
    return ScanPlanes(normals=n * s[:, None], offsets=d * s, inliers=np.array([p.inliers for p in ps], np.int64),
                      centroids=cen, spread=spread, labels=planes.labels, method="voxels")


#: the map's points farther than this (m) beyond the ICP's reach from the posed scan are not read
NEAR_MARGIN_M = 5.0


def coarse_pose(map_planes: Sequence, scan_planes: PlaneSet, scan_xyz: np.ndarray,
                params: RegisterParams = RegisterParams()) -> tuple[np.ndarray, int]:
    """((4, 4) pose from plane correspondences, how many were used); identity and 0 when the planes
    do not fix a pose."""
    pts = np.asarray(scan_xyz)
    lo, hi = pts.min(axis=0).astype(float), pts.max(axis=0).astype(float)
    sensor = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] + params.sensor_height_m])
    scan = _scan_planes(scan_planes, pts, sensor)
    mp = MapPlanes.from_planes(map_planes)
    prior = Prior(position=sensor, position_cov=np.eye(3) * params.prior_sigma_m**2, rotation=np.eye(3),
                  rotation_sigma_rad=math.radians(params.prior_rotation_deg))
    reach = float(np.linalg.norm(hi - lo)) + params.sensor_height_m
    match = consistent_match(scan, mp, prior, MatchParams(max_range_m=reach, support_m=3.0, offset_m=0.3,
                                                          max_hypotheses=1500))
    m = np.eye(4)
    if match.pose is None or len(match) < params.min_planes or not match.pose.observability.observable.all():
        return m, 0 if match.pose is None else len(match)
    r, t = match.pose.rotation, match.pose.position
    m[:3, :3] = r
    m[:3, 3] = t - r @ sensor
    return m, len(match)


def _thin(xyz: np.ndarray, voxel: float, origin: np.ndarray | None = None) -> np.ndarray:
    """Indices of one point per voxel (the first) of a grid from ``origin`` (default: the points' minimum)."""
    if voxel <= 0 or len(xyz) == 0:
        return np.arange(len(xyz))
    key = np.floor((xyz - (xyz.min(axis=0) if origin is None else np.asarray(origin, np.float64))) / voxel).astype(np.int64)
    key -= key.min(axis=0)
    span = key.max(axis=0) + 1
    flat = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]
    _, first = np.unique(flat, return_index=True)
    return np.sort(first)


def register_scan(map_planes: Sequence, map_xyz: np.ndarray, map_labels: np.ndarray, scan_xyz: np.ndarray,
                  scan_planes: PlaneSet | None = None, params: RegisterParams = RegisterParams(),
                  plane_params: PlaneParams = PlaneParams(), progress: Progress = no_progress) -> Registration:
    """Register ``scan_xyz`` (N, 3, map-local frame) to a map: its planes (objects with ``id``,
    ``normal``, ``offset``, ``inliers``, ``boundary``), cloud (M, 3) and labels (M,) (plane id or -1).

    ``scan_planes``: the scan's planes if already extracted (else extracted here with ``plane_params``).
    """
    import open3d as o3d

    pts = np.asarray(scan_xyz, dtype=np.float64)
    progress("register", 0.0)
    if scan_planes is None:
        scan_planes = extract_planes(pts, plane_params)
    progress("register", 0.3)
    m0, n_planes = coarse_pose(map_planes, scan_planes, pts, params)
    progress("register", 0.5)

    labels = np.asarray(map_labels)
    all_xyz = np.asarray(map_xyz)
    # the map's planar points over the scan's box once posed, widened by what ICP may still move it
    moved0 = pts @ m0[:3, :3].T + m0[:3, 3]
    reach = params.near_m + max(params.icp_distances_m, default=0.0) + NEAR_MARGIN_M
    lo, hi = moved0[:, :2].min(axis=0) - reach, moved0[:, :2].max(axis=0) + reach
    on = np.flatnonzero((labels >= 0) & ((all_xyz[:, :2] >= lo) & (all_xyz[:, :2] <= hi)).all(axis=1))
    mxyz = all_xyz[on].astype(np.float64)
    keep = _thin(mxyz, params.voxel_m, origin=all_xyz.min(axis=0) if len(all_xyz) else None)
    mxyz, mlab = mxyz[keep], labels[on][keep]
    by_id = {int(p.id): (np.asarray(p.normal, float), float(p.offset)) for p in map_planes}
    ids = np.array(sorted(by_id), dtype=np.int64)
    normals = np.array([by_id[i][0] for i in ids]).reshape(-1, 3)
    offsets = np.array([by_id[i][1] for i in ids])
    row = np.searchsorted(ids, mlab)
    tree = cKDTree(mxyz)

    moved = pts @ m0[:3, :3].T + m0[:3, 3]
    dist, nn = tree.query(moved, distance_upper_bound=params.near_m)
    ok = np.isfinite(dist)
    r = row[nn[ok]]
    ok[ok] = np.abs(np.einsum("ij,ij->i", moved[ok], normals[r]) + offsets[r]) <= params.plane_m
    part = np.flatnonzero(ok)
    part = part[_thin(pts[part], params.voxel_m)]
    if len(part) > params.max_points:
        part = part[:: math.ceil(len(part) / params.max_points)]
    progress("register", 0.6)

    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(mxyz))
    target.normals = o3d.utility.Vector3dVector(normals[row])
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[part]))
    m = m0.copy()
    est = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    for k, dmax in enumerate(params.icp_distances_m):
        res = o3d.pipelines.registration.registration_icp(
            source, target, dmax, m, est,
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=params.icp_iterations,
                                                              relative_fitness=1e-9, relative_rmse=1e-9))
        m = np.asarray(res.transformation, dtype=np.float64).copy()
        progress("register", 0.6 + 0.4 * (k + 1) / len(params.icp_distances_m))
    # the residual: point-to-plane distance of the unchanged part to its nearest map point's plane
    final = pts[part] @ m[:3, :3].T + m[:3, 3]
    dist, nn = tree.query(final, distance_upper_bound=params.icp_distances_m[-1])
    good = np.isfinite(dist)
    r = row[nn[good]]
    e = np.einsum("ij,ij->i", final[good], normals[r]) + offsets[r]
    residual = float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")
    return Registration(matrix=m, residual_m=residual, planes_matched=int(n_planes), points_used=int(len(part)))
