"""The localisation experiment: a flight through a scene, every method in the same run.

Per scan (``scan_hz`` along the path at ``speed_mps``), with the same scan, odometry and GPS for all:

- ``ours``: planes of the scan (:mod:`workers.localize.scanplanes`), the consistent matcher, the
  filter (:mod:`workers.localize.fusion`);
- ``descriptor``: the same planes and filter with the dissertation's descriptor matcher;
- ``icp``: point-to-plane ICP (Open3D) of the scan against the map's survey cloud, seeded with its
  own previous estimate moved by the odometry;
- ``gicp``: GICP (small_gicp) of the scan against the same cloud, seeded the same way;
- ``gps``: the receiver's fixes (:mod:`workers.localize.gps`), nothing when there is no fix;
- ``dead_reckoning``: the odometry alone, for reference.

The map is what the pipeline's plane stage makes of the survey cloud (workers/planes/). The truth
weaves gently across the street and in height, with small roll and pitch, so no method can ride a
straight line.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from tiles.tolerance import tol
from workers.localize.fusion import FilterParams, PlaneEkf
from workers.localize.gps import GpsParams, GpsReceiver, Odometry, OdometryParams
from workers.localize.lidar import LidarParams, beam_directions, simulate_scan
from workers.localize.match import (
    DescriptorParams,
    MapPlanes,
    MatchParams,
    Prior,
    consistent_match,
    descriptor_match,
)
from workers.localize.pose import rot_xyz, rot_z, wrap, yaw_of
from workers.localize.scanplanes import ScanPlaneParams, extract_scan_planes
from workers.localize.world import FreeSpace, Raycaster, World

METHODS = ("ours", "descriptor", "icp", "gicp", "gps", "dead_reckoning")
#: the registration baselines (scan against the survey cloud)
REGISTRATION = ("icp", "gicp")


@dataclass(frozen=True)
class FlightParams:
    """speed_mps, scan_hz: how fast and how often; weave_m / weave_period_m: the truth's sideways
    sinusoid; heave_m: its vertical one; tilt_deg: roll/pitch amplitude; init_sigma_m,
    init_yaw_deg: how well the start is known; icp: run the ICP baseline (the slowest part)."""

    seed: int = 0
    speed_mps: float = 10.0
    scan_hz: float = 2.0
    weave_m: float = 1.5
    weave_period_m: float = 150.0
    heave_m: float = 1.0
    tilt_deg: float = 2.0
    init_sigma_m: float = 1.0
    init_yaw_deg: float = 1.0
    lidar: LidarParams = field(default_factory=lambda: LidarParams(azimuth_step_deg=0.4))
    planes: ScanPlaneParams = field(default_factory=ScanPlaneParams)
    match: MatchParams = field(default_factory=MatchParams)
    descriptor: DescriptorParams = field(default_factory=DescriptorParams)
    filter: FilterParams = field(default_factory=FilterParams)
    odometry: OdometryParams = field(default_factory=OdometryParams)
    gps: GpsParams = field(default_factory=GpsParams)
    icp: bool = True


def trajectory(world: World, params: FlightParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times (K,), positions (K, 3), rotations (K, 3, 3)) of the true flight along the world's path."""
    path = world.path
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.r_[0.0, np.cumsum(seg)]
    step = params.speed_mps / params.scan_hz
    s = np.arange(0.0, cum[-1] + tol.length, step)
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    f = (s - cum[k]) / seg[k]
    base = path[k] + f[:, None] * (path[k + 1] - path[k])
    d = (path[k + 1] - path[k]) / seg[k][:, None]
    perp = np.stack([-d[:, 1], d[:, 0], np.zeros(len(d))], axis=1)
    perp /= np.maximum(np.linalg.norm(perp, axis=1, keepdims=True), tol.zero)
    rng = np.random.default_rng(params.seed + 7919)
    phase = rng.uniform(0, 2 * math.pi, 2)
    w = 2 * math.pi * s / params.weave_period_m
    pos = base + perp * (params.weave_m * np.sin(w + phase[0]))[:, None]
    pos[:, 2] += params.heave_m * np.sin(0.7 * w + phase[1])
    vel = np.gradient(pos, axis=0)
    yaw = np.arctan2(vel[:, 1], vel[:, 0])
    tilt = math.radians(params.tilt_deg)
    roll = tilt * np.sin(1.3 * w + phase[0])
    pitch = -tilt * (0.5 + 0.5 * np.cos(0.9 * w + phase[1]))
    rots = np.stack([rot_xyz(r, p, y) for r, p, y in zip(roll, pitch, yaw, strict=True)])
    return s / params.speed_mps, pos, rots


def _tilt_of(rot: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) of R = Rz · Ry · Rx."""
    return math.atan2(float(rot[2, 1]), float(rot[2, 2])), math.asin(-max(-1.0, min(1.0, float(rot[2, 0]))))


class IcpTracker:
    """Point-to-plane ICP of each scan against the survey cloud (cropped around the seed), seeded
    with the previous estimate moved by the odometry."""

    def __init__(self, cloud: np.ndarray, voxel_m: float = 0.4, scan_voxel_m: float = 0.6,
                 max_corr_m: float = 1.0, crop_m: float = 80.0):
        import open3d as o3d

        self.o3d = o3d
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(cloud, float)))
        pc = pc.voxel_down_sample(voxel_m)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=1.0, max_nn=20))
        self.xyz = np.asarray(pc.points)
        self.nrm = np.asarray(pc.normals)
        self.scan_voxel = scan_voxel_m
        self.max_corr = max_corr_m
        self.crop = crop_m

    def register(self, scan: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """(4, 4) pose of the scan (sensor → map) from the (4, 4) seed."""
        o3d = self.o3d
        c = seed[:3, 3]
        m = (np.abs(self.xyz - c) <= self.crop).all(axis=1)
        if m.sum() < 3 or len(scan) < 3:
            return np.array(seed, float)  # no map (or no scan) around the seed: nothing to register, the seed stands
        target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.xyz[m]))
        target.normals = o3d.utility.Vector3dVector(self.nrm[m])
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(scan, float))).voxel_down_sample(self.scan_voxel)
        res = o3d.pipelines.registration.registration_icp(
            src, target, self.max_corr, seed, o3d.pipelines.registration.TransformationEstimationPointToPlane(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=30))
        return np.asarray(res.transformation)


class GicpTracker:
    """GICP (small_gicp, the ``bench`` extra) of each scan against the survey cloud, seeded like
    :class:`IcpTracker`: the map cloud is downsampled, its covariances and k-d tree are built once."""

    def __init__(self, cloud: np.ndarray, voxel_m: float = 0.4, scan_voxel_m: float = 0.6, max_corr_m: float = 1.0):
        try:
            import small_gicp
        except ImportError as exc:  # the bench extra
            raise ImportError("the GICP baseline needs small_gicp: pip install 'navtiles[bench]'") from exc

        self.sg = small_gicp
        self.target, self.tree = small_gicp.preprocess_points(np.asarray(cloud, float), downsampling_resolution=voxel_m,
                                                              num_neighbors=10)
        self.scan_voxel = scan_voxel_m
        self.max_corr = max_corr_m

    def register(self, scan: np.ndarray, seed: np.ndarray) -> np.ndarray:
        src, _ = self.sg.preprocess_points(np.asarray(scan, float), downsampling_resolution=self.scan_voxel,
                                           num_neighbors=10)
        res = self.sg.align(self.target, src, self.tree, init_T_target_source=seed, registration_type="GICP",
                            max_correspondence_distance=self.max_corr, max_iterations=30)
        return np.asarray(res.T_target_source)


@dataclass
class FlightResult:
    """Per scan: truth (K, 3); estimates per method (K, 3), NaN where a method gave nothing;
    localized (K,) ours accepted a plane update; unobservable (K,) number of axes ours could not
    see; timings per stage (s, summed); counts; matched: per scan, the ids of the map planes ours
    matched (empty when its update was refused)."""

    times: np.ndarray
    truth: np.ndarray
    estimates: dict[str, np.ndarray]
    localized: dict[str, np.ndarray]
    unobservable: np.ndarray
    scan_planes: np.ndarray
    timings: dict[str, float]
    gps_info: dict[str, float]
    matched: list[list[int]] = field(default_factory=list)


def _prior(ekf: PlaneEkf, roll: float, pitch: float) -> Prior:
    return Prior(position=ekf.position, position_cov=ekf.P[:3, :3] + np.eye(3) * 0.01,
                 rotation=rot_xyz(roll, pitch, ekf.yaw),
                 rotation_sigma_rad=math.sqrt(ekf.P[3, 3]) + math.radians(0.3))


def fly(world: World, mp: MapPlanes, params: FlightParams = FlightParams(), raycaster: Raycaster | None = None,
        icp: IcpTracker | None = None, gicp: GicpTracker | None = None) -> FlightResult:
    """Fly the world's path once (seeded by ``params.seed``) and localise with every method; the
    registration baselines run when their tracker is given (and ``params.icp``)."""
    rc = raycaster or Raycaster(world.triangles)
    times, truth, rots = trajectory(world, params)
    k_n = len(times)
    rng = np.random.default_rng(params.seed)
    odo = Odometry(params.odometry, seed=params.seed + 1)
    gps = GpsReceiver(rc, params.gps, seed=params.seed + 2)
    dirs = beam_directions(params.lidar)
    yaw_true = np.array([yaw_of(r) for r in rots])
    p0 = truth[0] + rng.normal(0, params.init_sigma_m, 3)
    y0 = yaw_true[0] + math.radians(rng.normal(0, params.init_yaw_deg))
    s0, sy = params.init_sigma_m, math.radians(params.init_yaw_deg)
    ss = params.odometry.scale_sigma
    filters = {"ours": PlaneEkf(p0, y0, s0, sy, ss, params.filter),
               "descriptor": PlaneEkf(p0, y0, s0, sy, ss, params.filter)}
    dr_p, dr_yaw = p0.copy(), y0
    trackers = {name: t for name, t in (("icp", icp), ("gicp", gicp)) if t is not None and params.icp}
    reg_pose = {}
    for name in trackers:
        reg_pose[name] = np.eye(4)
        reg_pose[name][:3, :3] = rot_xyz(*_tilt_of(rots[0]), y0)
        reg_pose[name][:3, 3] = p0
    est = {m: np.full((k_n, 3), np.nan) for m in METHODS}
    loc = {m: np.zeros(k_n, bool) for m in METHODS}
    unobs = np.zeros(k_n, np.int64)
    n_planes = np.zeros(k_n, np.int64)
    tm = {"scan_sim": 0.0, "planes": 0.0, "match_ours": 0.0, "match_descriptor": 0.0, "filter": 0.0, "icp": 0.0,
          "gicp": 0.0, "gps": 0.0}
    matched_ids: list[list[int]] = []
    fixes = 0
    for k in range(k_n):
        roll, pitch = odo.tilt(*_tilt_of(rots[k]))
        if k > 0:
            dt = times[k] - times[k - 1]
            dp, dyaw = odo.step(truth[k - 1], yaw_true[k - 1], truth[k], yaw_true[k], dt)
            var_p, var_y = odo.process_noise(dp, dt)
            for f in filters.values():
                f.predict(dp, dyaw, var_p, var_y)
            dr_p = dr_p + rot_z(dr_yaw) @ dp
            dr_yaw = wrap(dr_yaw + dyaw)
            for name, pose in reg_pose.items():  # each seeded with its own estimate moved by the odometry
                yaw_r = yaw_of(pose[:3, :3])
                seed = np.eye(4)
                seed[:3, :3] = rot_xyz(roll, pitch, yaw_r + dyaw)
                seed[:3, 3] = pose[:3, 3] + rot_z(yaw_r) @ dp
                reg_pose[name] = seed
        est["dead_reckoning"][k] = dr_p
        t = time.perf_counter()
        scan = simulate_scan(rc, rots[k], truth[k], params.lidar, rng, dirs)
        tm["scan_sim"] += time.perf_counter() - t
        t = time.perf_counter()
        sp = extract_scan_planes(scan, params.planes, params.lidar)
        tm["planes"] += time.perf_counter() - t
        n_planes[k] = len(sp)
        for name, f in filters.items():
            prior = _prior(f, roll, pitch)
            t = time.perf_counter()
            m = consistent_match(sp, mp, prior, params.match) if name == "ours" else \
                descriptor_match(sp, mp, prior, params.descriptor, params.match)
            tm[f"match_{name}"] += time.perf_counter() - t
            t = time.perf_counter()
            info = f.update(m)
            tm["filter"] += time.perf_counter() - t
            est[name][k] = f.position
            loc[name][k] = info.accepted
            if name == "ours":
                unobs[k] = 3 - info.observable_axes if info.accepted else 3
                matched_ids.append([int(mp.ids[j]) for j in m.map] if info.accepted else [])
        for name, tracker in trackers.items():
            t = time.perf_counter()
            reg_pose[name] = tracker.register(scan, reg_pose[name])
            tm[name] += time.perf_counter() - t
            est[name][k] = reg_pose[name][:3, 3]
            loc[name][k] = True
        t = time.perf_counter()
        fx = gps.fix(truth[k], float(times[k]))
        tm["gps"] += time.perf_counter() - t
        if fx.position is not None:
            est["gps"][k] = fx.position
            loc["gps"][k] = True
            fixes += 1
    return FlightResult(times=times, truth=truth, estimates=est, localized=loc, unobservable=unobs,
                        scan_planes=n_planes, timings=tm, gps_info={"fix_share": fixes / max(k_n, 1)},
                        matched=matched_ids)


# ----------------------------------------------------------------------------------------------
# metrics


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two point sets (tracks as their sampled positions)."""
    a = a[np.isfinite(a).all(axis=1)]
    b = b[np.isfinite(b).all(axis=1)]
    if not len(a) or not len(b):
        return math.nan
    return float(max(cKDTree(b).query(a)[0].max(), cKDTree(a).query(b)[0].max()))


def track_metrics(truth: np.ndarray, est: np.ndarray, free: FreeSpace | None = None) -> dict:
    """Errors of one estimated track: mean, standard error, ATE RMSE, max (over scans with an
    estimate), Hausdorff distance to the truth, share of scans with an estimate, and the scans whose
    estimate lies outside free space."""
    ok = np.isfinite(est).all(axis=1)
    e = np.linalg.norm(est[ok] - truth[ok], axis=1)
    out: dict[str, Any] = {"mean_m": float(e.mean()) if len(e) else math.nan,
                           "se_m": float(e.std(ddof=1) / math.sqrt(len(e))) if len(e) > 1 else math.nan,
                           "ate_rmse_m": float(np.sqrt((e**2).mean())) if len(e) else math.nan,
                           "max_m": float(e.max()) if len(e) else math.nan,
                           "hausdorff_m": hausdorff(est, truth), "available": float(ok.mean())}
    if free is not None:
        outside = np.zeros(len(est), bool)
        outside[ok] = ~free.contains(est[ok])
        out["outside_free"] = int(outside.sum())
        out["outside_free_idx"] = np.flatnonzero(outside).tolist()
    return out


def with_seed(params: FlightParams, seed: int) -> FlightParams:
    return replace(params, seed=seed)
